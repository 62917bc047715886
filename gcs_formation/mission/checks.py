"""Cross-field rules of a mission, each reported as (key path, what was expected)."""

from __future__ import annotations

from numpy import array as np_array

from gcs_formation.laws.graph import graph_adjacency, unreachable_from_pinned
from gcs_formation.mission.schema import (
    BacksteppingFormation,
    DesFormation,
    Mission,
    PigeonFormation,
)
from gcs_formation.safety import fence_from_config

Problem = tuple[str, str]


def check_mission(m: Mission) -> list[Problem]:
    """Every cross-field problem of ``m``, in file order."""
    problems: list[Problem] = []
    _check_vehicle_ids(m, problems)
    _check_ladders(m, problems)
    _check_starts_inside_fence(m, problems)
    _check_leader_loss(m, problems)
    f = m.formation
    if isinstance(f, PigeonFormation):
        _check_pigeon(m, f, problems)
    elif isinstance(f, DesFormation):
        _check_des(m, f, problems)
    elif isinstance(f, BacksteppingFormation):
        _check_backstepping(m, f, problems)
    _check_faults_and_outputs(m, problems)
    _check_phases(m, problems)
    return problems


#: backstepping's frame in a phased mission: the transitions move NED offsets
_NED_PHASES = "fixed with phases (their transitions are planned in NED)"


def _check_phases(m: Mission, problems: list[Problem]) -> None:
    """Each phase's law fits the mission's leader and its neighbours (:func:`_check_phase_law`),
    each geometry checked as the formation's would be (its key paths under ``phases[k]``),
    every phase but the last with an end, the timed ones within the mission."""
    if m.phases is None:
        return
    if m.failsafe.leader_loss == "promote":
        problems.append(
            ("failsafe.leader_loss", "hold, land or virtual with phases (promote re-derives one shape)")
        )
    last = len(m.phases) - 1
    fixed_s = 0.0
    for k, phase in enumerate(m.phases):
        where = f"phases[{k}]"
        if not _check_phase_law(m, k, problems):
            continue
        own: list[Problem] = []
        pf = m.phase_formation(k)
        if isinstance(pf, BacksteppingFormation) and pf.frame == "course":
            key = f"{where}.formation.frame" if phase.formation is not None else "formation.frame"
            if (key, _NED_PHASES) not in problems:
                problems.append((key, _NED_PHASES))
        if isinstance(pf, PigeonFormation):
            _check_pigeon(m, pf, own)
        elif isinstance(pf, DesFormation):
            _check_des(m, pf, own)
        elif isinstance(pf, BacksteppingFormation):
            _check_backstepping(m, pf, own)
        # the phase's own section keeps its name; a geometry alone stands at the phase's level
        prefix = f"{where}.formation." if phase.formation is not None else f"{where}."
        problems.extend(
            (key.replace("formation.", prefix, 1), want) for key, want in own if phase.has_geometry
        )
        end = phase.end
        if k < last and end.open_ended:
            problems.append(
                (
                    f"{where}.end",
                    "after_s, formed_for_s or leader_reaches_ne_m (only the last phase runs to the end)",
                )
            )
        fixed_s += end.after_s or 0.0
    if not problems:  # every transition planned separated before anything flies
        _check_transitions(m, problems)
    if fixed_s >= m.timing.duration_s:
        problems.append(
            (
                "phases",
                f"phases that fit in timing.duration_s ({m.timing.duration_s:g} s); "
                f"their after_s add to {fixed_s:g} s",
            )
        )


def _check_phase_law(m: Mission, k: int, problems: list[Problem]) -> bool:
    """Phase ``k``'s law: pigeon_apf or des_follower behind a fleet leader, backstepping
    about a virtual one; a geometry the law has; a transition flown by a law with slots
    (never pigeon to pigeon: the V is derived from its hierarchy, it has no slots to move);
    a des_follower next to a pigeon V turning with the leader's course as the V does; the
    pigeon hierarchy after a transition re-derived from the slot assignment, not given.
    False when the phase cannot be checked further."""
    assert m.phases is not None
    phase, pf = m.phases[k], m.phase_formation(k)
    where = f"phases[{k}]"
    law_key = f"{where}.formation.law" if phase.formation is not None else "formation.law"
    fleet_leader = m.leader.vehicle_id is not None
    if fleet_leader and isinstance(pf, BacksteppingFormation):
        problems.append(
            (law_key, "pigeon_apf or des_follower behind a fleet leader (backstepping needs a virtual one)")
        )
        return False
    if not fleet_leader and not isinstance(pf, BacksteppingFormation):
        problems.append((law_key, f"backstepping about a virtual leader, not {pf.law}"))
        return False
    if isinstance(pf, PigeonFormation) and phase.has_geometry and phase.formation is None:
        problems.append(
            (where, "pigeon_apf's slots inside a formation section (the V is derived, not given)")
        )
        return False
    if isinstance(pf, DesFormation) and phase.offsets_ned_m is not None:
        problems.append((f"{where}.offsets_ned_m", "setpoints_body_m or shape (des_follower)"))
        return False
    if isinstance(pf, BacksteppingFormation) and phase.setpoints_body_m is not None:
        problems.append((f"{where}.setpoints_body_m", "offsets_ned_m or shape (backstepping)"))
        return False
    if k == 0:
        return True
    before = m.phase_formation(k - 1)
    laws = (before.law, pf.law)
    if laws == ("pigeon_apf", "pigeon_apf"):
        problems.append(
            (
                where,
                "a des_follower phase between two pigeon_apf phases "
                "(a transition is flown by a law with slots)",
            )
        )
        return False
    if "pigeon_apf" in laws:
        des = pf if isinstance(pf, DesFormation) else before
        if isinstance(des, DesFormation) and des.frame != "course":  # (else refused above)
            key = f"phases[{k if des is pf else k - 1}]"
            problems.append(
                (
                    key,
                    "formation.frame: course next to a pigeon_apf phase "
                    "(the V turns with the leader's course)",
                )
            )
            return False
    if isinstance(pf, PigeonFormation) and (pf.order is not None or pf.superiors is not None):
        given = "order" if pf.order is not None else "superiors"
        problems.append(
            (
                f"{where}.formation.{given}",
                "none after a transition: the hierarchy is re-derived from the slot assignment",
            )
        )
        return False
    return True


def _check_vehicle_ids(m: Mission, problems: list[Problem]) -> None:
    """Unique ids, a system id for ids above 254, the leader and per-vehicle ladders known."""
    ids = [v.id for v in m.vehicles]

    seen: dict[int, int] = {}
    for k, vid in enumerate(ids):
        if vid in seen:
            problems.append(
                (f"vehicles[{k}].id", f"a unique system id; {vid} is also vehicles[{seen[vid]}].id")
            )
        seen.setdefault(vid, k)
        if vid > 254 and m.vehicles[k].system_id is None:
            problems.append(
                (f"vehicles[{k}].system_id", f"a MAVLink system id 1..254 (required: id {vid} is above 254)")
            )
    known = set(ids)
    leader_id = m.leader.vehicle_id
    if leader_id is not None and leader_id not in known:
        problems.append(("leader.vehicle_id", f"the id of a vehicle in vehicles, got {leader_id}"))
    for vid in m.failsafe.per_vehicle:
        if vid not in known:
            problems.append((f"failsafe.per_vehicle.{vid}", f"the id of a vehicle in vehicles, got {vid}"))


def _check_ladders(m: Mission, problems: list[Problem]) -> None:
    """Every ladder holds only after the link timeout has called a vehicle lost."""
    for where, ladder in [("failsafe.ladder", m.failsafe.ladder)] + [
        (f"failsafe.per_vehicle.{vid}", lad) for vid, lad in m.failsafe.per_vehicle.items()
    ]:
        if ladder.hold_after_s <= m.flight.link_timeout_s:
            problems.append(
                (
                    f"{where}.hold_after_s",
                    f"a time after flight.link_timeout_s ({m.flight.link_timeout_s:g} s)",
                )
            )


def _check_starts_inside_fence(m: Mission, problems: list[Problem]) -> None:
    """Every start and run-up entry point is inside the geofence."""
    if m.safety.geofence is None:
        return
    fence = fence_from_config(m.safety.geofence)
    assert fence is not None
    run_up = m.flight.entry_run_up_s
    for k, v in enumerate(m.vehicles):
        p0 = v.initial.position_ned_m
        entry = [p - u * run_up for p, u in zip(p0, v.initial.velocity(), strict=True)]
        if fence.breached(np_array([p0, entry])).any():
            problems.append(
                (
                    f"vehicles[{k}].initial.position_ned_m",
                    "a start (and run-up entry point) inside safety.geofence",
                )
            )


def _check_leader_loss(m: Mission, problems: list[Problem]) -> None:
    """The leader-loss policy and succession fit the fleet."""
    ids = [v.id for v in m.vehicles]
    leader_id = m.leader.vehicle_id
    policy = m.failsafe.leader_loss
    if policy == "promote" and (leader_id is None or m.leader.external):
        problems.append(("failsafe.leader_loss", "'promote' needs a scripted fleet leader"))
    if policy == "virtual" and leader_id is None:
        problems.append(("failsafe.leader_loss", "'virtual' needs a fleet leader (scripted or external)"))
    if policy in ("virtual", "promote") and m.safety.separation_m is None:
        # the formation flies on past the lost leader, which holds where it was lost (on the
        # promoted leader's path): only the separation shield keeps the survivors off it
        problems.append(
            (
                "failsafe.leader_loss",
                f"'{policy}' flies on past the lost leader: "
                "keep the separation shield on (safety.separation on, safety.min_separation_m set) "
                "so it keeps every vehicle clear of it",
            )
        )
    if policy == "promote" and len(m.vehicles) < 3:
        problems.append(
            ("failsafe.leader_loss", "'promote' needs at least 3 vehicles (a new leader and a follower)")
        )
    succession = m.failsafe.succession
    if succession is not None:
        if policy != "promote":
            problems.append(("failsafe.succession", "applies to leader_loss: promote only"))
        for k, vid in enumerate(succession):
            if vid not in ids or vid == leader_id:
                problems.append((f"failsafe.succession[{k}]", f"a follower's id (fleet: {ids}), got {vid}"))
        if len(set(succession)) != len(succession):
            problems.append(("failsafe.succession", "each vehicle at most once"))


def _check_pigeon(m: Mission, f: PigeonFormation, problems: list[Problem]) -> None:
    ids = [v.id for v in m.vehicles]
    known, leader_id = set(ids), m.leader.vehicle_id
    if leader_id is None:
        problems.append(("leader", "pigeon_apf needs a fleet leader (leader.vehicle_id)"))
    if len(ids) < 3:
        problems.append(("vehicles", f"pigeon_apf needs at least 3 vehicles, got {len(ids)}"))
    if f.order is not None:
        if sorted(f.order) != sorted(ids):
            problems.append(("formation.order", "a permutation of the vehicle ids"))
        elif leader_id is not None and f.order[0] != leader_id:
            problems.append(("formation.order", f"the leader ({leader_id}) first"))
    if f.superiors is not None:
        for vid, sups in f.superiors.items():
            if vid not in known:
                problems.append((f"formation.superiors.{vid}", "a vehicle id of the fleet"))
            for s in sups:
                if s not in known or s == vid:
                    problems.append((f"formation.superiors.{vid}", f"ids of other vehicles, got {s}"))


def _check_des(m: Mission, f: DesFormation, problems: list[Problem]) -> None:
    ids = [v.id for v in m.vehicles]
    known, leader_id = set(ids), m.leader.vehicle_id
    followers = [vid for vid in ids if vid != leader_id]
    if leader_id is None:
        problems.append(("leader", "des_follower needs a fleet leader (leader.vehicle_id)"))
    if f.setpoints_body_m is not None:
        missing = [vid for vid in followers if vid not in f.setpoints_body_m]
        extra = [vid for vid in f.setpoints_body_m if vid not in followers]
        if missing:
            problems.append(
                ("formation.setpoints_body_m", f"a setpoint for every follower; missing {missing}")
            )
        if extra:
            problems.append(("formation.setpoints_body_m", f"follower ids only; not followers: {extra}"))
    if f.shape is not None and f.shape.name == "diamond" and len(followers) != 3:
        problems.append(("formation.shape.name", f"diamond needs 3 followers, got {len(followers)}"))
    for vid in f.yaw_deg or {}:
        if vid not in known:
            problems.append((f"formation.yaw_deg.{vid}", "a vehicle id of the fleet"))


def _check_backstepping(m: Mission, f: BacksteppingFormation, problems: list[Problem]) -> None:
    """Offsets for the fleet, a graph over it with a spanning tree rooted at a pinned vehicle
    (checked only when nothing else is wrong: the graph algebra needs valid ids)."""
    ids = [v.id for v in m.vehicles]
    known = set(ids)
    if m.leader.virtual is None:
        problems.append(("leader", "backstepping tracks a virtual leader (leader.virtual)"))
    if f.offsets_ned_m is not None:
        missing = [vid for vid in ids if vid not in f.offsets_ned_m]
        extra = [vid for vid in f.offsets_ned_m if vid not in known]
        if missing:
            problems.append(("formation.offsets_ned_m", f"an offset for every vehicle; missing {missing}"))
        if extra:
            problems.append(("formation.offsets_ned_m", f"fleet vehicle ids only; unknown {extra}"))
    if f.shape is not None and f.shape.name == "diamond" and len(ids) != 3:
        problems.append(("formation.shape.name", f"diamond needs 3 vehicles, got {len(ids)}"))
    g = f.graph
    for k, (i_id, j_id) in enumerate(g.edges or []):
        if i_id not in known or j_id not in known:
            problems.append((f"formation.graph.edges[{k}]", f"ids of fleet vehicles, got [{i_id}, {j_id}]"))
        elif i_id == j_id:
            problems.append((f"formation.graph.edges[{k}]", "two different vehicles (no self-loop)"))
    bad_pins = [p for p in g.pinned if p not in known]
    if bad_pins:
        problems.append(("formation.graph.pinned", f"fleet vehicle ids, unknown {bad_pins}"))
    elif not problems:
        adjacency = graph_adjacency(g, ids)
        unreached = unreachable_from_pinned(adjacency, [ids.index(p) for p in g.pinned])
        if unreached:
            names = [ids[r] for r in unreached]
            problems.append(
                (
                    "formation.graph",
                    "a spanning tree rooted at a pinned vehicle (L+B must be nonsingular); "
                    f"no information path from {list(g.pinned)} reaches vehicles {names}",
                )
            )


def _check_transitions(m: Mission, problems: list[Problem]) -> None:
    from gcs_formation.laws import build_law  # the laws build on the mission: import late
    from gcs_formation.planning.phases import PhasePlanError, plan_phases

    assert m.phases is not None
    laws = [build_law(m.phase_mission(k)) for k in range(len(m.phases))]
    try:
        plan_phases(m, laws)  # type: ignore[arg-type]
    except PhasePlanError as exc:
        problems.append((exc.key, str(exc).removeprefix(f"{exc.key}: ")))


def _check_faults_and_outputs(m: Mission, problems: list[Problem]) -> None:
    known = {v.id for v in m.vehicles}
    for k, w in enumerate(m.faults.comm_loss):
        if w.source != "leader" and w.source not in known:
            problems.append(
                (f"faults.comm_loss[{k}].source", f"'leader' or a fleet vehicle id, got {w.source}")
            )
        if w.to != "all":
            unknown = [t for t in w.to if t not in known]
            if unknown:
                problems.append((f"faults.comm_loss[{k}].to", f"fleet vehicle ids, unknown {unknown}"))
    snaps = m.outputs.snapshot_times_s or []
    late = [t for t in snaps if t > m.timing.duration_s]
    if late:
        problems.append(
            ("outputs.snapshot_times_s", f"times within the mission (<= {m.timing.duration_s} s), got {late}")
        )
