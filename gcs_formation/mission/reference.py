"""Mission-schema reference, generated from the pydantic models of :mod:`gcs_formation.mission.schema`.

``schema_reference_markdown()`` walks :class:`~gcs_formation.mission.schema.Mission` and every
model nested in it (depth-first, each model once) and renders one Markdown section per model:
its docstring, where it sits in a mission file, and a table of its keys (type, default,
description). Everything comes from the models (``model_fields``, the field annotations and
their constraint metadata), so ``docs/mission-schema.md`` cannot drift from the schema:

    python -m gcs_formation.mission.reference --out docs/mission-schema.md    # regenerate
    python -m gcs_formation.mission.reference --check docs/mission-schema.md  # exit 1 if stale
"""

from __future__ import annotations

import argparse
import enum
import inspect
import math
import re
import sys
import types
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal, Union, get_args, get_origin

import annotated_types as at
from pydantic import BaseModel
from pydantic.fields import FieldInfo
from pydantic_core import PydanticUndefined

from gcs_formation.mission.schema import Mission

#: The command that regenerates the committed reference (quoted in the header and in --check).
REGENERATE_COMMAND = "python -m gcs_formation.mission.reference --out docs/mission-schema.md"

_UNION_ORIGINS = (Union, types.UnionType)
_SEQUENCE_ORIGINS = (list, tuple, set, frozenset)
_NONE = type(None)


# --------------------------------------------------------------------------- text helpers


def _rst_to_md(text: str) -> str:
    """reStructuredText inline markup of the schema docstrings -> Markdown."""
    text = re.sub(r"``(.+?)``", r"`\1`", text)
    # Sphinx roles (:mod:`x`, :class:`~a.B`) become plain code; "~" only shortens the name in Sphinx.
    return re.sub(r":[a-z]+:`~?([^`]+)`", r"`\1`", text)


def _one_line(text: str) -> str:
    """Collapse whitespace so a description fits in one table cell."""
    return " ".join(text.split())


def _escape_html(text: str) -> str:
    """Outside code spans, a ``<`` that could open an HTML tag (``<id>``) is escaped."""
    parts = text.split("`")
    parts[::2] = [re.sub(r"<(?=[A-Za-z/!?])", r"\\<", p) for p in parts[::2]]
    return "`".join(parts)


def _cell(text: str) -> str:
    """A table cell: pipes escaped (GFM splits cells on them, even inside code spans)."""
    return text.replace("|", "\\|")


def _anchor(model: type[BaseModel]) -> str:
    """The Markdown anchor of a model's section (its heading is the bare class name)."""
    return model.__name__.lower()


def _link(model: type[BaseModel]) -> str:
    return f"[{model.__name__}](#{_anchor(model)})"


def _intro(model: type[BaseModel]) -> list[str]:
    """The model's own docstring (not an inherited one), one Markdown paragraph per paragraph."""
    doc = model.__dict__.get("__doc__")
    if not doc:
        return []
    paragraphs = inspect.cleandoc(doc).split("\n\n")
    # Wrapped lines are joined so a continuation line can never turn into a Markdown list or heading.
    return [_escape_html(_rst_to_md(_one_line(p))) for p in paragraphs if p.strip()]


def _number(x: object) -> str:
    """A bound, short: 0, 1.5, 1.5708 (pi/2)."""
    if isinstance(x, bool) or not isinstance(x, int | float):
        return str(x)
    if isinstance(x, float) and math.isfinite(x) and x.is_integer():
        return str(int(x))
    return f"{x:.6g}" if isinstance(x, float) else str(x)


def _value(value: Any) -> str:
    """A default or Literal value as it would be written in the YAML mission file."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, enum.Enum):
        return _value(value.value)
    if isinstance(value, str):
        return "'" + value.replace("'", "''") + "'"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, BaseModel):
        return _value(value.model_dump(mode="json", exclude_defaults=True))
    if isinstance(value, dict):
        return "{" + ", ".join(f"{_value(k)}: {_value(v)}" for k, v in value.items()) + "}"
    if isinstance(value, list | tuple | set | frozenset):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    return repr(value)


# --------------------------------------------------------------------------- types


def _split_metadata(metadata: Sequence[Any]) -> tuple[list[Any], str | None]:
    """Constraint objects and the discriminator key, from Field metadata or Annotated extras.

    A nested ``Annotated[float, Field(gt=0)]`` carries a FieldInfo whose own ``.metadata``
    holds the constraints, so FieldInfos are flattened.
    """
    constraints: list[Any] = []
    discriminator: str | None = None
    for item in metadata:
        if isinstance(item, FieldInfo):
            inner, inner_disc = _split_metadata(item.metadata)
            constraints += inner
            if isinstance(item.discriminator, str):
                discriminator = item.discriminator
            discriminator = inner_disc or discriminator
        else:
            constraints.append(item)
    return constraints, discriminator


def _numeric_bounds(constraints: Sequence[Any]) -> str:
    """'1..254' for ge+le, else '> 0, < 1.5708' style comparisons; '' when unbounded."""
    bounds: dict[str, Any] = {}
    multiple_of = None
    for c in constraints:
        if isinstance(c, at.Interval):
            bounds.update({k: getattr(c, k) for k in ("gt", "ge", "lt", "le") if getattr(c, k) is not None})
        for key in ("gt", "ge", "lt", "le"):
            if isinstance(c, getattr(at, key.capitalize())):
                bounds[key] = getattr(c, key)
        if isinstance(c, at.MultipleOf):
            multiple_of = c.multiple_of
    parts: list[str] = []
    if set(bounds) == {"ge", "le"}:
        parts.append(f"{_number(bounds['ge'])}..{_number(bounds['le'])}")
    else:
        symbols = {"gt": ">", "ge": ">=", "lt": "<", "le": "<="}
        parts += [f"{symbols[k]} {_number(bounds[k])}" for k in ("gt", "ge", "lt", "le") if k in bounds]
    if multiple_of is not None:
        parts.append(f"multiple of {_number(multiple_of)}")
    return ", ".join(parts)


def _other_constraints(constraints: Sequence[Any]) -> list[str]:
    """Length and pattern constraints, as short phrases."""
    lo = next((c.min_length for c in constraints if isinstance(c, at.MinLen)), None)
    hi = next((c.max_length for c in constraints if isinstance(c, at.MaxLen)), None)
    phrases: list[str] = []
    if lo is not None and hi is not None:
        phrases.append(f"length {lo}..{hi}")
    elif lo is not None:
        phrases.append(f"min length {lo}")
    elif hi is not None:
        phrases.append(f"max length {hi}")
    # Pydantic keeps `pattern=` (and allow_inf_nan, which StrictModel already forbids) in a general
    # metadata object of its own; only the public attribute name is relied on.
    pattern = next((getattr(c, "pattern", None) for c in constraints if getattr(c, "pattern", None)), None)
    if pattern is not None:
        phrases.append(f"matching `{pattern}`")
    return phrases


def _with_constraints(name: str, constraints: Sequence[Any]) -> str:
    """``float > 0``, ``int 1..254``, ``str (min length 1)``."""
    out = name
    bounds = _numeric_bounds(constraints)
    if bounds:
        out += f" {bounds}"
    others = _other_constraints(constraints)
    if others:
        out += f" ({', '.join(others)})"
    return out


def _discriminator_value(model: type[BaseModel], key: str) -> str | None:
    """The Literal value of ``model``'s discriminator field (``law: pigeon_apf``), if it has one."""
    field = model.model_fields.get(key)
    if field is None or get_origin(field.annotation) is not Literal:
        return None
    return " | ".join(str(v) for v in get_args(field.annotation))


def _render_type(tp: Any, constraints: Sequence[Any] = (), discriminator: str | None = None) -> str:
    """A readable type: ``float > 0``, ``list[VehicleConfig]``, ``'a' | 'b'``, ``... | null``.

    ``constraints`` are those of an enclosing Field / Annotated; on a union they apply to its
    non-null members (that is how pydantic applies them to ``X | None``).
    """
    origin = get_origin(tp)
    if origin is Annotated:
        base, *extras = get_args(tp)
        inner, inner_disc = _split_metadata(extras)
        return _render_type(base, [*constraints, *inner], inner_disc or discriminator)
    if origin in _UNION_ORIGINS:
        members = get_args(tp)
        # null last: 'float > 0 | null' reads as "a float, or null".
        ordered = [m for m in members if m is not _NONE] + [m for m in members if m is _NONE]
        rendered = []
        for member in ordered:
            if member is _NONE:
                rendered.append("null")
                continue
            text = _render_type(member, constraints)
            tag = _discriminator_value(member, discriminator) if _is_model(member) and discriminator else None
            rendered.append(f"{text} (`{discriminator}: {tag}`)" if tag is not None else text)
        return " | ".join(rendered)
    if origin is Literal:
        return " | ".join(f"`{_value(v)}`" for v in get_args(tp))
    if origin in _SEQUENCE_ORIGINS:
        args = get_args(tp)
        if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
            inner_text = f"{_render_type(args[0])}, ..."
        else:
            inner_text = ", ".join(_render_type(a) for a in args)
        return _with_constraints(f"{origin.__name__}[{inner_text}]", constraints)
    if origin is dict:
        key, val = get_args(tp)
        return _with_constraints(f"dict[{_render_type(key)}, {_render_type(val)}]", constraints)
    if tp is _NONE:
        return "null"
    if tp is Any:
        return "any"
    if _is_model(tp):
        return _link(tp)
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return " | ".join(f"`{_value(m.value)}`" for m in tp)
    name = tp.__name__ if isinstance(tp, type) else str(tp)
    return _with_constraints(name, constraints)


def _is_model(tp: Any) -> bool:
    return isinstance(tp, type) and issubclass(tp, BaseModel)


def _field_type(field: FieldInfo) -> str:
    constraints, disc = _split_metadata(field.metadata)
    discriminator = field.discriminator if isinstance(field.discriminator, str) else disc
    return _render_type(field.annotation, constraints, discriminator)


def _field_default(field: FieldInfo) -> str:
    if field.default_factory is not None:
        if getattr(field, "default_factory_takes_data", False):
            return "computed"  # depends on the other keys; cannot be shown as one value
        value = field.default_factory()  # type: ignore[call-arg]
    elif field.default is PydanticUndefined:
        return "required"
    else:
        value = field.default
    if isinstance(value, BaseModel) and not value.model_dump(exclude_defaults=True):
        return "all defaults"
    return f"`{_value(value)}`"


# --------------------------------------------------------------------------- walking the models


@dataclass(frozen=True)
class _Nested:
    """A model found inside a field's type, with the path suffix and tag that lead to it."""

    model: type[BaseModel]
    suffix: str  # '[]' for list items, '.<key>' for dict values
    tag: str | None  # 'law: pigeon_apf' for a member of a discriminated union


def _nested_models(tp: Any, suffix: str = "", discriminator: str | None = None) -> Iterator[_Nested]:
    """Models inside a type, in the order they appear."""
    origin = get_origin(tp)
    if origin is Annotated:
        base, *extras = get_args(tp)
        _, disc = _split_metadata(extras)
        yield from _nested_models(base, suffix, disc or discriminator)
    elif origin in _UNION_ORIGINS:
        for member in get_args(tp):
            if _is_model(member) and discriminator:
                value = _discriminator_value(member, discriminator)
                tag = f"{discriminator}: {value}" if value is not None else None
                yield _Nested(member, suffix, tag)
            else:
                yield from _nested_models(member, suffix)
    elif origin in _SEQUENCE_ORIGINS:
        for arg in get_args(tp):
            if arg is not Ellipsis:
                yield from _nested_models(arg, suffix + "[]")
    elif origin is dict:
        yield from _nested_models(get_args(tp)[1], suffix + ".<key>")
    elif _is_model(tp):
        yield _Nested(tp, suffix, None)


def _key(name: str, field: FieldInfo) -> str:
    """The key as written in the mission file (the alias when there is one)."""
    return field.alias or name


def _walk(root: type[BaseModel]) -> tuple[list[type[BaseModel]], dict[type[BaseModel], list[str]]]:
    """Models depth-first from ``root`` (each once, first visit order) and every path to each."""
    order: list[type[BaseModel]] = []
    paths: dict[type[BaseModel], list[str]] = {}

    def visit(model: type[BaseModel], path: str, tag: str | None, stack: tuple[type[BaseModel], ...]) -> None:
        if model not in paths:
            order.append(model)
            paths[model] = []
        if path:
            where = f"`{path}`" + (f" (`{tag}`)" if tag else "")
            if where not in paths[model]:
                paths[model].append(where)
        if model in stack:
            return  # a recursive model: its fields are already being walked
        for name, field in model.model_fields.items():
            disc = field.discriminator if isinstance(field.discriminator, str) else None
            field_path = f"{path}.{_key(name, field)}" if path else _key(name, field)
            for nested in _nested_models(field.annotation, discriminator=disc):
                visit(nested.model, field_path + nested.suffix, nested.tag, (*stack, model))

    visit(root, "", None, ())
    return order, paths


# --------------------------------------------------------------------------- rendering


def _header(models: Sequence[type[BaseModel]]) -> list[str]:
    lines = [
        "# Mission file reference",
        "",
        "<!-- Generated file: do not edit by hand. -->",
        "",
        "Generated from the pydantic models in `gcs_formation/mission/schema.py` by",
        f"`{REGENERATE_COMMAND}`;",
        "`tests/unit/test_mission_reference.py` fails when it is out of date.",
        "",
        "Every position is NED (North, East, Down) in metres about the mission origin. The unit of",
        "every key is in its name (`_m`, `_m_s`, `_s`, `_deg`, `_rad`, `_hz`, ...) and its description.",
    ]
    if all(m.model_config.get("extra") == "forbid" for m in models):
        lines += ["Unknown keys are rejected."]
    lines += [
        "",
        "In the tables, *type* gives bounds (`float > 0`, `int 1..254`), the choices of a key",
        "(`'a'` \\| `'b'`) and `null` when the key may be null; a key whose *default* is `required`",
        "must be given, any other may be left out. Rules between keys (exactly one of, ids that must",
        "exist, ...) are in the section texts and in `gcs_formation/mission/checks.py`.",
        "",
        "## Contents",
        "",
    ]
    lines += [f"- {_link(m)}" for m in models]
    return lines


def _section(model: type[BaseModel], where: Sequence[str]) -> list[str]:
    lines = ["", f"## {model.__name__}", ""]
    for paragraph in _intro(model):
        lines += [paragraph, ""]
    lines += ["Key path: " + (", ".join(where) if where else "the top level of the mission file") + ".", ""]
    lines += ["| key | type | default | description |", "| --- | --- | --- | --- |"]
    for name, field in model.model_fields.items():
        description = _escape_html(_rst_to_md(_one_line(field.description or "")))
        cells = [f"`{_key(name, field)}`", _field_type(field), _field_default(field), description]
        lines.append("| " + " | ".join(_cell(c) for c in cells) + " |")
    return lines


def schema_reference_markdown() -> str:
    """The Markdown reference of the mission schema (``docs/mission-schema.md``); pure, no I/O."""
    models, paths = _walk(Mission)
    lines = _header(models)
    for model in models:
        lines += _section(model, paths[model])
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- command


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m gcs_formation.mission.reference [--check FILE | --out FILE]``; returns the exit code."""
    parser = argparse.ArgumentParser(
        prog="python -m gcs_formation.mission.reference",
        description="Print the mission-schema reference (Markdown) generated from the pydantic models.",
    )
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--out", metavar="FILE", type=Path, help="write the reference to FILE")
    group.add_argument(
        "--check", metavar="FILE", type=Path, help="exit 1 if FILE differs from the generated reference"
    )
    args = parser.parse_args(argv)
    text = schema_reference_markdown()
    if args.check is not None:
        try:
            current = args.check.read_text(encoding="utf-8")
        except FileNotFoundError:
            current = None  # a missing file is as stale as a wrong one
        if current != text:
            command = f"python -m gcs_formation.mission.reference --out {args.check}"
            print(f"{args.check} is out of date: run {command}", file=sys.stderr)
            return 1
        return 0
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text, encoding="utf-8", newline="\n")
        return 0
    sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
