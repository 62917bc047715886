"""Small valid missions and paths for tests (importable: tests/ is on pythonpath)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = ROOT / "missions"

#: The ground phases of an embedded-stub flight, quicker than the defaults (for tests that
#: measure the formation): a 1 s EKF warm-up (``flight`` overrides), 10 m/s to the entry
#: points, and ArduCopter climbing at 5 m/s and landing at 5 then 2 m/s (stub parameters
#: WPNAV_SPEED_UP/DN, LAND_SPEED). None of these limits binds during a paper formation
#: (Z-T1 flown in memory: the same errors to 1e-4 m); they halve the simulated time of the
#: back-stepping flights (134 -> 71 s, 229 -> 112 s), which fly at speed-up 4 and 8.
QUICK_GROUND_FLIGHT: dict[str, Any] = {"stub_warmup_s": 1.0, "entry_speed_max_m_s": 10.0}
QUICK_GROUND_STUB = (
    "--param",
    "WPNAV_SPEED_UP=500",
    "--param",
    "WPNAV_SPEED_DN=500",
    "--param",
    "LAND_SPEED=200",
)


def load_bench(name: str) -> ModuleType:
    """``bench/<name>.py`` imported as module ``name`` (registered in ``sys.modules``:
    dataclasses look their module up)."""
    spec = importlib.util.spec_from_file_location(name, ROOT / "bench" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def small_backstepping() -> dict[str, Any]:
    """A valid 3-vehicle back-stepping mission (virtual leader, complete graph)."""
    return {
        "schema_version": 1,
        "name": "bs_small",
        "vehicles": [
            {
                "id": i,
                "initial": {"position_ned_m": [-10.0 * i, 5.0 * i, -10.0], "speed_m_s": 10.0},
                "model": {"kind": "point_mass_3dof"},
            }
            for i in (1, 2, 3)
        ],
        "leader": {"virtual": {"speed_m_s": 12.0}},
        "formation": {
            "law": "backstepping",
            "offsets_ned_m": {1: [0, 0, 0], 2: [-20, -20, 0], 3: [-20, 20, 0]},
            "graph": {"kind": "complete", "pinned": [1]},
        },
        "timing": {"law_period_s": 0.01, "duration_s": 2.0, "formation_tolerance_m": 0.2},
    }


def small_pigeon(n: int = 5) -> dict[str, Any]:
    """A valid n-vehicle pigeon mission (fleet leader 1 flying straight East)."""
    return {
        "schema_version": 1,
        "name": "pigeon_small",
        "vehicles": [
            {
                "id": i + 1,
                "initial": {
                    "position_ned_m": [7.5 * ((i + 1) // 2) * (1 if i % 2 else -1) * (i > 0), 0.0, 0.0],
                    "velocity_ned_m_s": [0.0, 3.0 if i == 0 else 0.0, 0.0],
                },
                "model": {"kind": "first_order", "tau_s": [1.0, 1.0, 1.0]},
            }
            for i in range(n)
        ],
        "leader": {"vehicle_id": 1, "profile": {"kind": "stages", "stages": [{"accel_ned_m_s2": [0, 0, 0]}]}},
        "formation": {"law": "pigeon_apf"},
        "timing": {"law_period_s": 0.5, "duration_s": 10.0, "formation_tolerance_m": 0.75},
    }
