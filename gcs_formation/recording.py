"""Builds a :class:`~gcs_formation.laws.base.Recording` sample by sample, and its metrics.

``simulate`` (from model states) and ``fly`` (from telemetry and the setpoints we sent)
both record through this, so timeseries.csv and metrics.json mean the same in both.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from gcs_formation.evaluation import law_metrics
from gcs_formation.laws.base import FormationLaw, Recording
from gcs_formation.metrics import core_metrics
from gcs_formation.mission.schema import Mission


class RecordingBuilder:
    """Collects one row per law sample; :meth:`build` stacks them (NED, SI units)."""

    def __init__(self, vehicle_ids: tuple[int, ...], follower_rows: np.ndarray) -> None:
        self.vehicle_ids = vehicle_ids
        self.follower_rows = np.asarray(follower_rows, dtype=int)
        self._t: list[float] = []
        self._pos: list[np.ndarray] = []
        self._vel: list[np.ndarray] = []
        self._sp: list[np.ndarray] = []
        self._lead_pos: list[np.ndarray] = []
        self._lead_vel: list[np.ndarray] = []
        self._lead_yaw: list[float] = []
        self._diag: list[dict[str, np.ndarray]] = []

    def __len__(self) -> int:
        return len(self._t)

    def times(self) -> list[float]:
        """The sample times recorded so far [s] (the builder's own list: do not modify)."""
        return self._t

    def rows(self, sl: slice) -> tuple[np.ndarray, ...]:
        """Samples ``sl`` stacked: t (k,), pos, vel, setpoints (k, n, 3), leader pos, vel (k, 3)."""
        return (
            np.asarray(self._t[sl]),
            np.stack(self._pos[sl]),
            np.stack(self._vel[sl]),
            np.stack(self._sp[sl]),
            np.stack(self._lead_pos[sl]),
            np.stack(self._lead_vel[sl]),
        )

    def leader_yaws(self, sl: slice) -> np.ndarray | None:
        """The leader's heading [rad] of samples ``sl`` (k,), NaN where it reported none;
        None when it never reported one."""
        yaw = np.asarray(self._lead_yaw[sl], dtype=float)
        return yaw if np.isfinite(yaw).any() else None

    def latest_leader(self) -> tuple[np.ndarray, np.ndarray, float]:
        """The leader's (position, velocity, heading) of the newest sample."""
        return self._lead_pos[-1], self._lead_vel[-1], self._lead_yaw[-1]

    def append(
        self,
        t_s: float,
        pos_ned_m: np.ndarray,
        vel_ned_m_s: np.ndarray,
        vel_sp_ned_m_s: np.ndarray,
        leader_pos_ned_m: np.ndarray,
        leader_vel_ned_m_s: np.ndarray,
        diagnostics: dict[str, np.ndarray],
        leader_yaw_rad: float = float("nan"),
    ) -> None:
        """Add the sample at ``t_s``: fleet state (n, 3), setpoints (n, 3), leader (3,) and
        its reported heading [rad] (NaN: none)."""
        self._t.append(t_s)
        self._pos.append(np.array(pos_ned_m, dtype=float))
        self._vel.append(np.array(vel_ned_m_s, dtype=float))
        self._sp.append(np.array(vel_sp_ned_m_s, dtype=float))
        self._lead_pos.append(np.array(leader_pos_ned_m, dtype=float))
        self._lead_vel.append(np.array(leader_vel_ned_m_s, dtype=float))
        self._lead_yaw.append(float(leader_yaw_rad))
        self._diag.append(diagnostics)

    def build(
        self,
        law: FormationLaw,
        formation_error: Callable[..., np.ndarray] | None = None,
    ) -> Recording:
        """Stack the samples and compute every vehicle's formation error with ``law`` (or
        ``formation_error(t, pos, vel, leader_pos, leader_vel, leader_yaw_rad=)``: several
        laws in turn)."""
        if not self._t:
            raise ValueError("no samples recorded")
        t = np.asarray(self._t)
        pos, vel = np.stack(self._pos), np.stack(self._vel)
        lead_pos, lead_vel = np.stack(self._lead_pos), np.stack(self._lead_vel)
        lead_yaw = self.leader_yaws(slice(None))
        keys = self._diag[0].keys() if self._diag else ()
        diagnostics = {
            k: np.stack([d[k] for d in self._diag]) for k in keys if all(k in d for d in self._diag)
        }
        return Recording(
            vehicle_ids=self.vehicle_ids,
            follower_rows=self.follower_rows,
            t_s=t,
            pos_ned_m=pos,
            vel_ned_m_s=vel,
            vel_sp_ned_m_s=np.stack(self._sp),
            leader_pos_ned_m=lead_pos,
            leader_vel_ned_m_s=lead_vel,
            formation_error_m=(formation_error or law.formation_error_m)(
                t, pos, vel, lead_pos, lead_vel, leader_yaw_rad=lead_yaw
            ),
            diagnostics=diagnostics,
            leader_yaw_rad=lead_yaw,
        )


def run_metrics(rec: Recording, mission: Mission, law: FormationLaw) -> dict[str, Any]:
    """metrics.json content: the core metrics plus the law's own (:mod:`gcs_formation.evaluation`)."""
    metrics = core_metrics(rec, mission.timing.formation_tolerance_m)
    metrics["mission"] = mission.name
    metrics["law"] = mission.formation.law
    metrics["law_metrics"] = law_metrics(law, rec)
    return metrics
