"""The mission-schema reference is generated from the pydantic models and committed up to date.

``docs/mission-schema.md`` must equal ``schema_reference_markdown()``; the walk over the models
here is independent of the generator's, so a model or field it missed would show.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path
from typing import Any, Literal, get_args, get_origin

import pytest
from pydantic import BaseModel

from gcs_formation.mission.reference import REGENERATE_COMMAND, main, schema_reference_markdown
from gcs_formation.mission.schema import FlightConfig, Mission

REPO = Path(__file__).resolve().parents[2]
DOC = REPO / "docs" / "mission-schema.md"


@pytest.fixture(scope="module")
def markdown() -> str:
    return schema_reference_markdown()


def _models_in(tp: Any) -> list[type[BaseModel]]:
    """Every model anywhere inside a type (unions, Annotated, containers)."""
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return [tp]
    return [m for arg in get_args(tp) for m in _models_in(arg)]


def _reachable(root: type[BaseModel]) -> list[type[BaseModel]]:
    seen: list[type[BaseModel]] = []
    todo = [root]
    while todo:
        model = todo.pop()
        if model in seen:
            continue
        seen.append(model)
        for field in model.model_fields.values():
            todo += _models_in(field.annotation)
    return seen


def _sections(markdown: str) -> dict[str, str]:
    """Model name -> its section text."""
    chunks = re.split(r"^## ", markdown, flags=re.MULTILINE)[1:]
    return {chunk.split("\n", 1)[0].strip(): chunk for chunk in chunks}


def _row(markdown: str, model: type[BaseModel], key: str) -> str:
    section = _sections(markdown)[model.__name__]
    rows = [line for line in section.splitlines() if line.startswith(f"| `{key}` |")]
    assert len(rows) == 1, f"{model.__name__}.{key}: expected one table row, got {rows}"
    return rows[0]


def _as_rendered(description: str) -> str:
    """A description as the table shows it: one line, RST ``code`` as `code`, pipes escaped."""
    text = " ".join(description.split()).replace("``", "`")
    return text.replace("|", "\\|")


def test_committed_reference_is_up_to_date(markdown: str) -> None:
    assert DOC.is_file(), f"{DOC.relative_to(REPO)} is missing: run {REGENERATE_COMMAND}"
    assert DOC.read_text(encoding="utf-8") == markdown, (
        f"{DOC.relative_to(REPO)} is out of date with the mission schema: run {REGENERATE_COMMAND}"
    )


def test_header_says_generated_and_frame(markdown: str) -> None:
    head = markdown.split("\n## ", 1)[0]
    assert REGENERATE_COMMAND in head
    assert "NED" in head and "metres about the mission origin" in head


def test_every_reachable_field_is_documented(markdown: str) -> None:
    sections = _sections(markdown)
    models = _reachable(Mission)
    assert len(models) > 20  # the walk itself reached the nested models
    for model in models:
        assert model.__name__ in sections, f"no section for {model.__name__}"
        for name, field in model.model_fields.items():
            row = _row(markdown, model, field.alias or name)
            if field.description:
                assert _as_rendered(field.description) in row, f"{model.__name__}.{name}: description missing"
            if field.is_required():
                assert "| required |" in row, f"{model.__name__}.{name} not marked required"


def test_sections_in_depth_first_order_each_once(markdown: str) -> None:
    names = re.findall(r"^## (\S+)$", markdown, flags=re.MULTILINE)
    models = [n for n in names if n != "Contents"]
    assert models[0] == "Mission"
    assert len(models) == len(set(models))
    # Depth-first: a nested model comes right after the field that holds it, before the next top key.
    assert models.index("VehicleConfig") < models.index("InitialState") < models.index("LeaderConfig")


def test_every_link_points_at_a_section(markdown: str) -> None:
    anchors = {name.lower() for name in _sections(markdown)}
    links = re.findall(r"\]\(#([^)]+)\)", markdown)
    assert links
    assert set(links) <= anchors


def test_literal_field_shows_all_choices(markdown: str) -> None:
    annotation = FlightConfig.model_fields["simulator"].annotation
    assert get_origin(annotation) is Literal
    row = _row(markdown, FlightConfig, "simulator")
    type_cell = row.split(" | ")[1]
    for choice in get_args(annotation):
        assert f"`'{choice}'`" in type_cell
    assert "| `'embedded'` |" in row  # the default


def test_constrained_fields_show_bounds(markdown: str) -> None:
    from gcs_formation.mission.schema import LinkFaultsConfig, VehicleConfig, VelocityLimitsConfig

    assert "| `telemetry_rate_hz` | float 1..100 |" in _row(markdown, FlightConfig, "telemetry_rate_hz")
    assert "| int 1..254 \\| null |" in _row(markdown, VehicleConfig, "system_id")
    assert "| float > 0 |" in _row(markdown, FlightConfig, "speedup")
    assert "| float > 0, < 1.5708 \\| null |" in _row(markdown, VelocityLimitsConfig, "max_sideslip_rad")
    assert "| float 0..10 |" in _row(markdown, LinkFaultsConfig, "latency_s")
    assert "list[[VehicleConfig](#vehicleconfig)] (min length 1)" in _row(markdown, Mission, "vehicles")


def test_unions_of_models_are_alternatives(markdown: str) -> None:
    from gcs_formation.mission.schema import LeaderConfig

    formation = _row(markdown, Mission, "formation")
    for model, law in [
        ("PigeonFormation", "pigeon_apf"),
        ("DesFormation", "des_follower"),
        ("BacksteppingFormation", "backstepping"),
    ]:
        assert f"[{model}](#{model.lower()}) (`law: {law}`)" in formation
    profile = _row(markdown, LeaderConfig, "profile")
    assert "[CircleProfile](#circleprofile) (`kind: circle`)" in profile
    assert profile.split(" | ")[1].endswith("\\| null")


def test_check_fresh_stale_and_missing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "docs" / "mission-schema.md"
    assert main(["--out", str(out)]) == 0
    assert out.read_text(encoding="utf-8") == schema_reference_markdown()
    assert main(["--check", str(out)]) == 0
    assert capsys.readouterr().err == ""

    out.write_text(out.read_text(encoding="utf-8").replace("float > 0", "float"), encoding="utf-8")
    assert main(["--check", str(out)]) == 1
    err = capsys.readouterr().err
    assert err == (f"{out} is out of date: run python -m gcs_formation.mission.reference --out {out}\n")

    assert main(["--check", str(tmp_path / "absent.md")]) == 1


def test_command_line(tmp_path: Path) -> None:
    command = [sys.executable, "-m", "gcs_formation.mission.reference"]
    printed = subprocess.run(command, capture_output=True, text=True, check=True, cwd=REPO)
    assert printed.stdout == schema_reference_markdown()

    stale = tmp_path / "mission-schema.md"
    stale.write_text("# old\n", encoding="utf-8")
    run = subprocess.run([*command, "--check", str(stale)], capture_output=True, text=True, cwd=REPO)
    assert run.returncode == 1
    assert run.stderr.strip() == (
        f"{stale} is out of date: run python -m gcs_formation.mission.reference --out {stale}"
    )
    assert subprocess.run([*command, "--out", str(stale)], cwd=REPO).returncode == 0
    assert subprocess.run([*command, "--check", str(stale)], cwd=REPO).returncode == 0
