"""Paper missions flown by ``fly`` on real ArduCopter SITL (4.7), one instance per vehicle.

Each flight is launched the way a user launches it (``flight.simulator: ardupilot_sitl``),
flown to the end and landed; the bands are the errors flown on this firmware when the
real-SITL tier was added (see the README's table), with a margin, so that a regression
fails. They are far looser than the stub's: closing that gap is the control-quality work
that follows.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from flyproc import fly_command
from helpers import MISSIONS, ROOT
from realsitl import first, fly_real, mission_file, processes_left, unless_starved

AP_SPEEDUP = 5.0  # 4 instances at 5x leave a core to fly them on these 2 cores
#: the 5 instances of pigeon_v5 and the 100 Hz law of backstepping_3_copter at 5x starved
#: `fly` on 2 cores (64 law samples skipped, 85 late ticks in Z-T1's 20 s: 10.3 m where an
#: idle machine gives 0.29 m): these two fly slower
PIGEON_SPEEDUP = 3.0
#: B-T3's 800 s at 5x starved `fly` on a slowed host (5,455 and 14,680 law samples skipped)
BT3_SPEEDUP = 3.0
ZT1_SPEEDUP = 2.5
PHASES_SPEEDUP = 2.0  # 6 instances: at 3x, 85-134 late ticks in some runs (transitions 1.8-4.2 m off)


def test_diamond_flies_with_one_command_and_every_instance_stops(arducopter: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    done = subprocess.run(
        fly_command(
            "fly",
            "missions/diamond.yaml",
            "--simulator",
            "ardupilot_sitl",
            "--sitl-binary",
            str(arducopter),
            "--quiet",
            "--no-plots",
            "--out",
            str(out),
        ),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert "no_geofence: simulator=ardupilot_sitl why=no safety.geofence" in done.stderr  # told
    metrics = json.loads((out / "metrics.json").read_text())
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    started = first(events, "simulator_started")
    assert started["simulator"] == "ardupilot_sitl" and len(started["pids"]) == 4
    assert processes_left(started) == []
    assert all((out / "sitl" / f"vehicle-{v}" / "arducopter.log").stat().st_size > 0 for v in (1, 2, 3, 4))
    assert all(v["final_landed"] and v["autopilot"] == "ardupilot" for v in metrics["vehicles"].values())
    # B-T2 from the written timeseries: the followers 60-120 s (flown at the mission's own 4x)
    rows = np.genfromtxt(out / "timeseries.csv", delimiter=",", names=True)
    late = rows[(rows["t_s"] >= 60.0) & (rows["t_s"] <= 120.0) & (rows["vehicle_id"] != 1)]
    print(
        f"\nB-T2 on ArduCopter: 60-120 s max {late['formation_error_m'].max():.3f} m, "
        f"mean {late['formation_error_m'].mean():.3f} m, final {metrics['final_formation_error_m']:.3f} m"
    )
    assert late.size > 100
    with unless_starved(metrics, out):
        # with flight.tracking's position targets and velocities put on their positions' terms:
        # 0.016-0.022 m (mean 0.006-0.008) in two runs, 1.69 m (mean 0.064) in a third (a 1.7 m
        # spike at 85 s not understood, 0.004-0.012 m before it); velocities only: 0.138 m
        assert late["formation_error_m"].max() <= 2.5
        assert late["formation_error_m"].mean() <= 0.1


def test_setup_and_flight_survive_30_percent_loss_200_ms_from_boot(arducopter: Path, tmp_path: Path) -> None:
    """A lossy relay (30 % each way, 200 ms simulated) between us and every instance from
    its boot: setup is resent until verified, the diamond flies and lands."""
    faults = {"link_faults": {"loss": 0.3, "latency_s": 0.2, "seed": 3}}
    f = fly_real(
        mission_file(tmp_path, "diamond", flight=faults),
        "ardupilot_sitl",
        arducopter,
        tmp_path / "out",
        AP_SPEEDUP,
    )
    assert f.result.ok, f.result.error
    relay = first(f.events, "simulator_started")["relay"]
    late = f.error_m(60.0, 120.0)
    done = [e for e in f.events if e["event"] == "step_done" and e["sends"]]
    resent = sum(e["sends"] - 1 for e in done)
    print(
        f"\nB-T2 on ArduCopter through 30 %/200 ms: 60-120 s max {late.max():.3f} m, "
        f"{resent} resends in {len(done)} setup steps (relay pid {relay['pid']})"
    )
    assert all(r.final_landed for r in f.result.reports.values())
    assert resent > 0  # the loss was real: something had to be sent again
    with unless_starved(f.metrics, f.out):  # a slowed host once: 897 skipped, 4.6 m
        assert late.max() <= 1.0


def test_des_commloss_b_t3(arducopter: Path, tmp_path: Path) -> None:
    f = fly_real(
        mission_file(tmp_path, "des_commloss"), "ardupilot_sitl", arducopter, tmp_path / "out", BT3_SPEEDUP
    )
    assert f.result.ok, f.result.error
    link_up = f.error_m(300.0, 400.0)
    lost = f.error_m(400.0, 800.0)
    print(
        f"\nB-T3 on ArduCopter: 300-400 s max {link_up.max():.3f} m; leader lost 400-800 s "
        f"max {lost.max():.3f} m, last 100 s max {f.error_m(700.0, 800.0).max():.3f} m"
    )
    with unless_starved(f.metrics, f.out):
        assert link_up.max() <= 0.2
        assert lost.max() <= 1.0


def test_pigeon_v5_d_t1(arducopter: Path, tmp_path: Path) -> None:
    f = fly_real(
        mission_file(tmp_path, "pigeon_v5"), "ardupilot_sitl", arducopter, tmp_path / "out", PIGEON_SPEEDUP
    )
    formed = f.metrics["formation_time_s"]
    final = f.error_m(290.0)
    print(
        f"\nD-T1 on ArduCopter: formed at {formed} s, 290-300 s max {final.max():.3f} m, "
        f"100-300 s max {f.error_m(100.0).max():.3f} m"
    )
    with unless_starved(f.metrics, f.out):
        # not formed (0.1 d = 0.75 m) when this tier was added: 2.17 m at 290-300 s, 2.38 m over
        # 100-300 s, the outer followers 4 and 5 off by 1-2 m in steady flight while ArduCopter
        # reports 2.5 % less velocity than it is asked for (stub: formed, see README). Today's
        # figure, not the bar: 2.17-3.14 m at 290-300 s and 2.32-6.36 m over 100-300 s in four runs
        assert final.max() <= 4.0
        assert f.error_m(100.0).max() <= 7.5


def test_backstepping_3_z_t1(arducopter: Path, tmp_path: Path) -> None:
    f = fly_real(
        MISSIONS / "backstepping_3_copter.yaml", "ardupilot_sitl", arducopter, tmp_path / "out", ZT1_SPEEDUP
    )
    err = np.nanmax(f.rec.formation_error_m[f.rec.t_s >= 15.0])
    final = f.metrics["final_formation_error_m"]
    print(f"\nZ-T1 (copter limits) on ArduCopter: 15-20 s max {err:.3f} m, final {final:.3f} m")
    assert all(r.final_landed for r in f.result.reports.values())
    with unless_starved(f.metrics, f.out):
        # 0.85 m at 15-20 s, 0.57 m final when this tier was added (stub: see README)
        assert err <= 1.5


def test_phases_6_changes_shape_on_real_firmware(arducopter: Path, tmp_path: Path) -> None:
    # handed over within 0.3 m, not the offline 0.1 m: ArduCopter holds the diamond at 0.14 m. A
    # 20 Hz law, not the mission's 100 Hz: 300 Hz of law at 3x beside 6 SITL instances starved
    # fly on 2 cores (601 law samples skipped, a 5.1 m transition in one run of two)
    timing = {"formation_tolerance_m": 0.3, "law_period_s": 0.05}
    path = mission_file(tmp_path, "phases_6", timing=timing)
    f = fly_real(path, "ardupilot_sitl", arducopter, tmp_path / "out", PHASES_SPEEDUP)
    assert f.result.ok, f.result.error
    started = [e for e in f.events if e["event"] == "transition_started"]
    phases = f.metrics["phases"]
    print(
        "\nphases_6 on ArduCopter: "
        + "; ".join(
            f"{p['name']}: "
            + (
                f"from planned slot max {p['max_error_from_planned_slot_m']:.3f} m, "
                f"formed after {p.get('formed_after_over_capt_min')}x CAPT, "
                f"min sep {p['min_separation_m']:.2f} m"
                if p["kind"] == "transition"
                else f"formed after {p['formation_time_s']} s, final {p['final_formation_error_m']:.3f} m"
            )
            for p in phases
        )
    )
    assert [e["name"] for e in started] == ["v", "line abreast"]
    assert [p["kind"] for p in phases] == ["phase", "transition", "phase", "transition", "phase"]
    # safety, not control quality: never skipped, starved or not
    assert min(p["min_separation_m"] for p in phases) >= 2.0  # safety.min_separation_m
    assert all(r.final_landed for r in f.result.reports.values())
    with unless_starved(f.metrics, f.out):
        counters = f.metrics["counters"]
        load = (
            f"(skipped law samples {counters['skipped_law_samples']}, "
            f"late ticks {counters['late_stream_ticks']})"
        )
        for p in phases[0::2]:  # held: the median error of each phase once it is under way
            held = np.median(f.error_m(p["t_start_s"] + 5.0, p["t_end_s"]).max(axis=1))
            assert held <= 0.2, (p["name"], held, load)
        # Today's figure, not the bar: 0.70 m from the planned slot at 2x with the slots'
        # acceleration fed forward (0.97-0.99 m without; stub 0.04-0.07 m): ArduCopter's
        # velocity loop lags more than the mission's 0.2 s model the feed-forward is folded with,
        # and the DES position correction (~0.2 1/s) takes it back slowly (issue 10's tracking)
        for p in phases[1::2]:
            assert p["max_error_from_planned_slot_m"] <= 1.2 and p["hand_over"] == "formed", (p, load)


pytestmark = [pytest.mark.real_sitl]
