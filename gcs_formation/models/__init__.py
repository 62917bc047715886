"""Vehicle models shared by ``simulate`` and ``sitl_stub``: pure math, NED, SI units.

:class:`FleetModel` groups the mission's vehicles by model kind so each group steps as one
vectorised numpy call.
"""

from __future__ import annotations

import math

import numpy as np

from gcs_formation.mission.schema import (
    FirstOrderModelConfig,
    PerfectModelConfig,
    PointMass3DOFModelConfig,
    VehicleConfig,
    VelocityLimitsConfig,
)
from gcs_formation.models.first_order import FirstOrderVelocityModel
from gcs_formation.models.limits import VelocityLimits
from gcs_formation.models.perfect import PerfectTrackingModel
from gcs_formation.models.point_mass_3dof import PointMass3DOFModel

__all__ = [
    "FirstOrderVelocityModel",
    "FleetModel",
    "PerfectTrackingModel",
    "PointMass3DOFModel",
    "VelocityLimits",
    "limits_from_config",
    "velocity_lag_s",
]


def limits_from_config(cfg: VelocityLimitsConfig) -> VelocityLimits:
    """One vehicle's :class:`VelocityLimits` from its mission entry."""
    lo = [(-np.inf if x is None else x) for x in cfg.vel_min_ned_m_s]
    hi = [(np.inf if x is None else x) for x in cfg.vel_max_ned_m_s]
    return VelocityLimits(
        np.array([lo], dtype=float),
        np.array([hi], dtype=float),
        np.array([np.inf if cfg.max_speed_m_s is None else cfg.max_speed_m_s]),
        np.array([np.inf if cfg.max_sideslip_rad is None else math.tan(cfg.max_sideslip_rad)]),
        np.array([0 if cfg.forward_axis == "north" else 1]),
    )


def velocity_lag_s(vehicle: VehicleConfig) -> np.ndarray:
    """Per-axis NED velocity time constant (3,) [s] of a vehicle's model (0 = perfect)."""
    m = vehicle.model
    if isinstance(m, FirstOrderModelConfig):
        return np.asarray(m.tau_s, dtype=float)
    if isinstance(m, PointMass3DOFModelConfig):
        return np.full(3, m.tau_speed_s)
    return np.zeros(3)


class FleetModel:
    """All vehicles of a mission; rows in mission vehicle order."""

    def __init__(self, vehicles: list[VehicleConfig]) -> None:
        self.n = len(vehicles)
        self.limits = VelocityLimits.stack([limits_from_config(v.limits) for v in vehicles])
        groups: dict[str, list[int]] = {}
        for row, v in enumerate(vehicles):
            groups.setdefault(v.model.kind, []).append(row)
        self._groups: list[tuple[np.ndarray, object]] = []
        for kind, rows in groups.items():
            idx = np.array(rows)
            pos = np.array([vehicles[r].initial.position_ned_m for r in rows], dtype=float)
            vel = np.array([vehicles[r].initial.velocity() for r in rows], dtype=float)
            lim = self.limits.subset(idx)
            cfgs = [vehicles[r].model for r in rows]
            if kind == "first_order":
                tau = np.array([c.tau_s for c in cfgs if isinstance(c, FirstOrderModelConfig)])
                project = all(c.project_state for c in cfgs if isinstance(c, FirstOrderModelConfig))
                model: object = FirstOrderVelocityModel(pos, lim.project(vel), tau, lim, project)
            elif kind == "point_mass_3dof":
                tau = np.array(
                    [
                        (c.tau_speed_s, c.tau_flight_path_s, c.tau_course_s)
                        for c in cfgs
                        if isinstance(c, PointMass3DOFModelConfig)
                    ]
                )
                model = PointMass3DOFModel(pos, vel, tau, lim)
            else:
                assert all(isinstance(c, PerfectModelConfig) for c in cfgs)
                model = PerfectTrackingModel(pos, vel, lim)
            self._groups.append((idx, model))

    @property
    def pos_ned_m(self) -> np.ndarray:
        out = np.empty((self.n, 3))
        for idx, model in self._groups:
            out[idx] = model.pos_ned_m  # type: ignore[attr-defined]
        return out

    @property
    def vel_ned_m_s(self) -> np.ndarray:
        out = np.empty((self.n, 3))
        for idx, model in self._groups:
            out[idx] = model.vel_ned_m_s  # type: ignore[attr-defined]
        return out

    def step(
        self, vel_sp_ned_m_s: np.ndarray, dt_s: float, accel_ff_ned_m_s2: np.ndarray | None = None
    ) -> None:
        """Hold the setpoints (n, 3) for ``dt_s`` and integrate every vehicle."""
        for idx, model in self._groups:
            ff = None if accel_ff_ned_m_s2 is None else accel_ff_ned_m_s2[idx]
            model.step(vel_sp_ned_m_s[idx], dt_s, ff)  # type: ignore[attr-defined]
