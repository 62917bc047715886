"""Load a mission file: YAML -> validated :class:`Mission`, or one clear MissionConfigError.

The error names the file, the key path (``formation.gains.k_p``, ``vehicles[2].id``) and
what was expected; it never leaks a traceback or a pydantic dump.
"""

from __future__ import annotations

import re
import reprlib
from functools import cache
from pathlib import Path
from typing import Any, get_args

import yaml
from pydantic import BaseModel, ValidationError
from pydantic_core import ErrorDetails
from yaml.composer import ComposerError
from yaml.constructor import ConstructorError

from gcs_formation.errors import MissionConfigError
from gcs_formation.mission.checks import check_mission
from gcs_formation.mission.schema import Mission

_MAX_SHOWN = 60
_PLAIN_KEY = re.compile(r"^[A-Za-z0-9_]+$")
# A mission is a few hundred values and six levels deep; far beyond that the file is
# broken or hostile (a YAML alias "bomb" expands to billions of values from a few lines).
_MAX_DEPTH = 64
_MAX_VALUES = 200_000
_REPR = reprlib.Repr()
_REPR.maxlevel = 3
_REPR.maxlist = _REPR.maxtuple = _REPR.maxdict = _REPR.maxset = 6
_REPR.maxstring = _REPR.maxother = _REPR.maxlong = _MAX_SHOWN


class _MissionLoader(yaml.SafeLoader):
    """Safe YAML with three refusals a plain ``safe_load`` lacks: a key given twice in
    one mapping (the second would silently win), nesting deeper than ``_MAX_DEPTH`` (the
    recursive composer would overflow the stack) and values its constructors cannot
    build (a date like 2001-13-45, an integer of 5000 digits), each with its position."""

    _depth = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        self._depth += 1
        try:
            if self._depth > _MAX_DEPTH:
                mark = self.peek_event().start_mark
                raise ComposerError(None, None, f"nested deeper than {_MAX_DEPTH} levels", mark)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node: Any, deep: bool = False) -> dict[Any, Any]:
        if isinstance(node, yaml.MappingNode):
            self.flatten_mapping(node)  # merge keys (<<) first: an override is not a duplicate
            seen: set[Any] = set()
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=True)
                try:
                    duplicate = key in seen
                    seen.add(key)
                except TypeError:
                    continue  # unhashable: the base class reports it
                if duplicate:
                    raise ConstructorError(
                        None, None, f"duplicate key {_REPR.repr(key)}", key_node.start_mark
                    )
        return super().construct_mapping(node, deep=deep)

    def construct_object(self, node: Any, deep: bool = False) -> Any:
        try:
            return super().construct_object(node, deep=deep)
        except (ValueError, OverflowError, TypeError) as exc:
            if isinstance(exc, yaml.YAMLError):
                raise
            reason = str(exc).split(":")[0]  # e.g. "month must be in 1..12"
            raise ConstructorError(None, None, f"invalid value ({reason})", node.start_mark) from None


def format_key_path(loc: tuple[Any, ...], data: Any = None) -> str:
    """('vehicles', 2, 'id') -> 'vehicles[2].id'.

    With the document ``data``, a part is written by what it indexes: ``[2]`` for a list
    item, ``.4`` for a mapping key even when the key is a number (a vehicle id:
    ``formation.setpoints_body_m.4``); without it, every int is an index.
    """
    out = ""
    node = data
    for part in loc:
        in_list = isinstance(node, list) if data is not None else isinstance(part, int)
        if in_list and isinstance(part, int):
            out += f"[{part}]"
        else:
            name = str(part)
            if isinstance(part, str) and not _PLAIN_KEY.match(part):
                name = _shown(part)  # '' or 'a.b' or 'x[1]': quoted, so the path stays readable
            out += ("." if out else "") + name
        try:
            node = node[part] if isinstance(node, (dict, list)) else None
        except (KeyError, IndexError, TypeError):
            node = None
    return out


def _strip_union_tags(loc: tuple[Any, ...], data: Any) -> tuple[Any, ...]:
    """Drop the discriminator/union tags pydantic inserts into ``loc`` (e.g. 'pigeon_apf')."""
    kept: list[Any] = []
    node = data
    if loc and loc[-1] == "[key]":  # pydantic's tag for a bad mapping key: the path ends at the key
        loc = loc[:-1]
    for i, part in enumerate(loc):
        last = i == len(loc) - 1
        if isinstance(node, dict):
            if part in node:
                kept.append(part)
                node = node[part]
            elif last:
                kept.append(part)
            continue  # a tag that is not a key of the input
        if isinstance(node, list):
            if isinstance(part, int) and 0 <= part < len(node):
                kept.append(part)
                node = node[part]
            elif isinstance(part, int):
                kept.append(part)
            continue  # a str here is a union tag
        if isinstance(part, str) and not isinstance(node, (dict, list)):
            continue  # below a scalar only a union member's tag ('constrained-int')
        kept.append(part)
    return tuple(kept)


def _shown(value: Any) -> str:
    """A short one-line repr (bounded in time too: the value may be an alias bomb)."""
    text = _REPR.repr(value).replace("\n", "\\n")
    return text if len(text) <= _MAX_SHOWN else text[: _MAX_SHOWN - 3] + "..."


@cache
def _boolean_fields() -> frozenset[str]:
    """Names of the schema's boolean fields (the only places a YAML true/false belongs)."""
    names: set[str] = set()
    seen: set[type] = set()

    def visit(tp: Any) -> None:
        for arg in get_args(tp):
            visit(arg)
        if isinstance(tp, type) and issubclass(tp, BaseModel) and tp not in seen:
            seen.add(tp)
            for name, info in tp.model_fields.items():
                if info.annotation is bool or bool in get_args(info.annotation):
                    names.add(name)
                visit(info.annotation)

    visit(Mission)
    return frozenset(names)


def _check_size(data: Any, file: str) -> None:
    """Refuse a cyclic document (an alias inside itself), one deeper than ``_MAX_DEPTH``
    or one that expands to more than ``_MAX_VALUES`` values, before anything walks it
    recursively (validation, error messages). Iterative, so it cannot overflow itself.

    Also refuse a YAML boolean anywhere but a boolean field: pydantic would silently read
    ``id: true`` as 1 and ``k_p: yes`` as 1.0 (YAML 1.1 reads yes/no/on/off as booleans).
    """
    count = 0
    stack: list[tuple[Any, tuple[Any, ...], bool]] = [(data, (), False)]
    on_path: set[int] = set()
    booleans = _boolean_fields()
    while stack:
        node, loc, leaving = stack.pop()
        if leaving:
            on_path.discard(id(node))
            continue
        if isinstance(node, bool) and not (loc and isinstance(loc[-1], str) and loc[-1] in booleans):
            raise MissionConfigError(
                file,
                format_key_path(loc, data),
                f"expected a number or a name, got {node} (YAML reads true/false/yes/no/on/off "
                "as booleans; quote the word if you mean it)",
            )
        if isinstance(node, dict):
            flag = next((k for k in node if isinstance(k, bool)), None)
            if flag is not None:
                raise MissionConfigError(
                    file,
                    format_key_path((*loc, str(flag)), data),
                    f"expected an id or a name as key, got the boolean {flag} (YAML reads "
                    "true/false/yes/no/on/off as booleans)",
                )
        count += 1
        if count > _MAX_VALUES:
            raise MissionConfigError(  # named at its top-level key: where the alias sits
                file,
                format_key_path(loc[:1], data),
                f"the document expands to more than {_MAX_VALUES} values (YAML aliases?); "
                "a mission has a few hundred",
            )
        if not isinstance(node, (dict, list)):
            continue
        if id(node) in on_path:
            raise MissionConfigError(
                file, format_key_path(loc, data), "a YAML alias inside itself (the document is cyclic)"
            )
        if len(loc) > _MAX_DEPTH:
            raise MissionConfigError(
                file, format_key_path(loc[:_MAX_DEPTH], data), f"nested deeper than {_MAX_DEPTH} levels"
            )
        on_path.add(id(node))
        stack.append((node, loc, True))
        items = node.items() if isinstance(node, dict) else enumerate(node)
        stack.extend((value, (*loc, key), False) for key, value in items)


def _expectation(error: ErrorDetails) -> str:
    kind = error["type"]
    ctx = error.get("ctx") or {}
    got = f", got {_shown(error.get('input'))}"
    if kind == "missing":
        return "missing required key"
    if kind == "extra_forbidden":
        return "unknown key (not part of mission schema v1)"
    if kind == "too_short":
        return f"expected at least {ctx.get('min_length')} item(s){got}"
    if kind == "too_long":
        return f"expected at most {ctx.get('max_length')} item(s){got}"
    if kind == "union_tag_not_found":
        return f"missing key {ctx.get('discriminator', '')} (one of {ctx.get('expected_tags', '?')})"
    if kind == "union_tag_invalid":
        return f"expected {ctx.get('discriminator', '')} to be one of {ctx.get('expected_tags')}{got}"
    if kind == "value_error":
        return str(error["msg"]).removeprefix("Value error, ")
    msg = str(error["msg"]).replace("Input should be", "expected")
    return msg + got


def parse_mission(data: Any, file: str) -> Mission:
    """Validate already-parsed YAML/JSON ``data`` from ``file`` (used for messages)."""
    if data is None:
        raise MissionConfigError(file, "", "the file is empty; expected a mapping with schema_version: 1")
    if not isinstance(data, dict):
        raise MissionConfigError(file, "", f"expected a mapping at the top level, got {type(data).__name__}")
    _check_size(data, file)
    odd = [k for k in data if not isinstance(k, str)]
    if odd:  # a model's keys are names; pydantic would not say which key is wrong
        raise MissionConfigError(
            file, _shown(odd[0]), "unknown key (keys are names; not part of mission schema v1)"
        )
    try:
        mission = Mission.model_validate(data)
    except ValidationError as exc:
        errors = exc.errors(include_url=False)
        # For a plain union (e.g. ``Vec3 | None``) pydantic reports one error per branch,
        # all under the same key; the first error in file order is the one to show.
        first = errors[0]
        loc = _strip_union_tags(tuple(first["loc"]), data)
        expected = _expectation(first)
        if first["type"] == "missing" and loc and isinstance(loc[-1], int):
            # Items missing from a fixed-length list (a Vec3 given two numbers): one error
            # per missing index; say how many the list needs.
            need = 1 + max(
                int(e_loc[-1])
                for e in errors
                if e["type"] == "missing"
                for e_loc in [_strip_union_tags(tuple(e["loc"]), data)]
                if e_loc[:-1] == loc[:-1] and isinstance(e_loc[-1], int)
            )
            given = sum(
                1
                for e in errors
                if e["type"] == "missing" and _strip_union_tags(tuple(e["loc"]), data)[:-1] == loc[:-1]
            )
            errors = errors[given - 1 :]  # the missing items are one problem
            expected = f"expected at least {need} item(s), got {_shown(first.get('input'))}"
            loc = loc[:-1]
        path = format_key_path(loc, data)
        more = f" (and {len(errors) - 1} more error(s))" if len(errors) > 1 else ""
        raise MissionConfigError(file, path, expected + more) from None
    problems = check_mission(mission)
    if problems:
        path, expected = problems[0]
        more = f" (and {len(problems) - 1} more error(s))" if len(problems) > 1 else ""
        raise MissionConfigError(file, path, expected + more)
    return mission


def load_mission(path: str | Path) -> Mission:
    """Read and validate a mission file; raise :class:`MissionConfigError` on any problem."""
    file = str(path)
    try:
        raw = Path(path).read_bytes()
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise MissionConfigError(
            file, "", f"cannot read the file: {exc.__class__.__name__}: {reason}"
        ) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        column = exc.start - (raw.rfind(b"\n", 0, exc.start) + 1) + 1  # in bytes
        raise MissionConfigError(
            file,
            f"line {line}, column {column}",
            f"not UTF-8 text (byte 0x{raw[exc.start]:02x}); save the file as UTF-8",
        ) from None
    try:
        data = yaml.load(text, Loader=_MissionLoader)  # a SafeLoader subclass
    except yaml.reader.ReaderError as exc:  # a character YAML does not allow (NUL, ...)
        pos = int(exc.position)
        line = text.count("\n", 0, pos) + 1
        column = pos - (text.rfind("\n", 0, pos) + 1) + 1
        raise MissionConfigError(
            file,
            f"line {line}, column {column}",
            f"invalid YAML: character {ord(text[pos]):#06x} is not allowed",
        ) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise MissionConfigError(file, where, f"invalid YAML: {problem}") from None
    except RecursionError:
        raise MissionConfigError(file, "", f"invalid YAML: nested deeper than {_MAX_DEPTH} levels") from None
    return parse_mission(data, file)
