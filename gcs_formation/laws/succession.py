"""Leader succession and re-formation: the mission the survivors fly (pure).

``failsafe.leader_loss: promote`` hands the lead to the next vehicle of the hierarchy and
re-derives the formation among the survivors, as a new, validated :class:`Mission`
(:func:`reformed_mission`; a pigeon formation that loses a follower is re-derived the same
way, about its leader):

* **who leads next** (:func:`succession_order`): ``failsafe.succession`` if given, else
  the pigeon hierarchy order (``formation.order``), else the fleet order;
* **pigeon_apf**: the new leader first, then the followers assigned to the V slots (D6)
  behind it by least total squared travel (see :func:`_nearest_slots` for why not the old
  order minus the lost); the superiors N_i of eq. (2) are re-derived (D1) on that order, so explicit
  ``formation.superiors`` overrides are dropped (they name positions that no longer exist);
* **des_follower**: every survivor keeps its place in the formation: its NED offset from
  the new leader is its offset from the old one minus the new leader's
  (``o_i' = o_i - o_new``), written back as ``setpoints_body_m`` in its (fixed) yaw frame;
* **the scripted profile**: the new leader flies the old leader's plan from where it is:
  velocity stages unchanged; a circle concentric, at the new leader's radius (a circle
  shifted by the offset would cross the old one, where the lost leader hovers); straight
  lines shifted by the new leader's offset from the old leader, from the next waypoint on;
* comm-loss windows from or only to lost vehicles are dropped.

NED, metres, in the mission frame throughout.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from gcs_formation.laws.base import FormationLaw
from gcs_formation.mission.schema import (
    CircleProfile,
    DesFormation,
    Mission,
    PigeonFormation,
    StraightLinesProfile,
)


def succession_order(mission: Mission) -> list[int]:
    """Vehicle ids that take the lead, first choice first (never the mission's leader)."""
    leader = mission.leader.vehicle_id
    explicit = mission.failsafe.succession
    f = mission.formation
    if explicit is not None:
        order = list(explicit)
    elif isinstance(f, PigeonFormation) and f.order is not None:
        order = list(f.order)
    else:
        order = list(mission.vehicle_ids)
    return [v for v in order if v != leader]


def reformed_mission(
    mission: Mission,
    leader_id: int,
    lost_ids: Sequence[int],
    pos_ned_m: np.ndarray,
    vel_ned_m_s: np.ndarray,
    next_waypoint: int = 0,
) -> Mission:
    """The mission the survivors fly: ``leader_id`` takes over from the lost fleet leader
    (a promotion), or, when it is the mission's leader, the formation re-forms without the
    lost followers (pigeon: the hierarchy re-derived; the leader's profile unchanged).

    Args:
        mission: the mission flown so far (itself possibly an earlier re-formation).
        leader_id: the survivor that leads from now on.
        lost_ids: every vehicle out of the formation (a lost leader among them).
        pos_ned_m, vel_ned_m_s: (n, 3) the fleet now, rows in ``mission`` vehicle order
            [m, m/s].
        next_waypoint: for a straight-lines profile, the waypoint the old leader flew to.

    Raises:
        ValueError: the leader is lost or not in the fleet, no follower would be left, or
            the mission has no scripted fleet leader.
    """
    old = mission.leader.vehicle_id
    if old is None or mission.leader.profile is None or mission.leader.external:
        raise ValueError("re-forming needs a scripted fleet leader")
    promoted = leader_id != old
    lost = set(lost_ids) | ({old} if promoted else set())
    survivors = [v for v in mission.vehicle_ids if v not in lost]
    if leader_id not in survivors:
        raise ValueError(f"vehicle {leader_id} cannot lead: it is lost or not in the fleet")
    if len(survivors) < 2:
        raise ValueError(f"no follower would be left behind vehicle {leader_id}")
    ids = list(mission.vehicle_ids)
    pos = np.asarray(pos_ned_m, dtype=float)
    vel = np.asarray(vel_ned_m_s, dtype=float)
    new_pos = pos[ids.index(leader_id)]
    doc: dict[str, Any] = mission.model_dump(mode="python")
    doc["vehicles"] = [v for v in doc["vehicles"] if v["id"] in survivors]
    doc["leader"]["vehicle_id"] = leader_id
    if promoted:
        shift = new_pos - pos[ids.index(old)]
        doc["leader"]["profile"] = _shifted_profile(mission, new_pos, shift, next_waypoint)
    f = mission.formation
    if isinstance(f, PigeonFormation):
        followers = [v for v in survivors if v != leader_id]
        rows = [ids.index(v) for v in followers]
        course_rad = _course_rad(vel[ids.index(leader_id)], vel[ids.index(old)])
        nearest = _nearest_slots(f, new_pos, course_rad, followers, pos[rows])
        doc["formation"]["order"] = [leader_id, *nearest]
        doc["formation"]["superiors"] = None  # re-derived (D1) on the new order
    elif isinstance(f, DesFormation):
        doc["formation"].update(_des_geometry(mission, leader_id, survivors))
    else:
        raise ValueError(f"formation law {f.law!r} has no fleet leader to promote")
    doc["faults"]["comm_loss"] = [
        w for w in (_window_among(w, survivors) for w in doc["faults"]["comm_loss"]) if w is not None
    ]
    fs = doc["failsafe"]
    if fs.get("succession") is not None:
        fs["succession"] = [v for v in fs["succession"] if v in survivors]
    fs["per_vehicle"] = {v: c for v, c in fs["per_vehicle"].items() if v in survivors}
    return Mission.model_validate(doc)


def _course_rad(new_leader_vel: np.ndarray, old_leader_vel: np.ndarray) -> float:
    """Course of the formation [rad from North toward East]: the new leader's, or the old
    leader's last while the new one hovers."""
    for v in (new_leader_vel, old_leader_vel):
        if math.hypot(v[0], v[1]) > 0.1:
            return math.atan2(v[1], v[0])
    return 0.0


def _nearest_slots(
    f: PigeonFormation, leader_pos: np.ndarray, course_rad: float, followers: list[int], pos: np.ndarray
) -> list[int]:
    """The followers in hierarchy order: the assignment of followers to the V slots (D6)
    behind the new leader with the least total squared travel (a linear assignment).

    Why not the old order minus the lost: every vehicle then moves up a position, crossing
    to the other side of the V (the first follower of the left ray becomes the right one's),
    and the (D9) ln potential has no path through the superiors in between: flown (D-T1,
    leader lost at 40 s), the last rank-2 vehicle settled 24 m off its slot, ahead of the V.
    With the assignment every follower was within 0.05 m of its slot 80 s later.
    """
    from scipy.optimize import linear_sum_assignment

    from gcs_formation.laws.pigeon_apf import PigeonApfLaw, PigeonApfParams, ned_to_paper, paper_to_ned

    # a law on positions 1..m+1 in row order gives the slots by hierarchy position
    law = PigeonApfLaw(len(followers) + 1, PigeonApfParams.from_config(f))
    heading_ned = np.array([math.cos(course_rad), math.sin(course_rad), 0.0])
    slots = paper_to_ned(law.slots_paper_m(ned_to_paper(leader_pos), ned_to_paper(heading_ned)))[1:, :2]
    cost = np.sum((pos[:, None, :2] - slots[None, :, :]) ** 2, axis=-1)  # follower x position
    who, where = linear_sum_assignment(cost)
    order = [0] * len(followers)
    for k, p in zip(who.tolist(), where.tolist(), strict=True):
        order[p] = followers[k]
    return order


def _shifted_profile(mission: Mission, new_pos: np.ndarray, shift: np.ndarray, next_waypoint: int) -> dict:
    profile = mission.leader.profile
    assert profile is not None
    doc: dict[str, Any] = profile.model_dump(mode="python")
    if isinstance(profile, CircleProfile):
        rel = new_pos[:2] - np.asarray(profile.center_ne_m, dtype=float)
        doc["radius_m"] = max(float(math.hypot(rel[0], rel[1])), 1e-3)
    elif isinstance(profile, StraightLinesProfile):
        left = profile.waypoints[min(next_waypoint, len(profile.waypoints) - 1) :]
        doc["waypoints"] = [
            {
                **w.model_dump(mode="python"),
                "position_ned_m": tuple(float(x) for x in np.asarray(w.position_ned_m) + shift),
            }
            for w in left
        ]
    return doc


def _des_geometry(mission: Mission, new_leader_id: int, survivors: list[int]) -> dict[str, Any]:
    """setpoints_body_m and yaw_deg of the survivors behind ``new_leader_id``."""
    from gcs_formation.laws.des_follower import params_from_mission, rotate_body_to_ned, rotate_ned_to_body

    p = params_from_mission(mission)
    ids = list(mission.vehicle_ids)
    # o_i: NED offset of follower i from the leader (P_i = P_L + o_i); the leader's is 0
    offset = np.zeros((len(ids), 2))
    offset[p.follower_rows] = -rotate_body_to_ned(p.setpoints_body_m, p.yaw_rad[p.follower_rows])
    new_row = ids.index(new_leader_id)
    rows = [ids.index(v) for v in survivors if v != new_leader_id]
    rel = offset[rows] - offset[new_row]  # offset from the new leader
    body = rotate_ned_to_body(-rel, p.yaw_rad[rows])
    return {
        "shape": None,
        "setpoints_body_m": {ids[r]: (float(b[0]), float(b[1])) for r, b in zip(rows, body, strict=True)},
        "yaw_deg": {ids[r]: math.degrees(float(p.yaw_rad[r])) for r in [new_row, *rows]},
    }


def _window_among(w: dict[str, Any], survivors: list[int]) -> dict[str, Any] | None:
    """A comm-loss window restricted to the survivors (None when nothing is left of it)."""
    if w["source"] != "leader" and w["source"] not in survivors:
        return None
    if w["to"] == "all":
        return w
    to = [v for v in w["to"] if v in survivors]
    return {**w, "to": to} if to else None


def formation_summary(mission: Mission, law: FormationLaw | None) -> dict[str, Any]:
    """What a re-formation set up, for its event: the pigeon hierarchy order and superiors
    N_i by vehicle id, as ``law`` (built from ``mission``) flies them, or the des_follower
    set-points (body FRD [m])."""
    f = mission.formation
    if isinstance(f, PigeonFormation):
        from gcs_formation.laws.pigeon_apf import PigeonApfLaw

        assert isinstance(law, PigeonApfLaw), "a pigeon summary reads the law's own hierarchy"
        ids = list(mission.vehicle_ids)
        order = [ids[r] for r in law.order_rows]
        superiors = {ids[r]: [ids[j] for j in law.superiors_rows[r]] for r in law.order_rows[1:]}
        return {"order": order, "superiors": {str(v): s for v, s in superiors.items()}}
    if isinstance(f, DesFormation) and f.setpoints_body_m is not None:
        sps = f.setpoints_body_m.items()
        return {"setpoints_body_m": {str(v): [round(x, 3) for x in sp] for v, sp in sps}}
    return {}
