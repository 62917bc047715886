"""Leader succession (failsafe.leader_loss: promote): the mission the survivors fly."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml
from helpers import MISSIONS

from gcs_formation.errors import MissionConfigError
from gcs_formation.laws.des_follower import params_from_mission, rotate_body_to_ned
from gcs_formation.laws.hierarchy import default_superiors
from gcs_formation.laws.pigeon_apf import PigeonApfLaw
from gcs_formation.laws.succession import formation_summary, reformed_mission, succession_order
from gcs_formation.mission.loader import parse_mission
from gcs_formation.mission.schema import Mission

SEP = {"min_separation_m": 2.0}


def _still(m: Mission, pos: dict[int, tuple[float, ...]] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Fleet arrays (n, 3) for reformed_mission: positions (default 0) and no velocity."""
    pos = pos or {}
    p = np.array([pos.get(v, (0.0, 0.0, 0.0)) for v in m.vehicle_ids], dtype=float)
    return p, np.zeros_like(p)


def _mission(name: str, **failsafe) -> Mission:
    doc = yaml.safe_load((MISSIONS / f"{name}.yaml").read_text())
    doc.setdefault("failsafe", {}).update({"leader_loss": "promote", **failsafe})
    doc.setdefault("safety", {})["min_separation_m"] = 2.0
    return parse_mission(doc, f"{name}.yaml")


def _offsets_ned(m: Mission) -> dict[int, np.ndarray]:
    """Each des_follower vehicle's NED offset from the leader (the leader's is 0)."""
    p = params_from_mission(m)
    ids = list(m.vehicle_ids)
    out = {m.leader.vehicle_id: np.zeros(2)}
    body = -rotate_body_to_ned(p.setpoints_body_m, p.yaw_rad[p.follower_rows])
    out.update({ids[r]: body[k] for k, r in enumerate(p.follower_rows)})
    return out


def test_pigeon_promotion_re_derives_the_superiors_of_eq_2_among_the_survivors() -> None:
    m = _mission("pigeon_v5")
    assert succession_order(m) == [2, 3, 4, 5]
    # the V of D-T1 formed and flying East: 2 and 4 on the North ray, 3 and 5 on the South
    pos = np.array([[0, 0, 0], [3.75, -6.5, 0], [-3.75, -6.5, 0], [7.5, -13, 0], [-7.5, -13, 0]], float)
    vel = np.tile([0.0, 3.0, 0.0], (5, 1))
    after = reformed_mission(m, 2, [1], pos, vel)
    assert after.vehicle_ids == (2, 3, 4, 5) and after.leader.vehicle_id == 2
    # slots behind 2: North rank 1 (7.5, -13), South rank 1 (0, -13), North rank 2 (11.25, -19.5);
    # the least total squared travel is 3 -> North 1, 5 -> South 1, 4 -> North 2 (56 + 56 + 169 m^2)
    assert after.formation.order == [2, 3, 5, 4] and after.formation.superiors is None
    law = PigeonApfLaw.from_mission(after)
    # (D1) on the new order: 3 and 5 are rank 1 under 2; 4 follows 2, 3 and 5
    by_pos = default_superiors(4)
    ids = list(after.vehicle_ids)
    assert (
        [[ids[j] for j in law.superiors_rows[ids.index(v)]] for v in (3, 5, 4)]
        == [[[2, 3, 5, 4][j - 1] for j in s] for s in by_pos[1:]]
        == [[2], [2], [2, 3, 5]]
    )
    summary = formation_summary(after, law)
    assert summary == {"order": [2, 3, 5, 4], "superiors": {"3": [2], "5": [2], "4": [2, 3, 5]}}
    # the velocity stages are the leader's plan whoever flies it
    assert after.leader.profile == m.leader.profile


def test_pigeon_promotion_skips_lost_vehicles_and_follows_formation_order() -> None:
    doc = yaml.safe_load((MISSIONS / "pigeon_v5.yaml").read_text())
    doc["formation"]["order"] = [1, 3, 2, 5, 4]
    doc["failsafe"] = {"leader_loss": "promote"}
    doc["safety"] = {"min_separation_m": 2.0}
    m = parse_mission(doc, "x.yaml")
    assert succession_order(m) == [3, 2, 5, 4]
    pos = {2: (3.75, -6.5, 0.0), 4: (7.5, -13.0, 0.0), 5: (-7.5, -13.0, 0.0)}
    after = reformed_mission(m, 2, [1, 3], *_still(m, pos))
    assert after.formation.order == [2, 4, 5]  # 4 is on the North rank-1 slot already


def test_des_promotion_keeps_every_survivor_in_its_place() -> None:
    m = _mission("diamond")
    before = _offsets_ned(m)
    after = reformed_mission(m, 3, [1], *_still(m))
    assert after.leader.vehicle_id == 3 and after.vehicle_ids == (2, 3, 4)
    now = _offsets_ned(after)
    for vid in (2, 4):  # o_i' = o_i - o_3: the diamond minus its head, nobody moves
        np.testing.assert_allclose(now[vid], before[vid] - before[3], atol=1e-12)
    assert set(formation_summary(after, None)["setpoints_body_m"]) == {"2", "4"}


def test_circle_leader_is_promoted_onto_the_concentric_circle_through_it() -> None:
    m = _mission("diamond")
    profile = m.leader.profile
    centre = np.array(profile.center_ne_m)
    new_pos = (centre[0] + 60.0, centre[1] + 80.0, -10.0)
    after = reformed_mission(m, 2, [1], *_still(m, {2: new_pos}))
    assert after.leader.profile.radius_m == pytest.approx(100.0)
    assert after.leader.profile.center_ne_m == profile.center_ne_m
    assert after.leader.profile.speed_m_s == profile.speed_m_s


def test_straight_lines_are_shifted_by_the_new_leaders_offset_from_the_next_waypoint() -> None:
    doc = yaml.safe_load((MISSIONS / "diamond.yaml").read_text())
    doc["leader"]["profile"] = {
        "kind": "straight_lines",
        "waypoints": [
            {"position_ned_m": [50.0, 0.0, -10.0], "speed_m_s": 2.0},
            {"position_ned_m": [50.0, 50.0, -10.0], "speed_m_s": 3.0},
        ],
    }
    doc["failsafe"] = {"leader_loss": "promote"}
    doc["safety"] = {"min_separation_m": 2.0}
    m = parse_mission(doc, "x.yaml")
    fleet = _still(m, {1: (50.0, 10.0, -10.0), 2: (45.0, 10.0, -12.0)})
    after = reformed_mission(m, 2, [1], *fleet, next_waypoint=1)
    (wp,) = after.leader.profile.waypoints
    assert wp.position_ned_m == pytest.approx((45.0, 50.0, -12.0)) and wp.speed_m_s == 3.0


def test_comm_loss_windows_of_lost_vehicles_are_dropped() -> None:
    doc = yaml.safe_load((MISSIONS / "des_commloss.yaml").read_text())
    doc["failsafe"] = {"leader_loss": "promote"}
    doc["safety"] = {"min_separation_m": 2.0}
    doc["faults"]["comm_loss"] = [
        {"source": "leader", "start_s": 1.0, "end_s": 2.0},
        {"source": 2, "to": [1, 3], "start_s": 1.0, "end_s": 2.0},
        {"source": 3, "to": [1], "start_s": 1.0, "end_s": 2.0},
    ]
    m = parse_mission(doc, "x.yaml")
    after = reformed_mission(m, 2, [1], *_still(m))
    windows = [(w.source, w.to) for w in after.faults.comm_loss]
    assert windows == [("leader", "all"), (2, [3])]


def test_promotion_refuses_a_lost_leader_or_an_empty_formation() -> None:
    m = _mission("diamond")
    with pytest.raises(ValueError, match="vehicle 2 cannot lead"):
        reformed_mission(m, 2, [1, 2], *_still(m))
    with pytest.raises(ValueError, match="no follower would be left"):
        reformed_mission(m, 2, [1, 3, 4], *_still(m))


@pytest.mark.parametrize(
    ("failsafe", "safety", "message"),
    [
        ({"leader_loss": "promote"}, {"separation": "off"}, "failsafe.leader_loss: .*separation shield on"),
        ({"leader_loss": "virtual"}, {"separation": False}, "failsafe.leader_loss: .*separation shield on"),
        ({"leader_loss": "promote", "succession": [1]}, SEP, r"failsafe.succession\[0\]"),
        ({"leader_loss": "promote", "succession": [2, 2]}, SEP, "at most once"),
        ({"leader_loss": "hold", "succession": [2]}, {}, "failsafe.succession: applies to .*promote"),
    ],
)
def test_mission_checks_of_promotion(failsafe: dict, safety: dict, message: str) -> None:
    doc = yaml.safe_load((MISSIONS / "diamond.yaml").read_text())
    doc["failsafe"] = failsafe
    doc["safety"] = safety
    with pytest.raises(MissionConfigError, match=message):
        parse_mission(doc, "diamond.yaml")


def test_promote_on_a_virtual_leader_mission_is_refused() -> None:
    doc = yaml.safe_load((MISSIONS / "backstepping_3.yaml").read_text())
    doc["failsafe"] = {"leader_loss": "promote"}
    doc["safety"] = {"min_separation_m": 2.0}
    with pytest.raises(MissionConfigError, match="'promote' needs a scripted fleet leader"):
        parse_mission(doc, "backstepping_3.yaml")


def test_yaw_frames_are_respected() -> None:
    doc = yaml.safe_load((MISSIONS / "diamond.yaml").read_text())
    doc["failsafe"] = {"leader_loss": "promote"}
    doc["safety"] = {"min_separation_m": 2.0}
    doc["formation"]["yaw_deg"] = {1: 0.0, 2: 90.0, 3: 45.0, 4: -30.0}
    m = parse_mission(doc, "x.yaml")
    before = _offsets_ned(m)
    after = reformed_mission(m, 4, [1], *_still(m))
    now = _offsets_ned(after)
    for vid in (2, 3):
        np.testing.assert_allclose(now[vid], before[vid] - before[4], atol=1e-12)
    assert after.formation.yaw_deg[4] == pytest.approx(-30.0)
    assert math.isclose(after.formation.yaw_deg[2], 90.0)


def test_a_lost_follower_re_forms_about_the_same_leader_on_the_same_plan() -> None:
    m = _mission("pigeon_v5")
    pos = np.array([[0, 0, 0], [3.75, -6.5, 0], [-3.75, -6.5, 0], [7.5, -13, 0], [-7.5, -13, 0]], float)
    after = reformed_mission(m, 1, [2], pos, np.tile([0.0, 3.0, 0.0], (5, 1)))
    assert after.leader.vehicle_id == 1 and after.vehicle_ids == (1, 3, 4, 5)
    assert after.leader.profile == m.leader.profile  # no shift: the leader flies on
    # slots behind 1: North 1 (3.75, -6.5), South 1 (-3.75, -6.5), North 2 (7.5, -13); the least
    # total squared travel is 3 -> N1, 5 -> S1, 4 stays on N2 (56 + 56 + 0 m^2, against 281 m^2
    # for 3 staying on S1)
    assert after.formation.order == [1, 3, 5, 4]
    d = _mission("diamond")
    kept = reformed_mission(d, 1, [3], *_still(d))
    assert kept.formation.setpoints_body_m == {2: (20.0, 0.0), 4: (10.0, 10.0)}  # DES: unchanged
