"""A position reference that makes a real autopilot fly the velocity a law commands.

The laws command velocities for a vehicle that flies them (laws.md's models: it integrates
what it is told, perhaps through a first-order lag). A real autopilot's velocity loop does
less: ArduCopter SITL reports about 2.5 % less speed than it flies and answers a step 95 %
in 1.6 s, PX4 SIH settles with a slow tail (88 % of a step after 5 s). Told a velocity
only, such a vehicle drifts off its slot by the loop's deficit, and only the law's own
position gain (about 0.2 1/s in the DES follower) pulls it back, through our link's
latency.

With each velocity setpoint this module gives a **position target that integrates the
commanded velocities**: where a vehicle that flew exactly what it was told would be. The
autopilot's own position loop (ArduCopter ``PSC_POSXY_P``, PX4 ``MPC_XY_P``, about 1 1/s,
run on board at hundreds of hertz without our latency) then flies ``v + kp (p_ref - p)``,
which removes the velocity loop's deficit; the law still closes its loop on the measured
positions, so the law stays the paper's law and this is part of the vehicle model.

Bounded, in two ways: the reference never leads or trails the vehicle's (predicted)
position by more than ``leash_m``, and the correction the autopilot flies on top of the
velocity, ``kp (p_ref - p)``, is cut so that ``v + kp (p_ref - p)`` stays inside the
mission's velocity limits (the set the velocity itself is projected into). A row not
commanded for ``stale_after_s`` starts again from its measured position.

Frames: mission NED [m], velocities [m/s], times [s] (the orchestrator's clock).
"""

from __future__ import annotations

import numpy as np

from gcs_formation.models.limits import RowLimits, VelocityLimits

__all__ = ["PositionReference"]


class PositionReference:
    """Per-vehicle position targets integrated from the velocities commanded.

    Args:
        limits: the fleet's velocity limits (one row per mission vehicle).
        position_gain_1_s: each vehicle's autopilot position-loop gain [1/s], (n,) or one
            for all (its firmware's default).
        leash_m: largest distance of a target from the vehicle's position [m].
        stale_after_s: a row not advanced for this long restarts at its position [s].
    """

    def __init__(
        self,
        limits: VelocityLimits,
        position_gain_1_s: float | np.ndarray,
        leash_m: float,
        stale_after_s: float = 0.5,
    ) -> None:
        n = limits.max_speed_m_s.shape[0]
        kp = np.broadcast_to(np.asarray(position_gain_1_s, dtype=float), (n,)).copy()
        if not (kp > 0.0).all() or not leash_m >= 0.0:
            raise ValueError(f"position gains must be > 0 and leash_m >= 0, got {kp}, {leash_m}")
        self.limits = limits
        self.kp_1_s = kp
        self.leash_m = float(leash_m)
        self.stale_after_s = float(stale_after_s)
        self.pos_ned_m = np.full((n, 3), np.nan)
        self._vel_ned_m_s = np.zeros((n, 3))
        self._at_s = np.full(n, -np.inf)
        self._row_limits = RowLimits(limits)
        #: how often a target was pulled in by the leash or the limits (diagnostics)
        self.pulled_in = 0

    def advance(
        self, t_s: float, rows: np.ndarray, pos_ned_m: np.ndarray, vel_cmd_ned_m_s: np.ndarray
    ) -> np.ndarray:
        """The position targets (m, 3) [m] to send now with ``vel_cmd_ned_m_s`` (m, 3) to
        ``rows`` (m,), whose positions now are ``pos_ned_m`` (m, 3).

        Each target moves by the velocity last commanded to its row over the time since
        (exact for a vehicle that flew it), then is pulled toward the vehicle's position
        until it is within the leash and the autopilot's correction within the limits.
        """
        rows = np.asarray(rows, dtype=int)
        ref = self.pos_ned_m[rows]
        dt = t_s - self._at_s[rows]
        fresh = ~np.isfinite(ref[:, 0]) | ~(dt <= self.stale_after_s)
        ref += self._vel_ned_m_s[rows] * np.where(fresh, 0.0, dt)[:, None]
        ref[fresh] = pos_ned_m[fresh]
        offset = ref - pos_ned_m
        dist = np.linalg.norm(offset, axis=1)
        far = dist > self.leash_m
        if far.any():
            offset[far] *= (self.leash_m / dist[far])[:, None]
        # what the autopilot will fly, kept within the velocity limits; never a larger
        # correction than the leash allowed (a velocity outside the limits: none at all)
        kp = self.kp_1_s[rows, None]
        flown = self._row_limits.of(rows).project(vel_cmd_ned_m_s + kp * offset)
        kept = (flown - vel_cmd_ned_m_s) / kp
        grew = np.linalg.norm(kept, axis=1) > np.linalg.norm(offset, axis=1) + 1e-12
        kept[grew] = 0.0
        cut = np.abs(kept - offset).max(axis=1) > 1e-12
        self.pulled_in += int(np.count_nonzero(far | cut))
        ref = pos_ned_m + kept
        self.pos_ned_m[rows] = ref
        self._vel_ned_m_s[rows] = vel_cmd_ned_m_s
        self._at_s[rows] = t_s
        return ref

    def forget(self, row: int) -> None:
        """Row ``row`` restarts from its position at its next :meth:`advance`."""
        self.pos_ned_m[row] = np.nan
