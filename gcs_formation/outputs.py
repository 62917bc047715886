"""Writers for a run's outputs: ``timeseries.csv`` and ``metrics.json``.

Both ``simulate`` and ``fly`` call these, so the files mean the same thing.
The CSV is NED about the mission origin, one row per vehicle per written sample.

``fly`` also writes the CSV *while* it flies (:class:`TimeseriesAppender`), so a crash
keeps the rows up to its last flush; the rows, their sampling and their formatting are
those of :func:`write_timeseries_csv` (one formatter, :func:`format_timeseries_rows`), so
the live file is a prefix of the final one (which only adds the last sample).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np

from gcs_formation.laws.base import Recording

TIMESERIES_COLUMNS = (
    "t_s",
    "vehicle_id",
    "north_m",
    "east_m",
    "down_m",
    "vn_m_s",
    "ve_m_s",
    "vd_m_s",
    "sp_vn_m_s",
    "sp_ve_m_s",
    "sp_vd_m_s",
    "formation_error_m",
)
TIMESERIES_HEADER = ",".join(TIMESERIES_COLUMNS) + "\n"
#: printf format of one CSV line: time to 0.1 ms, SI values to 1e-6
TIMESERIES_ROW_FORMAT = ",".join(["%.4f", "%d"] + ["%.6f"] * (len(TIMESERIES_COLUMNS) - 2)) + "\n"


def sample_step(t_s: Sequence[float] | np.ndarray, period_s: float | None) -> int:
    """Recording samples per written sample: 1 (all), or about ``period_s`` [s] worth,
    judged from the first two sample times [s] (1 while fewer than two are known)."""
    if period_s is None or len(t_s) < 2:
        return 1
    return max(1, round(period_s / float(t_s[1] - t_s[0])))


def sample_rows(t_s: np.ndarray, period_s: float | None) -> np.ndarray:
    """Indices of the samples to write: all of them, or about one every ``period_s``
    (always including the last)."""
    if period_s is None or t_s.size < 2:
        return np.arange(t_s.size)
    rows = np.arange(0, t_s.size, sample_step(t_s, period_s))
    if rows[-1] != t_s.size - 1:
        rows = np.append(rows, t_s.size - 1)
    return rows


def format_timeseries_rows(
    t_s: np.ndarray,
    vehicle_ids: Sequence[int],
    pos_ned_m: np.ndarray,
    vel_ned_m_s: np.ndarray,
    vel_sp_ned_m_s: np.ndarray,
    formation_error_m: np.ndarray,
) -> str:
    """CSV lines (no header) of K samples: times (K,) [s], states and setpoints (K, n, 3)
    [m, m/s], errors (K, n) [m]; one line per vehicle per sample, in vehicle order."""
    k, n = len(t_s), len(vehicle_ids)
    table = np.empty((k, n, len(TIMESERIES_COLUMNS)))
    table[:, :, 0] = np.asarray(t_s, dtype=float)[:, None]
    table[:, :, 1] = np.asarray(vehicle_ids)[None, :]
    table[:, :, 2:5] = pos_ned_m
    table[:, :, 5:8] = vel_ned_m_s
    table[:, :, 8:11] = vel_sp_ned_m_s
    table[:, :, 11] = formation_error_m
    fmt = TIMESERIES_ROW_FORMAT
    # what np.savetxt does per row (format % tuple(row)), kept here so both writers share it
    return "".join([fmt % tuple(row) for row in table.reshape(k * n, -1)])


def write_timeseries_csv(rec: Recording, path: Path, period_s: float | None = None) -> int:
    """Write ``timeseries.csv``; returns the number of data rows.

    Written to a temporary file and renamed over ``path``: a crash while writing leaves
    the previous file (e.g. the one ``fly`` wrote while flying), never half of this one.
    """
    rows = sample_rows(rec.t_s, period_s)
    text = format_timeseries_rows(
        rec.t_s[rows],
        rec.vehicle_ids,
        rec.pos_ned_m[rows],
        rec.vel_ned_m_s[rows],
        rec.vel_sp_ned_m_s[rows],
        rec.formation_error_m[rows],
    )
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", encoding="utf-8", newline="") as fh:
        fh.write(TIMESERIES_HEADER + text)
    os.replace(tmp, path)
    return rows.size * len(rec.vehicle_ids)


class TimeseriesAppender:
    """``timeseries.csv`` written while a recording grows (``fly``).

    The caller asks :meth:`due` which recording samples to write next, then gives exactly
    those to :meth:`append`; they are the samples :func:`sample_rows` would pick (every
    ``sample_step``-th one from the first), so the file is always a prefix of what
    :func:`write_timeseries_csv` writes for the whole recording (which adds the last
    sample). The file is created, with its header, on the first append.

    Args:
        path: the CSV file (truncated on the first append).
        vehicle_ids: column ``vehicle_id``, in recording row order.
        period_s: ``mission.outputs.timeseries_period_s`` [s] (None: every sample).
    """

    def __init__(self, path: Path, vehicle_ids: Sequence[int], period_s: float | None) -> None:
        self.path = path
        self.vehicle_ids = tuple(vehicle_ids)
        self.period_s = period_s
        self.next_index = 0  # the next recording sample to write
        self.rows = 0  # data rows written
        self._step: int | None = None
        self._fh: IO[str] | None = None

    def due(self, n_samples: int, first_t_s: Sequence[float]) -> range:
        """Indices of the samples to append now, out of ``n_samples`` recorded so far;
        ``first_t_s`` holds the first two sample times [s] once there are two."""
        if self._step is None:
            if self.period_s is not None and n_samples < 2:
                return range(0)  # the step is not known yet
            self._step = sample_step(first_t_s, self.period_s)
        return range(self.next_index, n_samples, self._step)

    def append(
        self,
        indices: range,
        t_s: np.ndarray,
        pos_ned_m: np.ndarray,
        vel_ned_m_s: np.ndarray,
        vel_sp_ned_m_s: np.ndarray,
        formation_error_m: np.ndarray,
    ) -> int:
        """Append the samples ``indices`` (from :meth:`due`), as in :func:`format_timeseries_rows`;
        returns the number of data rows written. Not flushed: call :meth:`flush`."""
        if len(indices) == 0:
            return 0
        if self._fh is None:
            self._fh = self.path.open("w", encoding="utf-8", newline="")
            self._fh.write(TIMESERIES_HEADER)
        # one write of whole lines: a flush never leaves half a sample on disk
        self._fh.write(
            format_timeseries_rows(
                t_s, self.vehicle_ids, pos_ned_m, vel_ned_m_s, vel_sp_ned_m_s, formation_error_m
            )
        )
        self.next_index = indices[-1] + indices.step
        written = len(indices) * len(self.vehicle_ids)
        self.rows += written
        return written

    def flush(self) -> None:
        if self._fh is not None and not self._fh.closed:
            self._fh.flush()

    def close(self) -> None:
        if self._fh is not None and not self._fh.closed:
            self._fh.close()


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
