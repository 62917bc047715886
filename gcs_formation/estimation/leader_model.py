"""First-order leader-model velocity estimator, laws.md §2.4 (B12)-(B17), vectorised over
the followers that each run their own copy.

Frames: positions and velocities handed in and out are horizontal NED (North, East) [m],
[m/s]; the model's internal velocity ``V_m`` and input ``U_m`` are in the leader's body
frame (forward, right) [m/s], rotated by the pre-agreed leader yaw ``delta_L``.

Per follower and per law sample (period ``T_e``)::

    (B12) e_m = P_L_hat - P_m                      P_L_hat from the follower's camera + own position
    (B13) U_m = R(delta_L)^T (c_n V_L_rx + K e_m)  c_n = 1 when a fresh leader message arrived
    (B14) T_m dV_m/dt = U_m - V_m
    (B15) dP_m/dt = R(delta_L) V_m
    (B16) V_L_hat = V_L_rx if c_n else R(delta_L) V_m

(B14)/(B15) are integrated exactly over one sample with ``U_m`` held (zero-order hold), like
the plant. With the link up e_m -> 0; with it lost and a constant leader velocity V_L,
e_m -> K^-1 V_L while R V_m -> V_L, which is what keeps the formation error at zero.

Inside, a horizontal vector (x, y) is the complex number x + iy, so R(delta) v is
``exp(i delta) * v``: one multiplication per rotation keeps a law sample cheap. The
``(k, 2)`` float API (:meth:`LeaderModelEstimator.step`) and the complex one
(:meth:`LeaderModelEstimator.update`) share the state.
"""

from __future__ import annotations

from collections import deque

import numpy as np

#: the turn rate is the course change over this much of the leader's messages [s]
TURN_WINDOW_S = 4.0


def _per_axis(z: np.ndarray, factor: np.ndarray, isotropic: bool) -> np.ndarray:
    """diag(fx, fy) applied to complex vectors z = x + iy."""
    if isotropic:
        return factor[0] * z
    return factor[0] * z.real + 1j * (factor[1] * z.imag)


class LeaderModelEstimator:
    """``k`` copies of the (B12)-(B16) leader model.

    Args:
        tau_s: (tau_x, tau_y) of T_m, leader body axes [s].
        gain_1_s: (K_x, K_y) of (B13) [1/s], applied to the NED model error as the paper writes.
        leader_yaw_rad: delta_L, from North toward East [rad] (fixed, pre-agreed).
        period_s: sample time T_e [s].
        k: number of followers.
    """

    def __init__(
        self,
        tau_s: tuple[float, float] | np.ndarray,
        gain_1_s: tuple[float, float] | np.ndarray,
        leader_yaw_rad: float,
        period_s: float,
        k: int,
    ) -> None:
        tau = np.asarray(tau_s, dtype=float).reshape(2)
        gain = np.asarray(gain_1_s, dtype=float).reshape(2)
        if np.any(tau <= 0) or np.any(gain <= 0) or period_s <= 0:
            raise ValueError("tau, K and the period must be > 0")
        self.tau_s = tau
        self.gain_1_s = gain
        self.period_s = float(period_s)
        self.k = k
        self._rot = complex(np.exp(1j * leader_yaw_rad))  # leader body -> NED
        self._gain_iso = bool(gain[0] == gain[1])
        self._tau_iso = bool(tau[0] == tau[1])
        # Exact ZOH of tau dV/dt = U - V over T: V+ = U + (V - U) a, and the body displacement
        # U T + (V - U) tau (1 - a) = U (T - tau (1 - a)) + V tau (1 - a).
        decay = np.exp(-period_s / tau)
        self._decay = decay
        self._disp_u = period_s - tau * (1.0 - decay)
        self._disp_v = tau * (1.0 - decay)
        # Equal axes (the usual case) reduce diag(...) to Python scalars: one multiply each.
        self._iso = self._gain_iso and self._tau_iso
        self._s_gain, self._s_decay = float(gain[0]), float(decay[0])
        self._s_disp_u, self._s_disp_v = float(self._disp_u[0]), float(self._disp_v[0])
        self._ones = np.ones(k, dtype=complex)
        self._pos = np.zeros(k, dtype=complex)  # P_m, NED
        self._vel = np.zeros(k, dtype=complex)  # V_m, leader body
        self._error = np.zeros(k, dtype=complex)  # last e_m, NED
        self._input = np.zeros(k, dtype=complex)  # last U_m, leader body
        self.initialised = False
        #: the leader's turn rate from its messages [rad/s], over TURN_WINDOW_S of them;
        #: a follower with neither fix nor message turns its held U_m at this rate
        self.turn_rate_rad_s = 0.0
        self._rx_prev: complex | None = None
        self._rx_unchanged_s = 0.0
        self._clock_s = 0.0  # law time since the start [s]
        #: (law time [s], unwrapped course [rad]) of the changed messages in the last TURN_WINDOW_S
        self._course_history: deque[tuple[float, float]] = deque()
        self._course_prev = 0j  # the last changed message's velocity, NED [m/s]
        self._last_rx = 0j  # the last leader velocity received, NED [m/s]
        self._blind = np.zeros(k, dtype=bool)  # rows blind at the last sample

    def _learn_turn_rate(self, v_rx: complex) -> None:
        """Update :attr:`turn_rate_rad_s` from the received leader velocity (NED, complex)
        [m/s] when it changes: the least-squares slope of its course over the last
        ``TURN_WINDOW_S`` of changed messages (0 below 0.5 m/s). One message to the next is
        far too short: real telemetry's 1 cm/s of noise on a 1 m/s leader is 0.2 rad/s of
        noise from message to message, and 5 mrad/s still over 3 s end to end. Messages
        come slower than law samples, and a lost link repeats the last one until it is
        declared lost: repeats teach nothing, except that one unchanged for 3 s is not
        turning."""
        self._clock_s += self.period_s
        self._rx_unchanged_s += self.period_s
        prev = self._rx_prev
        if prev is not None and v_rx == prev:
            if self._rx_unchanged_s > 3.0:
                self.turn_rate_rad_s = 0.0
            return
        self._rx_unchanged_s, self._rx_prev = 0.0, v_rx
        history = self._course_history
        if abs(v_rx) < 0.5:
            history.clear()
            self.turn_rate_rad_s = 0.0
            return
        # the course unwrapped along the messages: each one's change from the one before
        course = history[-1][1] + float(np.angle(v_rx * self._course_prev.conjugate())) if history else 0.0
        self._course_prev = v_rx
        history.append((self._clock_s, course))
        while self._clock_s - history[0][0] > TURN_WINDOW_S:
            history.popleft()
        if len(history) >= 3:
            t, c = np.array(history).T
            t = t - t.mean()
            self.turn_rate_rad_s = float(t @ (c - c.mean()) / (t @ t))

    # (k, 2) float views of the complex state: column 0 = x (North / forward), 1 = y.
    @property
    def pos_ned_m(self) -> np.ndarray:
        """(k, 2) P_m, the model's leader position, NED [m]."""
        return self._pos.view(float).reshape(self.k, 2)

    @property
    def vel_body_m_s(self) -> np.ndarray:
        """(k, 2) V_m, leader body frame [m/s]."""
        return self._vel.view(float).reshape(self.k, 2)

    @property
    def last_error_ned(self) -> np.ndarray:
        """(k,) complex: the last e_m, North + i East [m]."""
        return self._error

    @property
    def last_input_body(self) -> np.ndarray:
        """(k,) complex: the last U_m, forward + i right of the leader [m/s]."""
        return self._input

    @property
    def model_error_ned_m(self) -> np.ndarray:
        """(k, 2) the last e_m, NED [m]."""
        return self._error.view(float).reshape(self.k, 2)

    @property
    def input_body_m_s(self) -> np.ndarray:
        """(k, 2) the last U_m, leader body frame [m/s]."""
        return self._input.view(float).reshape(self.k, 2)

    def step(
        self,
        leader_pos_est_ned_m: np.ndarray,
        leader_vel_rx_ned_m_s: np.ndarray,
        link_up: np.ndarray,
    ) -> np.ndarray:
        """One sample of (B12)-(B16); returns V_L_hat (k, 2), NED [m/s].

        Args:
            leader_pos_est_ned_m: (k, 2) P_L_hat of (B12), each follower's camera-derived
                leader position, NED [m].
            leader_vel_rx_ned_m_s: (2,) the broadcast leader velocity, NED [m/s]; read only
                where ``link_up``.
            link_up: (k,) bool, c_n of (B13).
        """
        p_hat = np.ascontiguousarray(leader_pos_est_ned_m, dtype=float).view(complex)[:, 0]
        v = np.asarray(leader_vel_rx_ned_m_s, dtype=float)
        v_hat = self.update(p_hat, complex(v[0], v[1]), np.asarray(link_up, dtype=bool))
        return v_hat.view(float).reshape(self.k, 2)

    def update(
        self, leader_pos_est_ned: np.ndarray, leader_vel_rx_ned: complex, link_up: np.ndarray
    ) -> np.ndarray:
        """:meth:`step` on complex vectors (North + i East): P_L_hat (k,), V_L_rx, c_n (k,).

        Returns V_L_hat (k,) complex, NED [m/s]; a new array each call.
        """
        rot = self._rot
        all_up = bool(link_up.all())
        none_up = not all_up and not link_up.any()
        if not none_up:
            self._learn_turn_rate(leader_vel_rx_ned)
            self._last_rx = leader_vel_rx_ned
        if not self.initialised:
            # P_m = P_L_hat and V_m = R^T V_L_rx (zero where no message has arrived).
            self._pos = np.array(leader_pos_est_ned, dtype=complex)
            v0 = leader_vel_rx_ned * rot.conjugate()
            self._vel = np.where(link_up, v0, 0.0) if not all_up else np.full(self.k, v0)
            self.initialised = True
        e_m = leader_pos_est_ned - self._pos
        total = e_m.sum()
        blind: np.ndarray | None = None  # rows with neither a fix nor a message
        if total != total:  # NaN somewhere (one reduction keeps the usual case cheap)
            # No camera fix (or no model yet) for a row: start its model at the first fix,
            # and let it run open loop (e_m = 0) while the fix is missing; without the
            # message too, on its last input U_m (the leader flies on as it last did).
            self._pos = np.where(np.isnan(self._pos), leader_pos_est_ned, self._pos)
            e_m = leader_pos_est_ned - self._pos
            missing = np.isnan(e_m)
            e_m = np.where(missing, 0.0, e_m)
            blind = missing & ~link_up
        iso = self._iso
        drive = self._s_gain * e_m if iso else _per_axis(e_m, self.gain_1_s, self._gain_iso)
        v_m = self._vel
        if all_up:
            drive = drive + leader_vel_rx_ned
            v_hat = self._ones * leader_vel_rx_ned
        elif none_up:
            v_hat = rot * v_m
        else:
            drive = np.where(link_up, drive + leader_vel_rx_ned, drive)
            v_hat = np.where(link_up, leader_vel_rx_ned, rot * v_m)
        u_m = rot.conjugate() * drive
        if blind is not None and blind.any():
            turn = complex(np.exp(1j * self.turn_rate_rad_s * self.period_s))
            # A row going blind holds the leader's last reported velocity, turned on at the
            # turn rate for as long as that report was repeated, not its last U_m: the K e_m
            # in U_m is the camera's pull on the model, and real telemetry's jitter times K
            # (5 1/s) had it 0.8 m/s off on ArduCopter SITL (4 m after 10 s blind).
            start = blind & ~self._blind
            if start.any():
                stale = complex(np.exp(1j * self.turn_rate_rad_s * self._rx_unchanged_s))
                held = np.where(start, rot.conjugate() * self._last_rx * stale, self._input)
            else:
                held = self._input
            u_m = np.where(blind, held * turn, u_m)
            self._blind = blind
        elif self._blind.any():
            self._blind = np.zeros(self.k, dtype=bool)
        if iso:
            self._pos = self._pos + rot * (self._s_disp_u * u_m + self._s_disp_v * v_m)
            self._vel = u_m + self._s_decay * (v_m - u_m)
        else:
            tau_iso = self._tau_iso
            step = _per_axis(u_m, self._disp_u, tau_iso) + _per_axis(v_m, self._disp_v, tau_iso)
            self._pos = self._pos + rot * step
            self._vel = u_m + _per_axis(v_m - u_m, self._decay, tau_iso)
        self._error = e_m
        self._input = u_m
        return v_hat
