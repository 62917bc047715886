"""DENG: pigeon-hierarchy leader-follower with an artificial potential field (laws.md §1).

The law works internally in the paper's frame, x = East, y = North, z = Up (laws.md §0,
decision D1); the only conversions are at the boundary (:func:`ned_to_paper`, whose map is
its own inverse). Positions are metres about the mission origin, velocities m/s, the
"force" F is an acceleration in m/s^2 (per unit mass m).

Per sample, for every follower i (vectorised over vehicles):

* rank 1, enhanced variant (D8): F = -[K_p zeta (X - X0) + (K_v + w_L)(V - V^1)] towards
  the slot X0 of (D6), computed from the leader's position and course;
* rank >= 2, and every follower of the 'original' baseline (D9): the ln potential
  P = ln r^2 + d_ij^2 / r^2 over the superiors N_i (horizontal r), velocity consensus with
  the superiors, altitude consensus, and the leader-velocity term w_L;
* the command is l = V + (tau / m) F (D5), sent as a NED velocity setpoint; the runner
  projects it onto the vehicle limits Pi (D3).

The superior sums use padded (n, M) index arrays, so one numpy pass serves 5 or 500
vehicles. Data from a superior whose link is down this sample is replaced by the last
state received from it (the leader's state too, for the slot and the w_L term).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from gcs_formation.laws.base import LawInput, LawOutput
from gcs_formation.laws.hierarchy import Variant, default_superiors, rank_of, slot_offsets_hq_m
from gcs_formation.laws.leader_frame import course_yaw_rad
from gcs_formation.mission.schema import Mission, PigeonFormation, StagesProfile
from gcs_formation.models import VelocityLimits, limits_from_config, velocity_lag_s

# NED (N, E, D) <-> paper (x = E, y = N, z = Up): swap the horizontal axes, flip z.
_AXES = np.array([1, 0, 2])
_SIGN = np.array([1.0, 1.0, -1.0])
#: The V turns with the leader's course only while the leader moves at least this fast
#: horizontally [m/s]; slower, the last course is held. Not in the paper (Pi keeps u >= 1
#: m/s there): a hovering or braked copter's velocity is noise whose direction is
#: meaningless, and a braked leader read at 4 mm/s backwards turned the V by 180 deg (the
#: outer followers' slots jumped 30 m). The 'course' frame of des_follower holds alike.
COURSE_MIN_SPEED_M_S = 0.5


def ned_to_paper(vec_ned: np.ndarray) -> np.ndarray:
    """(..., 3) NED -> paper (East, North, Up). The same map converts paper -> NED."""
    return vec_ned[..., _AXES] * _SIGN


paper_to_ned = ned_to_paper


@dataclass(frozen=True)
class PigeonApfParams:
    """Gains and geometry of laws.md §1.4/§1.5 (defaults: the recommended readings).

    Attributes:
        k_p, k_v, k_h, k_1, k_2: paper gains (K_v in 1/s, K_h in 1/s^2, K_1/K_2 scales).
        w_leader_1_s: w_L, weight of the leader-velocity error [1/s] (the paper's "m").
        zeta_xy_1_m2: zeta of P_att in the horizontal plane [1/m^2]; None = 4 / d^2 (D4).
        zeta_z: zeta of P_att on the altitude channel.
        mass_kg: m of (D5), l = V + (tau / m) F.
        min_distance_m: clamp of r in the ln potential [m].
        spacing_m: d, rank-1 distance to the leader [m].
        angle_rad: theta between V^1 and P1 -> P2, in (pi/2, pi) [rad].
        variant: 'enhanced' (D8 + D9) or 'original' (Qiu baseline, D-T2).
        literal_sides: eq. (3)'s printed side signs (rank-1 followers cross).
    """

    k_p: float = 30.0
    k_v: float = 0.1
    k_h: float = 0.5
    k_1: float = 1.0
    k_2: float = 1.0
    w_leader_1_s: float = 1.0
    zeta_xy_1_m2: float | None = None
    zeta_z: float = 1.0
    mass_kg: float = 1.0
    min_distance_m: float = 0.1
    spacing_m: float = 7.5
    angle_rad: float = math.radians(150.0)
    variant: Variant = "enhanced"
    literal_sides: bool = False

    @property
    def zeta_xy(self) -> float:
        """Effective horizontal zeta [1/m^2]: matches the ln potential's stiffness 4/d^2."""
        if self.zeta_xy_1_m2 is not None:
            return self.zeta_xy_1_m2
        return 4.0 / self.spacing_m**2

    @staticmethod
    def from_config(cfg: PigeonFormation) -> PigeonApfParams:
        """Parameters from a mission's ``formation`` block."""
        g, s = cfg.gains, cfg.slots
        return PigeonApfParams(
            k_p=g.k_p,
            k_v=g.k_v,
            k_h=g.k_h,
            k_1=g.k_1,
            k_2=g.k_2,
            w_leader_1_s=g.w_leader,
            zeta_xy_1_m2=g.zeta_xy_1_m2,
            zeta_z=g.zeta_z,
            mass_kg=g.mass_kg,
            min_distance_m=g.min_distance_m,
            spacing_m=s.spacing_m,
            angle_rad=math.radians(s.angle_deg),
            variant=cfg.variant,
            literal_sides=s.literal_sides,
        )


class PigeonApfLaw:
    """The DENG law for ``n_vehicles`` rows (mission vehicle order), one of them the leader.

    Args:
        n_vehicles: number of rows n (>= 2).
        params: gains and geometry; defaults are laws.md §1.5.
        order_rows: rows in hierarchy order, the leader first; default 0, 1, ..., n-1.
        superiors_rows: N_i per row as rows (the leader's entry is ignored); default (D1)
            on the hierarchy order, with the 'original' N_3 = {1, 2} for that variant.
        tau_ned_s: (n, 3) velocity time constants per NED axis [s] of (D5); values <= 0
            (perfect tracking) are replaced by ``law_period_s``. Default 1 s.
        law_period_s: the sample time used in place of a zero time constant [s].
        limits: velocity set Pi of each row, only used by the paper evaluation
            (:func:`gcs_formation.evaluation.pigeon_apf_metrics`).
        formation_tolerance_m: e_slot tolerance of t_form; default 0.1 d (laws.md §1.7).
        formation_window_end_s: t_form is the first time after which e_slot stays within
            tolerance up to this time (the end of the straight first stage); None = the
            whole run.
        vehicle_ids: ids of the rows, for metric labels.
        reference_yaw_rad: the leader course at which :meth:`slot_offsets_ned_m` gives the
            slots (mission phases plan transitions in that frame) [rad].
    """

    name = "pigeon_apf"

    def __init__(
        self,
        n_vehicles: int,
        params: PigeonApfParams | None = None,
        *,
        order_rows: Sequence[int] | None = None,
        superiors_rows: Sequence[Sequence[int]] | None = None,
        tau_ned_s: np.ndarray | None = None,
        law_period_s: float = 0.5,
        limits: VelocityLimits | None = None,
        formation_tolerance_m: float | None = None,
        formation_window_end_s: float | None = None,
        vehicle_ids: Sequence[int] | None = None,
        reference_yaw_rad: float = 0.0,
    ) -> None:
        n = int(n_vehicles)
        if n < 2:
            raise ValueError(f"pigeon_apf needs a leader and at least one follower, got n = {n}")
        self.params = p = params or PigeonApfParams()
        if not (math.pi / 2 < p.angle_rad < math.pi):
            raise ValueError(f"theta must lie in (90, 180) deg, got {math.degrees(p.angle_rad)}")
        self.n = n
        self.vehicle_ids = tuple(vehicle_ids) if vehicle_ids is not None else tuple(range(1, n + 1))
        #: yaw of the slots' reference frame (:meth:`slot_offsets_ned_m`) [rad]
        self.reference_yaw_rad = float(reference_yaw_rad)
        self._set_hierarchy(order_rows, superiors_rows)

        tau = np.ones((n, 3)) if tau_ned_s is None else np.array(tau_ned_s, dtype=float)
        tau = np.where(tau > 0, tau, law_period_s)
        self._tau_over_m = tau[:, _AXES] / p.mass_kg  # per paper axis (E, N, U)
        self.limits = limits
        self.formation_tolerance_m = (
            0.1 * p.spacing_m if formation_tolerance_m is None else formation_tolerance_m
        )
        self.formation_window_end_s = formation_window_end_s

        self.reset()

    def _set_hierarchy(
        self, order_rows: Sequence[int] | None, superiors_rows: Sequence[Sequence[int]] | None
    ) -> None:
        """The hierarchy (order, superiors N_i) and everything derived from it: slots (D6),
        ranks, the padded superior arrays of the ln potential."""
        n, p = self.n, self.params
        order = list(range(n)) if order_rows is None else [int(r) for r in order_rows]
        if sorted(order) != list(range(n)):
            raise ValueError(f"order_rows must be a permutation of 0..{n - 1}, got {order}")
        self.order_rows = np.array(order, dtype=int)
        self.leader_row = order[0]
        position = np.empty(n, dtype=int)  # 1-based hierarchy position of each row
        position[self.order_rows] = np.arange(1, n + 1)
        self.position = position
        self.follower_rows = np.array([r for r in range(n) if r != self.leader_row], dtype=int)

        if superiors_rows is None:
            by_pos = default_superiors(n, p.variant)
            sups = [[order[j - 1] for j in by_pos[position[r] - 1]] for r in range(n)]
        else:
            if len(superiors_rows) != n:
                raise ValueError(f"superiors_rows needs one entry per row ({n})")
            sups = [[int(j) for j in s] for s in superiors_rows]
        sups[self.leader_row] = []
        for r, s in enumerate(sups):
            if any(j == r or not 0 <= j < n for j in s) or len(set(s)) != len(s):
                raise ValueError(f"row {r}: superiors must be distinct other rows, got {s}")
        self.superiors_rows = tuple(tuple(s) for s in sups)

        # Slot geometry (D6) per row: offsets along (h, q) and desired distances d_ij.
        offsets_by_pos = slot_offsets_hq_m(n, p.spacing_m, p.angle_rad, p.literal_sides)
        self._offset_hq = offsets_by_pos[position - 1]  # (n, 2)
        self.rank = np.array([rank_of(int(q)) for q in position])
        # Enhanced rank-1 followers track their slot (D8); everyone else uses (D9).
        self._slot_rows = (self.rank == 1) & (p.variant == "enhanced")

        width = max(1, max(len(s) for s in sups))
        nbr = np.tile(np.arange(n)[:, None], (1, width))  # padding: self, weight 0
        weight = np.zeros((n, width))
        for r, s in enumerate(sups):
            nbr[r, : len(s)] = s
            weight[r, : len(s)] = 1.0
        self._nbr = nbr
        self._weight = weight
        self._weight_sum = weight.sum(axis=1)
        self._d2 = np.sum((self._offset_hq[:, None, :] - self._offset_hq[nbr]) ** 2, axis=-1)
        self._nbr_not_leader = nbr != self.leader_row
        self._rows = np.arange(n)[:, None]

    # ----------------------------------------------------------------- phases

    def slot_offsets_ned_m(self) -> np.ndarray:
        """Each follower's slot (D6) from the leader, (n, 3) NED [m], with the leader's
        course at :attr:`reference_yaw_rad` (the V turns with the course: at course psi the
        slots are these turned by psi - reference_yaw_rad); level with the leader; the
        leader row NaN."""
        a_h, a_q = self._offset_hq[:, 0], self._offset_hq[:, 1]
        c, s = math.cos(self.reference_yaw_rad), math.sin(self.reference_yaw_rad)
        out = np.zeros((self.n, 3))
        out[:, 0] = a_h * c - a_q * s
        out[:, 1] = a_h * s + a_q * c
        out[self.leader_row] = np.nan
        return out

    def take_slots(self, offsets_ned_m: np.ndarray) -> None:
        """Re-derive the hierarchy so that each follower holds the V position whose slot
        (:meth:`slot_offsets_ned_m`) is ``offsets_ned_m`` (n, 3) [m] (a re-assignment of
        this V's own slots among the followers; superiors by (D1) on the new order); the
        received states are forgotten."""
        mine = self.slot_offsets_ned_m()
        want = np.asarray(offsets_ned_m, dtype=float)
        order = [self.leader_row] + [0] * (self.n - 1)
        for r in self.follower_rows:
            gap = np.linalg.norm(mine[self.follower_rows, :2] - want[r, :2], axis=1)
            k = int(np.argmin(gap))
            if gap[k] > 1e-6:
                raise ValueError(f"row {r}: {want[r, :2]} is not a slot of this V")
            order[int(self.position[self.follower_rows[k]]) - 1] = int(r)
        if sorted(order) != list(range(self.n)):
            raise ValueError("the slots given are not a permutation of this V's")
        self._set_hierarchy(order, None)
        self.reset()

    # ----------------------------------------------------------------- construction

    @staticmethod
    def from_mission(mission: Mission) -> PigeonApfLaw:
        """The law of ``mission`` (its ``formation`` must be a :class:`PigeonFormation`).

        Hierarchy order: ``formation.order`` or the leader followed by the other vehicles in
        fleet order. Superiors: (D1) on that order; entries of ``formation.superiors``
        replace N_i for the vehicles they name. Enhanced rank-1 followers track their slot
        from the leader (D8), so their N_i only matters in the 'original' variant. t_form's
        window ends with the leader's first stage (the straight flight of D7).
        """
        f = mission.formation
        if not isinstance(f, PigeonFormation):
            raise ValueError(f"{mission.name}: formation.law is {f.law!r}, not 'pigeon_apf'")
        leader_id = mission.leader.vehicle_id
        if leader_id is None:
            raise ValueError(f"{mission.name}: pigeon_apf needs a fleet leader")
        ids = list(mission.vehicle_ids)
        row = {vid: k for k, vid in enumerate(ids)}
        order_ids = (
            list(f.order) if f.order is not None else ([leader_id] + [v for v in ids if v != leader_id])
        )
        order_rows = [row[v] for v in order_ids]
        params = PigeonApfParams.from_config(f)
        by_pos = default_superiors(len(ids), params.variant)
        superiors = [[order_rows[j - 1] for j in by_pos[k]] for k in range(len(ids))]
        rows_sup: list[list[int]] = [[] for _ in ids]
        for k, r in enumerate(order_rows):
            rows_sup[r] = superiors[k]
        for vid, sups in (f.superiors or {}).items():  # explicit N_i override (D1)
            rows_sup[row[vid]] = [row[s] for s in sups]
        window_end: float | None = None
        profile = mission.leader.profile
        if isinstance(profile, StagesProfile) and len(profile.stages) > 1:
            window_end = profile.stages[0].until_s  # the straight first stage
        return PigeonApfLaw(
            len(ids),
            params,
            order_rows=order_rows,
            superiors_rows=rows_sup,
            tau_ned_s=np.array([velocity_lag_s(v) for v in mission.vehicles]),
            law_period_s=mission.timing.law_period_s,
            limits=VelocityLimits.stack([limits_from_config(v.limits) for v in mission.vehicles]),
            formation_tolerance_m=mission.timing.formation_tolerance_m,
            formation_window_end_s=window_end,
            vehicle_ids=ids,
            reference_yaw_rad=math.radians(mission.vehicles[row[leader_id]].initial.yaw_deg),
        )

    def reset(self) -> None:
        """Forget every received state (the next step seeds them from its input)."""
        # Paper-frame (position, velocity) last received: of each row's superiors (n, M, 6)
        # and of the leader by each row (n, 6).
        self._held: np.ndarray | None = None
        self._leader: np.ndarray | None = None
        # Last valid leader course per receiver; the reference yaw before the leader moves,
        # as formation_error_m.
        self._course = np.full(self.n, self.reference_yaw_rad)

    # ----------------------------------------------------------------- the law

    def slots_paper_m(self, leader_pos_m: np.ndarray, leader_vel_m_s: np.ndarray) -> np.ndarray:
        """Slots X*,i (..., n, 3) in the paper frame [m] from leader states (..., 3) in the
        paper frame, course phi = atan2(u^1, v^1) (D6); the leader's row is its position."""
        course = np.arctan2(leader_vel_m_s[..., 0], leader_vel_m_s[..., 1])
        return self._slots(leader_pos_m[..., None, :], course[..., None])

    def _slots(self, leader_pos_m: np.ndarray, course_rad: np.ndarray) -> np.ndarray:
        """Slots for leader positions (..., 3) and courses (...) already broadcastable
        against the rows (last axis n)."""
        s, c = np.sin(course_rad), np.cos(course_rad)
        a_h, a_q = self._offset_hq[:, 0], self._offset_hq[:, 1]
        shape = np.broadcast_shapes(leader_pos_m.shape[:-1], c.shape, (self.n,))
        slot = np.empty((*shape, 3))
        # h = (sin phi, cos phi), q = (cos phi, -sin phi): heading and its right-hand side.
        slot[..., 0] = leader_pos_m[..., 0] + a_h * s + a_q * c
        slot[..., 1] = leader_pos_m[..., 1] + a_h * c - a_q * s
        slot[..., 2] = leader_pos_m[..., 2]
        return slot

    def step(self, inp: LawInput) -> LawOutput:
        """One sample: NED velocity setpoints (n, 3) [m/s], the leader's row NaN.

        Diagnostics: ``slot_ned_m`` (n, 3), each row's slot X*,i as that row sees the
        leader; ``accel_cmd_ned_m_s2`` (n, 3), the commanded acceleration F / m.
        """
        p = self.params
        lead = self.leader_row
        # Paper-frame state (n, 6): position [m] then velocity [m/s]; the leader's row is
        # its broadcast state.
        state = np.empty((self.n, 6))
        state[:, :3] = ned_to_paper(np.asarray(inp.pos_ned_m, dtype=float))
        state[:, 3:] = ned_to_paper(np.asarray(inp.vel_ned_m_s, dtype=float))
        state[lead, :3] = ned_to_paper(np.asarray(inp.leader.pos_ned_m, dtype=float))
        state[lead, 3:] = ned_to_paper(np.asarray(inp.leader.vel_ned_m_s, dtype=float))
        pos, vel = state[:, :3], state[:, 3:]

        # Link bookkeeping: a superior's sample counts only if its link is up (the leader's
        # needs its broadcast too); otherwise the last state received from it is kept.
        link_up = np.asarray(inp.neighbor_link_up, dtype=bool)
        leader_up = np.asarray(inp.leader_link_up, dtype=bool)
        fresh = link_up[self._rows, self._nbr] & (self._nbr_not_leader | leader_up[:, None])
        fresh_leader = leader_up & link_up[:, lead]
        gathered = np.take(state, self._nbr, axis=0)  # (n, M, 6)
        if self._held is None or fresh.all():
            self._held = gathered
        else:
            self._held = np.where(fresh[..., None], gathered, self._held)
        if self._leader is None or fresh_leader.all():
            self._leader = np.broadcast_to(state[lead], (self.n, 6))
        else:
            self._leader = np.where(fresh_leader[:, None], state[lead], self._leader)
        held = self._held
        lead_pos, lead_vel = self._leader[:, :3], self._leader[:, 3:]
        dv_leader = vel - lead_vel  # V^i - V^1 as row i knows V^1

        # (D9): ln potential over the superiors, horizontal distance, r clamped; the sums
        # run over the padded (n, M) superior arrays (weight 0 on padding).
        w = self._weight
        gap = pos[:, None, :] - held[..., :3]  # (n, M, 3)
        r2 = np.maximum(gap[..., 0] ** 2 + gap[..., 1] ** 2, p.min_distance_m**2)
        dpdr = 2.0 * w * (1.0 - self._d2 / r2) / r2  # grad P = dpdr * gap_xy
        grad_xy = np.einsum("nm,nmk->nk", dpdr, gap[..., :2])
        vel_sum = self._weight_sum[:, None] * vel - np.einsum("nm,nmk->nk", w, held[..., 3:])
        z_sum = np.einsum("nm,nm->n", w, gap[..., 2])
        force = np.empty((self.n, 3))
        force[:, :2] = p.k_1 * (-p.k_p * grad_xy - p.k_v * vel_sum[:, :2] - p.w_leader_1_s * dv_leader[:, :2])
        force[:, 2] = p.k_2 * (-p.k_h * z_sum - p.k_v * vel_sum[:, 2] - p.w_leader_1_s * dv_leader[:, 2])

        # (D6)/(D8): slots from the leader's position and course; hold the last course
        # while the leader is (nearly) still.
        moving = np.hypot(lead_vel[:, 0], lead_vel[:, 1]) >= COURSE_MIN_SPEED_M_S
        self._course = np.where(moving, np.arctan2(lead_vel[:, 0], lead_vel[:, 1]), self._course)
        slot = self._slots(lead_pos, self._course)
        if self._slot_rows.any():
            rows = self._slot_rows
            damp = p.k_v + p.w_leader_1_s
            force[rows, :2] = -(
                p.k_p * p.zeta_xy * (pos[rows, :2] - slot[rows, :2]) + damp * dv_leader[rows, :2]
            )
            force[rows, 2] = -(
                p.k_h * p.zeta_z * (pos[rows, 2] - lead_pos[rows, 2]) + damp * dv_leader[rows, 2]
            )

        command = vel + self._tau_over_m * force  # (D5)
        command[lead] = np.nan
        force[lead] = np.nan
        slot[lead] = np.nan
        return LawOutput(
            vel_sp_ned_m_s=paper_to_ned(command),
            diagnostics={
                "slot_ned_m": paper_to_ned(slot),
                "accel_cmd_ned_m_s2": paper_to_ned(force / p.mass_kg),
            },
        )

    # ----------------------------------------------------------------- metrics

    def formation_error_m(
        self,
        t_s: np.ndarray,
        pos_ned_m: np.ndarray,
        vel_ned_m_s: np.ndarray,
        leader_pos_ned_m: np.ndarray,
        leader_vel_ned_m_s: np.ndarray,
        leader_yaw_rad: np.ndarray | None = None,
    ) -> np.ndarray:
        """e_slot per row (K, n) [m]: horizontal distance to the slot X*,i built from the
        leader's true position (K, 3) and course at each sample, the course held as the law
        holds it (below :data:`COURSE_MIN_SPEED_M_S`); 0 for the leader. The V turns with the
        course (the paper), so ``leader_yaw_rad`` is not read."""
        course = course_yaw_rad(leader_vel_ned_m_s, self.reference_yaw_rad, COURSE_MIN_SPEED_M_S)
        slot = self._slots(
            ned_to_paper(np.asarray(leader_pos_ned_m, dtype=float))[:, None, :], course[:, None]
        )
        pos = ned_to_paper(np.asarray(pos_ned_m, dtype=float))
        err = np.hypot(pos[..., 0] - slot[..., 0], pos[..., 1] - slot[..., 1])
        err[..., self.leader_row] = 0.0
        return err

    def relative_measurement(self, pos_ned_m: np.ndarray, leader_pos_ned_m: np.ndarray) -> np.ndarray | None:
        """The law uses broadcast states only: no onboard relative sensing."""
        return None
