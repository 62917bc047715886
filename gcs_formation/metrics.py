"""Formation metrics of a :class:`~gcs_formation.laws.base.Recording`, shared by
``simulate`` and ``fly`` so both report the same numbers the same way. Each law's own paper
metrics are in :mod:`gcs_formation.evaluation`."""

from __future__ import annotations

from typing import Any

import numpy as np

from gcs_formation.laws.base import Recording


def formation_time_s(t_s: np.ndarray, follower_error_m: np.ndarray, tolerance_m: float) -> float | None:
    """First time after which every follower's error stays <= tolerance until the end.

    ``follower_error_m`` is (K, n_followers). None if the formation is not held at the end.
    """
    worst = follower_error_m.max(axis=1) if follower_error_m.size else np.zeros_like(t_s)
    bad = np.flatnonzero(~(worst <= tolerance_m))
    if bad.size == 0:
        return float(t_s[0])
    if bad[-1] == t_s.size - 1:
        return None
    return float(t_s[bad[-1] + 1])


def min_pairwise_separation_m(pos_ned_m: np.ndarray) -> float:
    """Smallest 3-D distance between any two vehicles over all samples (K, n, 3) [m]."""
    n = pos_ned_m.shape[1]
    if n < 2:
        return float("inf")
    i, j = np.triu_indices(n, k=1)
    gaps = np.linalg.norm(pos_ned_m[:, i, :] - pos_ned_m[:, j, :], axis=-1)
    return float(gaps.min())


def core_metrics(rec: Recording, tolerance_m: float) -> dict[str, Any]:
    """The metrics every mission reports. A NaN formation error (a vehicle outside the
    formation flown after a leader promotion) counts as no error: the epochs report it."""
    err = rec.formation_error_m[:, rec.follower_rows]
    err = np.where(np.isnan(err), 0.0, err)
    t_form = formation_time_s(rec.t_s, err, tolerance_m)
    worst = err.max(axis=1)
    after = worst[rec.t_s >= t_form] if t_form is not None else np.array([])
    speed = np.linalg.norm(rec.vel_ned_m_s, axis=-1)
    return {
        "formation_time_s": t_form,
        "formation_tolerance_m": tolerance_m,
        "final_formation_error_m": float(worst[-1]),
        "max_formation_error_after_formed_m": float(after.max()) if after.size else None,
        "per_vehicle_final_error_m": {
            str(rec.vehicle_ids[r]): float(rec.formation_error_m[-1, r]) for r in rec.follower_rows
        },
        "min_separation_m": min_pairwise_separation_m(rec.pos_ned_m),
        "max_speed_m_s": float(speed.max()),
        "max_setpoint_speed_m_s": float(np.nanmax(np.linalg.norm(rec.vel_sp_ned_m_s, axis=-1))),
        "duration_s": float(rec.t_s[-1]),
        "samples": int(rec.t_s.size),
    }
