"""Mission schema v1: good files pass, every broken one gives one clear error.

A clear error names the file, the key path and what was expected, exits 2 from the CLI
and never shows a traceback.
"""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml
from helpers import MISSIONS, small_backstepping, small_pigeon

from gcs_formation.errors import MissionConfigError
from gcs_formation.mission.loader import load_mission, parse_mission
from gcs_formation.mission.schema import Mission


def _set(path: list[Any], value: Any) -> Callable[[dict[str, Any]], None]:
    def mutate(d: dict[str, Any]) -> None:
        node = d
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value

    return mutate


def _delete(path: list[Any]) -> Callable[[dict[str, Any]], None]:
    def mutate(d: dict[str, Any]) -> None:
        node = d
        for key in path[:-1]:
            node = node[key]
        del node[path[-1]]

    return mutate


# (case id, base mission, mutation, expected key path, expected words in the message)
BROKEN = [
    ("wrong-type", "diamond", _set(["timing", "duration_s"], "long"), "timing.duration_s", "valid number"),
    ("unknown-top-key", "diamond", _set(["colour"], "red"), "colour", "unknown key"),
    ("unknown-nested-key", "diamond", _set(["formation", "gainz"], 1), "formation.gainz", "unknown key"),
    (
        "offset-key-not-an-id",
        "backstepping",
        _set(["formation", "offsets_ned_m", "colour"], [0, 0, 0]),
        "formation.offsets_ned_m.colour",
        "valid integer",
    ),
    ("duplicate-id", "diamond", _set(["vehicles", 2, "id"], 2), "vehicles[2].id", "unique"),
    ("id-too-large", "diamond", _set(["vehicles", 0, "id"], 70000), "vehicles[0].id", "65535"),
    (
        "fence-concave",
        "diamond",
        _set(
            ["safety"],
            {
                "geofence": {
                    "polygon_ne_m": [[0, 0], [0, 10], [2, 2], [10, 0]],
                    "min_alt_m": 0,
                    "max_alt_m": 50,
                }
            },
        ),
        "safety.geofence",
        "convex",
    ),
    (
        "fence-two-shapes",
        "diamond",
        _set(
            ["safety"],
            {
                "geofence": {
                    "radius_m": 50,
                    "polygon_ne_m": [[0, 0], [0, 10], [10, 0]],
                    "min_alt_m": 0,
                    "max_alt_m": 50,
                }
            },
        ),
        "safety.geofence",
        "exactly one",
    ),
    ("id-needs-system-id", "diamond", _set(["vehicles", 0, "id"], 300), "vehicles[0].system_id", "254"),
    ("id-zero", "diamond", _set(["vehicles", 3, "id"], 0), "vehicles[3].id", "greater than or equal to 1"),
    ("missing-leader", "diamond", _delete(["leader"]), "leader", "missing required key"),
    ("leader-not-in-fleet", "diamond", _set(["leader", "vehicle_id"], 9), "leader.vehicle_id", "got 9"),
    (
        "negative-tau",
        "diamond",
        _set(["vehicles", 1, "model", "tau_s"], [-0.2, 0.2, 0.2]),
        "vehicles[1].model.tau_s[0]",
        "greater than 0",
    ),
    (
        "unknown-model",
        "diamond",
        _set(["vehicles", 0, "model", "kind"], "quantum"),
        "vehicles[0].model",
        "first_order",
    ),
    ("nan-value", "diamond", _set(["timing", "duration_s"], float("nan")), "timing.duration_s", "finite"),
    ("schema-version", "diamond", _set(["schema_version"], 3), "schema_version", "1 or 2"),
    (
        "stage-two-inputs",
        "pigeon",
        _set(["leader", "profile", "stages", 0, "velocity_ned_m_s"], [1, 0, 0]),
        "leader.profile.stages[0]",
        "exactly one",
    ),
    ("step-not-dividing", "diamond", _set(["timing", "integration_step_s"], 0.003), "timing", "divide"),
    (
        "comm-loss-backwards",
        "diamond",
        _set(["faults"], {"comm_loss": [{"source": "leader", "start_s": 50, "end_s": 40}]}),
        "faults.comm_loss[0]",
        "after start_s",
    ),
    (  # an id-or-'leader' union: the path stops at the key, not at pydantic's member tag
        "comm-loss-source-nan",
        "diamond",
        _set(["faults"], {"comm_loss": [{"source": float("nan"), "start_s": 40, "end_s": 50}]}),
        "faults.comm_loss[0].source",
        "finite number",
    ),
    (
        "des-missing-setpoint",
        "diamond",
        lambda d: (
            d["formation"].pop("shape"),
            d["formation"].update(setpoints_body_m={2: [20, 0], 3: [10, -10]}),
        ),
        "formation.setpoints_body_m",
        "missing [4]",
    ),
    (
        "pigeon-two-vehicles",
        "pigeon",
        lambda d: d.update(vehicles=d["vehicles"][:2]),
        "vehicles",
        "at least 3",
    ),
    (
        "no-spanning-tree",
        "backstepping",
        _set(["formation", "graph"], {"kind": "edges", "edges": [[2, 1], [1, 2]], "pinned": [1]}),
        "formation.graph",
        "spanning tree",
    ),
    (
        "pinned-unknown",
        "backstepping",
        _set(["formation", "graph", "pinned"], [7]),
        "formation.graph.pinned",
        "unknown [7]",
    ),
    (
        "backstepping-fleet-leader",
        "backstepping",
        _set(
            ["leader"],
            {"vehicle_id": 1, "profile": {"kind": "stages", "stages": [{"accel_ned_m_s2": [0, 0, 0]}]}},
        ),
        "leader",
        "virtual leader",
    ),
    (
        "negative-tolerance",
        "pigeon",
        _set(["timing", "formation_tolerance_m"], -1),
        "timing.formation_tolerance_m",
        "greater than 0",
    ),
    (
        "vector-too-short",
        "diamond",
        _set(["vehicles", 0, "initial", "position_ned_m"], [1.0, 2.0]),
        "vehicles[0].initial.position_ned_m",
        "3",
    ),
]

BASES = {"diamond": None, "pigeon": small_pigeon, "backstepping": small_backstepping}


@pytest.mark.parametrize(("case", "base", "mutate", "key_path", "words"), BROKEN, ids=[b[0] for b in BROKEN])
def test_broken_mission_names_file_key_and_expectation(
    case: str,
    base: str,
    mutate: Callable[[dict[str, Any]], None],
    key_path: str,
    words: str,
    diamond_data: dict[str, Any],
) -> None:
    data = diamond_data if base == "diamond" else BASES[base]()  # type: ignore[misc]
    mutate(data)
    with pytest.raises(MissionConfigError) as info:
        parse_mission(data, f"{case}.yaml")
    err = info.value
    assert err.file == f"{case}.yaml"
    assert err.key_path == key_path, str(err)
    assert words in err.expected, str(err)
    assert str(err).startswith(f"{case}.yaml: {key_path}: ")
    assert "\n" not in str(err)


def test_small_bases_are_valid(diamond_data: dict[str, Any]) -> None:
    for data in (diamond_data, small_pigeon(), small_backstepping()):
        assert isinstance(parse_mission(data, "x.yaml"), Mission)


def test_empty_file(tmp_path: Path) -> None:
    f = tmp_path / "empty.yaml"
    f.write_text("")
    with pytest.raises(MissionConfigError, match=r"empty\.yaml: the file is empty"):
        load_mission(f)


def test_invalid_yaml_reports_line(tmp_path: Path) -> None:
    f = tmp_path / "bad.yaml"
    f.write_text("schema_version: 1\nname: [unclosed\nvehicles: 3\n")
    with pytest.raises(MissionConfigError) as info:
        load_mission(f)
    assert info.value.key_path.startswith("line ")
    assert "invalid YAML" in info.value.expected


def test_top_level_must_be_mapping(tmp_path: Path) -> None:
    f = tmp_path / "list.yaml"
    f.write_text("- 1\n- 2\n")
    with pytest.raises(MissionConfigError, match="expected a mapping at the top level, got list"):
        load_mission(f)


def test_missing_file_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(MissionConfigError, match="cannot read the file"):
        load_mission(tmp_path / "nope.yaml")


def test_mission_is_frozen(diamond_data: dict[str, Any]) -> None:
    mission = parse_mission(diamond_data, "d.yaml")
    with pytest.raises(Exception, match="frozen"):
        mission.timing.duration_s = 5.0  # type: ignore[misc]


def test_every_shipped_mission_validates() -> None:
    files = sorted(MISSIONS.glob("*.yaml"))
    assert files, "missions/ is empty"
    for f in files:
        m = load_mission(f)
        assert m.schema_version == (2 if m.phases else 1), f  # v2: missions in phases only


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "gcs_formation.cli", *args],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )


def test_cli_validate_good_file_exits_0() -> None:
    proc = _cli("validate", str(MISSIONS / "diamond.yaml"))
    assert proc.returncode == 0, proc.stderr
    assert "ok (des_follower, 4 vehicles" in proc.stdout


def test_cli_validate_bad_file_exits_2_with_one_line(tmp_path: Path, diamond_data: dict[str, Any]) -> None:
    diamond_data["vehicles"][1]["model"]["tau_s"] = [0.2, "fast", 0.2]
    f = tmp_path / "broken.yaml"
    f.write_text(yaml.safe_dump(diamond_data))
    proc = _cli("validate", str(f))
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert lines == [
        f"error: {f}: vehicles[1].model.tau_s[1]: expected a valid number, "
        "unable to parse string as a number, got 'fast'"
    ]
