"""Writers for a run's outputs: ``timeseries.csv`` and ``metrics.json``.

Both ``simulate`` and (later) ``fly`` call these, so the files mean the same thing.
The CSV is NED about the mission origin, one row per vehicle per written sample.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from gcs_formation.laws.base import Recording

TIMESERIES_COLUMNS = (
    "t_s", "vehicle_id", "north_m", "east_m", "down_m", "vn_m_s", "ve_m_s", "vd_m_s",
    "sp_vn_m_s", "sp_ve_m_s", "sp_vd_m_s", "formation_error_m",
)


def sample_rows(t_s: np.ndarray, period_s: float | None) -> np.ndarray:
    """Indices of the samples to write: all of them, or about one every ``period_s``
    (always including the last)."""
    if period_s is None or t_s.size < 2:
        return np.arange(t_s.size)
    step = max(1, round(period_s / float(t_s[1] - t_s[0])))
    rows = np.arange(0, t_s.size, step)
    if rows[-1] != t_s.size - 1:
        rows = np.append(rows, t_s.size - 1)
    return rows


def write_timeseries_csv(rec: Recording, path: Path, period_s: float | None = None) -> int:
    """Write ``timeseries.csv``; returns the number of data rows."""
    rows = sample_rows(rec.t_s, period_s)
    k, n = rows.size, len(rec.vehicle_ids)
    table = np.empty((k, n, len(TIMESERIES_COLUMNS)))
    table[:, :, 0] = rec.t_s[rows, None]
    table[:, :, 1] = np.asarray(rec.vehicle_ids)[None, :]
    table[:, :, 2:5] = rec.pos_ned_m[rows]
    table[:, :, 5:8] = rec.vel_ned_m_s[rows]
    table[:, :, 8:11] = rec.vel_sp_ned_m_s[rows]
    table[:, :, 11] = rec.formation_error_m[rows]
    flat = table.reshape(k * n, -1)
    fmt = ["%.4f", "%d"] + ["%.6f"] * (len(TIMESERIES_COLUMNS) - 2)
    with path.open("w", encoding="utf-8", newline="") as fh:
        np.savetxt(fh, flat, delimiter=",", fmt=fmt, header=",".join(TIMESERIES_COLUMNS), comments="")
    return k * n


def _json_safe(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return _json_safe(value.tolist())
    if isinstance(value, (np.floating, float)):
        f = float(value)
        return f if math.isfinite(f) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def write_metrics_json(metrics: dict[str, Any], path: Path) -> None:
    """Write ``metrics.json`` (non-finite numbers become null)."""
    path.write_text(json.dumps(_json_safe(metrics), indent=2, sort_keys=True) + "\n", encoding="utf-8")
