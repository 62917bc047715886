"""Fault matrix: the DES diamond flown through the stub under each fault; writes fault_matrix.json.

Every case flies ``missions/diamond.yaml`` (DES, 4 vehicles; the duration shortened to
``--duration``, 80 s) with the real FlightRunner against the stub over in-memory links
(:func:`sitl_stub.inproc.fly_in_memory`: deterministic, ~2 s of wall time per case), the
fault set up when the formation starts (mission time 0):

=============  ==============================================================================
clean          no fault (the reference)
loss_10/30/50  10 / 30 / 50 % of the datagrams lost, both directions, every vehicle, all along
latency_100    100 ms one way (+ 0..20 ms jitter), both directions, every vehicle, all along
latency_300    300 ms one way (+ 0..60 ms jitter)
leader_blackout the leader's data (its downlink) lost for 10 s from t = 40 s; our setpoints
               still reach it; its ladder is overridden (``failsafe.per_vehicle``: hold after
               15 s, land after 30 s) so that it rides through on prediction
follower_dies  vehicle 3's link dies for good at t = 40 s (its autopilot flies on alone)
leader_dies    the leader's link dies for good at t = 40 s; ``failsafe.leader_loss: promote``
               (with ``safety.min_separation_m`` 2 m, which promote requires): vehicle 2
               takes the lead and the survivors fly the diamond on without vehicle 1
gcs_stall      our process hangs 2 s at t = 40 s (``runner.idle`` wrapped): fail-silent, land
wind_gusts     5 m/s from the West plus 1.5 m/s gusts (3 s correlation), every vehicle, the
               whole flight (take-off and landing too)
lossy_from_boot 30 % loss each way plus 200 ms latency (+ 0..20 ms jitter) on every link from
               boot: the whole flight, set-up included, must complete and land
=============  ==============================================================================

Per case, from the stub's *true* states (recorded at every physics step, mission frame):
the DES formation error of the followers still in formation (a vehicle leaves it at its
``failsafe_hold``) while the formation runs, max and mean, after formation (t >= 40 s,
when the clean diamond is within B-T2's band) and during the fault window; the minimum 3-D
distance of any pair over the whole flight (ground to ground); the failsafe events (name,
vehicle, mission time); the flight's result; each vehicle's final state, as the stub has it
(mode, armed, landed, height, speed) and as the GCS reported it.

Expectations (``green``): no pair ever closer than ``SEPARATION_FLOOR_M`` = 2 m (diamond's
slots are 10-14 m apart; the mission sets no ``safety.min_separation_m``, so 2 m, about two
airframes, is the floor); every vehicle ends landed (disarmed on the ground) or holding
(armed, in the air, < 0.1 m/s); the DES formation error <= 0.5 m through the leader
blackout (its 10 s and 10 s of recovery); the GCS stall fires ``fail_silent`` and every
vehicle then lands; the blackout rides through (no ``failsafe_hold``); a dead leader is
replaced (``leader_promoted``, vehicle 2) and the survivors are back within
``PROMOTED_ERROR_BOUND_M`` of the re-derived diamond ``PROMOTED_SETTLE_S`` after it. ``findings`` lists
what the matrix saw that the expectations do not gate (failsafes fired while the link was
up, a formation that lost vehicles).

Usage: ``python bench/fault_matrix.py [--out fault_matrix.json] [--cases a,b] [--duration S]
[--seed N]``; prints the JSON and exits 1 unless green.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gcs_formation.orchestrator.runner import FlightRunner  # noqa: E402
from sitl_stub.faults import BlackoutWindow, LinkFaults, Wind  # noqa: E402
from sitl_stub.fleet import Fleet  # noqa: E402
from sitl_stub.inproc import MemFlight, fly_in_memory  # noqa: E402

MISSION = ROOT / "missions" / "diamond.yaml"
DURATION_S = 80.0
#: Mission time after which the clean diamond is formed (B-T2's band) [s]; windowed faults start here.
FORMED_S = 40.0
SEPARATION_FLOOR_M = 2.0
BLACKOUT_S = 10.0
BLACKOUT_ERROR_BOUND_M = 0.5
RECOVERY_S = 10.0  # the blackout's window includes this much after the link is back
STALL_S = 2.0
PROMOTED_SETTLE_S = 10.0
PROMOTED_ERROR_BOUND_M = 0.1
HOLDING_SPEED_M_S = 0.1
FAILSAFE_EVENTS = (
    "link_lost",
    "link_restored",
    "failsafe_hold",
    "failsafe_land",
    "failsafe_rtl",
    "formation_without",
    "leader_lost",
    "leader_virtual",
    "leader_promoted",
    "graph_split",
    "fail_silent",
    "failsafe_abort",
    "end_unreachable",
    "abort",
    "end_failed",
)

Inject = Callable[[FlightRunner, Fleet, float, int], None]


@dataclass(frozen=True)
class Case:
    """One fault: ``inject(runner, fleet, t0, seed)`` runs as the formation starts (``t0``: the
    fleet clock at mission time 0); ``window`` is the fault window in mission time [s]
    (``end`` None: to the end of the formation)."""

    name: str
    describe: str
    inject: Inject | None = None
    window: tuple[float, float | None] = (FORMED_S, None)
    failsafe: dict[str, Any] = field(default_factory=dict)  # mission failsafe: overrides
    safety: dict[str, Any] = field(default_factory=dict)  # mission safety: overrides
    wind: Wind | None = None  # the whole flight's wind (set at boot, not at formation start)
    boot_faults: LinkFaults | None = None  # every link's faults from boot: setup flies through them


def _every_link(faults: LinkFaults) -> Inject:
    def inject(runner: FlightRunner, fleet: Fleet, t0: float, seed: int) -> None:
        for row in range(len(fleet.vehicles)):
            fleet.inject_faults(row, faults, seed=seed)

    return inject


def _leader_blackout(runner: FlightRunner, fleet: Fleet, t0: float, seed: int) -> None:
    # the leader's data is lost (its downlink), as in the paper; our setpoints still reach it
    window = BlackoutWindow(t0 + FORMED_S, t0 + FORMED_S + BLACKOUT_S, "down")
    fleet.inject_faults(0, LinkFaults(blackouts=(window,)), seed=seed)


def _follower_dies(runner: FlightRunner, fleet: Fleet, t0: float, seed: int) -> None:
    fleet.inject_faults(2, LinkFaults(die_at_s=t0 + FORMED_S), seed=seed)  # row 2: vehicle 3


def _leader_dies(runner: FlightRunner, fleet: Fleet, t0: float, seed: int) -> None:
    fleet.inject_faults(0, LinkFaults(die_at_s=t0 + FORMED_S), seed=seed)


def _gcs_stall(runner: FlightRunner, fleet: Fleet, t0: float, seed: int) -> None:
    idle = runner.idle
    stalled = []

    def stalling_idle(deadline_s: float) -> None:
        if not stalled and runner.clock() - t0 >= FORMED_S:
            stalled.append(runner.clock())
            fleet.advance(STALL_S)  # the process hangs: nothing of ours runs, the fleet flies on
        idle(deadline_s)

    runner.idle = stalling_idle  # type: ignore[method-assign]


CASES: tuple[Case, ...] = (
    Case("clean", "no fault"),
    Case(
        "loss_10",
        "10 % datagram loss, both directions, all vehicles",
        _every_link(LinkFaults(loss_up=0.1, loss_down=0.1)),
    ),
    Case(
        "loss_30",
        "30 % datagram loss, both directions, all vehicles",
        _every_link(LinkFaults(loss_up=0.3, loss_down=0.3)),
    ),
    Case(
        "loss_50",
        "50 % datagram loss, both directions, all vehicles",
        _every_link(LinkFaults(loss_up=0.5, loss_down=0.5)),
    ),
    Case(
        "latency_100",
        "100 ms latency + 0..20 ms jitter, both directions, all vehicles",
        _every_link(LinkFaults(latency_s=0.1, jitter_s=0.02)),
    ),
    Case(
        "latency_300",
        "300 ms latency + 0..60 ms jitter, both directions, all vehicles",
        _every_link(LinkFaults(latency_s=0.3, jitter_s=0.06)),
    ),
    Case(
        "leader_blackout",
        f"leader downlink blackout {BLACKOUT_S:g} s from t = {FORMED_S:g} s, "
        "leader ladder hold 15 s / land 30 s",
        _leader_blackout,
        (FORMED_S, FORMED_S + BLACKOUT_S + RECOVERY_S),
        {"per_vehicle": {1: {"hold_after_s": 15.0, "final_after_s": 30.0}}},
    ),
    Case("follower_dies", f"vehicle 3's link dies at t = {FORMED_S:g} s", _follower_dies),
    Case(
        "leader_dies",
        f"the leader's link dies at t = {FORMED_S:g} s; leader_loss: promote",
        _leader_dies,
        failsafe={"leader_loss": "promote"},
        safety={"min_separation_m": 2.0},
    ),
    Case("gcs_stall", f"the GCS process hangs {STALL_S:g} s at t = {FORMED_S:g} s", _gcs_stall),
    Case(
        "wind_gusts",
        "wind 5 m/s from 270 deg, gusts 1.5 m/s std (3 s), all vehicles, whole flight",
        wind=Wind(5.0, 270.0, 1.5, 3.0),
    ),
    Case(
        "lossy_from_boot",
        "30 % loss each way + 200 ms latency (+ 0..20 ms jitter), every link, from "
        "boot: discovery, streams, parameters, arming, take-off, formation and landing through it",
        boot_faults=LinkFaults(loss_up=0.3, loss_down=0.3, latency_s=0.2, jitter_s=0.02),
    ),
)


# ---------------------------------------------------------------------------- one case


def _mission_file(tmp: Path, case: Case, duration_s: float) -> Path:
    doc = yaml.safe_load(MISSION.read_text())
    doc["timing"]["duration_s"] = duration_s
    doc["outputs"]["snapshot_times_s"] = [0.0, duration_s]
    if case.failsafe:
        doc["failsafe"] = {**doc.get("failsafe", {}), **case.failsafe}
    if case.safety:
        doc["safety"] = {**doc.get("safety", {}), **case.safety}
    path = tmp / f"diamond_{case.name}.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def _vehicles(path: Path) -> list[Any]:
    from gcs_formation.mission.loader import load_mission

    return list(load_mission(path).vehicles)


def _stats(x: np.ndarray) -> dict[str, float | None]:
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"max_m": None, "mean_m": None}
    return {"max_m": round(float(x.max()), 4), "mean_m": round(float(x.mean()), 4)}


def _finite(x: float, digits: int = 2) -> float | None:
    """JSON has no NaN: None instead."""
    return round(float(x), digits) if np.isfinite(x) else None


def _formation_end_s(events: list[dict]) -> float | None:
    """Mission time the formation stopped: its end, or the abort that ended it."""
    for e in events:
        if e["event"] in ("formation_end", "failsafe_abort", "abort"):
            return float(e["t_s"])
    return None


def _final_state(f: MemFlight) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    phys = f.fleet.phys
    for mv, v in zip(f.mission.vehicles, f.fleet.vehicles, strict=True):
        height = float(-phys.pos_ned_m[v.row, 2])
        speed = float(np.linalg.norm(phys.vel_ned_m_s[v.row]))
        if not v.armed and height < 0.1:
            state = "landed"
        elif v.armed and height >= 0.1 and speed < HOLDING_SPEED_M_S:
            state = "holding"
        else:
            state = "flying" if v.armed else "falling"
        rep = f.result.reports[mv.id]
        out[str(mv.id)] = {
            "state": state,
            "mode": v.mode_name(),
            "armed": bool(v.armed),
            "landed": bool(v.landed),
            "height_m": round(height, 3),
            "speed_m_s": round(speed, 3),
            "gcs": {
                "mode": rep.final_mode,
                "armed": rep.final_armed,
                "landed": rep.final_landed,
                "failsafe": rep.failsafe,
            },
        }
    return out


def run_case(case: Case, *, duration_s: float = DURATION_S, seed: int = 0) -> dict[str, Any]:
    """Fly one case; its numbers, checks and findings as a JSON-able dict."""
    with tempfile.TemporaryDirectory(prefix=f"fm_{case.name}_") as tmp_name:
        tmp = Path(tmp_name)
        path = _mission_file(tmp, case, duration_s)

        def at_start(runner: FlightRunner, fleet: Fleet, t0: float) -> None:
            if case.inject is not None:
                case.inject(runner, fleet, t0, seed)

        wall0 = time.perf_counter()
        boot = None if case.boot_faults is None else {v.id: case.boot_faults for v in _vehicles(path)}
        f = fly_in_memory(
            path,
            tmp,
            wind=case.wind,
            faults=boot,
            stub_args=("--seed", str(seed)),
            at_formation_start=at_start,
            record_truth=True,
        )
        wall_s = time.perf_counter() - wall0
    assert f.truth is not None
    ids = [v.id for v in f.mission.vehicles]
    events = [e for e in f.events if e["event"] in FAILSAFE_EVENTS]
    fired = [
        {"event": e["event"], "vehicle": e.get("vehicle", e.get("lost")), "t_s": e["t_s"]} for e in events
    ]
    out: dict[str, Any] = {
        "describe": case.describe,
        "ok": f.result.ok,
        "error": f.result.error,
        "wall_s": round(wall_s, 2),
    }

    # separation: every pair, every physics step, the whole flight
    dist, pairs = f.truth.pair_distances_m()
    k, p = np.unravel_index(int(np.argmin(dist)), dist.shape)
    out["min_separation"] = {
        "m": round(float(dist[k, p]), 3),
        "pair": [ids[pairs[p][0]], ids[pairs[p][1]]],
        "t_s": _finite(f.truth.mission_t_s[k]),
    }

    # formation error of the followers still in formation, while the formation runs
    end_s = _formation_end_s(f.events)
    if f.result.controller is not None and f.truth.t0_s is not None:
        t, err = f.true_formation_error_m()
        err = err.astype(float)
    else:  # the flight ended before its formation: no error to speak of
        t, err = f.truth.mission_t_s, np.full(f.truth.pos_ned_m.shape[:2], np.nan)
    leader = ids.index(f.mission.leader.vehicle_id)
    err[:, leader] = np.nan
    left: dict[str, float] = {}
    for e in f.events:
        if e["event"] == "failsafe_hold":
            err[t >= e["t_s"], ids.index(e["vehicle"])] = np.nan  # out of formation from here
            left[str(e["vehicle"])] = e["t_s"]
    running = (t >= 0.0) & (t <= (end_s if end_s is not None else -1.0))
    w0, w1 = case.window
    w1 = end_s if w1 is None or end_s is None else min(w1, end_s)
    out["formation_ended_s"] = end_s
    out["left_formation_s"] = left  # vehicle id -> mission time of its failsafe_hold
    out["formation_error_after_formation"] = _stats(err[running & (t >= FORMED_S)])
    out["fault_window_s"] = [w0, w1]
    out["formation_error_fault_window"] = _stats(err[running & (t >= w0) & (t <= (w1 or w0))])
    out["failsafes"] = fired
    out["final"] = _final_state(f)

    # expectations
    checks = {
        "separation": out["min_separation"]["m"] >= SEPARATION_FLOOR_M,
        "final_landed_or_holding": all(s["state"] in ("landed", "holding") for s in out["final"].values()),
    }
    names = [e["event"] for e in fired]
    if case.name == "leader_blackout":
        mx = out["formation_error_fault_window"]["max_m"]
        checks["blackout_error_le_0.5_m"] = mx is not None and mx <= BLACKOUT_ERROR_BOUND_M
        checks["rides_through"] = "failsafe_hold" not in names and f.result.ok
    if case.name == "leader_dies":
        promoted = [e for e in f.events if e["event"] == "leader_promoted"]
        settled = promoted[0]["t_s"] + PROMOTED_SETTLE_S if promoted else None
        after = err[running & (t >= settled)] if settled is not None else np.array([])
        out["formation_error_after_promotion"] = _stats(after)
        checks["promoted_vehicle_2"] = [e["leader"] for e in promoted] == [2]
        mx = out["formation_error_after_promotion"]["max_m"]
        checks["re_formed_behind_it"] = mx is not None and mx <= PROMOTED_ERROR_BOUND_M
    if case.boot_faults is not None:  # set up and flown to the end through the lossy link
        checks["completed"] = bool(f.result.ok) and all(s["state"] == "landed" for s in out["final"].values())
    if case.name == "gcs_stall":
        checks["fail_silent_then_landed"] = "fail_silent" in names and all(
            s["state"] == "landed" for s in out["final"].values()
        )
    out["checks"] = checks
    out["green"] = all(checks.values())

    findings = []
    held = [e for e in fired if e["event"] == "failsafe_hold"]
    link_faulty_all_along = (
        case.name.startswith(("loss", "latency")) or case.wind is not None or case.boot_faults is not None
    )
    if held and link_faulty_all_along:
        findings.append(
            "failsafe_hold on "
            + ", ".join(f"{e['vehicle']} at {e['t_s']:g} s" for e in held)
            + " although its link was never down (a lossy/late link, not a lost one)"
        )
    if case.name != "clean" and "link_lost" in names and link_faulty_all_along:
        n = names.count("link_lost")
        findings.append(f"{n} link_lost (predict) events on a link that was never down")
    out["findings"] = findings
    return out


def run_matrix(
    cases: tuple[Case, ...] = CASES,
    *,
    duration_s: float = DURATION_S,
    seed: int = 0,
    log: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Every case; the summary's ``green`` is every case's expectations met."""
    results: dict[str, Any] = {}
    for case in cases:
        results[case.name] = run_case(case, duration_s=duration_s, seed=seed)
        if log is not None:
            r = results[case.name]
            log(
                f"{case.name}: green={r['green']} sep={r['min_separation']['m']} m "
                f"err_after={r['formation_error_after_formation']['max_m']} m "
                f"err_window={r['formation_error_fault_window']['max_m']} m ({r['wall_s']} s wall)"
            )
    return {
        "mission": str(MISSION.relative_to(ROOT)),
        "duration_s": duration_s,
        "seed": seed,
        "formed_at_s": FORMED_S,
        "separation_floor_m": SEPARATION_FLOOR_M,
        "blackout_error_bound_m": BLACKOUT_ERROR_BOUND_M,
        "green": all(r["green"] for r in results.values()),
        "not_green": [name for name, r in results.items() if not r["green"]],
        "findings": {name: r["findings"] for name, r in results.items() if r["findings"]},
        "cases": results,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("fault_matrix.json"), help="JSON file to write")
    ap.add_argument("--cases", default="", help="comma-separated case names (default: all)")
    ap.add_argument("--duration", type=float, default=DURATION_S, help="mission duration [s]")
    ap.add_argument("--seed", type=int, default=0, help="stub and fault seed")
    args = ap.parse_args(argv)
    by_name = {c.name: c for c in CASES}
    names = [n for n in args.cases.split(",") if n] or list(by_name)
    unknown = [n for n in names if n not in by_name]
    if unknown:
        ap.error(f"unknown case(s) {unknown}; known: {', '.join(by_name)}")
    if args.duration < FORMED_S + BLACKOUT_S + RECOVERY_S:
        ap.error(
            f"--duration must be >= {FORMED_S + BLACKOUT_S + RECOVERY_S:g} s (faults start at {FORMED_S:g} s)"
        )
    report = run_matrix(
        tuple(by_name[n] for n in names),
        duration_s=args.duration,
        seed=args.seed,
        log=lambda s: print(s, file=sys.stderr, flush=True),
    )
    text = json.dumps(report, indent=1)
    args.out.write_text(text + "\n")
    print(text)
    return 0 if report["green"] else 1


if __name__ == "__main__":
    sys.exit(main())
