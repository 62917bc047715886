"""FollowingClock: our clock runs at the vehicles' rate, continuously and monotonically."""

from __future__ import annotations

import itertools

import pytest

from gcs_formation.orchestrator.timebase import FollowingClock


class _Wall:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def _feed(clock: FollowingClock, wall: _Wall, vehicle_rates: dict[int, float], seconds: int) -> list[float]:
    """Each vehicle's clock runs at its rate [vehicle s per wall s]; fed once a wall second."""
    changes = []
    boots = {k: 0.0 for k in vehicle_rates}
    for _ in range(seconds):
        wall.t += 1.0
        for k, r in vehicle_rates.items():
            boots[k] += r
        rate = clock.observe([(k, boots[k], clock()) for k in vehicle_rates])
        if rate is not None:
            changes.append(rate)
    return changes


def test_follows_the_median_vehicle_rate() -> None:
    wall = _Wall()
    clock = FollowingClock(2.0, monotonic=wall)
    changes = _feed(clock, wall, {1: 1.95, 2: 1.95, 3: 1.96, 4: 1.2}, 60)
    assert changes, "a 2.5 % slower fleet changed nothing"
    assert clock.rate == pytest.approx(1.95, rel=1e-3)  # the median; the straggler is outvoted
    assert clock.adjustments == len(changes) <= 2


def test_within_the_deadband_nothing_changes() -> None:
    wall = _Wall()
    clock = FollowingClock(5.0, monotonic=wall)
    assert _feed(clock, wall, {1: 5.005, 2: 4.996}, 60) == []
    assert clock.rate == 5.0


def test_continuous_and_monotonic_across_a_change() -> None:
    wall = _Wall()
    clock = FollowingClock(1.0, monotonic=wall)
    before = []
    boots = 0.0
    for _ in range(30):
        wall.t += 1.0
        boots += 0.9
        at = clock()
        before.append(at)
        clock.observe([(1, boots, at)])
        assert clock() == pytest.approx(at, abs=1e-9)  # a rate change rebases, never jumps
    assert all(b > a for a, b in itertools.pairwise(before))
    assert clock.rate == pytest.approx(0.9, rel=1e-3)


def test_a_reboot_or_implausible_ratio_is_ignored() -> None:
    wall = _Wall()
    clock = FollowingClock(1.0, monotonic=wall)
    assert _feed(clock, wall, {1: 3.0}, 40) == []  # 3x ours: a stall or a reboot, not a rate
    # a reboot (vehicle time runs backwards) restarts that vehicle's window
    clock.observe([(1, 0.5, clock())])
    assert clock.rate == 1.0
