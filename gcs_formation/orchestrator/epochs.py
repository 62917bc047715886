"""Law epochs: the stretches of a formation flown by one law each (the mission's own, then
the survivors' after a re-formation), and a recording seen through them.

Rows are the controller's full mission rows; an epoch's law works on its own rows
(``LawEpoch.rows``, a subset in the law's order). Times are mission times [s], states NED.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import cast

import numpy as np

from gcs_formation.laws.base import FormationLaw, LawOutput, Recording
from gcs_formation.mission.schema import Mission


@dataclass(frozen=True)
class LawEpoch:
    """A stretch of the formation flown by one law: the mission's own, or the one the
    survivors fly after a re-formation (:meth:`FormationController.reform`).

    ``rows`` (m,) are the controller's (full mission) rows the law's rows stand for, in the
    law's row order; ``t_start_s`` the mission time of its first law sample [s];
    ``first_sample`` that sample's index in the controller's recording.
    """

    mission: Mission
    law: FormationLaw
    rows: np.ndarray
    leader_id: int | None
    t_start_s: float
    first_sample: int


def epochs_formation_error_m(
    epochs: Sequence[LawEpoch],
    ids: Sequence[int],
    t_s: np.ndarray,
    pos_ned_m: np.ndarray,
    vel_ned_m_s: np.ndarray,
    leader_pos_ned_m: np.ndarray | None,
    leader_vel_ned_m_s: np.ndarray | None,
    leader_yaw_rad: np.ndarray | None = None,
) -> np.ndarray:
    """Formation error (K, n) [m] of states (K, n, 3) at mission times ``t_s`` (K,), each
    sample measured by the law of its epoch (NaN for a vehicle outside that epoch's
    formation); leader states (K, 3) default to each epoch's leader row of the states, its
    heading (K,) [rad] to none."""
    err = np.full(np.shape(pos_ned_m)[:2], np.nan)
    ends = [e.t_start_s for e in epochs[1:]] + [math.inf]
    for k, (epoch, end) in enumerate(zip(epochs, ends, strict=True)):
        start = -math.inf if k == 0 else epoch.t_start_s
        sel = np.flatnonzero((t_s >= start - 1e-9) & (t_s < end - 1e-9))
        if sel.size == 0:
            continue
        if leader_pos_ned_m is None or leader_vel_ned_m_s is None:
            if epoch.leader_id is None:
                raise ValueError("a virtual leader's states must be given")
            r = ids.index(epoch.leader_id)
            lead_pos, lead_vel = pos_ned_m[sel, r], vel_ned_m_s[sel, r]
        else:
            lead_pos, lead_vel = leader_pos_ned_m[sel], leader_vel_ned_m_s[sel]
        lead_yaw = None if leader_yaw_rad is None else leader_yaw_rad[sel]
        err[np.ix_(sel, epoch.rows)] = epoch.law.formation_error_m(
            t_s[sel],
            pos_ned_m[sel][:, epoch.rows],
            vel_ned_m_s[sel][:, epoch.rows],
            lead_pos,
            lead_vel,
            lead_yaw,
        )
    return err


def cut_epochs(
    epochs: Sequence[LawEpoch], ids: Sequence[int], rec: Recording
) -> list[tuple[LawEpoch, Recording]]:
    """Each epoch's samples of ``rec`` (mission rows ``ids``) in its own rows and follower
    rows (what its law's metrics expect); epochs without samples are left out."""
    n = len(ids)
    bounds = [e.first_sample for e in epochs] + [rec.t_s.size]
    out = []
    for epoch, a, b in zip(epochs, bounds[:-1], bounds[1:], strict=True):
        if b <= a:
            continue
        rows = epoch.rows
        local_followers = np.array(
            [k for k, r in enumerate(rows.tolist()) if ids[r] != epoch.leader_id], dtype=int
        )
        if len(epochs) == 1:
            local_followers = rec.follower_rows

        def cut(a_: np.ndarray, rows_: np.ndarray = rows, lo: int = a, hi: int = b) -> np.ndarray:
            return a_[lo:hi][:, rows_] if a_.ndim >= 2 and a_.shape[1] == n else a_[lo:hi]

        out.append(
            (
                epoch,
                replace(
                    rec,
                    vehicle_ids=tuple(ids[r] for r in rows.tolist()),
                    follower_rows=local_followers,
                    t_s=rec.t_s[a:b],
                    pos_ned_m=cut(rec.pos_ned_m),
                    vel_ned_m_s=cut(rec.vel_ned_m_s),
                    vel_sp_ned_m_s=cut(rec.vel_sp_ned_m_s),
                    leader_pos_ned_m=rec.leader_pos_ned_m[a:b],
                    leader_vel_ned_m_s=rec.leader_vel_ned_m_s[a:b],
                    leader_yaw_rad=None if rec.leader_yaw_rad is None else rec.leader_yaw_rad[a:b],
                    formation_error_m=cut(rec.formation_error_m),
                    diagnostics={k: cut(v) for k, v in rec.diagnostics.items()},
                ),
            )
        )
    return out


def scatter_output(out: LawOutput, rows: np.ndarray, n: int) -> LawOutput:
    """A law's output on rows ``rows`` (m of them) as mission rows (n): the rows outside
    filled with NaN (False / -1 for boolean / integer diagnostics)."""

    def full(a: np.ndarray | None) -> np.ndarray | None:
        if a is None:
            return None
        a = np.asarray(a)
        if a.ndim == 0 or a.shape[0] != rows.size:
            return a  # not per row
        fill = False if a.dtype == bool else (-1 if np.issubdtype(a.dtype, np.integer) else np.nan)
        b = np.full((n, *a.shape[1:]), fill, dtype=a.dtype)
        b[rows] = a
        return b

    vel = full(out.vel_sp_ned_m_s)
    assert vel is not None
    diagnostics = {k: cast("np.ndarray", full(v)) for k, v in out.diagnostics.items()}  # arrays stay arrays
    return LawOutput(vel, full(out.accel_ff_ned_m_s2), full(out.yaw_rad), diagnostics)
