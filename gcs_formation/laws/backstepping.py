"""ZHANG: virtual-leader consensus tracking with (L + B) coupling and back-stepping-like
guidance (Zhang, Lu, Xu, Feng, JSEE 2018), laws.md section 3, equations (Z3)-(Z9).

Frames. The law's inside is the paper's (x, y, z) = (North, East, Up) of laws.md section 0,
so that gamma > 0 climbs and chi (from North toward East) is the NED course. The boundary
converts once: inputs NED -> (N, E, Up) by negating z; outputs back the same way. Units SI:
m, m/s, m/s^2, rad, s.

Every vehicle is a follower of the virtual leader (no fleet leader row). Per sample:

* (Z3) delta_i = p_i - p_r - Delta_i; (Z4) eps = (L + B) delta, per axis;
* (Z5) u_i = dp_r/dt - alpha eps_i (``feedforward=False`` drops dp_r/dt, Z-T2);
* (Z7) du_i/dt = d2p_r/dt2 - alpha deps_i/dt, deps/dt = (L + B)(v - dp_r/dt) from MEASURED
  velocities (never a numerical derivative); without feed-forward d2p_r/dt2 is dropped too;
* inner loop, by ``inner_loop``:
  ``backstepping``: (Z8) v_d, gamma_d, chi_d of u and their analytic rates, (Z9) the
  commands v_c, gamma_c, chi_c inverting the (Z1) first-order model, sent as the NED vector
  v_c [cos g_c cos chi_c, cos g_c sin chi_c, -sin g_c] (exact only for a Z1 model with the
  same time constants, laws.md 3.7); ``lead``: v_sp = u + tau_ap du/dt (S2);
  ``accel_ff``: v_sp = u and acceleration feed-forward du/dt.

Two departures from the literal continuous-time (Z9), both for the held vector setpoint:

* the setpoint is held for one law period T_s, so the gain tau of (Z9) is replaced by the
  exact zero-order-hold gain T_s / (1 - exp(-T_s / tau)) of laws.md section 0 (1.005 tau at
  1 ms, 1.05 tau at 10 ms); with it the imposed error dynamics hold per sample and a 10 ms
  law reproduces the continuous-time reference of laws.md 3.6 (the literal tau at 10 ms
  leaves a 1e-2 m floor and misses Z-T1 (b)/(c)). ``sample_time_s=None`` restores tau;
* v_c is floored at ``min_speed_cmd_m_s`` (0.01 m/s): a negative speed cannot be carried by
  a velocity vector (it would be read as |v_c| along the reversed direction).

Lost links (kept simple on purpose):

* neighbour j -> i: what vehicles exchange is their own tracking error and its rate,
  (delta_j, ddelta_j/dt), i.e. position and velocity relative to their slot on the virtual
  leader, which every vehicle knows. While the link is down, i holds the last pair it
  received (zero-order hold), which is dead-reckoning j along the leader's motion;
* leader -> i: the virtual leader's trajectory is a broadcast plan, so a row whose leader
  link is down propagates the last sample it received with that sample's constant NED
  acceleration (p + v dt + a dt^2 / 2, v + a dt, a). Every row needs dp_r/dt for (Z5), so
  this applies to all rows, pinned or not;
* at the first sample every row is assumed to know its neighbours' and the leader's state
  (the plan and positions are exchanged before take-off), even if a link is down.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, cast

import numpy as np

from gcs_formation.frames import (
    rot2,
    speed_course_fpa_to_vel_ned,
    vel_ned_to_speed_course_fpa,
    wrap_angle,
)
from gcs_formation.laws.base import LawInput, LawOutput
from gcs_formation.laws.graph import Coupling, mission_coupling, solve
from gcs_formation.laws.leader_frame import course_yaw_rad, turning_offsets
from gcs_formation.mission.schema import BacksteppingFormation, Mission
from gcs_formation.mission.shapes import shape_offsets_frd

# NED <-> (N, E, Up): the map is its own inverse.
_NEU = np.array([1.0, 1.0, -1.0])

InnerLoop = Literal["backstepping", "lead", "accel_ff"]


@dataclass(frozen=True)
class BacksteppingParams:
    """Gains of laws.md 3.5 (paper values by default).

    Attributes:
        alpha_1_s: alpha_i of (Z5) [1/s], the same on every axis and vehicle.
        lambda_speed_1_s, lambda_flight_path_1_s, lambda_course_1_s: imposed error rates of
            (Z9) [1/s].
        model_tau_s: (tau_v, tau_gamma, tau_chi) of the (Z1) model the inner loop inverts [s].
        feedforward: include dp_r/dt (and d2p_r/dt2) in (Z5)/(Z7).
        inner_loop: 'backstepping', 'lead' or 'accel_ff' (see the module docstring).
        tau_ap_s: autopilot velocity lag of the 'lead' form [s].
        singular_eps_m_s: below this horizontal speed |u_h| [m/s] chi_d is held and its rate
            zeroed (laws.md Z8); below it for |u| gamma_d is held too.
        sample_time_s: hold time T_s of the setpoints [s]. None: the continuous (Z9) gain
            tau; a value: the exact zero-order-hold gain T_s / (1 - exp(-T_s / tau)) of
            laws.md section 0, so that the first-order model, driven by a command held for
            T_s, moves by exactly T_s (dx_d - lambda e) per sample.
        min_speed_cmd_m_s: floor on v_c [m/s]. The NED vector setpoint cannot carry v_c < 0:
            the model (and any autopilot) would read |v_c| along the reversed direction
            (course + pi, -gamma). The floor keeps the commanded direction.
        frame: 'fixed' (the paper's inertial offsets) or 'course' (offsets turning with the
            virtual leader's course; :func:`~gcs_formation.laws.leader_frame.turning_offsets`).
        course_min_speed_m_s: 'course': below this horizontal leader speed [m/s] the frame
            holds its yaw.
    """

    alpha_1_s: float = 2.0
    lambda_speed_1_s: float = 2.0
    lambda_flight_path_1_s: float = 2.0
    lambda_course_1_s: float = 2.0
    model_tau_s: tuple[float, float, float] = (0.1, 0.1, 0.1)
    feedforward: bool = True
    inner_loop: InnerLoop = "backstepping"
    tau_ap_s: float = 0.1
    singular_eps_m_s: float = 1e-6
    sample_time_s: float | None = None
    min_speed_cmd_m_s: float = 0.01
    frame: Literal["fixed", "course"] = "fixed"
    course_min_speed_m_s: float = 0.5

    @staticmethod
    def from_config(cfg: BacksteppingFormation, sample_time_s: float | None = None) -> BacksteppingParams:
        return BacksteppingParams(
            alpha_1_s=cfg.alpha_1_s,
            lambda_speed_1_s=cfg.lambda_speed_1_s,
            lambda_flight_path_1_s=cfg.lambda_flight_path_1_s,
            lambda_course_1_s=cfg.lambda_course_1_s,
            model_tau_s=cast("tuple[float, float, float]", tuple(cfg.model_tau_s)),
            feedforward=cfg.feedforward,
            inner_loop=cfg.inner_loop,
            tau_ap_s=cfg.tau_ap_s,
            sample_time_s=sample_time_s,
            frame=cfg.frame,
            course_min_speed_m_s=cfg.course_min_speed_m_s,
        )

    def inner_gain_s(self) -> np.ndarray:
        """(3,) the gain multiplying (dx_d - lambda e) in (Z9) [s]: tau, or its ZOH form."""
        tau = np.asarray(self.model_tau_s, dtype=float)
        if self.sample_time_s is None:
            return tau
        return zoh_gain_s(tau, self.sample_time_s)


def zoh_gain_s(tau_s: np.ndarray | float, sample_time_s: float) -> np.ndarray:
    """T / (1 - exp(-T / tau)) [s]: with x' = (x_c - x) / tau and x_c held for T, the
    command x_c = x + g a moves x by exactly T a over the sample (laws.md section 0, S1)."""
    tau = np.asarray(tau_s, dtype=float)
    return sample_time_s / -np.expm1(-sample_time_s / tau)


@dataclass(frozen=True)
class DesiredStates:
    """(Z8) for k vehicles: desired speed [m/s], flight-path [rad, + up], course [rad] and
    their time derivatives, from u and du/dt in (N, E, Up)."""

    speed_m_s: np.ndarray
    flight_path_rad: np.ndarray
    course_rad: np.ndarray
    speed_rate_m_s2: np.ndarray
    flight_path_rate_rad_s: np.ndarray
    course_rate_rad_s: np.ndarray


def desired_states(
    u_neu_m_s: np.ndarray,
    u_dot_neu_m_s2: np.ndarray,
    *,
    hold_course_rad: np.ndarray | None = None,
    hold_flight_path_rad: np.ndarray | None = None,
    eps_m_s: float = 1e-6,
) -> DesiredStates:
    """(Z8): v_d = |u|, gamma_d = atan2(u_z, h), chi_d = atan2(u_y, u_x), h = |u_xy|, and

    dv_d = u . du / |u|, dchi_d = (u_x du_y - u_y du_x) / h^2,
    dgamma_d = (du_z h^2 - u_z (u_x du_x + u_y du_y)) / (|u|^2 h),

    all analytic in u and du/dt (k, 3), (N, E, Up). Where h < eps the course is held at
    ``hold_course_rad`` (0 if None) with zero rate; where |u| < eps the flight path is
    held likewise and the speed rate is 0.
    """
    ux, uy, uz = u_neu_m_s[:, 0], u_neu_m_s[:, 1], u_neu_m_s[:, 2]
    dx, dy, dz = u_dot_neu_m_s2[:, 0], u_dot_neu_m_s2[:, 1], u_dot_neu_m_s2[:, 2]
    h = np.hypot(ux, uy)
    norm = np.hypot(h, uz)
    ok_h = h >= eps_m_s
    ok_n = norm >= eps_m_s
    # Safe denominators: the masked entries are replaced below, this only avoids 0/0.
    h_safe = np.where(ok_h, h, 1.0)
    n_safe = np.where(ok_n, norm, 1.0)
    hold_c = np.zeros_like(h) if hold_course_rad is None else hold_course_rad
    hold_g = np.zeros_like(h) if hold_flight_path_rad is None else hold_flight_path_rad
    course = np.where(ok_h, np.arctan2(uy, ux), hold_c)
    course_rate = np.where(ok_h, (ux * dy - uy * dx) / h_safe**2, 0.0)
    fpa = np.where(ok_n, np.arctan2(uz, h), hold_g)
    fpa_rate = np.where(ok_h & ok_n, (dz * h**2 - uz * (ux * dx + uy * dy)) / (n_safe**2 * h_safe), 0.0)
    speed_rate = np.where(ok_n, (ux * dx + uy * dy + uz * dz) / n_safe, 0.0)
    return DesiredStates(norm, fpa, course, speed_rate, fpa_rate, course_rate)


def backstepping_commands(
    speed_m_s: np.ndarray,
    flight_path_rad: np.ndarray,
    course_rad: np.ndarray,
    desired: DesiredStates,
    gain_s: tuple[float, float, float] | np.ndarray,
    lambda_1_s: tuple[float, float, float] | np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(Z9): x_c = x + g_x (dx_d - lambda_x e_x) for x = v, gamma, chi.

    With g_x = tau_x and the (Z1) model dx/dt = (x_c - x)/tau_x this imposes
    de_x/dt = -lambda_x e_x exactly (continuous time); with the ZOH gain of
    :func:`zoh_gain_s` it holds exactly per sample. e_chi is wrapped. Returns
    (v_c [m/s], gamma_c [rad], chi_c [rad], errors (k, 3) = (e_v [m/s], e_gamma [rad],
    e_chi [rad])).
    """
    tau_v, tau_g, tau_c = (float(x) for x in gain_s)
    lam_v, lam_g, lam_c = (float(x) for x in lambda_1_s)
    e_v = speed_m_s - desired.speed_m_s
    e_g = flight_path_rad - desired.flight_path_rad
    e_c = wrap_angle(course_rad - desired.course_rad)
    v_c = speed_m_s + tau_v * (desired.speed_rate_m_s2 - lam_v * e_v)
    g_c = flight_path_rad + tau_g * (desired.flight_path_rate_rad_s - lam_g * e_g)
    c_c = course_rad + tau_c * (desired.course_rate_rad_s - lam_c * e_c)
    return v_c, g_c, c_c, np.stack([e_v, e_g, e_c], axis=1)


def offsets_from_config(cfg: BacksteppingFormation, mission: Mission) -> np.ndarray:
    """Formation offsets Delta_i (n, 3), NED [m], in fleet order (inertial and constant).

    A named shape is laid out in the virtual leader's initial frame: FRD offsets rotated
    by chi_r(0) into NED.
    """
    ids = mission.vehicle_ids
    if cfg.offsets_ned_m is not None:
        return np.array([cfg.offsets_ned_m[vid] for vid in ids], dtype=float)
    assert cfg.shape is not None
    frd = shape_offsets_frd(cfg.shape, len(ids))
    course = mission.leader.virtual.course_rad if mission.leader.virtual is not None else 0.0
    out = frd.copy()
    out[:, :2] = frd[:, :2] @ rot2(course).T
    return out


class BacksteppingLaw:
    """(Z3)-(Z9) for n vehicles tracking a virtual leader; rows in fleet order.

    State kept between samples: the last neighbour errors received per edge, the last
    leader sample received per row, and the held chi_d / gamma_d of the (Z8) singularity.
    """

    name = "backstepping"

    def __init__(
        self,
        params: BacksteppingParams,
        offsets_ned_m: np.ndarray,
        coupling: Coupling,
        initial_course_rad: float = 0.0,
    ) -> None:
        self.params = params
        self.offsets_ned_m = np.array(offsets_ned_m, dtype=float).reshape(-1, 3)
        self.coupling = coupling
        n = self.offsets_ned_m.shape[0]
        if coupling.n != n:
            raise ValueError(f"graph has {coupling.n} rows, offsets {n}")
        self._offsets_neu = self.offsets_ned_m * _NEU
        self._offset_rates_neu = np.zeros_like(self._offsets_neu)  # moving slots (phases)
        # 'course': the offsets in the leader's frame (given at its initial course), each
        # row's frame yaw, and the slots' acceleration fed forward in (Z7)
        self.initial_course_rad = float(initial_course_rad)
        o = self.offsets_ned_m
        self._body_ne_m = (o[:, 0] + 1j * o[:, 1]) * np.exp(-1j * self.initial_course_rad)
        self._frame_yaw_rad = np.full(n, self.initial_course_rad)
        self._offset_accels_neu = np.zeros_like(self._offsets_neu)
        self._gain = params.inner_gain_s()
        self._lambda = np.array(
            [params.lambda_speed_1_s, params.lambda_flight_path_1_s, params.lambda_course_1_s]
        )
        self._started = False
        # Leader as last received per row (N, E, Up) and its time [s].
        self._lead_pos = np.zeros((n, 3))
        self._lead_vel = np.zeros((n, 3))
        self._lead_acc = np.zeros((n, 3))
        self._lead_t = np.zeros(n)
        # Neighbour (delta, ddelta/dt) held per edge; valid only when _held_current.
        self._last_delta = np.zeros((n, 3))
        self._last_delta_dot = np.zeros((n, 3))
        nnz = coupling.edge_rows.size
        self._held_delta = np.zeros((nnz, 3))
        self._held_delta_dot = np.zeros((nnz, 3))
        self._held_current = False
        self._hold_course = np.zeros(n)
        self._hold_fpa = np.zeros(n)

    @classmethod
    def from_mission(cls, mission: Mission, *, sparse: bool | None = None) -> BacksteppingLaw:
        """Build from a validated mission; ``sparse`` picks the (L + B) storage (None: auto)."""
        cfg = mission.formation
        if not isinstance(cfg, BacksteppingFormation):
            raise ValueError(f"not a backstepping formation: {cfg.law!r}")
        if mission.leader.virtual is None:
            raise ValueError("backstepping tracks a virtual leader (leader.virtual)")
        coupling = mission_coupling(cfg.graph, mission.vehicle_ids, sparse=sparse)
        # The setpoints are held for one law period (simulate and fly alike).
        params = BacksteppingParams.from_config(cfg, sample_time_s=mission.timing.law_period_s)
        course = mission.leader.virtual.course_rad
        return cls(params, offsets_from_config(cfg, mission), coupling, initial_course_rad=course)

    # ------------------------------------------------------------------ step

    def _leader_views(self, inp: LawInput) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per-row leader position, velocity, acceleration (n, 3), (N, E, Up)."""
        s = inp.leader
        pos = np.asarray(s.pos_ned_m, dtype=float) * _NEU
        vel = np.asarray(s.vel_ned_m_s, dtype=float) * _NEU
        acc = np.asarray(s.accel_ned_m_s2, dtype=float) * _NEU
        up = np.asarray(inp.leader_link_up, dtype=bool)
        if not self._started or up.all():
            self._lead_pos[:], self._lead_vel[:], self._lead_acc[:] = pos, vel, acc
            self._lead_t[:] = inp.t_s
            return self._lead_pos, self._lead_vel, self._lead_acc
        self._lead_pos[up], self._lead_vel[up], self._lead_acc[up] = pos, vel, acc
        self._lead_t[up] = inp.t_s
        dt = (inp.t_s - self._lead_t)[:, None]
        view_pos = self._lead_pos + self._lead_vel * dt + 0.5 * self._lead_acc * dt**2
        view_vel = self._lead_vel + self._lead_acc * dt
        return view_pos, view_vel, self._lead_acc

    def _couple(
        self, delta: np.ndarray, delta_dot: np.ndarray, link_up: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(Z4) eps = (L + B) delta and deps/dt = (L + B) ddelta/dt, with held neighbours."""
        c = self.coupling
        edge_up: np.ndarray | None = None
        if link_up is not None and not np.all(link_up):
            edge_up = np.asarray(link_up, dtype=bool)[c.edge_rows, c.edge_cols]
            if edge_up.all():
                edge_up = None
        if edge_up is None:
            eps, eps_dot = c.apply(delta), c.apply(delta_dot)
            self._held_current = False
        else:
            if not self._held_current:
                # Every edge last received at the previous sample (or now, at the first).
                self._held_delta = self._last_delta[c.edge_cols]
                self._held_delta_dot = self._last_delta_dot[c.edge_cols]
            fresh_cols = c.edge_cols[edge_up]
            self._held_delta[edge_up] = delta[fresh_cols]
            self._held_delta_dot[edge_up] = delta_dot[fresh_cols]
            self._held_current = True
            eps = c.apply_with_held(delta, self._held_delta)
            eps_dot = c.apply_with_held(delta_dot, self._held_delta_dot)
        self._last_delta, self._last_delta_dot = delta, delta_dot
        return eps, eps_dot

    def step(self, inp: LawInput) -> LawOutput:
        """One law sample: NED velocity setpoints (n, 3) [m/s] (and accel FF for 'accel_ff')."""
        prm = self.params
        pos = np.asarray(inp.pos_ned_m, dtype=float) * _NEU
        vel = np.asarray(inp.vel_ned_m_s, dtype=float) * _NEU
        lead_pos, lead_vel, lead_acc = self._leader_views(inp)
        turning = prm.frame == "course"
        if turning:
            self._turn_offsets(lead_vel, lead_acc)
        delta = pos - lead_pos - self._offsets_neu  # (Z3)
        delta_dot = vel - lead_vel - self._offset_rates_neu  # zero rates: constant offsets
        if not self._started:
            self._last_delta, self._last_delta_dot = delta, delta_dot
        eps, eps_dot = self._couple(delta, delta_dot, inp.neighbor_link_up)  # (Z4)
        alpha = prm.alpha_1_s
        if prm.feedforward:
            u = lead_vel + self._offset_rates_neu - alpha * eps  # (Z5), the slot's own motion added
            u_dot = lead_acc - alpha * eps_dot  # (Z7)
            if turning:
                u_dot += self._offset_accels_neu  # the turning slot's own acceleration
        else:
            u = -alpha * eps
            u_dot = -alpha * eps_dot
        diagnostics: dict[str, np.ndarray] = {
            "virtual_velocity_ned_m_s": u * _NEU,
            "epsilon_norm_m": np.linalg.norm(eps, axis=1),
        }
        accel_ff: np.ndarray | None = None
        if prm.inner_loop == "backstepping":
            # v, gamma, chi of each vehicle from its measured NED velocity.
            speed, course, fpa = vel_ned_to_speed_course_fpa(np.asarray(inp.vel_ned_m_s, float))
            if not self._started:
                self._hold_course, self._hold_fpa = course.copy(), fpa.copy()
            desired = desired_states(
                u,
                u_dot,
                hold_course_rad=self._hold_course,
                hold_flight_path_rad=self._hold_fpa,
                eps_m_s=prm.singular_eps_m_s,
            )
            self._hold_course, self._hold_fpa = desired.course_rad, desired.flight_path_rad
            v_c, g_c, c_c, errors = backstepping_commands(
                speed, fpa, course, desired, self._gain, self._lambda
            )
            diagnostics["speed_cmd_m_s"] = v_c  # before the floor
            vel_sp = speed_course_fpa_to_vel_ned(np.maximum(v_c, prm.min_speed_cmd_m_s), c_c, g_c)
            diagnostics["inner_errors"] = errors
        elif prm.inner_loop == "lead":
            vel_sp = (u + prm.tau_ap_s * u_dot) * _NEU  # (S2) with lambda = 1/tau_ap
            diagnostics["speed_cmd_m_s"] = np.linalg.norm(vel_sp, axis=1)
        else:
            vel_sp = u * _NEU
            accel_ff = u_dot * _NEU
            diagnostics["speed_cmd_m_s"] = np.linalg.norm(vel_sp, axis=1)
        self._started = True
        return LawOutput(vel_sp_ned_m_s=vel_sp, accel_ff_ned_m_s2=accel_ff, diagnostics=diagnostics)

    def _turn_offsets(self, lead_vel_neu: np.ndarray, lead_acc_neu: np.ndarray) -> None:
        """'course': each row's offsets, their rates and accelerations turned by the course of
        its view of the virtual leader ((n, 3) N, E, Up; the vertical offsets stay)."""
        yaw, off, rate, acc = turning_offsets(
            self._body_ne_m,
            lead_vel_neu[:, 0] + 1j * lead_vel_neu[:, 1],
            lead_acc_neu[:, 0] + 1j * lead_acc_neu[:, 1],
            self._frame_yaw_rad,
            self.params.course_min_speed_m_s,
        )
        self._frame_yaw_rad = yaw
        for out, value in (
            (self._offsets_neu, off),
            (self._offset_rates_neu, rate),
            (self._offset_accels_neu, acc),
        ):
            out[:, 0] = value.real
            out[:, 1] = value.imag
        self.offsets_ned_m = self._offsets_neu * _NEU

    def slot_offsets_ned_m(self) -> np.ndarray:
        """Delta_i (n, 3) NED [m] flown now (a copy)."""
        return self.offsets_ned_m.copy()

    def take_slots(self, offsets_ned_m: np.ndarray) -> None:
        """Hold ``offsets_ned_m`` (n, 3) NED [m] (:meth:`move_slots` standing still)."""
        self.move_slots(offsets_ned_m, np.zeros_like(offsets_ned_m))

    def move_slots(
        self, offsets_ned_m: np.ndarray, rates_ned_m_s: np.ndarray, accels_ned_m_s2: np.ndarray | None = None
    ) -> None:
        """Fly Delta_i = ``offsets_ned_m`` (n, 3) NED [m], moving at ``rates_ned_m_s``
        [m/s]: (Z3) and its rate about the moving slot (the rate also fed forward in (Z5)).
        ``accels_ned_m_s2`` is not used: (Z5)-(Z9) carry no reference acceleration (the
        virtual leader's neither)."""
        o, r = np.asarray(offsets_ned_m, dtype=float), np.asarray(rates_ned_m_s, dtype=float)
        keep = (np.isnan(o).any(axis=1) | np.isnan(r).any(axis=1))[:, None]
        self.offsets_ned_m = np.where(keep, self.offsets_ned_m, o)
        self._offsets_neu = self.offsets_ned_m * _NEU
        self._offset_rates_neu = np.where(keep, self._offset_rates_neu, r * _NEU)

    # ------------------------------------------------------------------ evaluation

    def formation_error_m(
        self,
        t_s: np.ndarray,
        pos_ned_m: np.ndarray,
        vel_ned_m_s: np.ndarray,
        leader_pos_ned_m: np.ndarray,
        leader_vel_ned_m_s: np.ndarray,
        leader_yaw_rad: np.ndarray | None = None,
    ) -> np.ndarray:
        """||delta_i|| = ||p_i - p_r - Delta_i|| (3-D) [m], (K, n) from (K, n, 3) and (K, 3);
        in the 'course' frame Delta_i turned by the leader's course at each sample (a virtual
        leader's heading is its course: ``leader_yaw_rad`` is not read)."""
        if self.params.frame == "course":
            yaw = course_yaw_rad(
                leader_vel_ned_m_s, self.initial_course_rad, self.params.course_min_speed_m_s
            )
            ne = self._body_ne_m[None, :] * np.exp(1j * yaw)[:, None]
            slots = np.broadcast_to(self.offsets_ned_m, (len(yaw), *self.offsets_ned_m.shape)).copy()
            slots[..., 0], slots[..., 1] = ne.real, ne.imag
        else:
            slots = self.offsets_ned_m[None, :, :]
        delta = pos_ned_m - leader_pos_ned_m[:, None, :] - slots
        return np.linalg.norm(delta, axis=-1)

    def relative_measurement(self, pos_ned_m: np.ndarray, leader_pos_ned_m: np.ndarray) -> np.ndarray | None:
        """No onboard relative sensing: neighbours and the leader are heard over the link."""
        return None

    def steady_lag_m(self, leader_speed_m_s: float) -> np.ndarray:
        """Static lag without feed-forward, |v_r| alpha^-1 (L + B)^-1 1, per vehicle (n,) [m]."""
        ones = np.ones(self.coupling.n)
        return leader_speed_m_s / self.params.alpha_1_s * solve(self.coupling.matrix, ones)
