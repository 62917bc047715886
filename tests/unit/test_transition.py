"""The transition planner (gcs_formation/planning/transition.py): CAPT assignment, the
synchronised trapezoidal profile, the exact separation check and the layer fallbacks.

Separation is always re-checked here by sampling the plan in time (``offsets_at``), never by
trusting the planner's own ``min_separation_m``; sampling can only over-estimate a minimum,
so ``sampled >= d_min`` is a necessary condition the planner's exact claim must pass.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from scipy.spatial.distance import pdist

from gcs_formation.planning import (
    BetaProfile,
    TransitionPlan,
    assign_slots,
    capt_min_time_s,
    min_time_s,
    plan_transition,
)

SETTINGS = settings(
    max_examples=80, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)


def _times(plan: TransitionPlan, per_segment: int) -> np.ndarray:
    """Sample times: ``per_segment`` evenly over every segment, ends included."""
    edges = np.concatenate([[0.0], np.cumsum([p.duration_s for p in plan.profiles])])
    return np.unique(np.concatenate([np.linspace(a, b, per_segment) for a, b in itertools.pairwise(edges)]))


def _sampled_min_distance(plan: TransitionPlan, per_segment: int = 200) -> float:
    return min(float(pdist(plan.offsets_at(float(t))).min()) for t in _times(plan, per_segment))


def _cost(s: np.ndarray, g: np.ndarray, perm: np.ndarray | tuple[int, ...]) -> float:
    return float(((g[list(perm)] - s) ** 2).sum())


def _check_plan_flies_start_to_goal(plan: TransitionPlan, s: np.ndarray, g: np.ndarray) -> None:
    np.testing.assert_allclose(plan.offsets_at(-1.0), s, atol=1e-12)
    np.testing.assert_allclose(plan.offsets_at(0.0), s, atol=1e-12)
    np.testing.assert_allclose(plan.offsets_at(plan.duration_s), g[plan.goal_of_start], atol=1e-9)
    np.testing.assert_allclose(plan.offsets_at(plan.duration_s + 5.0), g[plan.goal_of_start], atol=1e-9)
    assert sorted(plan.goal_of_start.tolist()) == list(range(len(s)))


# ---------------------------------------------------------------- assignment


def test_a_line_moved_north_keeps_every_vehicle_in_its_own_column() -> None:
    s = np.array([[0.0, -5.0, -10.0], [0.0, 0.0, -10.0], [0.0, 5.0, -10.0]])
    g = (s + np.array([10.0, 0.0, 0.0]))[::-1]  # goals listed in the reverse order
    assert assign_slots(s, g).tolist() == [2, 1, 0]


def test_a_line_to_an_echelon_matches_east_order_rearrangement_inequality() -> None:
    """Sum of squares is minimal when the east coordinates are matched in sorted order."""
    s = np.array([[0.0, e, -10.0] for e in (-10.0, -5.0, 0.0, 5.0, 10.0)])
    echelon = np.array([[-5.0 * k, 2.5 * k - 5.0, -10.0] for k in range(5)])
    shuffle = [3, 0, 4, 1, 2]
    g = echelon[shuffle]  # g[m] = echelon[shuffle[m]]
    got = assign_slots(s, g)
    assert [shuffle[m] for m in got] == [0, 1, 2, 3, 4]
    plan = plan_transition(s, g, 2.0, 5.0, 2.0)
    assert plan.capt_condition_holds and plan.separated and plan.fallback is None


def test_a_hexagon_turned_20_degrees_turns_each_vehicle_20_degrees_not_40_back() -> None:
    ang = np.radians(np.arange(6) * 60.0)
    s = np.c_[10 * np.cos(ang), 10 * np.sin(ang), np.full(6, -10.0)]
    turned = ang + np.radians(20.0)
    g = np.c_[10 * np.cos(turned), 10 * np.sin(turned), np.full(6, -10.0)]
    assert assign_slots(s, g).tolist() == [0, 1, 2, 3, 4, 5]
    assert assign_slots(s, np.roll(g, 2, axis=0)).tolist() == [2, 3, 4, 5, 0, 1]
    turned = ang + np.radians(40.0)  # now the vertex behind is nearer
    g = np.c_[10 * np.cos(turned), 10 * np.sin(turned), np.full(6, -10.0)]
    assert assign_slots(s, g).tolist() == [5, 0, 1, 2, 3, 4]


def test_assignment_cost_equals_brute_force_for_up_to_six_vehicles() -> None:
    rng = np.random.default_rng(20140101)
    for _ in range(60):
        n = int(rng.integers(1, 7))
        s, g = rng.uniform(-20, 20, (n, 3)), rng.uniform(-20, 20, (n, 3))
        best = min(_cost(s, g, p) for p in itertools.permutations(range(n)))
        assert _cost(s, g, assign_slots(s, g)) == pytest.approx(best, rel=1e-12, abs=1e-9)


# ---------------------------------------------------------------- time profile


def test_min_time_closed_form_trapezoid_triangle_and_their_boundary() -> None:
    assert min_time_s(100.0, 5.0, 2.0) == pytest.approx(100 / 5 + 5 / 2)  # 22.5 s
    assert min_time_s(4.0, 5.0, 2.0) == pytest.approx(2 * math.sqrt(2.0))  # triangle
    assert min_time_s(12.5, 5.0, 2.0) == pytest.approx(5.0)  # D = v^2/a: both give 2 v / a
    assert min_time_s(12.5 + 1e-9, 5.0, 2.0) == pytest.approx(5.0)
    assert min_time_s(0.0, 5.0, 2.0) == 0.0
    with pytest.raises(ValueError):
        min_time_s(1.0, 0.0, 2.0)


@pytest.mark.parametrize(("distance_m", "peak_m_s"), [(100.0, 5.0), (4.0, math.sqrt(4.0 * 2.0))])
def test_finite_differences_stay_within_limits_and_reach_them(distance_m: float, peak_m_s: float) -> None:
    """Longest path D binds: it reaches v_max (trapezoid) or sqrt(D a) (triangle) and a_max."""
    v_max, a_max = 5.0, 2.0
    s = np.array([[0.0, 0.0, -10.0], [0.0, 10.0, -10.0], [0.0, 20.0, -10.0]])
    g = s + np.array([[distance_m, 0, 0], [0.5 * distance_m, 0, 0], [0.1 * distance_m, 0, 0]])
    plan = plan_transition(s, g, 2.0, v_max, a_max)
    assert plan.duration_s == pytest.approx(min_time_s(distance_m, v_max, a_max), rel=1e-12)
    assert plan.duration_s == pytest.approx(capt_min_time_s(s, g, v_max, a_max), rel=1e-12)
    h = 1e-4
    ts = np.linspace(-0.1, plan.duration_s + 0.1, 1501)
    x = np.array([[plan.offsets_at(float(t) + k * h) for k in (-1, 0, 1)] for t in ts])  # (T, 3, n, 3)
    vel = (x[:, 2] - x[:, 0]) / (2 * h)
    acc = (x[:, 2] - 2 * x[:, 1] + x[:, 0]) / h**2
    speed, accel = np.linalg.norm(vel, axis=2), np.linalg.norm(acc, axis=2)
    assert speed.max() <= v_max + 1e-6
    assert accel.max() <= a_max + 1e-3
    assert speed[:, 0].max() == pytest.approx(peak_m_s, rel=1e-3)
    assert accel[:, 0].max() == pytest.approx(a_max, rel=1e-3)
    assert speed[:, 2].max() == pytest.approx(0.1 * peak_m_s, rel=1e-3)  # same beta, 1/10 the path
    ff = np.array([plan.velocities_at(float(t)) for t in ts])
    np.testing.assert_allclose(ff, vel, atol=2 * a_max * h)
    # the acceleration feed-forward is the second difference, away from its switching times
    ff_acc = np.array([plan.accelerations_at(float(t)) for t in ts])
    smooth = np.abs(ff_acc - acc).max(axis=(1, 2)) < 1e-3
    assert smooth.mean() >= 0.99  # only the samples within h of a switch differ
    assert np.abs(ff_acc).max() == pytest.approx(a_max, rel=1e-12)


def test_a_per_vehicle_speed_limit_binds_the_vehicle_with_the_smallest_v_over_d() -> None:
    s = np.array([[0.0, 0.0, 0.0], [0.0, 10.0, 0.0]])
    g = s + np.array([[100.0, 0, 0], [40.0, 0, 0]])
    plan = plan_transition(s, g, 2.0, np.array([10.0, 1.0]), 50.0)
    prof = plan.profiles[0]
    assert prof.rate_max_per_s == pytest.approx(1.0 / 40.0)  # vehicle 1: 1 m/s over 40 m
    ts = np.linspace(0.0, plan.duration_s, 400)
    v = np.array([np.linalg.norm(plan.velocities_at(float(t)), axis=1) for t in ts])
    assert v[:, 1].max() == pytest.approx(1.0, rel=1e-9) and v[:, 0].max() == pytest.approx(2.5, rel=1e-9)
    assert BetaProfile.for_paths(np.zeros(3), 1.0, 1.0).duration_s == 0.0


# ---------------------------------------------------------------- separation


def test_closed_form_min_separation_matches_dense_sampling() -> None:
    rng = np.random.default_rng(7)
    for _ in range(20):
        n = int(rng.integers(2, 12))
        s, g = rng.uniform(-10, 10, (n, 3)), rng.uniform(-10, 10, (n, 3))
        d = min(pdist(s).min(), pdist(g).min()) * 0.99
        try:
            plan = plan_transition(s, g, d, 4.0, 3.0)
        except ValueError:
            continue
        sampled = _sampled_min_distance(plan, per_segment=4001)
        fastest = max(
            float(np.linalg.norm(p1 - p0, axis=1).max())
            for p0, p1 in itertools.pairwise(plan.waypoints_ned_m)
        )
        # sampling over-estimates by at most the relative speed times half a sample in beta
        assert plan.min_separation_m - 1e-9 <= sampled <= plan.min_separation_m + 2 * fastest / 4000


def test_two_vehicles_crossing_at_one_altitude_take_altitude_layers() -> None:
    s = np.array([[-1.1, 0.0, -10.0], [1.1, 0.0, -10.0]])
    g = np.array([[0.0, -1.1, -10.0], [0.0, 1.1, -10.0]])
    plan = plan_transition(s, g, 2.0, 3.0, 1.0)
    assert not plan.capt_condition_holds  # 2.2 m < sqrt(2) * 2 m
    assert plan.fallback == "altitude_layers" and plan.separated
    assert plan.waypoints_ned_m.shape == (4, 2, 3)
    assert sorted(plan.waypoints_ned_m[1, :, 2].tolist()) == pytest.approx([-10.0 - 2.2, -10.0])
    assert plan.min_separation_m >= 2.0 and _sampled_min_distance(plan) >= 2.0 - 1e-9
    assert plan.duration_s / capt_min_time_s(s, g, 3.0, 1.0) > 1.0
    _check_plan_flies_start_to_goal(plan, s, g)
    # what the synchronised plan alone would have done: 2 * 0.55 * sqrt(2) m at mid-course
    s_only = plan_transition(s, g, 1.5, 3.0, 1.0)
    assert s_only.fallback is None and s_only.min_separation_m == pytest.approx(1.1 * math.sqrt(2.0))


def test_contradictory_altitude_orders_fall_back_to_north_lanes() -> None:
    s = np.array([[-1.3, 0.6, -1.6], [0.3, 1.3, -0.4]])
    g = np.array([[0.0, 1.1, 0.8], [1.7, 1.6, -1.6]])
    plan = plan_transition(s, g, 2.0, 3.0, 1.0)
    assert plan.fallback == "north_lanes" and plan.separated
    assert _sampled_min_distance(plan) >= 2.0 - 1e-9
    _check_plan_flies_start_to_goal(plan, s, g)


def test_starts_too_close_raise_naming_the_pair() -> None:
    s = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [10.0, 1.5, 0.0]])
    with pytest.raises(ValueError, match=r"starts 1 and 2 are 1\.500 m apart"):
        plan_transition(s, s + 20.0, 2.0, 3.0, 1.0)
    with pytest.raises(ValueError, match="must both be"):
        plan_transition(s, s[:2], 2.0, 3.0, 1.0)


def test_single_vehicle_and_no_motion() -> None:
    s = np.array([[1.0, 2.0, 3.0]])
    plan = plan_transition(s, s + 1.0, 2.0, 3.0, 1.0)
    assert plan.separated and plan.min_separation_m == math.inf and plan.closest_pair is None
    still = plan_transition(np.eye(3) * 5, np.eye(3) * 5, 2.0, 3.0, 1.0)
    assert still.duration_s == 0.0 and np.all(still.velocities_at(0.0) == 0.0)


# ---------------------------------------------------------------- properties


def _shape(kind: str, n: int, spacing: float, rng: np.random.Generator, rotate: bool = True) -> np.ndarray:
    """n points at least ``spacing`` apart, in NED, rotated at random unless not ``rotate``."""
    if kind == "circle":
        r = spacing / (2 * math.sin(math.pi / n))
        a = 2 * math.pi * np.arange(n) / n
        pts = np.c_[r * np.cos(a), r * np.sin(a), np.zeros(n)]
    elif kind == "line":
        pts = np.c_[spacing * np.arange(n), np.zeros(n), np.zeros(n)]
    elif kind == "grid3d":
        side = math.ceil(n ** (1 / 3))
        pts = spacing * np.array([(k // side**2, (k // side) % side, k % side) for k in range(n)], float)
    else:
        side = math.ceil(math.sqrt(n))
        pts = spacing * np.array([(k // side, k % side, 0) for k in range(n)], float)
    if not rotate:
        return pts
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return pts @ q.T


KINDS = st.sampled_from(["grid2d", "grid3d", "circle", "line"])


@SETTINGS
@given(
    n=st.integers(3, 100),
    kinds=st.tuples(KINDS, KINDS),
    d_min=st.floats(0.5, 3.0),
    factor=st.floats(1.02, 2.0),
    jitter=st.floats(0.0, 0.99),
    seed=st.integers(0, 2**32 - 1),
)
def test_capt_shapes_are_separated_along_the_synchronised_plan(
    n: int, kinds: tuple[str, str], d_min: float, factor: float, jitter: float, seed: int
) -> None:
    rng = np.random.default_rng(seed)
    bar = math.sqrt(2) * d_min * 1.01
    spacing = bar * factor + 1e-6
    radius = jitter * (spacing - bar) / 2  # a jitter ball of this radius keeps pairs > bar apart
    shapes = []
    for kind in kinds:
        u = rng.normal(size=(n, 3))
        u *= (radius * rng.uniform(0, 1, (n, 1))) / np.linalg.norm(u, axis=1, keepdims=True)
        shapes.append(_shape(kind, n, spacing, rng) + u)
    s = shapes[0] + [0.0, 0.0, -20.0]
    g = shapes[1] + rng.uniform(-3 * spacing, 3 * spacing, 3)
    plan = plan_transition(s, g, d_min, 5.0, 2.0)
    assert plan.capt_condition_holds and plan.fallback is None and plan.separated
    assert plan.min_separation_m >= min(pdist(s).min(), pdist(g).min()) / math.sqrt(2) - 1e-9  # CAPT bound
    assert _sampled_min_distance(plan, per_segment=120) >= d_min - 1e-9
    assert plan.duration_s == pytest.approx(capt_min_time_s(s, g, 5.0, 2.0))
    _check_plan_flies_start_to_goal(plan, s, g)


@SETTINGS
@given(
    n=st.integers(3, 40),
    flat=st.booleans(),
    d_min=st.floats(0.5, 3.0),
    factor=st.floats(1.0, 1.4),
    seed=st.integers(0, 2**32 - 1),
)
def test_tight_shapes_are_separated_by_the_plan_or_a_fallback_or_raise(
    n: int, flat: bool, d_min: float, factor: float, seed: int
) -> None:
    rng = np.random.default_rng(seed)
    spacing = d_min * factor + 1e-6
    if flat:  # both at one altitude, turned in the horizontal plane only
        s, g = _shape("grid2d", n, spacing, rng, False), _shape("circle", n, spacing, rng, False)
        c, w = math.cos(seed % 7), math.sin(seed % 7)
        g = g @ np.array([[c, -w, 0], [w, c, 0], [0, 0, 1]]).T
        s[:, 2] = g[:, 2] = -10.0
    else:
        s, g = _shape("grid3d", n, spacing, rng), _shape("grid3d", n, spacing, rng)
    g = g + rng.uniform(-spacing, spacing, 3) * [1.0, 1.0, 0.0 if flat else 1.0]
    v_max, a_max = 4.0, 2.0
    try:
        plan = plan_transition(s, g, d_min, v_max, a_max)
    except ValueError as err:
        event("raised")
        assert "no separated transition" in str(err) or "closer than" in str(err)
        return
    event(f"fallback={plan.fallback}, capt={plan.capt_condition_holds}")
    assert plan.separated and plan.min_separation_m >= d_min
    assert _sampled_min_distance(plan, per_segment=80) >= d_min - 1e-9
    if plan.fallback is not None:
        assert plan.fallback in {"altitude_layers", "north_lanes", "east_lanes"}
        assert plan.duration_s / capt_min_time_s(s, g, v_max, a_max) > 1.0
        speeds = [np.linalg.norm(plan.velocities_at(float(t)), axis=1).max() for t in _times(plan, 40)]
        assert max(speeds) <= v_max + 1e-9
    _check_plan_flies_start_to_goal(plan, s, g)
