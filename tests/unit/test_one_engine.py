"""``simulate`` stays bit-for-bit what it was before it drove ``FormationController``.

Every mission of missions/*.yaml (the 0.01 s ones cut to 8 s, comm-loss windows and leader
stages scaled with them) and variants that switch on what no paper mission does (position,
velocity and camera noise, integration sub-steps, acceleration feed-forward, the separation
shield, setpoint acceleration limits, a neighbour comm loss, an external leader offline) are
run, and digests of the recording's arrays and of metrics.json are compared with
tests/data/offline_digests.json, written by the engine as it was before the refactor.

Bit-exact digests hold for one numpy build and CPU; elsewhere (another numpy, Python or
machine than the file records) the test compares per-array sums at a relative 1e-6.
Regenerate only from a known-good engine: ``python tests/unit/test_one_engine.py --write``;
``--full`` checks (or with ``--write`` stores) the full-length runs (about 3 minutes), kept in
tests/data/offline_digests_full.json.
"""

from __future__ import annotations

import argparse
import copy
import hashlib
import json
import math
import platform
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from gcs_formation.errors import SimulationError
from gcs_formation.laws import build_law
from gcs_formation.laws.base import FormationLaw, LawInput, LawOutput
from gcs_formation.mission.loader import parse_mission
from gcs_formation.mission.schema import Mission
from gcs_formation.simulate import SimulationResult, simulate

ROOT = Path(__file__).resolve().parents[2]
MISSIONS = ROOT / "missions"
DATA = ROOT / "tests" / "data"
DIGESTS = DATA / "offline_digests.json"
FULL_DIGESTS = DATA / "offline_digests_full.json"
SHORT_S = 8.0  # missions sampled every 0.01 s are cut to this [s]
FULL_IN_TESTS = ("pigeon_v5", "pigeon_v5_original", "pigeon_v5_sway")  # ~1 s each at full length

Data = dict[str, Any]


def _load(name: str) -> Data:
    return copy.deepcopy(yaml.safe_load((MISSIONS / f"{name}.yaml").read_text()))


def _shorten(data: Data) -> Data:
    """Cut a fine-sampled mission to SHORT_S, scaling its comm-loss windows, stage times and
    phase ends with it (so the 400-800 s loss of an 800 s mission is still flown, as 4-8 s)."""
    timing = data["timing"]
    full_s = float(timing["duration_s"])
    if timing["law_period_s"] > 0.05 or full_s <= SHORT_S:
        return data
    scale = SHORT_S / full_s
    timing["duration_s"] = SHORT_S
    for window in data.get("faults", {}).get("comm_loss", []):
        window["start_s"] *= scale
        window["end_s"] *= scale
    for stage in data["leader"].get("profile", {}).get("stages", []):
        if stage.get("until_s") is not None:
            stage["until_s"] *= scale
    for phase in data.get("phases") or []:
        end = phase.get("end", {})
        for key in ("after_s", "formed_for_s", "timeout_s"):
            if key in end:
                end[key] *= scale
    data.get("outputs", {}).pop("snapshot_times_s", None)
    return data


def _variant(name: str, edit: Callable[[Data], None]) -> Callable[[], Data]:
    def build() -> Data:
        data = _shorten(_load(name))
        edit(data)
        data["name"] = f"{data['name']}_variant"
        return data

    return build


def _noise(**sigmas: float) -> Callable[[Data], None]:
    def edit(data: Data) -> None:
        data.setdefault("faults", {})["noise"] = {"seed": 11, **sigmas}

    return edit


def _all(*edits: Callable[[Data], None]) -> Callable[[Data], None]:
    def edit(data: Data) -> None:
        for e in edits:
            e(data)

    return edit


def _set(path: str, value: Any) -> Callable[[Data], None]:
    def edit(data: Data) -> None:
        *head, last = path.split(".")
        node = data
        for key in head:
            node = node.setdefault(key, {})
        node[last] = value

    return edit


def _vehicles(key: str, value: Any) -> Callable[[Data], None]:
    def edit(data: Data) -> None:
        for v in data["vehicles"]:
            v.setdefault("limits", {})[key] = value

    return edit


def _neighbour_loss(data: Data) -> None:
    data.setdefault("faults", {}).setdefault("comm_loss", []).append(
        {"source": data["vehicles"][1]["id"], "to": "all", "start_s": 1.0, "end_s": 3.0}
    )


_POS_VEL = {"position_sigma_m": 0.05, "velocity_sigma_m_s": 0.02}
_CAMERA = {"range_sigma_m": 0.05, "bearing_sigma_deg": 0.5}

CASES: dict[str, Callable[[], Data]] = {
    **{p.stem: (lambda name=p.stem: _shorten(_load(name))) for p in sorted(MISSIONS.glob("*.yaml"))},
    "diamond_noise_substeps": _variant(
        "diamond", _all(_noise(**_POS_VEL, **_CAMERA), _set("timing.integration_step_s", 0.0025))
    ),
    "des_commloss_pos_noise_neighbour_loss": _variant(
        "des_commloss", _all(_noise(**_POS_VEL, **_CAMERA), _neighbour_loss)
    ),
    "des_triangle_external_leader": _variant("des_triangle_line", _set("leader.external", True)),
    "backstepping_accel_ff_substeps_noise": _variant(
        "backstepping_3",
        _all(
            _set("formation.inner_loop", "accel_ff"),
            _set("timing.integration_step_s", 0.0025),
            _noise(**_POS_VEL),
            _set("safety.separation", "off"),  # the feed-forward reaches the model unfolded
        ),
    ),
    "copter_accel_ff_folded_shield_fence": _variant(
        "backstepping_3_copter",
        _all(
            _set("formation.inner_loop", "accel_ff"),
            _set("safety.min_separation_m", 20.0),
            _set("safety.geofence.max_alt_m", 5.0),
            _noise(**_POS_VEL),
        ),
    ),
    "copter_shield_accel_limit_fence": _variant(
        "backstepping_3_copter",
        _all(
            _set("safety.min_separation_m", 12.0),
            _set("safety.geofence.max_alt_m", 3.0),
            _vehicles("max_accel_m_s2", 3.0),
            _noise(**_POS_VEL),
        ),
    ),
    "pigeon_shield_noise_substeps": _variant(
        "pigeon_v5",
        _all(
            _set("safety.min_separation_m", 7.0),
            _set("timing.integration_step_s", 0.125),
            _noise(**_POS_VEL),
            _neighbour_loss,
        ),
    ),
}


def mission_of(case: str, *, full: bool = False) -> Mission:
    data = _load(case) if full else CASES[case]()
    return parse_mission(data, f"<{case}>")


def _sha(a: np.ndarray) -> str:
    a = np.ascontiguousarray(a)
    return hashlib.sha256(f"{a.dtype.str}{a.shape}".encode() + a.tobytes()).hexdigest()


def _sums(a: np.ndarray) -> list[float]:
    """Order-free summaries of an array, for other builds than the digests'."""
    x = np.nan_to_num(np.asarray(a, dtype=float), nan=0.0, posinf=0.0, neginf=0.0)
    return [float(np.sum(x)), float(np.sum(np.abs(x))), float(np.sum(x * x))]


def digest(result: SimulationResult) -> dict[str, Any]:
    """Digests (sha256) and sums of every recording array and of metrics.json's text."""
    rec = result.recording
    arrays = {
        "t_s": rec.t_s,
        "pos_ned_m": rec.pos_ned_m,
        "vel_ned_m_s": rec.vel_ned_m_s,
        "vel_sp_ned_m_s": rec.vel_sp_ned_m_s,
        "leader_pos_ned_m": rec.leader_pos_ned_m,
        "leader_vel_ned_m_s": rec.leader_vel_ned_m_s,
        "formation_error_m": rec.formation_error_m,
        "follower_rows": rec.follower_rows,
        **{f"diagnostics.{k}": v for k, v in sorted(rec.diagnostics.items())},
    }
    metrics_text = json.dumps(result.metrics, sort_keys=True, default=float)
    return {
        "sha256": {k: _sha(v) for k, v in arrays.items()}
        | {"metrics": hashlib.sha256(metrics_text.encode()).hexdigest()},
        "sums": {k: _sums(v) for k, v in arrays.items()},
        "metrics": json.loads(metrics_text),
    }


def environment() -> dict[str, str]:
    """What bit-exactness depends on: numpy's build, Python, and the SIMD kernels numpy
    dispatches to on this CPU (an AVX-512 machine rounds the last bit of sin/exp otherwise
    than an AVX2 one: same numpy, same Python, another digest)."""
    return {
        "numpy": np.__version__,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "simd": ",".join(sorted(k for k, on in _cpu_features().items() if on)),
    }


def _cpu_features() -> dict[str, bool]:
    try:
        from numpy._core._multiarray_umath import __cpu_features__  # type: ignore[attr-defined]
    except ImportError:  # numpy < 2
        from numpy.core._multiarray_umath import __cpu_features__  # type: ignore[attr-defined]
    return dict(__cpu_features__)


def _close(a: Any, b: Any) -> bool:
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_close(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and isinstance(b, (int, float)):
        return (math.isnan(a) and math.isnan(b)) or math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-9)
    return bool(a == b)


def check(case: str, got: dict[str, Any], stored: dict[str, Any]) -> None:
    assert case in stored["cases"], f"{case}: no stored digest (a new mission? store it with --write)"
    want = stored["cases"][case]
    if stored["environment"] == environment():
        assert got["sha256"] == want["sha256"], f"{case}: the offline run changed"
    else:  # another numpy build: the last bits of sin/exp may differ, the run may not
        assert got["sha256"].keys() == want["sha256"].keys()
        assert _close(got["sums"], want["sums"]), f"{case}: the offline run changed"
        assert _close(got["metrics"], want["metrics"]), f"{case}: its metrics changed"


@pytest.fixture(scope="module")
def stored() -> dict[str, Any]:
    return json.loads(DIGESTS.read_text())


@pytest.mark.parametrize("case", sorted(CASES))
def test_offline_run_unchanged(case: str, stored: dict[str, Any]) -> None:
    check(case, digest(simulate(mission_of(case))), stored)


@pytest.mark.slow
@pytest.mark.parametrize("case", FULL_IN_TESTS)
def test_full_length_run_unchanged(case: str) -> None:
    check(case, digest(simulate(mission_of(case, full=True))), json.loads(FULL_DIGESTS.read_text()))


def test_variants_switch_on_what_they_claim(stored: dict[str, Any]) -> None:
    """The variants really exercise the shield, the fence and the scaled comm loss (else
    the digests would not cover them)."""
    cases = stored["cases"]
    assert cases["copter_shield_accel_limit_fence"]["metrics"]["geofence_clamps"] > 0
    assert cases["pigeon_shield_noise_substeps"]["metrics"]["separation_corrections"] > 0
    assert cases["pigeon_shield_noise_substeps"]["metrics"]["separation_uncertified_samples"] > 0
    assert mission_of("des_commloss").faults.comm_loss[0].start_s == pytest.approx(4.0)


class _Nan:
    """A law that answers NaN from ``t_nan_s`` on (wraps the mission's law)."""

    def __init__(self, law: FormationLaw, t_nan_s: float, value: float = math.nan) -> None:
        self.inner, self.t_nan_s, self.value = law, t_nan_s, value

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    def relative_measurement(self, pos_ned_m: np.ndarray, leader_pos_ned_m: np.ndarray) -> np.ndarray | None:
        return self.inner.relative_measurement(pos_ned_m, leader_pos_ned_m)

    def formation_error_m(self, *args: np.ndarray) -> np.ndarray:
        return self.inner.formation_error_m(*args)

    def step(self, inp: LawInput) -> LawOutput:
        out = self.inner.step(inp)
        if inp.t_s < self.t_nan_s - 1e-9:
            return out
        return LawOutput(np.full_like(out.vel_sp_ned_m_s, self.value), None, None, out.diagnostics)


def test_non_finite_setpoint_is_refused() -> None:
    mission = mission_of("diamond")
    with pytest.raises(
        SimulationError, match=r"^diamond: law produced a non-finite setpoint at t = 0\.050 s$"
    ):
        simulate(mission, law=_Nan(build_law(mission), 0.05))


def test_non_finite_state_is_refused() -> None:
    mission = mission_of("diamond")
    huge = _Nan(build_law(mission), 0.02, value=1e308)  # the followers' lag overflows after 2 s
    with (
        np.errstate(over="ignore", invalid="ignore"),
        pytest.raises(SimulationError, match=r"^diamond: non-finite vehicle state at t = 2\.020 s$"),
    ):
        simulate(mission, law=huge)


def test_external_leader_without_profile_is_refused() -> None:
    data = _shorten(_load("des_triangle_line"))
    data["leader"] = {"vehicle_id": data["leader"]["vehicle_id"], "external": True}
    with pytest.raises(SimulationError, match="has no profile to stand in for the pilot offline"):
        simulate(parse_mission(data, "<external>"))


def test_progress_is_reported_about_100_times() -> None:
    seen: list[float] = []
    simulate(mission_of("pigeon_v5"), progress=seen.append)
    n = 601
    every = n // 100
    assert seen == [k / (n - 1) for k in range(0, n, every)] + [1.0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--write", action="store_true", help="store the digests (known-good engine only)")
    parser.add_argument("--full", action="store_true", help="the full-length missions instead")
    args = parser.parse_args()
    cases = [p.stem for p in sorted(MISSIONS.glob("*.yaml"))] if args.full else sorted(CASES)
    path = FULL_DIGESTS if args.full else DIGESTS
    got = {}
    for case in cases:
        got[case] = digest(simulate(mission_of(case, full=args.full)))
        print(case, got[case]["sha256"]["metrics"][:16], flush=True)
    if args.write:
        DATA.mkdir(exist_ok=True)
        path.write_text(json.dumps({"environment": environment(), "cases": got}, indent=1, sort_keys=True))
        return
    stored = json.loads(path.read_text())
    for case in cases:
        check(case, got[case], stored)
    print("all", len(cases), "runs unchanged")


if __name__ == "__main__":
    main()
