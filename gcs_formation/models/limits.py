"""Velocity constraint set Pi of laws.md (D3), vectorised over vehicles.

The set is a per-axis NED box, an optional bound on the 3-D speed, and an optional
side-slip cone ``|v_lateral| <= tan(psi_max) * v_forward`` about a fixed forward axis
(North or East). All three are convex; :meth:`VelocityLimits.project` clips the box, then
the cone, then moves the point toward the slowest point of the box until it meets the
speed bound. The result always lies in the box and cone, and within the speed bound
whenever the three intersect; it is not always the Euclidean projection, which the papers
do not require.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class VelocityLimits:
    """Stacked limits for k vehicles.

    Attributes:
        vel_min_ned_m_s: (k, 3) lower bounds per NED axis (-inf where unbounded).
        vel_max_ned_m_s: (k, 3) upper bounds per NED axis (+inf where unbounded).
        max_speed_m_s: (k,) bound on the norm of the 3-D velocity (+inf where unbounded).
        tan_max_sideslip: (k,) tan(psi_max) of the side-slip cone (+inf where unbounded).
        forward_axis: (k,) 0 for North, 1 for East: the cone's forward axis.
    """

    vel_min_ned_m_s: np.ndarray
    vel_max_ned_m_s: np.ndarray
    max_speed_m_s: np.ndarray
    tan_max_sideslip: np.ndarray
    forward_axis: np.ndarray

    @staticmethod
    def unbounded(k: int) -> VelocityLimits:
        return VelocityLimits(
            np.full((k, 3), -np.inf),
            np.full((k, 3), np.inf),
            np.full(k, np.inf),
            np.full(k, np.inf),
            np.zeros(k, dtype=int),
        )

    @staticmethod
    def stack(items: list[VelocityLimits]) -> VelocityLimits:
        return VelocityLimits(
            np.concatenate([i.vel_min_ned_m_s for i in items]),
            np.concatenate([i.vel_max_ned_m_s for i in items]),
            np.concatenate([i.max_speed_m_s for i in items]),
            np.concatenate([i.tan_max_sideslip for i in items]),
            np.concatenate([i.forward_axis for i in items]),
        )

    def subset(self, rows: np.ndarray | list[int]) -> VelocityLimits:
        rows = np.asarray(rows, dtype=int)
        return VelocityLimits(
            self.vel_min_ned_m_s[rows],
            self.vel_max_ned_m_s[rows],
            self.max_speed_m_s[rows],
            self.tan_max_sideslip[rows],
            self.forward_axis[rows],
        )

    def project(self, vel_ned_m_s: np.ndarray) -> np.ndarray:
        """Return a copy of ``vel_ned_m_s`` (k, 3) moved into the constraint set."""
        v = self._box_and_cone(vel_ned_m_s)
        if np.isfinite(self.max_speed_m_s).any():
            over = np.einsum("ij,ij->i", v, v) > self.max_speed_m_s**2
            if not over.any():  # the common case: already slow enough (same result, cheaper)
                return v
            # Pull v toward c, the slowest point of the box (inside the cone too, when the
            # forward bound is >= 0), along the segment c->v, which stays in box and cone by
            # convexity: largest s in [0, 1] with |c + s (v - c)| <= max_speed.
            c = np.clip(np.zeros_like(v), self.vel_min_ned_m_s, self.vel_max_ned_m_s)
            d = v - c
            a = np.einsum("ij,ij->i", d, d)
            b = 2.0 * np.einsum("ij,ij->i", c, d)
            cc = np.einsum("ij,ij->i", c, c) - self.max_speed_m_s**2
            with np.errstate(invalid="ignore", divide="ignore"):
                root = (-b + np.sqrt(np.maximum(b * b - 4 * a * cc, 0.0))) / (2 * a)
            s = np.clip(np.nan_to_num(root, nan=0.0), 0.0, 1.0)
            v = np.where(over[:, None], c + s[:, None] * d, v)
        return v

    def _box_and_cone(self, vel_ned_m_s: np.ndarray) -> np.ndarray:
        v = np.clip(vel_ned_m_s, self.vel_min_ned_m_s, self.vel_max_ned_m_s)
        if np.isfinite(self.tan_max_sideslip).any():
            rows = np.arange(v.shape[0])
            fwd = self.forward_axis
            lat = 1 - fwd
            bound = self.tan_max_sideslip * np.maximum(v[rows, fwd], 0.0)
            v[rows, lat] = np.clip(v[rows, lat], -bound, bound)
        return v

    def violation(self, vel_ned_m_s: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """Per-vehicle boolean: is ``vel_ned_m_s`` (k, 3) outside the set by more than ``tol``?"""
        return np.linalg.norm(self.project(vel_ned_m_s) - vel_ned_m_s, axis=-1) > tol


def limit_rate(previous: np.ndarray, target: np.ndarray, max_step: np.ndarray | float) -> np.ndarray:
    """``target`` (k, 3) moved back toward ``previous`` (k, 3) so that each row changes by at
    most ``max_step`` (k,) (3-D norm; inf = unbounded), along the straight segment.

    For a velocity setpoint held for T, ``max_step = a_max T`` is the acceleration limit of
    the setpoint [m/s]. The result lies on the segment previous -> target, so it is inside
    any convex set (Pi) that holds both.
    """
    previous = np.asarray(previous, dtype=float)
    target = np.asarray(target, dtype=float)
    step = np.broadcast_to(np.asarray(max_step, dtype=float), target.shape[:1])
    if not np.isfinite(step).any():
        return target.copy()
    change = target - previous
    size = np.linalg.norm(change, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(size > step, step / size, 1.0)
    return previous + np.nan_to_num(scale, nan=1.0)[:, None] * change


class RowLimits:
    """The limits of the rows last asked for, kept until other rows are asked for: a fleet
    tick asks for the same rows every time, and :meth:`VelocityLimits.subset` copies."""

    def __init__(self, limits: VelocityLimits) -> None:
        self.limits = limits
        self._key: bytes | None = None
        self._rows_limits = limits

    def of(self, rows: np.ndarray) -> VelocityLimits:
        """The limits of ``rows`` (m,) of :attr:`limits`."""
        key = rows.tobytes()
        if key != self._key:
            self._key, self._rows_limits = key, self.limits.subset(rows)
        return self._rows_limits
