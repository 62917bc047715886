"""Failsafe ladder, leader loss and fail-silent streaming, flown in memory against the stub.

Times: the stub's clock is the runner's (simulated seconds); faults are injected when the
formation starts, at mission time t = 0.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from helpers import MISSIONS
from memflight import fly_in_memory
from rich.console import Console

from gcs_formation.geodesy import geodetic_to_ned
from gcs_formation.logs import ALERT_EVENTS, alert_line
from gcs_formation.orchestrator.view import LiveView
from sitl_stub.faults import BlackoutWindow, LinkFaults


def _mission(tmp: Path, name: str = "diamond", **sections) -> Path:
    doc = yaml.safe_load((MISSIONS / f"{name}.yaml").read_text())
    for key, value in sections.items():
        doc[key] = {**doc.get(key, {}), **value}
    path = tmp / f"{name}_fs.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def _dies(row: int, at_s: float):
    """An ``at_formation_start`` hook: stub row ``row``'s link dies for good at mission time ``at_s``."""

    def hook(runner, fleet, t0: float) -> None:
        fleet.inject_faults(row, LinkFaults(die_at_s=t0 + at_s))

    return hook


def _events(flight, name: str) -> list[dict]:
    return [e for e in flight.events if e["event"] == name]


def test_a_dying_follower_climbs_the_ladder_and_the_others_fly_on(tmp_path: Path) -> None:
    path = _mission(tmp_path, timing={"duration_s": 60.0}, outputs={"snapshot_times_s": [0.0, 60.0]})

    f = fly_in_memory(path, tmp_path, at_formation_start=_dies(2, 20.0))  # vehicle 3
    lost = _events(f, "link_lost")
    hold = _events(f, "failsafe_hold")
    land = _events(f, "failsafe_land")
    assert [e["vehicle"] for e in lost] == [3] and [e["vehicle"] for e in hold] == [3]
    assert [e["vehicle"] for e in land] == [3]
    # rungs at the mission's times after the last report: link 1 s, hold 3 s, land 10 s
    assert 20.9 <= lost[0]["t_s"] <= 21.3 and 22.9 <= hold[0]["t_s"] <= 23.3
    assert 29.9 <= land[0]["t_s"] <= 30.3
    assert _events(f, "formation_without")[0]["survivors"] == [1, 2, 4]
    assert not f.result.ok and "vehicle 3" in (f.result.error or "")
    rec = f.result.controller.recording()
    others = [rec.vehicle_ids.index(v) for v in (2, 4)]
    assert rec.formation_error_m[rec.t_s >= 48.0][:, others].max() <= 0.04  # B-T2 band (2x) holds
    assert all(f.result.reports[v].final_landed for v in (1, 2, 4))


def test_a_10_s_leader_blackout_rides_on_the_des_estimator(tmp_path: Path) -> None:
    path = _mission(
        tmp_path,
        timing={"duration_s": 90.0},
        outputs={"snapshot_times_s": [0.0, 90.0]},
        failsafe={"per_vehicle": {1: {"hold_after_s": 15.0, "final_after_s": 30.0}}},
    )

    truth: list[tuple[float, np.ndarray]] = []

    def blackout(runner, fleet, t0: float) -> None:
        # the leader's data is lost (its downlink), as in the paper; our setpoints still reach it
        fleet.inject_faults(0, LinkFaults(blackouts=(BlackoutWindow(t0 + 50.0, t0 + 60.0, "down"),)))
        offsets = np.array([geodetic_to_ned(v.home, runner.origin) for v in fleet.vehicles])
        idle = runner.idle

        def recording_idle(deadline_s: float) -> None:  # the stub's true positions, mission frame
            idle(deadline_s)
            truth.append((runner.clock() - t0, fleet.phys.pos_ned_m.copy() + offsets))

        runner.idle = recording_idle

    f = fly_in_memory(path, tmp_path, at_formation_start=blackout)
    assert f.result.ok, f.result.error
    assert [e["vehicle"] for e in _events(f, "link_lost")] == [1]
    assert [e["vehicle"] for e in _events(f, "link_restored")] == [1]
    assert not _events(f, "failsafe_hold")
    rec = f.result.controller.recording()
    assert np.nanmax(rec.diagnostics["c_n"][(rec.t_s > 51.5) & (rec.t_s < 59.5)][:, rec.follower_rows]) == 0.0
    # What the vehicles really did (the recording holds what we saw, and we saw nothing):
    t = np.array([k for k, _ in truth])
    pos = np.array([p for _, p in truth])
    err = f.result.controller.law.formation_error_m(t, pos, pos * 0, pos[:, 0], pos[:, 0] * 0)[:, 1:]
    assert err[(t >= 40.0) & (t < 50.0)].max() <= 0.05
    # the bound through a 10 s leader blackout, on what the vehicles really did
    # (the leader dead-reckoned by the setpoints we keep sending it, see FlightRunner.observe)
    assert err[(t >= 50.0) & (t <= 70.0)].max() <= 0.5
    assert err[(t >= 80.0) & (t <= 90.0)].max() <= 0.1


def _true_min_separation_m(f, t_from_s: float) -> float:
    """Smallest true 3-D distance between any two vehicles from mission time ``t_from_s``."""
    pos = f.truth.pos_ned_m[f.truth.mission_t_s >= t_from_s]
    i, j = np.triu_indices(pos.shape[1], k=1)
    return float(np.linalg.norm(pos[:, i] - pos[:, j], axis=-1).min())


def test_leader_lost_for_good_policy_virtual_carries_on_and_says_so(tmp_path: Path) -> None:
    path = _mission(
        tmp_path,
        timing={"duration_s": 60.0},
        outputs={"snapshot_times_s": [0.0, 60.0]},
        failsafe={"leader_loss": "virtual"},
        safety={"min_separation_m": 2.0},
    )

    f = fly_in_memory(path, tmp_path, at_formation_start=_dies(0, 30.0), record_truth=True)
    (switch,) = _events(f, "leader_virtual")
    assert switch["lost"] == 1 and 32.9 <= switch["t_s"] <= 33.3
    assert f.result.controller.leader_is_virtual_stand_in
    rec = f.result.controller.recording()
    after = rec.t_s >= 40.0
    # the followers keep the diamond about the stand-in (the recording's leader row)
    assert rec.formation_error_m[after][:, rec.follower_rows].max() <= 0.1
    # the lost leader, hovering where it was cut off, is an obstacle to the shield
    assert _true_min_separation_m(f, 0.0) >= 2.0
    assert not f.result.ok  # a lost vehicle is never a clean mission


def test_leader_lost_policy_promote_hands_the_lead_on_and_the_diamond_flies_on(tmp_path: Path) -> None:
    path = _mission(
        tmp_path,
        timing={"duration_s": 60.0},
        outputs={"snapshot_times_s": [0.0, 60.0]},
        failsafe={"leader_loss": "promote"},
        safety={"min_separation_m": 2.0},
    )

    f = fly_in_memory(path, tmp_path, at_formation_start=_dies(0, 30.0), record_truth=True)
    (switch,) = _events(f, "leader_promoted")
    assert switch["lost"] == 1 and switch["leader"] == 2 and switch["vehicles"] == [2, 3, 4]
    assert 32.9 <= switch["t_s"] <= 33.3  # the leader's hold rung: 3 s after its last report
    # each keeps its place: 3 and 4 sit (-10, +-10) m from 2, as they did from each other before
    assert switch["setpoints_body_m"] == {"3": [-10.0, -10.0], "4": [-10.0, 10.0]}
    c = f.result.controller
    assert c.leader_id == 2 and [e.leader_id for e in c.epochs] == [1, 2]
    t, err = f.true_formation_error_m()
    assert np.isnan(err[t >= 34.0][:, 0]).all()  # the lost leader is in no formation
    assert np.nanmax(err[t >= 40.0][:, 1:]) <= 0.04  # the B-T2 band (2x) behind the new leader
    # the new leader flies the leader's circle from where it was: concentric, at its own radius
    centre = np.array([-5.0, 0.0])
    radius = np.linalg.norm(f.truth.pos_ned_m[:, 1, :2] - centre, axis=1)
    r0 = radius[np.argmin(np.abs(t - switch["from_t_s"]))]
    assert np.abs(radius[t >= 40.0] - r0).max() <= 0.5
    assert _true_min_separation_m(f, 0.0) >= 2.0
    m = c.metrics()
    assert [e["leader"] for e in m["epochs"]] == [1, 2] and m["epochs"][1]["vehicles"] == [2, 3, 4]
    assert m["epochs"][1]["final_formation_error_m"] <= 0.04
    assert not f.result.ok and "vehicle 1" in f.result.error
    assert all(f.result.reports[v].final_landed for v in (2, 3, 4))
    # the operator sees who leads and who is out
    console = Console(record=True, width=200)
    console.print(LiveView.table(f.runner))
    rows = {line.split()[1]: line for line in console.export_text().splitlines() if line[:1] == "│"}
    assert "out (land)" in rows["1"] and "leader" in rows["2"] and "follower" in rows["3"]
    alerts = [alert_line(e) for e in f.events if e["event"] in ALERT_EVENTS]
    assert any(a.startswith(f"t = {switch['t_s']:.1f} s  leader_promoted: lost=1 leader=2 ") for a in alerts)


def test_promote_re_derives_the_pigeon_hierarchy_and_the_v_re_forms(tmp_path: Path) -> None:
    # D-T1's V of five; the leader dies at 40 s, well before the heave of 50 s
    path = _mission(
        tmp_path,
        "pigeon_v5",
        timing={"duration_s": 130.0},
        outputs={"snapshot_times_s": [0.0, 130.0]},
        failsafe={"leader_loss": "promote"},
        safety={"min_separation_m": 2.0},
    )

    f = fly_in_memory(path, tmp_path, at_formation_start=_dies(0, 40.0), record_truth=True)
    (switch,) = _events(f, "leader_promoted")
    assert switch["leader"] == 2 and sorted(switch["order"]) == [2, 3, 4, 5]
    order = switch["order"]  # positions by nearest slot; superiors (D1) on that order
    assert switch["superiors"] == {str(order[1]): [2], str(order[2]): [2], str(order[3]): order[:3]}
    t, err = f.true_formation_error_m()
    flying = t <= 130.0  # (then they land: a hovering leader has no course to build slots from)
    assert np.nanmax(err[flying & (t >= 110.0)][:, 1:]) <= 0.1 * 7.5  # every survivor in its slot (0.1 d)
    assert np.nanmax(err[flying & (t >= 125.0)][:, 1:]) <= 0.05
    assert _true_min_separation_m(f, 0.0) >= 2.0  # the V re-formed past the hovering lost leader
    assert all(f.result.reports[v].final_landed for v in (2, 3, 4, 5))


def test_a_lost_pigeon_follower_re_derives_the_hierarchy_about_the_same_leader(tmp_path: Path) -> None:
    # D-T1's V, formed; vehicle 2 (the North rank-1 follower, a superior of 4 and 5) dies at 60 s
    path = _mission(
        tmp_path, "pigeon_v5", timing={"duration_s": 140.0}, outputs={"snapshot_times_s": [0.0, 140.0]}
    )

    f = fly_in_memory(path, tmp_path, at_formation_start=_dies(1, 60.0), record_truth=True)
    (reformed,) = _events(f, "formation_reformed")
    assert reformed["lost"] == 2 and reformed["leader"] == 1 and reformed["vehicles"] == [1, 3, 4, 5]
    assert 62.9 <= reformed["t_s"] <= 63.3
    order = reformed["order"]
    assert order[0] == 1 and sorted(order[1:]) == [3, 4, 5]
    assert reformed["superiors"] == {str(order[1]): [1], str(order[2]): [1], str(order[3]): order[:3]}
    assert not _events(f, "leader_promoted") and f.result.controller.leader_id == 1
    t, err = f.true_formation_error_m()
    flying = t <= 140.0
    assert np.isnan(err[flying & (t >= 64.0)][:, 1]).all()  # 2 is in no formation
    # the V of four, re-formed: within D-T1's final band, 0.01 d (laws.md). Measured 0.004 to
    # 0.060 m over the heave from 119 s, depending on the phase of the telemetry stream
    # against the 0.5 s law samples (a 20 ms shift of the stream request moves it)
    assert np.nanmax(err[flying & (t >= 110.0)][:, 2:]) <= 0.01 * 7.5
    assert _true_min_separation_m(f, 0.0) >= 2.0
    assert all(f.result.reports[v].final_landed for v in (1, 3, 4, 5))


def test_promote_with_no_formation_left_holds_everyone(tmp_path: Path) -> None:
    path = _mission(
        tmp_path,
        timing={"duration_s": 60.0},
        outputs={"snapshot_times_s": [0.0, 60.0]},
        failsafe={"leader_loss": "promote"},
        safety={"min_separation_m": 2.0},
    )

    def kill_three(runner, fleet, t0: float) -> None:
        for row, at_s in ((1, 10.0), (2, 10.0), (0, 20.0)):  # 2 and 3 first, then the leader
            fleet.inject_faults(row, LinkFaults(die_at_s=t0 + at_s))

    f = fly_in_memory(path, tmp_path, at_formation_start=kill_three)
    assert not _events(f, "leader_promoted")
    (lost,) = _events(f, "leader_lost")
    assert lost["vehicle"] == 1 and lost["policy"] == "promote"
    assert "no vehicle left to lead: holding" in f.result.error
    assert f.result.reports[4].final_mode == "BRAKE"


def test_leader_lost_policy_hold_stops_everyone(tmp_path: Path) -> None:
    path = _mission(
        tmp_path,
        timing={"duration_s": 60.0},
        outputs={"snapshot_times_s": [0.0, 60.0]},
        failsafe={"leader_loss": "hold"},
    )

    f = fly_in_memory(path, tmp_path, at_formation_start=_dies(0, 30.0))
    assert _events(f, "leader_lost")[0]["policy"] == "hold"
    assert not f.result.ok and "leader 1 lost" in f.result.error
    for vid in (2, 3, 4):
        assert f.result.reports[vid].final_mode == "BRAKE"
        v = f.fleet.vehicles[vid - 1]
        assert np.linalg.norm(v.phys.vel_ned_m_s[v.row]) < 0.05


def test_a_stalled_loop_goes_silent_and_the_autopilots_stop_by_themselves(tmp_path: Path) -> None:
    path = _mission(tmp_path, timing={"duration_s": 60.0}, outputs={"snapshot_times_s": [0.0, 60.0]})
    seen = {}

    def stall_at_30(runner, fleet, t0: float) -> None:
        idle = runner.idle

        def stalling_idle(deadline_s: float) -> None:
            if "stalled" not in seen and runner.clock() - t0 >= 30.0:
                seen["stalled"] = True
                fleet.advance(5.0)  # the process hangs 5 s: nothing of ours runs
                seen["applied_before"] = [v.counters.sp_applied for v in fleet.vehicles]
                seen["speed_after_stall"] = [
                    float(np.linalg.norm(v.phys.vel_ned_m_s[v.row])) for v in fleet.vehicles
                ]
            idle(deadline_s)

        runner.idle = stalling_idle

    f = fly_in_memory(path, tmp_path, at_formation_start=stall_at_30)
    (silent,) = _events(f, "fail_silent")
    assert silent["late_s"] >= 4.9
    # GUID_TIMEOUT (3 s) stopped every vehicle during the 5 s hang, on its own
    assert max(seen["speed_after_stall"]) < 0.05
    applied_after = [v.counters.sp_applied for v in f.fleet.vehicles]
    assert applied_after == seen["applied_before"]  # not one setpoint after the stall
    assert not f.result.ok and "stalled" in f.result.error
    assert all(r.final_landed for r in f.result.reports.values())


def test_losing_the_pinned_vehicle_splits_the_graph_and_the_policy_fires(tmp_path: Path) -> None:
    # Z-T1's complete graph is pinned at vehicle 1 only: without it, 2 and 3 no longer
    # receive the virtual leader, so the configured graph_split policy ('land') fires.
    path = _mission(tmp_path, "backstepping_3", failsafe={"graph_split": "land"})

    f = fly_in_memory(path, tmp_path, at_formation_start=_dies(0, 8.0))
    (split,) = _events(f, "graph_split")
    assert split["lost"] == 1 and split["cut_off"] == [2, 3] and split["policy"] == "land"
    assert 10.9 <= split["t_s"] <= 11.3  # the hold rung, 3 s after the last report
    assert not f.result.ok and "no longer hear a pinned vehicle" in f.result.error
    assert all(f.result.reports[v].final_landed for v in (2, 3))
    assert f.result.reports[1].failsafe in ("hold", "land")


def test_a_vehicle_outside_the_geofence_is_reported_and_held_the_others_fly_on(tmp_path: Path) -> None:
    # A 130 m cylinder holds the whole diamond; at t = 10 s vehicle 3 is thrown 60 m
    # outward (a position jump: GPS glitch, gust), outside the fence.
    path = _mission(
        tmp_path,
        timing={"duration_s": 30.0},
        outputs={"snapshot_times_s": [0.0, 30.0]},
        safety={
            "geofence": {
                "center_ne_m": [-5.0, 0.0],
                "radius_m": 130.0,
                "min_alt_m": 0.0,
                "max_alt_m": 100.0,
                "breach_action": "hold",
            }
        },
    )

    def jump_at_10(runner, fleet, t0: float) -> None:
        idle = runner.idle

        def jumping_idle(deadline_s: float) -> None:
            if not getattr(runner, "_jumped", False) and runner.clock() - t0 >= 10.0:
                runner._jumped = True
                fleet.phys.pos_ned_m[2, 0] -= 60.0  # vehicle 3, 60 m further from the centre
            idle(deadline_s)

        runner.idle = jumping_idle

    f = fly_in_memory(path, tmp_path, at_formation_start=jump_at_10)
    (breach,) = _events(f, "geofence_breach")
    assert breach["vehicle"] == 3 and breach["action"] == "hold" and 10.0 <= breach["t_s"] <= 10.3
    assert [e["vehicle"] for e in _events(f, "failsafe_hold")] == [3]
    assert f.result.reports[3].failsafe == "hold" and not f.result.ok
    assert all(f.result.reports[v].final_landed for v in (1, 2, 4, 3))


def test_a_convex_polygon_fence_clamps_setpoints_and_detects_breaches() -> None:
    from gcs_formation.safety import PolygonFence

    fence = PolygonFence(((0.0, 0.0), (0.0, 10.0), (10.0, 10.0), (10.0, 0.0)), 0.0, 50.0, horizon_s=1.0)
    pos = np.array([[5.0, 9.0, -10.0], [5.0, 5.0, -10.0], [12.0, 5.0, -10.0]])
    assert fence.breached(pos).tolist() == [False, False, True]
    v = fence.apply(pos, np.array([[0.0, 5.0, 0.0], [0.0, 5.0, 0.0], [1.0, 0.0, 0.0]]))
    assert v[0, 1] == pytest.approx(1.0)  # 1 m from the east edge, 1 s horizon: 1 m/s east
    assert v[1, 1] == pytest.approx(5.0)  # 5 m from it: untouched
    assert v[2, 0] == pytest.approx(-1.0)  # outside the north edge: back in at 1 m/s


def test_takeoff_is_refused_when_two_vehicles_stand_closer_than_the_separation(tmp_path: Path) -> None:
    path = _mission(
        tmp_path,
        timing={"duration_s": 20.0},
        outputs={"snapshot_times_s": [0.0, 20.0]},
        safety={"min_separation_m": 2.0},
    )
    # vehicle 3's home 1.2 m from vehicle 2's (-95, -25): their vertical climbs could touch
    f = fly_in_memory(path, tmp_path, stub_args=("--offset", "3:-95.7,-24.0"))
    (refused,) = _events(f, "takeoff_refused")
    assert [p[:2] for p in refused["pairs"]] == [[2, 3]]
    assert refused["pairs"][0][2] == pytest.approx(1.22, abs=0.01)
    assert "vehicles 2 and 3 stand 1.22 m apart" in f.result.error and "nothing was armed" in f.result.error
    assert not any(v.armed for v in f.fleet.vehicles)


def test_vehicles_over_one_another_fly_apart_before_they_land(tmp_path: Path) -> None:
    # at the end of the formation vehicle 3 is found 1 m beside and 6 m above vehicle 2 (put
    # there in the stub): landing straight down, it would come down on it
    path = _mission(
        tmp_path,
        timing={"duration_s": 20.0},
        outputs={"snapshot_times_s": [0.0, 20.0]},
        safety={"min_separation_m": 2.0},
    )

    def stack_at_the_end(runner, fleet) -> None:
        finish = runner.finish

        def stacked_finish(action=None) -> None:
            if runner.phase == "formation":
                ph = fleet.phys  # rows: vehicles; positions about each vehicle's own home
                home = np.array([geodetic_to_ned(v.home, runner.origin) for v in fleet.vehicles])
                ph.pos_ned_m[2] = ph.pos_ned_m[1] + home[1] - home[2] + np.array([1.0, 0.0, -6.0])
                ph.vel_ned_m_s[2] = ph.vel_ned_m_s[1]
                fleet.advance(0.2)  # a report of the new position reaches us
                for _ in range(20):
                    runner._cycle(runner.clock() + 0.01)
            finish(action)

        runner.finish = stacked_finish

    f = fly_in_memory(path, tmp_path, before_fly=stack_at_the_end, record_truth=True)
    assert f.result.ok, f.result.error
    (spread,) = _events(f, "landing_spread")
    assert spread["moving"] == [2, 3] and [p[:2] for p in spread["pairs"]] == [[2, 3]]
    pos = f.truth.pos_ned_m[f.truth.mission_t_s >= 21.0]
    gap = np.linalg.norm(pos[:, 1] - pos[:, 2], axis=-1)
    assert gap.min() >= 2.0  # apart all the way down
    ne = pos[-1, 1:3, :2]
    assert np.linalg.norm(ne[0] - ne[1]) >= 10.0  # each landed on its own takeoff spot
    assert all(r.final_landed for r in f.result.reports.values())


def test_a_promotion_that_cannot_be_built_falls_back_to_hold_and_says_why(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from gcs_formation.orchestrator.core import FormationController

    def broken(self, leader_id, lost_ids, fleet):
        raise ValueError("no mission for the survivors")

    monkeypatch.setattr(FormationController, "reform", broken)
    path = _mission(
        tmp_path,
        timing={"duration_s": 40.0},
        outputs={"snapshot_times_s": [0.0, 40.0]},
        failsafe={"leader_loss": "promote"},
        safety={"min_separation_m": 2.0},
    )

    f = fly_in_memory(path, tmp_path, at_formation_start=_dies(0, 20.0))
    (failed,) = _events(f, "reform_failed")
    assert failed["leader"] == 2 and failed["error"] == "no mission for the survivors"
    assert _events(f, "leader_lost")[0]["policy"] == "promote"
    assert "no formation behind vehicle 2 (no mission for the survivors): holding" in f.result.error
    assert all(f.result.reports[v].final_mode == "BRAKE" for v in (2, 3, 4))


def test_a_busy_moment_at_the_formations_end_still_lands_every_vehicle(tmp_path: Path) -> None:
    # The real ArduCopter case: something of ours ran long right after the formation ended,
    # so every vehicle's last report we had read was older than flight.link_timeout_s while
    # their fresh reports waited in the links. Judged on that, finish() called all four
    # unreachable, left them in GUIDED and the flight ended ok.
    path = _mission(tmp_path, timing={"duration_s": 30.0}, outputs={"snapshot_times_s": [0.0, 30.0]})
    seen = {}

    def busy_after_the_formation(runner, fleet) -> None:
        formation = runner.formation

        def formation_then_busy() -> None:
            formation()
            seen["busy_s"] = 2.5 * runner.flight.link_timeout_s
            fleet.advance(seen["busy_s"])  # the vehicles talk on, nothing of ours reads

        runner.formation = formation_then_busy

    f = fly_in_memory(path, tmp_path, before_fly=busy_after_the_formation)
    assert seen["busy_s"] > 2.0
    assert _events(f, "end_unreachable") == []
    assert f.result.ok, f.result.error
    assert all(r.final_landed for r in f.result.reports.values())
    assert [v.armed for v in f.fleet.vehicles] == [False] * 4


def test_a_vehicle_silent_at_the_end_fails_the_flight_and_is_left_to_its_failsafe(tmp_path: Path) -> None:
    # Vehicle 3 falls silent 1.2 s before the formation ends, too late for the ladder to take
    # it out (link lost at 1 s, predicted on): the others land after a 1 s wait for its
    # telemetry; it is reported unreachable and the flight is not ok.
    path = _mission(tmp_path, timing={"duration_s": 30.0}, outputs={"snapshot_times_s": [0.0, 30.0]})
    f = fly_in_memory(path, tmp_path, at_formation_start=_dies(2, 28.8))
    (end,) = _events(f, "formation_end")
    (unreachable,) = _events(f, "end_unreachable")
    assert unreachable["vehicle"] == 3 and unreachable["failsafe"] == "predict"
    assert unreachable["t_s"] - end["t_s"] == pytest.approx(1.0, abs=0.05)  # flight.link_timeout_s
    assert not f.result.ok
    assert f.result.error == "vehicle 3 unreachable at the end: not landed, left to its own failsafe"
    assert all(f.result.reports[v].final_landed for v in (1, 2, 4))
    assert not f.result.reports[3].final_landed
