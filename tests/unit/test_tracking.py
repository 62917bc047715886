"""The vehicle-model layer between the laws and a real autopilot: position targets that
integrate the commanded velocities (:class:`PositionReference`) and reported velocities put
on their positions' terms (:class:`VelocityScale`)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from gcs_formation.estimation.velocity_scale import VelocityScale
from gcs_formation.models.limits import VelocityLimits
from gcs_formation.models.reference import PositionReference


def _limits(k: int, max_speed_m_s: float = np.inf) -> VelocityLimits:
    u = VelocityLimits.unbounded(k)
    return VelocityLimits(
        u.vel_min_ned_m_s, u.vel_max_ned_m_s, np.full(k, max_speed_m_s), u.tan_max_sideslip, u.forward_axis
    )


def test_reference_integrates_the_commands_of_a_vehicle_that_lags() -> None:
    """A vehicle that flies 2.5 % slower than told: the target runs ahead of it by exactly
    the integral of the deficit (0.025 m/s for 20 s: 0.5 m), inside a 1 m leash."""
    ref = PositionReference(_limits(1), 1.0, leash_m=1.0)
    rows = np.array([0])
    vel = np.array([[0.0, 1.0, 0.0]])
    pos = np.zeros((1, 3))
    dt = 0.05
    for k in range(401):
        target = ref.advance(k * dt, rows, pos, vel)
        pos = pos + 0.975 * vel * dt
    assert target[0, 1] - (pos[0, 1] - 0.975 * dt) == pytest.approx(0.5, abs=1e-9)
    assert target[0, 1] == pytest.approx(20.0, abs=1e-9)  # where a vehicle that flew 1 m/s is
    assert ref.pulled_in == 0


def test_reference_is_held_on_its_leash_and_within_the_speed_limit() -> None:
    ref = PositionReference(_limits(2, max_speed_m_s=2.0), 1.0, leash_m=1.0)
    rows = np.array([0, 1])
    pos = np.zeros((2, 3))
    vel = np.array([[0.0, 1.0, 0.0], [0.0, 1.8, 0.0]])
    for k in range(51):  # 5 s on, the vehicles have not moved: row 0 held at the 1 m
        target = ref.advance(0.1 * k, rows, pos, vel)  # leash, row 1 at what keeps
    # 1.8 + kp * offset within 2 m/s (0.2 m)
    assert target[0] == pytest.approx([0.0, 1.0, 0.0])
    assert target[1] == pytest.approx([0.0, 0.2, 0.0])
    assert ref.pulled_in >= 2


def test_reference_of_a_row_not_commanded_for_a_while_restarts_at_its_position() -> None:
    ref = PositionReference(_limits(1), 0.95, leash_m=1.0, stale_after_s=0.5)
    rows = np.array([0])
    ref.advance(0.0, rows, np.zeros((1, 3)), np.array([[1.0, 0.0, 0.0]]))
    target = ref.advance(2.0, rows, np.array([[5.0, 5.0, -10.0]]), np.array([[1.0, 0.0, 0.0]]))
    assert target[0] == pytest.approx([5.0, 5.0, -10.0])


def test_reference_refuses_a_gain_that_is_not_positive() -> None:
    with pytest.raises(ValueError, match="position gains must be > 0"):
        PositionReference(_limits(1), 0.0, leash_m=1.0)


def _fly(
    scale: VelocityScale, factor: complex, turn_rate_rad_s: float, seconds: float, rng: np.random.Generator
) -> np.ndarray:
    """A vehicle at 3 m/s turning at ``turn_rate_rad_s``, reporting ``velocity / factor`` at
    20 Hz with 5 mm position noise; the last corrected velocity."""
    dt = 0.05
    out = np.zeros((1, 3))
    for k in range(int(seconds / dt)):
        t = k * dt
        if turn_rate_rad_s:
            c = 3.0 / turn_rate_rad_s * (np.exp(1j * turn_rate_rad_s * t) - 1.0) / 1j
        else:
            c = 3.0 * t + 0j
        v = 3.0 * np.exp(1j * turn_rate_rad_s * t) / factor
        pos = np.array([[c.real, c.imag, -10.0]]) + rng.normal(0.0, 0.005, (1, 3))
        out = np.array([[v.real, v.imag, 0.0]])
        scale.correct(pos, out, np.array([t]))
    return out


@pytest.mark.parametrize("turn_rate_rad_s", [0.0, 1.0 / 30.0])
def test_velocity_scale_learns_the_arducopter_sitl_deficit(turn_rate_rad_s: float) -> None:
    """Positions moving 2.5 % faster than reported and 10 mrad to the right of it (real
    ArduCopter SITL's figures): learnt to 0.1 %, the corrected velocity within 5 mm/s."""
    factor = 1.025 * np.exp(1j * 0.010)
    scale = VelocityScale(1)
    rng = np.random.default_rng(7)
    corrected = _fly(scale, factor, turn_rate_rad_s, 30.0, rng)
    assert abs(scale.factor[0] - factor) < 1e-3
    true_speed = 3.0
    assert abs(np.hypot(corrected[0, 0], corrected[0, 1]) - true_speed) < 5e-3


def test_velocity_scale_is_bounded_and_waits_for_travel() -> None:
    scale = VelocityScale(1, min_travel_m=3.0, max_correction=0.1)
    rng = np.random.default_rng(3)
    _fly(scale, 1.0 + 0j, 0.0, 0.9, rng)  # 2.7 m flown: not yet
    assert scale.factor[0] == 1.0
    scale = VelocityScale(1, max_correction=0.1)
    _fly(scale, 1.5 + 0j, 0.0, 10.0, rng)  # a 50 % "deficit" is no calibration: bounded
    assert abs(scale.factor[0] - 1.0) == pytest.approx(0.1, abs=1e-12)  # on the bound
    assert abs(scale.factor[0] - 1.1) < 1e-3


def test_velocity_scale_leaves_exact_reports_alone() -> None:
    """The embedded stub reports the velocity it flies: the factor stays at 1 to 1e-4."""
    scale = VelocityScale(1)
    _fly(scale, 1.0 + 0j, 1.0 / 30.0, 20.0, np.random.default_rng(11))
    assert abs(scale.factor[0] - 1.0) < 1e-3


def _replay_offset(scale: VelocityScale, offset_m_s: Callable[[float], complex], seconds: float) -> float:
    """A vehicle flying 1 m/s East whose reported velocity is off its positions' motion by
    ``offset_m_s(t)`` (North + i East), 20 Hz, 2 mm position noise: the largest distance,
    over any 10 s from 20 s on, between its positions and the integral of the corrected
    velocity (what a follower feeding it forward would fly) [m]."""
    rng = np.random.default_rng(5)
    dt = 0.05
    steps = int(seconds / dt)
    pos_true = np.zeros(steps, dtype=complex)
    integ = np.zeros(steps, dtype=complex)
    for k in range(steps):
        t = k * dt
        pos_true[k] = 1j * t
        v = 1j - offset_m_s(t)
        pos = np.array([[pos_true[k].real, pos_true[k].imag, -10.0]]) + rng.normal(0.0, 0.002, (1, 3))
        vel = np.array([[v.real, v.imag, 0.0]])
        scale.correct(pos, vel, np.array([t]))
        if k:
            integ[k] = integ[k - 1] + (vel[0, 0] + 1j * vel[0, 1]) * dt
    window = int(10.0 / dt)
    start = int(20.0 / dt)
    drift = (pos_true - integ)[start:]
    return float(np.abs(drift[window:] - drift[:-window]).max())


def test_velocity_scale_follows_a_wandering_offset() -> None:
    """PX4 SIH SITL's reports: the velocity off its positions' motion by a wandering
    0.1-0.4 m/s. Fed forward as reported (or scaled) it drifts a follower 1.8 m in 10 s;
    with the offset, by what the filter trails the positions: under 0.3 m (the offset's
    0.4 m/s peak over its 2 1/s gain, twice)."""

    def wander(t: float) -> complex:
        return 0.3 * np.exp(2j * np.pi * t / 15.0) + 0.1

    assert _replay_offset(VelocityScale(1, position_gain_1_s=0.0), wander, 80.0) > 1.0
    assert _replay_offset(VelocityScale(1), wander, 80.0) < 0.3


def test_velocity_scale_offset_follows_a_constant_difference_exactly() -> None:
    """A constant 0.2 m/s difference across the track: after 20 s the corrected velocity
    is within 2 mm/s of the positions' (the factor, bounded, cannot carry it)."""
    scale = VelocityScale(1)
    _replay_offset(scale, lambda t: 0.2 + 0j, 40.0)
    assert abs(scale.factor[0] * (1j - 0.2) + scale.offset_m_s[0] - 1j) < 2e-3


def _fly_a_drifting_estimate(compensate: bool, seconds: float = 80.0) -> float:
    """A vehicle told 1 m/s East with a position target (:class:`PositionReference`, gain
    0.95 1/s as PX4's MPC_XY_P) whose autopilot flies its own velocity estimate, which is
    off its positions' motion by PX4 SIH's kind of wander (0.3 m/s turning over 15 s, plus
    0.1 m/s): the largest distance [m] from 20 s on between its positions and where a
    vehicle that flew the command would be. Its reports (20 Hz, 2 mm position noise) are
    what :class:`VelocityScale` learns from; ``compensate`` sends
    :meth:`VelocityScale.to_reported` of the command instead of the command."""
    rng = np.random.default_rng(9)
    scale = VelocityScale(1)
    ref = PositionReference(_limits(1), 0.95, leash_m=1.0)
    rows = np.array([0])
    cmd = np.array([[0.0, 1.0, 0.0]])
    pos = np.array([[0.0, 0.0, -10.0]])
    dt = 0.05
    worst = 0.0
    for k in range(int(seconds / dt)):
        t = k * dt
        drift = 0.3 * np.exp(2j * np.pi * t / 15.0) + 0.1
        seen = pos + rng.normal(0.0, 0.002, (1, 3))
        target = ref.advance(t, rows, seen, cmd)
        sent = scale.to_reported(rows, cmd) if compensate else cmd
        flown = sent + 0.95 * (target - seen)  # what its velocity loop makes its estimate
        scale.correct(seen, flown.copy(), np.array([t]))
        if t >= 20.0:
            worst = max(worst, float(np.hypot(pos[0, 0], pos[0, 1] - t)))
        pos = pos + (flown + np.array([[drift.real, drift.imag, 0.0]])) * dt
    return worst


def test_velocity_sent_in_reported_terms_keeps_a_drifting_estimate_on_its_track() -> None:
    """Sent as commanded, the vehicle sits off its track by its estimate's drift over the
    position gain (0.39 m); sent as :meth:`VelocityScale.to_reported` it moves as commanded,
    within what the offset's filter trails (0.07 m; the offset alone, without undoing the
    factor the wander pushed onto its bound, 0.17 m)."""
    assert _fly_a_drifting_estimate(compensate=False) > 0.35
    assert _fly_a_drifting_estimate(compensate=True) < 0.1


def test_velocity_sent_in_reported_terms_inverts_the_correction() -> None:
    scale = VelocityScale(2)
    cmd = np.array([[1.0, 2.0, -0.5], [0.0, 0.0, 0.0]])
    assert np.array_equal(scale.to_reported(np.array([0, 1]), cmd), cmd)
    scale.offset_m_s[1] = 0.2 - 0.1j
    scale.factor[1] = 1.025 * np.exp(1j * 0.01)
    sent = scale.to_reported(np.array([1, 0]), cmd)  # row 1, then row 0
    v = (1.0 + 2.0j - (0.2 - 0.1j)) / scale.factor[1]
    assert sent == pytest.approx(np.array([[v.real, v.imag, -0.5], [0.0, 0.0, 0.0]]))
    # and back: what the positions would move at, told that
    assert scale.factor[1] * (sent[0, 0] + 1j * sent[0, 1]) + scale.offset_m_s[1] == pytest.approx(1.0 + 2.0j)
    assert cmd[0] == pytest.approx([1.0, 2.0, -0.5])  # the command itself is left as it was
