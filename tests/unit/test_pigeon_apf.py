"""pigeon_apf (laws.md §1): hierarchy (D1), slots (D6), potential (D9), the vectorised step
against a per-vehicle loop written straight from the spec, the leader row and lost links."""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from numpy.testing import assert_allclose

from gcs_formation.laws import build_law
from gcs_formation.laws.base import LawInput, LeaderSample
from gcs_formation.laws.hierarchy import (
    default_superiors,
    desired_distance_m,
    rank_of,
    slot_offsets_hq_m,
)
from gcs_formation.laws.pigeon_apf import PigeonApfLaw, PigeonApfParams, ned_to_paper
from gcs_formation.mission.loader import parse_mission

MISSIONS = Path(__file__).resolve().parents[2] / "missions"
D_M = 7.5
THETA = math.radians(150.0)


def _input(
    pos_ned: np.ndarray,
    vel_ned: np.ndarray,
    leader_row: int = 0,
    leader_up: np.ndarray | None = None,
    links: np.ndarray | None = None,
) -> LawInput:
    n = pos_ned.shape[0]
    return LawInput(
        t_s=0.0,
        pos_ned_m=pos_ned,
        vel_ned_m_s=vel_ned,
        leader=LeaderSample(pos_ned[leader_row], vel_ned[leader_row], np.zeros(3)),
        leader_link_up=np.ones(n, bool) if leader_up is None else leader_up,
        neighbor_link_up=np.ones((n, n), bool) if links is None else links,
    )


# ----------------------------------------------------------------------------- hierarchy


def test_superiors_d1_n5() -> None:
    assert default_superiors(5) == [(), (1,), (1,), (1, 2, 3), (1, 2, 3)]
    # Qiu's baseline: UAV3 also follows UAV2 (the asymmetry D-T2 measures).
    assert default_superiors(5, "original") == [(), (1,), (1, 2), (1, 2, 3), (1, 2, 3)]


def test_superiors_d1_n9() -> None:
    assert default_superiors(9) == [
        (),
        (1,),
        (1,),
        (1, 2, 3),
        (1, 2, 3),
        (2, 4, 5),
        (3, 4, 5),
        (4, 6, 7),
        (5, 6, 7),
    ]
    assert [rank_of(p) for p in range(1, 10)] == [0, 1, 1, 2, 2, 3, 3, 4, 4]


def test_law_superior_rows_follow_mission_order() -> None:
    # Leader in row 2; hierarchy order rows [2, 0, 4, 1, 3] = positions 1..5.
    law = PigeonApfLaw(5, order_rows=[2, 0, 4, 1, 3])
    assert law.leader_row == 2
    assert law.superiors_rows == ((2,), (2, 0, 4), (), (2, 0, 4), (2,))


def test_from_mission_order_and_superiors_override() -> None:
    data = yaml.safe_load((MISSIONS / "pigeon_v5.yaml").read_text())
    data = copy.deepcopy(data)
    data["formation"]["order"] = [1, 3, 2, 5, 4]
    data["formation"]["superiors"] = {4: [1, 2]}
    law = build_law(parse_mission(data, "test"))
    assert isinstance(law, PigeonApfLaw)
    # position 2 = id 3 (row 2), position 3 = id 2 (row 1), 4 = id 5 (row 4), 5 = id 4 (row 3)
    assert law.superiors_rows == ((), (0,), (0,), (0, 1), (0, 2, 1))
    assert law.formation_window_end_s == 50.0
    assert law.formation_tolerance_m == 0.75


# ----------------------------------------------------------------------------- slots


def test_slot_offsets_and_desired_distances() -> None:
    off = slot_offsets_hq_m(7, D_M, THETA)
    c, s = math.cos(THETA), math.sin(THETA)
    assert_allclose(off[1], [D_M * c, -D_M * s])  # UAV2: sigma = -1
    assert_allclose(off[2], [D_M * c, D_M * s])
    assert_allclose(off[3], [2 * D_M * c, -2 * D_M * s])
    assert_allclose(off[6], [3 * D_M * c, 3 * D_M * s])
    assert desired_distance_m(off, 2, 1) == pytest.approx(D_M)
    assert desired_distance_m(off, 3, 2) == pytest.approx(2 * D_M * s)  # d32 = 2 d sin(theta)
    assert desired_distance_m(off, 4, 1) == pytest.approx(2 * D_M)
    assert desired_distance_m(off, 4, 2) == pytest.approx(D_M)
    assert desired_distance_m(off, 4, 3) == pytest.approx(12.990381, abs=1e-6)
    assert desired_distance_m(off, 5, 3) == pytest.approx(D_M)


def test_slots_behind_leader_on_own_side_and_rotate_with_course() -> None:
    law = PigeonApfLaw(5)
    # Flying East (course 90 deg): behind = -x (West); UAV2 north (+y), as in Table II.
    east = law.slots_paper_m(np.zeros(3), np.array([3.0, 0.0, 0.0]))
    assert_allclose(east[1], [D_M * math.cos(THETA), D_M * math.sin(THETA), 0.0], atol=1e-12)
    assert east[1, 0] < 0 and east[1, 1] > 0 and east[2, 1] < 0
    assert_allclose(east[3, :2], 2 * east[1, :2])
    # Flying North (course 0): behind = -y; UAV2 on the left = West (-x).
    north = law.slots_paper_m(np.array([1.0, 2.0, 3.0]), np.array([0.0, 3.0, 0.0]))
    assert_allclose(north[1], [1.0 - D_M * 0.5, 2.0 + D_M * math.cos(THETA), 3.0], atol=1e-12)


def test_literal_sides_swaps_rank1_sides() -> None:
    lit = PigeonApfLaw(5, PigeonApfParams(literal_sides=True))
    rec = PigeonApfLaw(5)
    lead_pos, lead_vel = np.zeros(3), np.array([3.0, 0.0, 0.0])
    a, b = lit.slots_paper_m(lead_pos, lead_vel), rec.slots_paper_m(lead_pos, lead_vel)
    assert a[1, 1] < 0 < b[1, 1]  # literal eq. (3): UAV2 on the right (south) when flying east
    assert_allclose(a[1], b[2])
    assert_allclose(a[2], b[1])
    assert_allclose(a[4], b[3])


def test_formation_error_at_table2_start() -> None:
    law = PigeonApfLaw(5)
    y = np.array([0.0, 7.5, -7.5, 15.0, -15.0])
    pos = np.zeros((1, 5, 3))
    pos[0, :, 0] = y  # NED North = paper y
    err = law.formation_error_m(
        np.zeros(1), pos, np.zeros((1, 5, 3)), np.zeros((1, 3)), np.array([[0.0, 3.0, 0.0]])
    )
    c, s = math.cos(THETA), math.sin(THETA)
    assert err[0, 0] == 0.0
    assert err[0, 1] == pytest.approx(math.hypot(D_M * c, 7.5 - D_M * s))
    assert err[0, 1] == pytest.approx(err[0, 2])
    assert err[0, 3] == pytest.approx(math.hypot(2 * D_M * c, 15.0 - 2 * D_M * s))


def test_a_braked_leader_does_not_turn_the_v() -> None:
    """Flying East, then braked to 4 mm/s backwards (D-T1 on a host that starved the stub):
    the slots keep the last course above 0.5 m/s, in the law and in its error metric. With
    the course of any non-zero speed the V turned 180 deg: e_slot 15 m and 30 m."""
    law = PigeonApfLaw(5, reference_yaw_rad=math.pi / 2)
    east = law.slots_paper_m(np.zeros(3), np.array([3.0, 0.0, 0.0]))
    pos = ned_to_paper(east)  # back to NED: the map is its own inverse
    for lead_east_m_s in (3.0, 0.3, -0.004):
        vel = np.zeros((5, 3))
        vel[0, 1] = lead_east_m_s
        out = law.step(_input(pos, vel))
        assert_allclose(out.diagnostics["slot_ned_m"][1:], pos[1:], atol=1e-12)
    lead_vel = np.array([[0.0, 3.0, 0.0], [0.0, 0.3, 0.0], [0.0, -0.004, 0.0]])
    err = law.formation_error_m(
        np.arange(3.0), np.repeat(pos[None], 3, 0), np.zeros((3, 5, 3)), np.zeros((3, 3)), lead_vel
    )
    assert err.max() == pytest.approx(0.0, abs=1e-12)
    # before the leader first moves, its initial yaw (East) is the course
    fresh = PigeonApfLaw(5, reference_yaw_rad=math.pi / 2)
    still = fresh.formation_error_m(
        np.zeros(1), pos[None], np.zeros((1, 5, 3)), np.zeros((1, 3)), np.zeros((1, 3))
    )
    assert still.max() == pytest.approx(0.0, abs=1e-12)


# ----------------------------------------------------------------------------- potential


def _ln_potential(r: float, d: float) -> float:
    return math.log(r**2) + d**2 / r**2


def test_ln_potential_minimum_at_desired_distance() -> None:
    r = np.linspace(1.0, 30.0, 29001)
    values = np.log(r**2) + D_M**2 / r**2
    assert r[np.argmin(values)] == pytest.approx(D_M, abs=1e-3)


@pytest.mark.parametrize("r", [2.0, 5.0, 7.5, 9.0, 20.0])
def test_potential_force_is_minus_kp_gradient(r: float) -> None:
    # Original variant, 2 vehicles: UAV2 feels only the ln potential of the leader (d21 = d)
    # when their velocities agree.
    params = PigeonApfParams(variant="original")
    law = PigeonApfLaw(2, params)
    bearing = math.radians(35.0)  # paper direction of leader -> UAV2
    pos_paper = np.array([[0.0, 0.0, 0.0], [r * math.sin(bearing), r * math.cos(bearing), 0.0]])
    vel_paper = np.tile([3.0, 0.0, 0.0], (2, 1))
    out = law.step(_input(ned_to_paper(pos_paper), ned_to_paper(vel_paper)))
    accel = ned_to_paper(out.diagnostics["accel_cmd_ned_m_s2"][1])
    radial = float(accel[:2] @ pos_paper[1, :2]) / r
    h = 1e-6
    dpdr = (_ln_potential(r + h, D_M) - _ln_potential(r - h, D_M)) / (2 * h)
    assert radial == pytest.approx(-params.k_p * dpdr, rel=1e-5, abs=1e-6)
    if r > D_M + 1e-9:
        assert radial < 0  # attracts
    elif r < D_M - 1e-9:
        assert radial > 0  # repels
    else:
        assert abs(radial) < 1e-9
    # l = V + (tau/m) F with tau = 1 s.
    assert_allclose(out.vel_sp_ned_m_s[1], ned_to_paper(vel_paper[1] + accel))


# ----------------------------------------------------------------------------- the step


def _reference_step(
    params: PigeonApfParams,
    order: list[int],
    superiors: list[list[int]],
    pos_ned: np.ndarray,
    vel_ned: np.ndarray,
    tau_ned: np.ndarray,
    seen: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]],
) -> np.ndarray:
    """laws.md (D5)-(D9) one vehicle at a time. ``seen[(i, j)]`` = the NED (pos, vel) of
    row j as row i knows it."""
    n = pos_ned.shape[0]
    lead = order[0]
    d, th = params.spacing_m, params.angle_rad
    zeta = params.zeta_xy
    pos_of = {r: p for p, r in enumerate(order, start=1)}

    def slot_hq(row: int) -> np.ndarray:
        pp = pos_of[row]
        if pp == 1:
            return np.zeros(2)
        sigma = (-1.0 if pp % 2 == 0 else 1.0) * (-1.0 if params.literal_sides else 1.0)
        return (pp // 2) * d * np.array([math.cos(th), sigma * math.sin(th)])

    out = np.full((n, 3), np.nan)
    for i in range(n):
        if i == lead:
            continue
        X = np.array([pos_ned[i, 1], pos_ned[i, 0], -pos_ned[i, 2]])
        V = np.array([vel_ned[i, 1], vel_ned[i, 0], -vel_ned[i, 2]])
        lp, lv = seen[(i, lead)]
        X1 = np.array([lp[1], lp[0], -lp[2]])
        V1 = np.array([lv[1], lv[0], -lv[2]])
        F = np.zeros(3)
        if params.variant == "enhanced" and pos_of[i] in (2, 3):
            phi = math.atan2(V1[0], V1[1])
            hv = np.array([math.sin(phi), math.cos(phi)])
            qv = np.array([math.cos(phi), -math.sin(phi)])
            a_h, a_q = slot_hq(i)
            X0 = X1[:2] + a_h * hv + a_q * qv
            F[:2] = -(
                params.k_p * zeta * (X[:2] - X0) + (params.k_v + params.w_leader_1_s) * (V[:2] - V1[:2])
            )
            F[2] = -(
                params.k_h * params.zeta_z * (X[2] - X1[2])
                + (params.k_v + params.w_leader_1_s) * (V[2] - V1[2])
            )
        else:
            grad = np.zeros(2)
            vsum = np.zeros(3)
            zsum = 0.0
            for j in superiors[i]:
                jp, jv = seen[(i, j)]
                Xj = np.array([jp[1], jp[0], -jp[2]])
                Vj = np.array([jv[1], jv[0], -jv[2]])
                rel = X[:2] - Xj[:2]
                r = max(float(np.hypot(*rel)), params.min_distance_m)
                dij = float(np.linalg.norm(slot_hq(i) - slot_hq(j)))
                grad += 2.0 * (1.0 / r**2 - dij**2 / r**4) * rel
                vsum += V - Vj
                zsum += X[2] - Xj[2]
            F[:2] = params.k_1 * (
                -params.k_p * grad - params.k_v * vsum[:2] - params.w_leader_1_s * (V[:2] - V1[:2])
            )
            F[2] = params.k_2 * (
                -params.k_h * zsum - params.k_v * vsum[2] - params.w_leader_1_s * (V[2] - V1[2])
            )
        tau = np.array([tau_ned[i, 1], tau_ned[i, 0], tau_ned[i, 2]])
        lvec = V + tau / params.mass_kg * F
        out[i] = [lvec[1], lvec[0], -lvec[2]]
    return out


@pytest.mark.parametrize("variant", ["enhanced", "original"])
@pytest.mark.parametrize("literal", [False, True])
def test_vectorised_step_matches_loop_reference_n7(variant: str, literal: bool) -> None:
    rng = np.random.default_rng(7)
    n = 7
    order = [3, 0, 6, 1, 5, 2, 4]  # the leader sits in row 3
    params = PigeonApfParams(variant=variant, literal_sides=literal)  # type: ignore[arg-type]
    tau = rng.uniform(0.3, 2.0, (n, 3))
    law = PigeonApfLaw(n, params, order_rows=order, tau_ned_s=tau)
    pos_a = rng.normal(0.0, 12.0, (n, 3))
    vel_a = rng.normal(0.0, 1.0, (n, 3))
    vel_a[3] = [0.4, 2.8, -0.1]
    law.step(_input(pos_a, vel_a, leader_row=3))

    pos_b = pos_a + rng.normal(0.0, 3.0, (n, 3))
    vel_b = vel_a + rng.normal(0.0, 0.5, (n, 3))
    pos_b[order[4]] = pos_b[order[1]]  # position 5 on top of position 2: exercises the r clamp
    links = rng.random((n, n)) > 0.3
    leader_up = rng.random(n) > 0.3
    out = law.step(_input(pos_b, vel_b, 3, leader_up, links))

    seen = {}
    for i in range(n):
        for j in range(n):
            up = links[i, j] and (j != 3 or leader_up[i])
            seen[(i, j)] = (pos_b[j], vel_b[j]) if up else (pos_a[j], vel_a[j])
    ref = _reference_step(params, order, [list(s) for s in law.superiors_rows], pos_b, vel_b, tau, seen)
    assert_allclose(out.vel_sp_ned_m_s, ref, rtol=1e-12, atol=1e-12)


def test_leader_row_is_nan_and_followers_finite() -> None:
    law = PigeonApfLaw(5, order_rows=[2, 0, 1, 3, 4])
    pos = np.random.default_rng(1).normal(0, 10, (5, 3))
    vel = np.tile([0.0, 3.0, 0.0], (5, 1))
    out = law.step(_input(pos, vel, leader_row=2))
    assert np.isnan(out.vel_sp_ned_m_s[2]).all()
    assert np.isfinite(np.delete(out.vel_sp_ned_m_s, 2, axis=0)).all()
    assert np.isnan(out.diagnostics["slot_ned_m"][2]).all()
    assert law.relative_measurement(pos, pos[2]) is None


def test_tau_per_ned_axis_scales_the_command() -> None:
    tau = np.array([[1.0, 1.0, 1.0], [2.0, 0.5, 3.0], [1.0, 1.0, 1.0]])
    law = PigeonApfLaw(3, tau_ned_s=tau)
    pos = np.array([[0.0, 0.0, 0.0], [4.0, -5.0, 1.0], [-9.0, -7.0, -2.0]])
    vel = np.array([[0.0, 3.0, 0.0], [0.1, 1.0, 0.0], [0.0, 1.5, 0.2]])
    out = law.step(_input(pos, vel))
    accel = out.diagnostics["accel_cmd_ned_m_s2"]
    assert_allclose(out.vel_sp_ned_m_s[1:], vel[1:] + tau[1:] * accel[1:])
    assert np.abs(accel[1:]).min() > 1e-3


def test_lost_superior_link_holds_last_received_state() -> None:
    rng = np.random.default_rng(3)
    pos_a = rng.normal(0.0, 10.0, (5, 3))
    vel_a = np.tile([0.0, 3.0, 0.0], (5, 1)) + rng.normal(0.0, 0.2, (5, 3))
    pos_b = pos_a.copy()
    pos_b[:, 1] += 1.5  # everyone flew 1.5 m East
    pos_b[1] += [2.0, 0.0, -1.0]  # UAV2 also moved 2 m North, 1 m up
    vel_b = vel_a.copy()
    vel_b[1] += [0.3, 0.0, 0.0]

    links = np.ones((5, 5), bool)
    links[3, 1] = False  # UAV4 does not hear UAV2 (a superior of UAV4 and UAV5)
    lost, fresh = PigeonApfLaw(5), PigeonApfLaw(5)
    lost.step(_input(pos_a, vel_a))
    fresh.step(_input(pos_a, vel_a))
    out_lost = lost.step(_input(pos_b, vel_b, links=links))
    # UAV4 computes as if UAV2 were still where it was last heard.
    stale_pos, stale_vel = pos_b.copy(), vel_b.copy()
    stale_pos[1], stale_vel[1] = pos_a[1], vel_a[1]
    ref = PigeonApfLaw(5).step(_input(stale_pos, stale_vel)).vel_sp_ned_m_s
    out_fresh = fresh.step(_input(pos_b, vel_b)).vel_sp_ned_m_s
    # Row 3 = UAV4's own state is current; only UAV2's data is stale.
    ref_row = ref[3]
    assert_allclose(out_lost.vel_sp_ned_m_s[3], ref_row, rtol=1e-12)
    assert np.abs(out_lost.vel_sp_ned_m_s[3] - out_fresh[3]).max() > 1e-2
    assert_allclose(out_lost.vel_sp_ned_m_s[4], out_fresh[4])  # UAV5 still hears UAV2

    # The link comes back: UAV4 uses the current data again.
    again = lost.step(_input(pos_b, vel_b)).vel_sp_ned_m_s
    assert_allclose(again[3], out_fresh[3])


def test_lost_leader_link_holds_slot_reference() -> None:
    pos_a = np.array([[0.0, 0.0, 0.0], [5.0, -6.0, 0.0], [-5.0, -6.0, 0.0]])
    vel_a = np.array([[0.0, 3.0, 0.0], [0.0, 2.0, 0.0], [0.0, 2.0, 0.0]])
    law = PigeonApfLaw(3)
    law.step(_input(pos_a, vel_a))
    pos_b = pos_a + np.array([0.0, 1.5, 0.0])
    pos_b[0] += [0.0, 3.0, 0.0]
    vel_b = vel_a.copy()
    vel_b[0] = [0.3, 2.9, 0.0]  # the leader turns a little
    leader_up = np.array([True, False, True])
    out = law.step(_input(pos_b, vel_b, leader_up=leader_up))
    slots = out.diagnostics["slot_ned_m"]
    held = PigeonApfLaw(3).slots_paper_m(ned_to_paper(pos_a[0]), ned_to_paper(vel_a[0]))
    now = PigeonApfLaw(3).slots_paper_m(ned_to_paper(pos_b[0]), ned_to_paper(vel_b[0]))
    assert_allclose(slots[1], ned_to_paper(held[1]))  # UAV2 lost the leader: old slot
    assert_allclose(slots[2], ned_to_paper(now[2]))  # UAV3 hears it: current slot


def test_benchmark_shape_n500_runs() -> None:
    law = PigeonApfLaw(500)
    rng = np.random.default_rng(0)
    pos = rng.normal(0.0, 50.0, (500, 3))
    vel = np.tile([0.0, 3.0, 0.0], (500, 1))
    out = law.step(_input(pos, vel))
    assert out.vel_sp_ned_m_s.shape == (500, 3)
    assert np.isfinite(out.vel_sp_ned_m_s[1:]).all()
    assert law.superiors_rows[499] == (495, 497, 498)  # N_500 = {496, 498, 499}, 0-based rows


def _mission_with(**formation: Any) -> Any:
    data = yaml.safe_load((MISSIONS / "pigeon_v5.yaml").read_text())
    data["formation"].update(formation)
    return parse_mission(data, "test")


def test_from_mission_rejects_non_pigeon() -> None:
    data = yaml.safe_load((MISSIONS / "diamond.yaml").read_text())
    with pytest.raises(ValueError, match="pigeon_apf"):
        PigeonApfLaw.from_mission(parse_mission(data, "diamond"))


def test_from_mission_literal_sides_flag() -> None:
    law = PigeonApfLaw.from_mission(_mission_with(slots={"literal_sides": True}))
    slot = law.slots_paper_m(np.zeros(3), np.array([3.0, 0.0, 0.0]))
    assert slot[1, 1] < 0  # UAV2's slot south of an eastbound leader
