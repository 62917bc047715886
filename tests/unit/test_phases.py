"""Missions in phases (schema v2): the schema's rules, the planned transitions, the phase
clock, the laws' moving slots, and phases_6 flown offline."""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import pytest
import yaml
from helpers import MISSIONS

from gcs_formation.errors import MissionConfigError
from gcs_formation.laws import build_law
from gcs_formation.laws.base import SlotLaw
from gcs_formation.laws.pigeon_apf import PigeonApfLaw
from gcs_formation.mission.loader import load_mission, parse_mission
from gcs_formation.mission.schema import PhaseConfig
from gcs_formation.planning.phases import PhaseClock, PhasePlanError, plan_phases
from gcs_formation.simulate import simulate

PHASES_6 = MISSIONS / "phases_6.yaml"
V_THEN_COLUMN = MISSIONS / "v_then_column.yaml"


def _doc() -> dict[str, Any]:
    return yaml.safe_load(PHASES_6.read_text())


def _laws(mission) -> list[SlotLaw]:
    return [build_law(mission.phase_mission(k)) for k in range(len(mission.phases))]  # type: ignore[misc]


# ---------------------------------------------------------------- schema


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d.update(schema_version=1), "phases need schema_version: 2"),
        (
            lambda d: (d["phases"][1].pop("shape"), d["phases"][1].update(offsets_ned_m={2: [0, 0, 0]})),
            r"phases\[1\]\.offsets_ned_m: .*setpoints_body_m or shape \(des_follower\)",
        ),
        (
            lambda d: d["phases"][0].pop("end"),
            r"phases\[0\]\.end: after_s, formed_for_s or leader_reaches_ne_m",
        ),
        (
            lambda d: d["phases"][0]["end"].update(after_s=300.0),
            "phases: phases that fit in timing.duration_s",
        ),
        (
            lambda d: d["phases"][1]["shape"].update(name="diamond"),
            r"phases\[1\]\.shape\.name: diamond needs 3 followers, got 5",
        ),
        (
            lambda d: d["phases"][1]["end"].pop("timeout_s"),
            r"phases\[1\]\.end: formed_for_s needs timeout_s",
        ),
    ],
)
def test_phase_mistakes_name_the_key_and_what_was_expected(edit, message: str) -> None:
    doc = _doc()
    edit(doc)
    with pytest.raises(MissionConfigError, match=message):
        parse_mission(doc, "phases_6.yaml")


def test_a_v1_mission_is_one_phase_of_its_own_formation() -> None:
    m = load_mission(MISSIONS / "diamond.yaml")
    assert m.schema_version == 1 and m.phases is None
    assert m.phase_formation(0) is m.formation
    with pytest.raises(IndexError):
        m.phase_formation(1)


# ---------------------------------------------------------------- planning


def test_transitions_are_planned_separated_with_the_least_squared_travel() -> None:
    m = load_mission(PHASES_6)
    laws = _laws(m)
    goals = [law.slot_offsets_ned_m() for law in laws]  # before re-assignment
    transitions = plan_phases(m, laws)
    assert [t.into for t in transitions] == [1, 2]
    for tr, goal in zip(transitions, goals[1:], strict=True):
        rows = tr.rows
        assert rows.tolist() == [1, 2, 3, 4, 5]  # the followers
        # the next law now flies the re-assigned goal: a permutation of its own slots
        np.testing.assert_array_equal(laws[tr.into].slot_offsets_ned_m()[rows], tr.goal_ned_m[rows])
        assert sorted(map(tuple, tr.goal_ned_m[rows].round(9))) == sorted(map(tuple, goal[rows].round(9)))
        travel = ((tr.goal_ned_m[rows] - tr.start_ned_m[rows]) ** 2).sum()
        assert travel <= ((goal[rows] - tr.start_ned_m[rows]) ** 2).sum() + 1e-9  # vs fleet order
        assert tr.plan.separated and tr.plan.min_separation_m >= 2.0
        assert tr.plan.duration_s == pytest.approx(tr.capt_min_time_s)
    # column -> V: the followers behind, rank k at 8k m; each keeps going where it is nearest
    np.testing.assert_allclose(transitions[0].start_ned_m[1:, 1], [-8.0, -16.0, -24.0, -32.0, -40.0])


def test_a_transition_that_cannot_be_separated_is_refused_before_the_flight() -> None:
    doc = _doc()
    doc["safety"] = {"min_separation_m": 9.0}  # the column's 8 m spacing is already closer
    with pytest.raises(
        MissionConfigError,
        match=r"phases_6.yaml: phases\[1\]: the transition into it: starts 0 and 1 are 8.000 m apart, "
        r"closer than min_separation_m 9.0 m",
    ):
        parse_mission(doc, "phases_6.yaml")
    m = load_mission(PHASES_6)
    with pytest.raises(PhasePlanError, match=r"phases\[1\]: the transition into it: starts"):
        plan_phases(
            m.model_copy(update={"safety": m.safety.model_copy(update={"min_separation_m": 9.0})}), _laws(m)
        )


# ---------------------------------------------------------------- the phase clock


def test_the_clock_ends_phases_on_time_and_on_formation_with_a_timeout() -> None:
    m = load_mission(PHASES_6)
    transitions = plan_phases(m, _laws(m))
    phases = list(m.phases or [])
    clock = PhaseClock(phases, transitions, settle_s=0.0)
    log = []
    d0, d1 = (t.plan.duration_s for t in transitions)
    t_v_formed = 60.0 + d0 + 3.0
    for k in range(0, 30000):
        t = k * 0.01
        formed = t >= t_v_formed
        events, slots = clock.advance(t, formed)
        log += [(e.name, round(e.t_s, 2), e.fields.get("phase", e.fields.get("into"))) for e in events]
        if clock.in_transition:
            assert slots is not None
    starts = [e for e in log if e[0] == "transition_started"]
    assert starts[0][1] == 60.0  # column: after_s 60
    done = [e for e in log if e[0] == "transition_done"]
    assert done[0][1] == pytest.approx(60.0 + d0, abs=0.011)
    # v: formed from 3 s into it, for 10 s
    assert starts[1][1] == pytest.approx(t_v_formed + 10.0, abs=0.025)  # on the 0.01 s samples
    assert done[1][1] == pytest.approx(t_v_formed + 10.0 + d1, abs=0.035)
    assert [e[0] for e in log].count("phase_started") == 3

    timeout = PhaseClock(phases, transitions, settle_s=0.0)
    names = []
    for k in range(0, 30000):
        events, _ = timeout.advance(k * 0.01, False)
        names += [(e.name, round(e.t_s, 2)) for e in events]
    v_started = [t for name, t in names if name == "phase_started"][1]
    assert v_started == pytest.approx(60.0 + d0, abs=0.011)
    assert ("phase_timeout", round(v_started + 120.0, 2)) in names  # v never formed: timeout_s


def test_the_clock_ends_a_phase_when_the_leader_reaches_a_waypoint_or_on_its_timeout() -> None:
    m = load_mission(PHASES_6)
    transitions = plan_phases(m, _laws(m))
    phases = list(m.phases or [])

    def first_transition(end: dict[str, Any]) -> tuple[float, list[str]]:
        edited = [
            phases[0].model_copy(update={"end": PhaseConfig.model_validate({"name": "c", "end": end}).end})
        ]
        clock = PhaseClock(edited + phases[1:], transitions, settle_s=0.0)
        for k in range(10000):
            t = k * 0.01
            leader = np.array([0.0, 1.5 * t, -10.0])  # East at 1.5 m/s
            events, _ = clock.advance(t, False, leader)
            if any(e.name == "transition_started" for e in events):
                return t, clock.ended_by
        raise AssertionError("phase 0 never ended")

    t, why = first_transition({"leader_reaches_ne_m": [0.0, 90.0], "timeout_s": 70.0})
    assert t == pytest.approx(88.0 / 1.5, abs=0.011) and why == ["leader_reached"]  # within 2 m
    t, why = first_transition({"leader_reaches_ne_m": [0.0, 90.0], "within_m": 0.5, "timeout_s": 70.0})
    assert t == pytest.approx(89.5 / 1.5, abs=0.011) and why == ["leader_reached"]
    t, why = first_transition({"leader_reaches_ne_m": [20.0, 90.0], "timeout_s": 70.0})
    assert t == pytest.approx(70.0, abs=0.011) and why == ["timeout"]  # 20 m north of its track


def test_the_next_law_takes_over_once_the_vehicles_are_on_their_slots_or_on_the_timeout() -> None:
    m = load_mission(PHASES_6)
    transitions = plan_phases(m, _laws(m))
    d0 = transitions[0].plan.duration_s

    def first_hand_over(on_slots_after_s: float, timeout_s: float) -> tuple[float, list[str]]:
        clock = PhaseClock(list(m.phases or []), transitions, settle_s=0.0, hand_over_timeout_s=timeout_s)
        names: list[str] = []
        for k in range(20000):
            t = k * 0.01
            asked = clock.wants_formed(t)
            # read only after the paths, with a hand-over to wait for
            assert asked == (timeout_s > 0 and clock.in_transition and t - 60.0 >= d0 - 1e-9)
            events, slots = clock.advance(t, asked and t >= 60.0 + on_slots_after_s)
            names += [e.name for e in events]
            if "transition_done" in names:
                assert slots is not None and not slots[1].any()  # held on the goal while waiting
                return t, names
        raise AssertionError("no hand-over")

    t, names = first_hand_over(d0 + 2.5, timeout_s=30.0)  # on their slots 2.5 s after the paths
    assert t == pytest.approx(60.0 + d0 + 2.5, abs=0.011) and "transition_timeout" not in names
    t, names = first_hand_over(d0 + 50.0, timeout_s=30.0)  # never there: 30 s later at the latest
    assert t == pytest.approx(60.0 + d0 + 30.0, abs=0.011) and "transition_timeout" in names
    t, _ = first_hand_over(d0 + 50.0, timeout_s=0.0)  # 0: when the paths end
    assert t == pytest.approx(60.0 + d0, abs=0.011)


@pytest.mark.parametrize(
    ("end", "message"),
    [
        (
            {"after_s": 5.0, "leader_reaches_ne_m": [0, 1]},
            "give one of .*not after_s and leader_reaches_ne_m",
        ),
        ({"leader_reaches_ne_m": [0, 1]}, "leader_reaches_ne_m needs timeout_s"),
        ({"after_s": 5.0, "within_m": 1.0}, "within_m applies to leader_reaches_ne_m only"),
        ({"after_s": 5.0, "timeout_s": 9.0}, "timeout_s applies to formed_for_s or leader_reaches_ne_m only"),
    ],
)
def test_a_phase_end_takes_one_condition(end: dict[str, Any], message: str) -> None:
    doc = _doc()
    doc["phases"][0]["end"] = end
    with pytest.raises(MissionConfigError, match=message):
        parse_mission(doc, "phases_6.yaml")


def test_slots_move_along_the_plan_and_stop_on_the_goal() -> None:
    m = load_mission(PHASES_6)
    tr = plan_phases(m, _laws(m))[0]
    mid, rate, _ = tr.offsets_at(0.5 * tr.plan.duration_s)
    np.testing.assert_allclose(mid[tr.rows], 0.5 * (tr.start_ned_m + tr.goal_ned_m)[tr.rows], atol=1e-9)
    assert np.linalg.norm(rate[tr.rows], axis=1).max() <= m.transition.max_speed_m_s + 1e-9
    end, rate_end, accel_end = tr.offsets_at(tr.plan.duration_s + 1.0)
    np.testing.assert_array_equal(end[tr.rows], tr.goal_ned_m[tr.rows])
    assert not rate_end[tr.rows].any() and not accel_end[tr.rows].any()


@pytest.mark.parametrize("mission", ["phases_6", "backstepping_3"])
def test_moving_a_law_s_slots_round_trips(mission: str) -> None:
    m = load_mission(MISSIONS / f"{mission}.yaml")
    law = build_law(m.phase_mission(0) if m.phases else m)
    slots = law.slot_offsets_ned_m()  # type: ignore[attr-defined]
    moved = np.where(np.isnan(slots), np.nan, slots + np.array([1.0, -2.0, 0.5]))
    law.move_slots(moved, np.zeros_like(moved))  # type: ignore[attr-defined]
    np.testing.assert_allclose(law.slot_offsets_ned_m(), moved, atol=1e-12)  # type: ignore[attr-defined]


def test_a_pigeon_v_re_derives_its_hierarchy_from_the_slots_it_is_given() -> None:
    m = load_mission(V_THEN_COLUMN)
    law = build_law(m.phase_mission(0))
    assert isinstance(law, PigeonApfLaw)
    slots = law.slot_offsets_ned_m()
    # leader East (yaw 90): rank-1 slots 7.5 m behind at 30 deg to either side, level with it
    np.testing.assert_allclose(slots[1], [7.5 * np.sin(np.radians(30)), -7.5 * np.cos(np.radians(30)), 0.0])
    assert np.isnan(slots[0]).all()
    swapped = slots[[0, 4, 3, 2, 1]]  # rows 1 and 4, 2 and 3 trade places
    law.take_slots(swapped)
    np.testing.assert_allclose(law.slot_offsets_ned_m()[1:], swapped[1:], atol=1e-12)
    assert list(law.order_rows) == [0, 4, 3, 2, 1]
    assert law.superiors_rows[2] == (0, 4, 3)  # (D1) on the new order: position 4 under 1, 2, 3
    with pytest.raises(ValueError, match="is not a slot of this V"):
        law.take_slots(np.where(np.isnan(slots), np.nan, slots + 1.0))


def _law_change(edit) -> dict[str, Any]:
    doc = yaml.safe_load(V_THEN_COLUMN.read_text())
    edit(doc)
    return doc


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (
            lambda d: d["phases"][1].update(
                formation={
                    "law": "backstepping",
                    "shape": {"name": "v", "spacing_m": 8},
                    "graph": {"kind": "complete", "pinned": [2]},
                }
            ),
            r"phases\[1\]\.formation\.law: pigeon_apf or des_follower behind a fleet leader",
        ),
        (
            lambda d: d["phases"][1]["formation"].update(frame="fixed"),
            r"phases\[1\]: formation\.frame: course next to a pigeon_apf phase",
        ),
        (
            lambda d: d["phases"].pop(1),
            r"phases\[1\]: a des_follower phase between two pigeon_apf phases",
        ),
        (
            lambda d: d["phases"][2]["formation"].update(order=[1, 2, 3, 4, 5]),
            r"phases\[2\]\.formation\.order: none after a transition: the hierarchy is re-derived",
        ),
        (
            lambda d: d["phases"][1].update(shape={"name": "column", "spacing_m": 8.0}),
            r"phases\[1\]: give shape inside formation",
        ),
        (
            lambda d: d["phases"][0].update(shape={"name": "v", "spacing_m": 8.0}),
            r"phases\[0\]: pigeon_apf's slots inside a formation section",
        ),
        (
            lambda d: d["phases"][1]["formation"]["shape"].update(spacing_m=-1.0),
            r"phases\[1\]\.formation\.shape\.spacing_m",
        ),
    ],
)
def test_law_changes_that_cannot_fly_name_the_key(edit, message: str) -> None:
    with pytest.raises(MissionConfigError, match=message):
        parse_mission(_law_change(edit), "v_then_column.yaml")


# ---------------------------------------------------------------- flown offline


def _flown_over_capt(transition: dict[str, Any]) -> float:
    """A transition flown, from its start to the next law's taking over (the vehicles in
    their new slots), over the CAPT minimum time within the same limits."""
    flown_s = transition["t_end_s"] - transition["t_start_s"]
    return flown_s / transition["plan"]["capt_min_time_s"]


def test_v_then_column_changes_law_twice_separated_and_forms_each_phase() -> None:
    res = simulate(load_mission(V_THEN_COLUMN))
    rows = res.metrics["phases"]
    assert [(r["kind"], r.get("law"), r.get("ended_by")) for r in rows] == [
        ("phase", "pigeon_apf", "formed"),
        ("transition", None, None),
        ("phase", "des_follower", "after"),
        ("transition", None, None),
        ("phase", "pigeon_apf", "mission_end"),
    ]
    for r in rows:
        assert r["min_separation_m"] >= 5.0, r  # true positions (safety.min_separation_m 2)
    for r in rows[1::2]:
        assert r["plan"]["fallback"] is None
        # a fresh DES law flies out of the V (its estimator starting): 0.155 m; into it 0.039 m
        assert r["max_error_from_planned_slot_m"] <= 0.2
        assert r["hand_over"] == "formed" and _flown_over_capt(r) <= 1.05  # the bar: 1.2
    for r in rows[0::2]:
        assert r["formation_time_s"] is not None
    assert rows[2]["final_formation_error_m"] <= 1e-5 and rows[4]["final_formation_error_m"] <= 1e-5
    assert res.metrics["separation_corrections"] == 0


def test_phases_6_changes_shape_twice_separated_and_forms_each_phase() -> None:
    res = simulate(load_mission(PHASES_6))
    rows = res.metrics["phases"]
    assert [(r["kind"], r["name"]) for r in rows] == [
        ("phase", "column"),
        ("transition", "transition to v"),
        ("phase", "v"),
        ("transition", "transition to line abreast"),
        ("phase", "line abreast"),
    ]
    for r in rows:
        assert r["min_separation_m"] >= 2.0, r  # true positions, every stretch
    for r in rows[1::2]:
        assert r["plan"]["fallback"] is None and r["plan"]["capt_condition_holds"]
        # the followers fly the plan: 0.007 m with the slots' acceleration fed forward (0.28 m
        # without), handed over formed (0.1 m) 7 ms after the paths end
        assert r["max_error_from_planned_slot_m"] <= 0.02
        assert r["hand_over"] == "formed" and _flown_over_capt(r) <= 1.01  # the bar: 1.2
    for r in rows[0::2]:
        assert r["formation_time_s"] is not None and r["final_formation_error_m"] <= 0.1
    assert res.metrics["separation_corrections"] == 0
    # the line abreast really is one: followers beside the leader (East track), 8 m apart
    rec = res.recording
    north = np.sort(rec.pos_ned_m[-1, 1:, 0] - rec.pos_ned_m[-1, 0, 0])
    np.testing.assert_allclose(north, [-16.0, -8.0, 8.0, 16.0, 24.0], atol=0.1)


def test_a_phase_with_its_own_graph_and_gains_flies_a_fresh_law() -> None:
    doc = yaml.safe_load((MISSIONS / "grid_circle_16.yaml").read_text())
    own = {k: v for k, v in doc["formation"].items() if k != "shape"}
    doc["phases"][1].pop("shape")
    doc["phases"][1]["formation"] = {
        **own,
        "shape": {"name": "circle", "spacing_m": 30.0},
        "graph": {"kind": "ring", "pinned": [1, 9]},
        "alpha_1_s": 1.0,
    }
    doc["timing"]["duration_s"] = 55.0
    doc["outputs"]["snapshot_times_s"] = [0.0, 55.0]
    res = simulate(parse_mission(doc, "ring_graph.yaml"))
    rows = res.metrics["phases"]
    assert [(r["kind"], r.get("ended_by")) for r in rows] == [
        ("phase", "formed"),
        ("transition", None),
        ("phase", "formed"),
        ("transition", None),
    ]
    # handed over formed (after the grid law flew the transition), the ring graph's fresh
    # law keeps the ring from its first sample: formed at once and held its 10 s
    ring = rows[2]
    assert rows[1]["hand_over"] == "formed" and ring["formation_time_s"] == 0.0
    assert ring["t_end_s"] - ring["t_start_s"] == pytest.approx(10.0, abs=0.05)
    assert ring["max_formation_error_after_formed_m"] <= 0.2
    assert min(r["min_separation_m"] for r in rows) >= 6.5


def test_a_phase_without_a_geometry_flies_the_formation_s_own() -> None:
    m = load_mission(PHASES_6)
    first: PhaseConfig = (m.phases or [])[0]
    assert not first.has_geometry
    assert m.phase_formation(0) == m.formation
    doc = copy.deepcopy(_doc())
    doc["phases"][2]["setpoints_body_m"] = {k: [0.0, 8.0 * k] for k in range(2, 7)}  # 8 m apart
    doc["phases"][2].pop("shape")
    m2 = parse_mission(doc, "phases_6.yaml")
    assert m2.phase_formation(2).setpoints_body_m[6] == (0.0, 48.0)  # type: ignore[union-attr]


def test_grid_circle_16_about_a_virtual_leader_flies_its_ring_and_grid_separated() -> None:
    res = simulate(load_mission(MISSIONS / "grid_circle_16.yaml"))
    rows = res.metrics["phases"]
    assert [r["name"] for r in rows] == [
        "grid",
        "transition to ring",
        "ring",
        "transition to grid again",
        "grid again",
    ]
    assert min(r["min_separation_m"] for r in rows) >= 2.0
    for r in rows[1::2]:
        assert r["hand_over"] == "formed" and _flown_over_capt(r) <= 1.05  # 1.02: 0.6 s wait
        assert r["max_error_from_planned_slot_m"] <= 0.3  # 0.25 m: the lead inner loop's lag
    rec = res.recording
    ring = next(r for r in rows if r["name"] == "ring")
    k = int(np.searchsorted(rec.t_s, ring["t_end_s"])) - 1
    radius = np.linalg.norm(rec.pos_ned_m[k, :, :2] - rec.leader_pos_ned_m[k, :2], axis=1)
    np.testing.assert_allclose(radius, 30.0, atol=0.2)  # a 30 m ring about the virtual leader
