"""DES leader-follower with a first-order leader model (Bastourous et al., ICMRE 2020),
laws.md §2. Pure numpy: no clock, no I/O; vectorised over followers.

Frames (laws.md §0, B5): world NED (x North, y East); body FRD (x forward, y right); a yaw
delta_i is measured from North toward East and ``R(delta) b`` maps a body vector to NED.
All geometry is horizontal. Per follower i (the leader row is NaN everywhere):

* camera: range d_i [m] and bearing theta_i [rad] of the leader in i's body frame, seen from
  the camera at body offset l (FRD); ``rho_i = l + d_i [cos theta_i, sin theta_i]`` is the
  leader relative to i's CoG, body frame (§2.1);
* setpoint p_SP,i: the desired rho_i, body frame [m] (for equal yaws minus the shape offset);
* Holt DES per signal (B1)-(B4) on d and the unwrapped theta; errors (B5) ``e_hat`` and (B6)
  ``e_tilde`` [m, body]; saturated law (B8)-(B11) with ``eps = e_hat`` (or ``e_tilde``);
* leader velocity estimate (B16), NED [m/s], by the configured estimator (§2.4):
  ``leader_model`` (B12)-(B16), ``off`` (zero while the link is lost), ``hold_last`` (last
  received velocity) or ``kalman`` (filterpy constant-velocity filter on the camera-derived
  leader position). With the link up every mode uses the received velocity (decision B4);
* command (B17) ``V_cmd = R(delta_i)^T V_L_hat + Gamma`` (body) and setpoint (§2.8)
  ``[vN, vE] = R(delta_i) V_cmd``, ``vD = -sat(k_h (h_ref - h), -r, r)`` with h = -down.

``formation.frame: course`` (not in the paper, issue 10): each follower's yaw is
``psi_L + delta_i - delta_L`` with psi_L the course of its leader-velocity estimate
(:class:`~gcs_formation.laws.leader_frame.LeaderFrame`), so the body-frame setpoints, and
with them the slots, turn with the leader; the command gains the slot's rotation
``omega x R(psi_L) o_i``. The frame is taken from the previous sample's estimate (one law
period late). ``formation.frame: heading``: psi_L is the heading the leader reports, and
omega its rate (predicted one period on, so not late), each follower's frame turning on at
the last rate while the leader is not heard; where no heading is reported (the offline
models) the course stands in. ``fixed`` is the paper's law, bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from gcs_formation.estimation.des import HoltDes, holt_forecast
from gcs_formation.estimation.leader_model import LeaderModelEstimator
from gcs_formation.laws.base import LawInput, LawOutput
from gcs_formation.laws.leader_frame import LeaderFrame, course_yaw_rad
from gcs_formation.mission.schema import DesFormation, Mission
from gcs_formation.mission.shapes import shape_offsets_frd

if TYPE_CHECKING:
    from gcs_formation.estimation.kalman import KalmanLeaderEstimator

_TWO_PI = 2.0 * math.pi

#: Columns of the per-sample diagnostics, all (n, ...) with NaN in the leader row.
DIAGNOSTIC_KEYS = (
    "e_hat_body_m",  # (n, 2) filtered error e_hat (B5), follower body [m]
    "model_error_ned_m",  # (n, 2) e_m (B12): camera leader position - model position, NED [m]
    "model_input_body_m_s",  # (n, 2) U_m (B13), leader body [m/s] (leader_model only)
    "leader_vel_est_ned_m_s",  # (n, 2) V_L_hat (B16), NED [m/s]
    "c_n",  # (n,) 1.0 if a fresh leader message arrived this sample
)


@dataclass(frozen=True)
class DesFollowerParams:
    """Everything the DES law needs, resolved from a mission (arrays are read-only by use).

    Attributes:
        n: fleet size; ``leader_row`` the leader's row, ``follower_rows`` (n_f,) the others.
        yaw_rad: (n,) fixed yaws delta, from North toward East [rad].
        setpoints_body_m: (n_f, 2) p_SP,i, follower body FRD [m].
        camera_offset_m: (2,) l, body FRD [m].
        alpha, lam: (2,) DES factors for (range, bearing).
        forecast_steps: m of (B3).
        a_y: A_y of (B9); v_max_m_s (2,) (V_xm, V_ym); d_max_m (2,) (D_xm, D_ym).
        use_prediction: eps = e_tilde instead of e_hat.
        estimator: 'leader_model' | 'off' | 'hold_last' | 'kalman'.
        model_tau_s (2,), model_gain_1_s (2,): T_m and K of (B13)/(B14).
        kalman_accel_sigma_m_s2, kalman_position_sigma_m: Kalman noise levels.
        altitude_ref_m, altitude_gain_1_s, altitude_rate_max_m_s: the §2.8 altitude hold.
        period_s: T_e [s].
        frame: 'fixed' | 'course' | 'heading'; course_min_speed_m_s, course_rate_filter_s
            the course frame's settings (also the heading frame's, where no heading is known).
    """

    n: int
    leader_row: int
    follower_rows: np.ndarray
    yaw_rad: np.ndarray
    setpoints_body_m: np.ndarray
    camera_offset_m: np.ndarray
    alpha: np.ndarray
    lam: np.ndarray
    forecast_steps: int
    a_y: float
    v_max_m_s: np.ndarray
    d_max_m: np.ndarray
    use_prediction: bool
    estimator: str
    model_tau_s: np.ndarray
    model_gain_1_s: np.ndarray
    kalman_accel_sigma_m_s2: float
    kalman_position_sigma_m: float
    altitude_ref_m: float
    altitude_gain_1_s: float
    altitude_rate_max_m_s: float
    period_s: float
    frame: str = "fixed"
    course_min_speed_m_s: float = 0.5
    course_rate_filter_s: float = 0.5

    @property
    def leader_yaw_rad(self) -> float:
        return float(self.yaw_rad[self.leader_row])


def params_from_mission(mission: Mission) -> DesFollowerParams:
    """Resolve a des_follower mission into :class:`DesFollowerParams`."""
    f = mission.formation
    if not isinstance(f, DesFormation):
        raise ValueError(f"{mission.name}: formation.law is {f.law!r}, not 'des_follower'")
    if mission.leader.vehicle_id is None:
        raise ValueError(f"{mission.name}: des_follower needs a fleet leader")
    ids = list(mission.vehicle_ids)
    n = len(ids)
    leader_row = ids.index(mission.leader.vehicle_id)
    follower_rows = np.array([r for r in range(n) if r != leader_row], dtype=int)
    yaw_map = f.yaw_deg or {}
    yaw = np.radians([yaw_map.get(v.id, v.initial.yaw_deg) for v in mission.vehicles])
    if f.setpoints_body_m is not None:
        sp = np.array([f.setpoints_body_m[ids[r]] for r in follower_rows], dtype=float)
    else:
        assert f.shape is not None
        offsets = shape_offsets_frd(f.shape, follower_rows.size)[:, :2]
        # Offset o_i of follower i from the leader, leader FRD: P_i = P_L + R(dL) o_i, so the
        # desired leader position relative to i in i's body is -R(d_i)^T R(d_L) o_i.
        rel = -rotate_body_to_ned(offsets, np.full(follower_rows.size, yaw[leader_row]))
        sp = rotate_ned_to_body(rel, yaw[follower_rows])
    gain = f.estimator_gain_1_s or tuple(1.0 / t for t in f.leader_model_tau_s)
    return DesFollowerParams(
        n=n,
        leader_row=leader_row,
        follower_rows=follower_rows,
        yaw_rad=yaw,
        setpoints_body_m=sp,
        camera_offset_m=np.asarray(f.camera_offset_m, dtype=float),
        alpha=np.array([f.alpha_range, f.alpha_bearing]),
        lam=np.array([f.lambda_range, f.lambda_bearing]),
        forecast_steps=f.forecast_steps,
        a_y=f.a_y,
        v_max_m_s=np.asarray(f.v_max_m_s, dtype=float),
        d_max_m=np.asarray(f.d_max_m, dtype=float),
        use_prediction=f.use_prediction,
        estimator=f.estimator,
        model_tau_s=np.asarray(f.leader_model_tau_s, dtype=float),
        model_gain_1_s=np.asarray(gain, dtype=float),
        kalman_accel_sigma_m_s2=f.kalman_accel_noise_m_s2,
        kalman_position_sigma_m=f.kalman_position_noise_m,
        altitude_ref_m=f.altitude_ref_m,
        altitude_gain_1_s=f.altitude_gain_1_s,
        altitude_rate_max_m_s=f.altitude_rate_max_m_s,
        period_s=mission.timing.law_period_s,
        frame=f.frame,
        course_min_speed_m_s=f.course_min_speed_m_s,
        course_rate_filter_s=f.course_rate_filter_s,
    )


def rotate_body_to_ned(v: np.ndarray, yaw_rad: np.ndarray) -> np.ndarray:
    """Rows of body vectors (k, 2) -> NED with R(yaw_k)."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1]], axis=-1)


def rotate_ned_to_body(v: np.ndarray, yaw_rad: np.ndarray) -> np.ndarray:
    """Rows of NED vectors (k, 2) -> body with R(yaw_k)^T."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1]], axis=-1)


def saturation(eps: np.ndarray, v_m: np.ndarray | float, d_m: np.ndarray | float) -> np.ndarray:
    """(B8) ``f(eps, V_m, D_m) = V_m sat(eps / D_m, -1, 1)`` (units of V_m)."""
    return v_m * np.clip(eps / d_m, -1.0, 1.0)


def formation_action(
    eps_body_m: np.ndarray,
    v_max_m_s: np.ndarray,
    d_max_m: np.ndarray,
    a_y: float,
) -> np.ndarray:
    """(B9) Gamma of the errors eps (k, 2) body [m] -> (k, 2) body [m/s].

    ``sigma = f(eps, 1, D_m)``; ``Gamma = [(1 - A_y |sigma_y|) V_xm sigma_x, V_ym sigma_y]``.
    """
    sigma = saturation(eps_body_m, 1.0, d_max_m)
    gamma = sigma * v_max_m_s
    gamma[:, 0] *= 1.0 - a_y * np.abs(sigma[:, 1])
    return gamma


class DesFollowerLaw:
    """The BAST law for every follower (a :class:`~gcs_formation.laws.base.FormationLaw`).

    State: the DES filters (2 signals per follower) and the chosen leader-velocity
    estimator. ``step`` must be called once per law period T_e.

    Inside ``step`` a horizontal vector (x, y) is the complex number x + iy (body:
    forward + i right; NED: North + i East), so ``R(delta) v`` is ``exp(i delta) v``: one
    multiplication per rotation keeps a sample at a few tens of microseconds.
    """

    name = "des_follower"

    def __init__(self, params: DesFollowerParams) -> None:
        p = self.params = params
        rows = p.follower_rows
        self._nf = nf = rows.size
        # A contiguous follower block (the usual "leader first") is indexed by a slice, which
        # numpy serves as a view instead of a fancy-index copy.
        contiguous = nf > 0 and np.array_equal(rows, np.arange(rows[0], rows[0] + nf))
        self._fsel: slice | np.ndarray = slice(int(rows[0]), int(rows[0]) + nf) if contiguous else rows
        self._cos_all = np.cos(p.yaw_rad)
        # 2.8: each follower holds its fixed yaw delta_i (mask 2503 on the wire).
        self._yaw_sp = np.where(np.arange(p.n) == p.leader_row, np.nan, p.yaw_rad)
        self._sin_all = np.sin(p.yaw_rad)
        self._rot = np.exp(1j * p.yaw_rad[rows])  # follower body -> NED
        self._sp = p.setpoints_body_m[:, 0] + 1j * p.setpoints_body_m[:, 1]
        # moving slots (mission phases): the setpoint's rate (body) and the altitude offsets
        # (down, from altitude_ref_m) with their rates; all zero for a one-phase mission
        self._sp_rate = np.zeros(nf, dtype=complex)
        self._down_offset_m = np.zeros(nf)
        self._down_rate_m_s = np.zeros(nf)
        self._slots_move = False
        #: a moving slot's acceleration, (body complex, down) [m/s^2], None when not fed forward
        self._slot_accel: tuple[np.ndarray, np.ndarray] | None = None
        self._cam = complex(p.camera_offset_m[0], p.camera_offset_m[1])
        self._inv_d = 1.0 / p.d_max_m
        # one DES over 2 nf signals: [d_1 .. d_nf, theta_1 .. theta_nf]
        self._des = HoltDes(np.repeat(p.alpha, nf), np.repeat(p.lam, nf))
        self._model: LeaderModelEstimator | None = None
        self._kalman: KalmanLeaderEstimator | None = None
        if p.estimator == "leader_model":
            self._model = LeaderModelEstimator(
                p.model_tau_s, p.model_gain_1_s, p.leader_yaw_rad, p.period_s, nf
            )
        elif p.estimator == "kalman":
            from gcs_formation.estimation.kalman import KalmanLeaderEstimator  # filterpy: lazy

            self._kalman = KalmanLeaderEstimator(
                p.period_s, p.kalman_accel_sigma_m_s2, p.kalman_position_sigma_m, nf
            )
        elif p.estimator not in ("off", "hold_last"):
            raise ValueError(f"unknown estimator {p.estimator!r}")
        self._last_rx = np.zeros(nf, dtype=complex)  # hold_last: last received V_L, NED
        # NaN templates copied each sample (cheaper than np.full)
        self._out_nan = np.full((p.n, 3), np.nan)
        self._diag_nan = np.full((p.n, 4), complex(np.nan, np.nan))
        self._row_nan = np.full(p.n, np.nan)
        self._frame: LeaderFrame | None = None
        if p.frame in ("course", "heading"):
            self._frame = LeaderFrame(
                p.leader_yaw_rad, nf, p.period_s, p.course_min_speed_m_s, p.course_rate_filter_s
            )
            self._yaw_sp = self._yaw_sp.copy()  # turns with the frame from now on

    def _turn_with_the_leader(self, v_hat: np.ndarray, inp: LawInput) -> np.ndarray:
        """'course' / 'heading' frame: the slots' rotation ``i omega R(psi_L) o_i`` (nf,) NED
        [m/s] for this sample, then every follower's frame, yaw and rotation moved for the
        next one: to the course of its leader-velocity estimate ``v_hat`` (nf,) complex NED
        [m/s], or to the leader's reported heading (``inp.leader``; NaN: the course)."""
        frame = self._frame
        assert frame is not None
        # slot offset from the leader, NED: R(psi_L) o_i = -R(delta_i) p_SP,i (body setpoint)
        feedforward = 1j * frame.rate_rad_s * (-self._rot * self._sp)
        p = self.params
        leader = inp.leader
        if p.frame == "heading" and math.isfinite(leader.yaw_rad):
            frame.follow_heading(leader.yaw_rad, leader.yaw_rate_rad_s, inp.leader_link_up[self._fsel])
        else:
            frame.update(v_hat)
        rows = p.follower_rows
        yaw = frame.yaw_rad + (p.yaw_rad[rows] - p.leader_yaw_rad)
        self._rot = np.exp(1j * yaw)
        self._yaw_sp[rows] = yaw
        self._cos_all[rows] = self._rot.real
        self._sin_all[rows] = self._rot.imag
        return feedforward

    def slot_offsets_ned_m(self) -> np.ndarray:
        """Each follower's slot from the leader, (n, 3) NED [m] in the formation frame
        (``-R(delta_i) p_SP,i``; down: the altitude offset); the leader row NaN."""
        p = self.params
        rows = p.follower_rows
        out = np.full((p.n, 3), np.nan)
        slot = -np.exp(1j * p.yaw_rad[rows]) * self._sp
        out[rows, 0], out[rows, 1], out[rows, 2] = slot.real, slot.imag, self._down_offset_m
        return out

    def take_slots(self, offsets_ned_m: np.ndarray) -> None:
        """Hold ``offsets_ned_m`` (n, 3) NED [m] (:meth:`move_slots` standing still)."""
        self.move_slots(offsets_ned_m, np.zeros_like(offsets_ned_m))

    def move_slots(
        self, offsets_ned_m: np.ndarray, rates_ned_m_s: np.ndarray, accels_ned_m_s2: np.ndarray | None = None
    ) -> None:
        """Fly the slots ``offsets_ned_m`` (n, 3) NED [m] moving at ``rates_ned_m_s`` [m/s]
        (see :class:`~gcs_formation.laws.base.SlotLaw`): p_SP,i = -R(delta_i)^T o_i. Their
        ``accels_ned_m_s2`` [m/s^2], when not all zero, are sent as the acceleration
        feed-forward (``LawOutput.accel_ff_ned_m_s2``, turned with the follower's frame)."""
        p = self.params
        rows = p.follower_rows
        o, r = np.asarray(offsets_ned_m, dtype=float)[rows], np.asarray(rates_ned_m_s, dtype=float)[rows]
        keep = np.isnan(o).any(axis=1) | np.isnan(r).any(axis=1)
        back = -np.exp(-1j * p.yaw_rad[rows])
        self._sp = np.where(keep, self._sp, back * (o[:, 0] + 1j * o[:, 1]))
        self._sp_rate = np.where(keep, self._sp_rate, back * (r[:, 0] + 1j * r[:, 1]))
        self._down_offset_m = np.where(keep, self._down_offset_m, o[:, 2])
        self._down_rate_m_s = np.where(keep, self._down_rate_m_s, r[:, 2])
        self._slots_move = True
        a = None if accels_ned_m_s2 is None else np.asarray(accels_ned_m_s2, dtype=float)[rows]
        if a is None or not np.any(np.nan_to_num(a)):
            self._slot_accel = None
        else:
            a = np.where(keep[:, None] | np.isnan(a), 0.0, a)
            self._slot_accel = (back * (a[:, 0] + 1j * a[:, 1]), a[:, 2])  # body, down

    @classmethod
    def from_mission(cls, mission: Mission) -> DesFollowerLaw:
        """Build the law of a des_follower ``mission``."""
        return cls(params_from_mission(mission))

    # ------------------------------------------------------------------ sensing

    def relative_measurement(self, pos_ned_m: np.ndarray, leader_pos_ned_m: np.ndarray) -> np.ndarray:
        """Noise-free camera (range [m], bearing [rad]) of the leader per row, (n, 2).

        Inputs are NED positions (n, 3) and (3,) [m]. The bearing is in (-pi, pi], in the
        follower's body frame from forward toward right, seen from the camera at body offset
        l; the range is from the camera. The leader row is NaN.
        """
        rel_n = leader_pos_ned_m[0] - pos_ned_m[:, 0]
        rel_e = leader_pos_ned_m[1] - pos_ned_m[:, 1]
        c, s = self._cos_all, self._sin_all
        bx = c * rel_n + s * rel_e - self.params.camera_offset_m[0]
        by = c * rel_e - s * rel_n - self.params.camera_offset_m[1]
        out = np.empty((self.params.n, 2))
        out[:, 0] = np.hypot(bx, by)
        out[:, 1] = np.arctan2(by, bx)
        out[self.params.leader_row] = np.nan
        return out

    # ------------------------------------------------------------------ law

    def step(self, inp: LawInput) -> LawOutput:
        """One law sample: filter the camera, estimate V_L, return NED velocity setpoints.

        Reads ``inp.relative_measurement`` (n, 2) camera (range [m], bearing [rad]); without
        one it derives the same geometry from the measured positions. A NaN measurement
        coasts that signal on its DES trend.
        """
        p = self.params
        fsel = self._fsel
        nf = self._nf
        meas = inp.relative_measurement
        if meas is None:  # no camera: the same geometry from the measured positions
            meas = self.relative_measurement(inp.pos_ned_m, inp.leader.pos_ned_m)
        meas_f = meas[fsel]
        theta = meas_f[:, 1]
        des = self._des
        if des.samples_seen[nf]:
            # Unwrap against the smoothed bearing S_theta (always finite, even after a gap).
            ref = des.level[nf:]
            theta = ref + ((theta - ref + math.pi) % _TWO_PI - math.pi)
        missing = np.isnan(meas_f).any(axis=1)
        if missing.any():
            # Blind (no fix and no message: an external leader's lost telemetry is both):
            # hold the geometry, do not coast it on its trend. Holt's trend at 50 Hz is
            # mostly noise, and 500 samples of it put a follower 1 m off on ArduCopter SITL.
            blind = missing & ~inp.leader_link_up[fsel]
            if blind.any():
                des.trend[np.concatenate((blind, blind))] = 0.0
        des.update(np.concatenate((meas_f[:, 0], theta)))
        level = des.level
        s_d, s_th = level[:nf], level[nf:]
        rho_hat = self._cam + s_d * np.exp(1j * s_th)  # (B5) leader rel. to the CoG, body [m]
        e_hat = rho_hat - self._sp
        if p.use_prediction:
            f = holt_forecast(level, des.trend, p.forecast_steps)
            eps = self._cam + f[:nf] * np.exp(1j * f[nf:]) - self._sp  # (B6) e_tilde
        else:
            eps = e_hat
        # (B8)/(B9) on the (nf, 2) float view of eps
        sigma = np.minimum(np.maximum(eps.view(float).reshape(nf, 2) * self._inv_d, -1.0), 1.0)
        gamma2 = sigma * p.v_max_m_s
        gamma2[:, 0] *= 1.0 - p.a_y * np.abs(sigma[:, 1])
        gamma = gamma2.view(complex)[:, 0]

        link = inp.leader_link_up[fsel]
        v_rx_ned = inp.leader.vel_ned_m_s
        v_rx = complex(v_rx_ned[0], v_rx_ned[1])
        rot = self._rot
        model_error: np.ndarray | None = None
        model_input: np.ndarray | None = None
        if self._model is not None or self._kalman is not None:
            own = inp.pos_ned_m[fsel]
            own_c = own[:, 0] + 1j * own[:, 1]  # own position, North + i East [m]
            p_hat = own_c + rot * rho_hat  # (B12) camera-derived leader position, NED [m]
            if np.isnan(meas_f).any():  # no fix: the coasted DES is a prediction, not a fix
                p_hat = np.where(np.isnan(meas_f).any(axis=1), np.nan, p_hat)
            if self._model is not None:
                v_hat = self._model.update(p_hat, v_rx, link)
                model_error = self._model.last_error_ned
                model_input = self._model.last_input_body
            else:
                assert self._kalman is not None
                # The Kalman filter gets the raw camera fix: it does its own smoothing.
                raw = own_c + rot * (self._cam + meas_f[:, 0] * np.exp(1j * meas_f[:, 1]))
                v_kf = self._kalman.step(raw.view(float).reshape(nf, 2))
                v_kf_c = v_kf.view(complex)[:, 0]
                v_hat = np.where(link, v_rx, v_kf_c)
                model_error = p_hat - self._kalman.pos_ned_m.view(complex)[:, 0]
        elif p.estimator == "hold_last":
            self._last_rx = np.where(link, v_rx, self._last_rx)
            v_hat = self._last_rx
        else:  # 'off': no estimate while the link is lost (ablation 1)
            v_hat = np.where(link, v_rx, 0.0 + 0.0j)

        # (B17) V_cmd = R^T V_L_hat + Gamma (body); sent as R V_cmd = V_L_hat + R Gamma (NED).
        v_ne = v_hat + rot * gamma
        if self._slots_move:  # the slot moves at p_SP' (body): rho must follow it
            v_ne = v_ne - rot * self._sp_rate
        if self._frame is not None:
            v_ne = v_ne + self._turn_with_the_leader(v_hat, inp)
        out = self._out_nan.copy()
        out[fsel, :2] = v_ne.view(float).reshape(nf, 2)
        # altitude hold (2.8): h = -down, vD = -sat(k_h (h_ref - h), -r, r)
        climb = p.altitude_gain_1_s * (p.altitude_ref_m + inp.pos_ned_m[fsel, 2])
        rate = p.altitude_rate_max_m_s
        if self._slots_move:  # a slot below/above h_ref, moving at its rate
            climb = climb - p.altitude_gain_1_s * self._down_offset_m
            out[fsel, 2] = np.minimum(np.maximum(-climb, -rate), rate) + self._down_rate_m_s
        else:
            out[fsel, 2] = np.minimum(np.maximum(-climb, -rate), rate)

        # Diagnostics as complex columns (x + iy), exposed as (n, 2) float views.
        diag = self._diag_nan.copy()
        diag[fsel, 0] = e_hat
        if model_error is not None:
            diag[fsel, 1] = model_error
        if model_input is not None:
            diag[fsel, 2] = model_input
        diag[fsel, 3] = v_hat
        flat = diag.view(float)
        c_n = self._row_nan.copy()
        c_n[fsel] = link
        accel_ff = None
        if self._slot_accel is not None:  # the slot's own acceleration, NED: -R(delta_i) p_SP''
            body, down = self._slot_accel
            accel_ff = self._out_nan.copy()
            accel_ff[fsel, :2] = (-rot * body).view(float).reshape(nf, 2)
            accel_ff[fsel, 2] = down
        return LawOutput(
            vel_sp_ned_m_s=out,
            accel_ff_ned_m_s2=accel_ff,
            yaw_rad=self._yaw_sp,
            diagnostics={
                "e_hat_body_m": flat[:, 0:2],
                "model_error_ned_m": flat[:, 2:4],
                "model_input_body_m_s": flat[:, 4:6],
                "leader_vel_est_ned_m_s": flat[:, 6:8],
                "c_n": c_n,
            },
        )

    # ------------------------------------------------------------------ evaluation

    def formation_error_body_m(
        self,
        pos_ned_m: np.ndarray,
        leader_pos_ned_m: np.ndarray,
        leader_vel_ned_m_s: np.ndarray | None = None,
        leader_yaw_rad: np.ndarray | None = None,
    ) -> np.ndarray:
        """True errors e = rho_i - p_SP,i, (K, n, 2) in each follower's body frame [m].

        ``rho_i = R(delta_i)^T (P_L - P_i)`` is the leader relative to i's CoG, which equals
        the paper's ``l + d [cos theta, sin theta]``; the leader row is 0. Inputs are true
        positions (K, n, 3) and (K, 3), NED [m]. In the 'course' frame delta_i turns with the
        true course of ``leader_vel_ned_m_s`` (K, 3) NED [m/s] (required then); in the
        'heading' frame with ``leader_yaw_rad`` (K,) [rad], the course where it is NaN or None.
        """
        p = self.params
        rel = leader_pos_ned_m[:, None, :2] - pos_ned_m[..., :2]
        if self._frame is None:
            c, s = np.cos(p.yaw_rad), np.sin(p.yaw_rad)
        else:
            if leader_vel_ned_m_s is None:
                raise ValueError(f"the {p.frame!r} frame's error needs the leader's velocity")
            psi = course_yaw_rad(leader_vel_ned_m_s, p.leader_yaw_rad, p.course_min_speed_m_s)
            if p.frame == "heading" and leader_yaw_rad is not None:
                heading = np.asarray(leader_yaw_rad, dtype=float)
                psi = np.where(np.isfinite(heading), heading, psi)
            yaw = psi[:, None] + (p.yaw_rad - p.leader_yaw_rad)[None, :]
            c, s = np.cos(yaw), np.sin(yaw)
        err = np.empty(rel.shape)
        err[..., 0] = c * rel[..., 0] + s * rel[..., 1]
        err[..., 1] = c * rel[..., 1] - s * rel[..., 0]
        err[:, p.follower_rows] -= self._sp.view(float).reshape(-1, 2)  # p_SP,i (moved by phases)
        err[:, p.leader_row] = 0.0
        return err

    def formation_error_m(
        self,
        t_s: np.ndarray,
        pos_ned_m: np.ndarray,
        vel_ned_m_s: np.ndarray,
        leader_pos_ned_m: np.ndarray,
        leader_vel_ned_m_s: np.ndarray,
        leader_yaw_rad: np.ndarray | None = None,
    ) -> np.ndarray:
        """|e| per vehicle and sample, (K, n) [m]; 0 for the leader (see formation_error_body_m)."""
        err = self.formation_error_body_m(pos_ned_m, leader_pos_ned_m, leader_vel_ned_m_s, leader_yaw_rad)
        return np.hypot(err[..., 0], err[..., 1])
