"""Load a mission file: YAML -> validated :class:`Mission`, or one clear MissionConfigError.

The error names the file, the key path (``formation.gains.k_p``, ``vehicles[2].id``) and
what was expected; it never leaks a traceback or a pydantic dump.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from gcs_formation.errors import MissionConfigError
from gcs_formation.mission.checks import check_mission
from gcs_formation.mission.schema import Mission

_MAX_SHOWN = 60


def format_key_path(loc: tuple[Any, ...]) -> str:
    """('vehicles', 2, 'id') -> 'vehicles[2].id'."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def _strip_union_tags(loc: tuple[Any, ...], data: Any) -> tuple[Any, ...]:
    """Drop the discriminator/union tags pydantic inserts into ``loc`` (e.g. 'pigeon_apf')."""
    kept: list[Any] = []
    node = data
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
        if not last and isinstance(part, str) and not isinstance(node, (dict, list)):
            continue
        kept.append(part)
    return tuple(kept)


def _shown(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= _MAX_SHOWN else text[: _MAX_SHOWN - 3] + "..."


def _expectation(error: dict[str, Any]) -> str:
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
        raise MissionConfigError(
            file, "", f"expected a mapping at the top level, got {type(data).__name__}"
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
            expected = f"expected at least {loc[-1] + 1} items, got {_shown(first.get('input'))}"
            loc = loc[:-1]
        path = format_key_path(loc)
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
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionConfigError(file, "", f"cannot read the file: {exc.__class__.__name__}: {exc}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise MissionConfigError(file, where, f"invalid YAML: {problem}") from None
    return parse_mission(data, file)
