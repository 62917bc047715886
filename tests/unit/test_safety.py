"""Separation and geofence filters: properties over random fleets (hypothesis, seeded)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, seed, settings
from hypothesis import strategies as st

from gcs_formation.safety import CylinderFence, SeparationFilter

D_MIN = 3.0


def _fly(pos: np.ndarray, want_vel: np.ndarray, flt: SeparationFilter, dt: float, steps: int) -> float:
    """Perfect-tracking vehicles under the filter; returns the smallest separation seen."""
    worst = np.inf
    for _ in range(steps):
        v, _ = flt.apply(pos, want_vel)
        pos = pos + v * dt
        gaps = np.linalg.norm(pos[:, None] - pos[None], axis=-1) + np.eye(len(pos)) * 1e9
        worst = min(worst, float(gaps.min()))
    return worst


@seed(20261213)
@settings(max_examples=40, deadline=None)
@given(n=st.integers(2, 8), rng_seed=st.integers(0, 2**31 - 1))
def test_separation_never_violated_on_collision_courses(n: int, rng_seed: int) -> None:
    rng = np.random.default_rng(rng_seed)
    # Vehicles on a circle of 30 m, all flying at 3 m/s through the centre: a pile-up.
    ang = rng.uniform(0, 2 * np.pi, n)
    ang = np.sort(ang) + np.arange(n) * 1e-3
    pos = np.stack([30 * np.cos(ang), 30 * np.sin(ang), rng.uniform(-1, 1, n)], axis=1)
    pos[:, :2] += rng.normal(0, 0.5, (n, 2))
    gaps = np.linalg.norm(pos[:, None] - pos[None], axis=-1) + np.eye(n) * 1e9
    if gaps.min() < D_MIN + 0.5:
        pos += np.arange(n)[:, None] * np.array([0.0, 0.0, D_MIN + 1.0])  # start apart
    want = -pos / np.linalg.norm(pos, axis=1, keepdims=True) * 3.0
    worst = _fly(pos, want, SeparationFilter(D_MIN, gamma_1_s=1.0, sweeps=30), dt=0.02, steps=800)
    assert worst >= D_MIN * 0.98


def test_filter_leaves_distant_vehicles_untouched() -> None:
    pos = np.array([[0.0, 0.0, 0.0], [50.0, 0.0, 0.0]])
    want = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    v, fixes = SeparationFilter(D_MIN).apply(pos, want)
    assert fixes == 0
    np.testing.assert_array_equal(v, want)


def test_inactive_vehicle_is_an_obstacle_that_does_not_move() -> None:
    pos = np.array([[0.0, 0.0, 0.0], [3.5, 0.0, 0.0]])
    want = np.array([[0.0, 0.0, 0.0], [-2.0, 0.0, 0.0]])
    v, fixes = SeparationFilter(D_MIN, gamma_1_s=1.0).apply(pos, want, active=np.array([False, True]))
    assert fixes > 0
    np.testing.assert_array_equal(v[0], [0.0, 0.0, 0.0])
    # row 1 may close only at gamma (d^2 - d_min^2) / (2 d) = (12.25 - 9) / 7 m/s
    assert v[1, 0] >= -(12.25 - 9.0) / 7.0 - 1e-9


def test_many_vehicles_use_the_neighbour_search() -> None:
    rng = np.random.default_rng(3)
    pos = rng.uniform(-200, 200, (300, 3))
    want = rng.normal(0, 2, (300, 3))
    v, _ = SeparationFilter(D_MIN).apply(pos, want)
    far = np.linalg.norm(pos[:, None] - pos[None], axis=-1) + np.eye(300) * 1e9
    untouched = far.min(axis=1) > 40
    np.testing.assert_array_equal(v[untouched], want[untouched])


def test_fence_clamps_outward_motion_and_returns_breaches() -> None:
    fence = CylinderFence((0.0, 0.0), 100.0, 5.0, 50.0, horizon_s=2.0, return_speed_m_s=1.0)
    pos = np.array([[99.0, 0.0, -20.0], [120.0, 0.0, -20.0], [0.0, 0.0, -49.0], [0.0, 0.0, -3.0]])
    want = np.array([[5.0, 1.0, 0.0], [2.0, 0.0, 0.0], [0.0, 0.0, -3.0], [0.0, 0.0, 1.0]])
    v = fence.apply(pos, want)
    assert v[0, 0] <= 0.5 + 1e-9 and v[0, 1] == 1.0      # may reach the wall within 2 s, no further
    assert v[1, 0] <= -1.0 + 1e-9                          # outside: pointed back in
    assert -v[2, 2] <= 0.5 + 1e-9                          # climb limited below the ceiling
    assert -v[3, 2] >= 1.0 - 1e-9                          # below the floor: climbs back
    np.testing.assert_array_equal(fence.breached(pos), [False, True, False, True])
