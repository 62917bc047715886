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
        if isinstance(node, list) and isinstance(part, int) and 0 <= part < len(node):
            kept.append(part)
            node = node[part]
            continue
        if not last and isinstance(part, str) and not isinstance(node, (dict, list)):
            continue
        kept.append(part)
    return tuple(kept)


def _shown(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= _MAX_SHOWN else text[: _MAX_SHOWN - 3] + "..."


def _expectation(error: dict[str, Any]) -> str:
    kind = error["type"]
    if kind == "missing":
        return "missing required key"
    if kind == "extra_forbidden":
        return "unknown key (not part of mission schema v1)"
    msg = str(error["msg"])
    msg = msg.replace("Input should be", "expected").replace("Value error, ", "")
    if kind.startswith(("literal_", "int_", "float_", "greater", "less", "string_", "bool_",
                        "too_", "tuple_", "list_", "dict_", "finite_", "union_tag")):
        msg += f", got {_shown(error.get('input'))}"
    return msg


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
        # Pydantic reports every branch of a failed union; the deepest one is the real cause.
        first = max(errors, key=lambda e: len(e["loc"]))
        if first["type"] == "union_tag_invalid" or len(errors) == 1:
            first = errors[0] if first["type"] != "union_tag_invalid" else first
        path = format_key_path(_strip_union_tags(tuple(first["loc"]), data))
        more = f" (and {len(errors) - 1} more error(s))" if len(errors) > 1 else ""
        raise MissionConfigError(file, path, _expectation(first) + more) from None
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
