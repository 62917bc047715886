"""Paper evaluation of a run: each law's own metrics of laws.md (§1.9, §2.9, §3.10).

The laws (:mod:`gcs_formation.laws`) only fly; what a paper scenario checks of a finished
:class:`~gcs_formation.laws.base.Recording` (asymmetry, model error, decay rates, ...) lives
here, one function per law, chosen by :func:`law_metrics` from the law's type. The result is
written under ``law_metrics`` in ``metrics.json``; the metrics every mission reports are in
:mod:`gcs_formation.metrics`.

Frames and units as in the recording: NED positions [m] about the mission origin, NED
velocities [m/s], times [s], angles [rad].
"""

from __future__ import annotations

from typing import TypeAlias

import numpy as np

from gcs_formation.frames import vel_ned_to_speed_course_fpa, wrap_angle
from gcs_formation.laws.backstepping import BacksteppingLaw
from gcs_formation.laws.base import FormationLaw, Recording
from gcs_formation.laws.des_follower import DesFollowerLaw
from gcs_formation.laws.pigeon_apf import PigeonApfLaw

LawMetrics: TypeAlias = dict[str, float | list[float] | None]
"""A law's own metrics: JSON-serialisable numbers, lists of numbers or None."""


def law_metrics(law: FormationLaw, rec: Recording) -> LawMetrics:
    """The own metrics of ``law`` over ``rec`` (its rows, in the law's vehicle order)."""
    if isinstance(law, PigeonApfLaw):
        return pigeon_apf_metrics(law, rec)
    if isinstance(law, DesFollowerLaw):
        return des_follower_metrics(law, rec)
    if isinstance(law, BacksteppingLaw):
        return backstepping_metrics(law, rec)
    raise TypeError(f"no paper metrics for a {type(law).__name__} ({law.name!r})")


def log_slope_1_s(t_s: np.ndarray, value: np.ndarray, t0_s: float, t1_s: float) -> float:
    """Least-squares decay rate -d ln(value)/dt on [t0, t1] [1/s] (positive for decay)."""
    sel = (t_s >= t0_s) & (t_s <= t1_s) & (value > 0)
    if sel.sum() < 2:
        return float("nan")
    slope = np.polyfit(t_s[sel], np.log(value[sel]), 1)[0]
    return float(-slope)


def pigeon_apf_metrics(law: PigeonApfLaw, rec: Recording) -> LawMetrics:
    """laws.md §1.9 metrics of a pigeon_apf run.

    * ``t_form_s``: first time after which e_slot <= tolerance holds up to
      ``formation_window_end_s`` (None if not held at the window end);
    * ``max_e_slot_after_form_m`` on [t_form, end], ``final_e_slot_m``;
    * asymmetry a(t) = ||y2 - y1| - |y3 - y1|| (y = North, positions 2 and 3):
      ``asymmetry_at_window_end_m``, ``max_asymmetry_after_form_m``;
    * ``max_e_z_m``: max over time and followers of |z^i - z^1|;
    * ``tv_vel_m_s``: total variation sum_k |V_k+1 - V_k| of each follower (follower
      row order) over [0, window end] (D-T4, informational), ``tv_vel_total_m_s``;
    * ``pi_violated`` and ``max_pi_violation_m_s`` over recorded states and setpoints.
    """
    t = rec.t_s
    followers = rec.follower_rows
    e_slot = rec.formation_error_m[:, followers].max(axis=1)
    t_end = law.formation_window_end_s if law.formation_window_end_s is not None else t[-1]
    window = t <= t_end + 1e-9
    bad = np.flatnonzero(window & ~(e_slot <= law.formation_tolerance_m))
    last_in_window = int(np.flatnonzero(window)[-1])
    t_form: float | None
    if bad.size == 0:
        t_form = float(t[0])
    elif bad[-1] >= last_in_window:
        t_form = None
    else:
        t_form = float(t[bad[-1] + 1])
    after = t >= t_form if t_form is not None else np.zeros_like(t, dtype=bool)

    order = law.order_rows
    north = rec.pos_ned_m[..., 0]
    lead = north[:, order[0]]
    asym = (
        np.abs(np.abs(north[:, order[1]] - lead) - np.abs(north[:, order[2]] - lead))
        if law.n >= 3
        else np.zeros_like(t)
    )
    k_end = int(np.argmin(np.abs(t - t_end)))
    e_z = np.abs(rec.pos_ned_m[:, followers, 2] - rec.pos_ned_m[:, [law.leader_row], 2])

    steps = np.diff(rec.vel_ned_m_s[window][:, followers], axis=0)
    tv = np.linalg.norm(steps, axis=-1).sum(axis=0)

    violation = 0.0
    if law.limits is not None:
        for series in (rec.vel_ned_m_s, rec.vel_sp_ned_m_s):
            flat = series.reshape(-1, 3)
            lim = law.limits.subset(np.tile(np.arange(law.n), series.shape[0]))
            finite = np.isfinite(flat).all(axis=1)
            gap = np.linalg.norm(lim.project(flat) - flat, axis=1)
            violation = max(violation, float(gap[finite].max(initial=0.0)))
    return {
        "t_form_s": t_form,
        "formation_tolerance_m": float(law.formation_tolerance_m),
        "formation_window_end_s": float(t_end),
        "max_e_slot_after_form_m": float(e_slot[after].max()) if after.any() else None,
        "final_e_slot_m": float(e_slot[-1]),
        "asymmetry_at_window_end_m": float(asym[k_end]),
        "max_asymmetry_after_form_m": float(asym[after].max()) if after.any() else None,
        "max_e_z_m": float(e_z.max()) if e_z.size else 0.0,
        "tv_vel_m_s": [float(x) for x in tv],
        "tv_vel_total_m_s": float(tv.sum()),
        "pi_violated": bool(violation > 1e-9),
        "max_pi_violation_m_s": violation,
    }


def des_follower_metrics(law: DesFollowerLaw, rec: Recording) -> LawMetrics:
    """Model-error and estimator statistics of a des_follower run (laws.md §2.9).

    * ``model_error_max_link_up_m`` / ``model_error_max_link_lost_m``: max |e_m| over the
      follower samples with / without a fresh leader message, and
      ``model_error_max_before_first_loss_m`` before the first lost sample (None for the
      estimators without a model error: 'off', 'hold_last');
    * per *loss segment* (all followers without link and the true leader velocity
      constant for >= 10 s; in time order): ``loss_segment_start_s``/``_end_s``, the
      mean e_m (NED, over followers) on the segment's last 50 s (or second half)
      ``model_error_tail_mean_north_m``/``_east_m``, next to the steady state the theory
      predicts, K^-1 V_L, ``model_error_theory_north_m``/``_east_m``;
    * ``leader_vel_est_rms_error_link_lost_m_s``: RMS |V_L_hat - V_L| without link;
    * ``formation_error_max_link_lost_m``: max |e| without link.

    Empty without the law's diagnostics (``c_n``) or without samples.
    """
    diag = rec.diagnostics
    if "c_n" not in diag or rec.t_s.size == 0:
        return {}
    rows = law.params.follower_rows
    link = diag["c_n"][:, rows] > 0.5
    e_m = np.linalg.norm(diag["model_error_ned_m"][:, rows], axis=-1)
    have_error = bool(np.isfinite(e_m).all())  # leader_model and kalman report one
    have_model = law.params.estimator == "leader_model"

    def _max(values: np.ndarray) -> float | None:
        return float(values.max()) if values.size else None

    lost = ~link
    first_loss = int(np.argmax(lost.any(axis=1))) if lost.any() else rec.t_s.size
    out: LawMetrics = {
        "model_error_max_link_up_m": _max(e_m[link]) if have_error else None,
        "model_error_max_before_first_loss_m": _max(e_m[:first_loss]) if have_error else None,
        "model_error_max_link_lost_m": _max(e_m[lost]) if have_error else None,
    }
    lead_v = rec.leader_vel_ned_m_s[:, :2]
    v_err = np.linalg.norm(diag["leader_vel_est_ned_m_s"][:, rows] - lead_v[:, None], axis=-1)
    out["leader_vel_est_rms_error_link_lost_m_s"] = (
        float(np.sqrt(np.mean(v_err[lost] ** 2))) if lost.any() else None
    )
    out["formation_error_max_link_lost_m"] = _max(rec.formation_error_m[:, rows][lost])

    starts: list[float] = []
    ends: list[float] = []
    tails: list[np.ndarray] = []
    theories: list[np.ndarray] = []
    all_lost = lost.all(axis=1)
    steady = np.r_[True, np.all(np.abs(np.diff(lead_v, axis=0)) < 1e-9, axis=1)]
    ok = all_lost & steady
    # maximal runs of consecutive samples where ok holds
    edges = np.flatnonzero(np.diff(np.r_[0, ok.astype(np.int8), 0]))
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        t0, t1 = float(rec.t_s[a]), float(rec.t_s[b - 1])
        if t1 - t0 < 10.0:
            continue
        starts.append(t0)
        ends.append(t1)
        if not have_model:
            continue
        tail_from = max(t1 - 50.0, 0.5 * (t0 + t1))
        sel = slice(a + int(np.searchsorted(rec.t_s[a:b], tail_from)), b)
        mean = diag["model_error_ned_m"][sel][:, rows].mean(axis=(0, 1))
        tails.append(mean)
        theories.append(lead_v[a] / law.params.model_gain_1_s)  # e_m -> K^-1 V_L
    out["loss_segment_start_s"] = starts
    out["loss_segment_end_s"] = ends
    if have_model:
        out["model_error_tail_mean_north_m"] = [float(t[0]) for t in tails]
        out["model_error_tail_mean_east_m"] = [float(t[1]) for t in tails]
        out["model_error_theory_north_m"] = [float(t[0]) for t in theories]
        out["model_error_theory_east_m"] = [float(t[1]) for t in theories]
    return out


def backstepping_metrics(law: BacksteppingLaw, rec: Recording) -> LawMetrics:
    """laws.md §3.10 numbers of a backstepping run: rates, decay checkpoints, steady lag,
    velocity consistency with the virtual leader, range of the speed command."""
    t = rec.t_s
    err = rec.formation_error_m
    worst = err.max(axis=1)
    t_end = float(t[-1])
    lam = law.coupling.lambda_min()

    def at(time_s: float, values: np.ndarray) -> np.ndarray | None:
        if time_s > t_end + 1e-9:
            return None
        return values[int(np.argmin(np.abs(t - time_s)))]

    def reached(fraction: float) -> float | None:
        # First time after which max||delta|| stays at or below fraction * max||delta(0)||.
        above = np.flatnonzero(worst > fraction * worst[0])
        if above.size == 0:
            return float(t[0])
        return None if above[-1] == t.size - 1 else float(t[above[-1] + 1])

    out: LawMetrics = {
        "lambda_min": lam,
        "expected_rate_1_s": law.params.alpha_1_s * lam,
        "log_slope_5_15_1_s": log_slope_1_s(t, worst, 5.0, 15.0) if t_end >= 15.0 else None,
        "max_error_0_m": float(worst[0]),
    }
    for time_s in (3.0, 10.0, 20.0):
        w = at(time_s, worst)
        key = f"{time_s:g}"
        out[f"max_error_{key}s_m"] = None if w is None else float(w)
        out[f"max_error_ratio_{key}s"] = None if w is None else float(w / worst[0])
    for pct in (10, 5, 2):
        out[f"time_to_{pct}pct_s"] = reached(pct / 100.0)
    window = t >= t_end - 5.0
    out["steady_lag_m"] = err[window].mean(axis=0).tolist()
    if law.params.feedforward:
        out["expected_steady_lag_m"] = None
    else:
        speed = float(np.linalg.norm(rec.leader_vel_ned_m_s[window], axis=1).mean())
        out["expected_steady_lag_m"] = law.steady_lag_m(speed).tolist()
    # Consistency with the leader at 10 s: |v_i - v_r|, |chi_i - chi_r|, |gamma_i - gamma_r|.
    vel10, lead10 = at(10.0, rec.vel_ned_m_s), at(10.0, rec.leader_vel_ned_m_s)
    if vel10 is None or lead10 is None:
        for key in ("speed", "course", "flight_path"):
            out[f"{key}_error_10s"] = None
    else:
        v, chi, gam = vel_ned_to_speed_course_fpa(vel10)
        v_r, chi_r, gam_r = vel_ned_to_speed_course_fpa(lead10)
        out["speed_error_10s"] = np.abs(v - v_r).tolist()
        out["course_error_10s"] = np.abs(wrap_angle(chi - chi_r)).tolist()
        out["flight_path_error_10s"] = np.abs(gam - gam_r).tolist()
    if "speed_cmd_m_s" in rec.diagnostics:
        cmd = rec.diagnostics["speed_cmd_m_s"]
        out["max_speed_cmd_m_s"] = float(np.max(cmd))
        out["min_speed_cmd_m_s"] = float(np.min(cmd))
    return out
