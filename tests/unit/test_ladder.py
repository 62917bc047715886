"""The failsafe ladder on its own: told silences [s], it returns rung updates (no I/O)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gcs_formation.mission.schema import FailsafeConfig, FailsafeLadder
from gcs_formation.orchestrator.ladder import COMMAND_REPEAT_S, Ladder, Rung, RungUpdate

LINK_TIMEOUT_S = 1.0  # flight.link_timeout_s; the default ladder: hold 3 s, land 10 s
OK, PREDICT, HOLD, LAND, RTL = Rung.OK, Rung.PREDICT, Rung.HOLD, Rung.LAND, Rung.RTL


def _ladder(ids=(1, 2, 3), **config) -> Ladder:
    return Ladder(FailsafeConfig(**config), ids, LINK_TIMEOUT_S)


def _walk(ladder: Ladder, silences: dict[int, float]) -> list[RungUpdate]:
    """One look with these silences (others heard just now), every update entered."""
    silent_s = np.array([silences.get(v, 0.0) for v in ladder.ids])
    updates = ladder.assess(silent_s)
    for u in updates:
        ladder.enter(u)
    return updates


@pytest.mark.parametrize(
    ("rung", "silent_s", "want"),
    [
        (OK, 0.5, OK),
        (OK, 1.5, PREDICT),  # beyond the link timeout: predicted
        (PREDICT, 0.2, OK),  # heard again before hold: restored
        (PREDICT, 2.9, PREDICT),
        (PREDICT, 3.5, HOLD),
        (OK, 3.5, HOLD),
        (HOLD, 0.1, HOLD),  # latched from hold on, even when heard again
        (HOLD, 9.9, HOLD),
        (HOLD, 10.5, LAND),  # the final action after final_after_s
        (PREDICT, 10.5, LAND),
        (LAND, 0.1, LAND),
        (LAND, 5.0, LAND),  # never back down to hold
        (RTL, 0.1, RTL),  # (a geofence breach's rung) latched too
    ],
)
def test_transition_table(rung: Rung, silent_s: float, want: Rung) -> None:
    ladder = _ladder()
    ladder.rung[2] = rung
    assert ladder.want(2, silent_s) == want


def test_a_silent_vehicle_climbs_the_ladder_and_stays_out() -> None:
    ladder = _ladder()
    seen = []
    for silent_s in (0.5, 1.2, 2.0, 3.1, 5.0, 10.2, 0.0, 0.0):
        for u in _walk(ladder, {3: silent_s}):
            if u.changed:
                seen.append((u.vehicle_id, u.previous, u.rung, u.silent_s, u.lost))
    assert seen == [
        (3, OK, PREDICT, 1.2, False),
        (3, PREDICT, HOLD, 3.1, True),  # leaving the formation loses the vehicle (the runner acts)
        (3, HOLD, LAND, 10.2, False),
    ]
    assert ladder.rung == {1: OK, 2: OK, 3: LAND} and ladder.lost() == [3]


def test_a_vehicle_silent_past_the_final_action_at_the_first_look_is_lost_too() -> None:
    """Straight from ok to land (an external leader never heard when the formation starts):
    the runner must still apply the leader-loss policy, never fly on behind it silently."""
    ladder = _ladder()
    (u,) = [u for u in _walk(ladder, {1: 10.5}) if u.changed]
    assert (u.vehicle_id, u.previous, u.rung, u.lost) == (1, OK, LAND, True)
    (again,) = _walk(ladder, {1: 11.0})
    assert (again.rung, again.changed, again.lost) == (LAND, False, False)


def test_only_quiet_vehicles_and_those_on_the_ladder_are_looked_at_in_mission_order() -> None:
    ladder = _ladder(ids=(5, 1, 3))
    ladder.enter(RungUpdate(3, OK, HOLD, 3.5, lost=True))
    updates = ladder.assess(np.array([1.5, 0.0, 0.0]))
    assert [(u.vehicle_id, u.rung, u.changed) for u in updates] == [(5, PREDICT, True), (3, HOLD, False)]
    assert ladder.rung[5] == OK  # nothing changes until the runner enters the update
    ladder.enter(updates[0])
    assert ladder.rung[5] == PREDICT


def test_per_vehicle_ladders_and_the_rtl_final_action() -> None:
    ladder = _ladder(
        per_vehicle={2: FailsafeLadder(hold_after_s=15.0, final_after_s=30.0, final_action="rtl")}
    )
    assert ladder.want(1, 5.0) == HOLD and ladder.want(2, 5.0) == PREDICT
    assert ladder.want(2, 31.0) == RTL and ladder.want(1, 31.0) == LAND


def test_a_geofence_breach_enters_its_rung_at_once_and_latches() -> None:
    ladder = _ladder()
    _walk(ladder, {1: 1.5})  # predicted when it is found outside
    u = ladder.breach(1, LAND)
    assert (u.previous, u.rung, u.silent_s, u.lost) == (PREDICT, LAND, 0.0, True)
    ladder.enter(u)
    (again,) = _walk(ladder, {})  # heard again: it stays out
    assert (again.rung, again.changed) == (LAND, False)


def test_the_mode_command_is_repeated_once_a_second() -> None:
    ladder = _ladder()
    due = [t for t in np.arange(0.0, 3.05, 0.1).round(2) if ladder.command_due(1, float(t))]
    assert due == [0.0, 1.0, 2.0, 3.0] and COMMAND_REPEAT_S == 1.0
    assert ladder.command_due(2, 0.5)  # each vehicle on its own schedule


def test_rungs_keep_the_strings_of_the_event_log_and_metrics() -> None:
    assert [r.value for r in Rung] == ["ok", "predict", "hold", "land", "rtl"]
    assert Rung("hold") is HOLD and HOLD == "hold" and f"{HOLD}" == "hold"
    assert json.dumps({"3": LAND}) == '{"3": "land"}'
    assert [r.event for r in Rung] == [
        "link_restored",
        "link_lost",
        "failsafe_hold",
        "failsafe_land",
        "failsafe_rtl",
    ]
    assert [r.out_of_formation for r in Rung] == [False, False, True, True, True]
