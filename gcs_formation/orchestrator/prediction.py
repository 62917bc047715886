"""How far a vehicle we only observe (an external leader) may be from where we predict it.

While its data is lost the fleet estimate flies it on at its last speed and turn rate
(:mod:`~gcs_formation.orchestrator.fleet`). That prediction is only as good as the leader's
recent motion was steady: :class:`PredictionCheck` learns, from the leader's own reports,
how much it manoeuvres beyond a constant turn (the rms acceleration the constant-turn model
does not explain, over :data:`BASELINE_S` between reports, filtered over
:data:`MANOEUVRE_FILTER_S`), and from it the prediction's uncertainty after a silence t,
``a t^2 / 2`` [m]: where a pilot flying on like that would be. When the data comes back it
measures the prediction's real miss (the fresh report against the prediction for the same
instant), so a user sees both side by side.

Pure numpy, no clock: times are the runner's [s]; rows in mission order; NED [m, m/s].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: reports compared this far apart [s]: at 20 Hz a velocity's noise over one report period
#: (1 cm/s in 50 ms) would read as 0.2 m/s^2 of manoeuvre; over a second, 0.01 m/s^2
BASELINE_S = 1.0
#: time constant of the mean square of the unexplained acceleration [s]
MANOEUVRE_FILTER_S = 4.0


def prediction_uncertainty_m(manoeuvre_m_s2: np.ndarray, silent_s: np.ndarray) -> np.ndarray:
    """``a t^2 / 2`` per row [m] for rms manoeuvre accelerations (n,) [m/s^2] and silences
    (n,) [s]; NaN where the acceleration is (a row we command: not predicted this way)."""
    return 0.5 * manoeuvre_m_s2 * np.square(silent_s)


@dataclass(frozen=True)
class PredictionReturn:
    """An observed row's data came back after ``silent_s`` [s] at ``at_s`` [s, runner's
    clock]: the fresh report was ``miss_m`` [m] (horizontal) from the prediction for the
    same instant, whose uncertainty then was ``uncertainty_m`` [m]."""

    row: int
    at_s: float
    silent_s: float
    miss_m: float
    uncertainty_m: float


class PredictionCheck:
    """The manoeuvre each observed row (``observed`` (n,) bool) flies beyond a constant turn,
    and every return of one whose data was lost (:attr:`returns`, oldest first)."""

    def __init__(self, observed: np.ndarray) -> None:
        n = observed.shape[0]
        self._observed = observed
        self._mean_square = np.where(observed, 0.0, np.nan)
        self._ref_at_s = np.full(n, np.nan)
        self._ref_vel = np.full(n, np.nan + 0j)
        self.returns: list[PredictionReturn] = []

    @property
    def manoeuvre_m_s2(self) -> np.ndarray:
        """Each row's rms acceleration beyond a constant turn (n,) [m/s^2]; NaN for rows we
        do not only observe."""
        return np.sqrt(self._mean_square)

    def learn(self, sampled_s: np.ndarray, vel_ned_m_s: np.ndarray, turn_rate_rad_s: np.ndarray) -> None:
        """Fold in the observed rows' reports sampled at ``sampled_s`` (n,) [s] with
        velocities (n, 3) [m/s], the turn rates (n,) [rad/s] the prediction would use. A
        silence longer than the baseline is one baseline: what a constant turn over the gap
        did not explain is exactly the prediction's error."""
        v = vel_ned_m_s[:, 0] + 1j * vel_ned_m_s[:, 1]
        dt = sampled_s - self._ref_at_s
        start = self._observed & np.isfinite(sampled_s) & ~np.isfinite(self._ref_at_s)
        due = self._observed & np.isfinite(dt) & (dt >= BASELINE_S)
        if due.any():
            d = dt[due]
            expected = self._ref_vel[due] * np.exp(1j * turn_rate_rad_s[due] * d)
            accel_sq = np.abs(v[due] - expected) ** 2 / d**2
            blend = d / (MANOEUVRE_FILTER_S + d)
            self._mean_square[due] += blend * (accel_sq - self._mean_square[due])
        take = start | due
        self._ref_at_s[take], self._ref_vel[take] = sampled_s[take], v[take]

    def came_back(
        self,
        now_s: float,
        rows: np.ndarray,
        silent_s: np.ndarray,
        predicted_ne_m: np.ndarray,
        fresh_ne_m: np.ndarray,
        manoeuvre_m_s2: np.ndarray,
    ) -> None:
        """Rows ``rows`` (k,) heard again at ``now_s`` after ``silent_s`` (k,) [s]: their
        prediction for now (k, 2) against the fresh reports brought to now (k, 2) [m], and
        the uncertainty of ``manoeuvre_m_s2`` (k,) [m/s^2] (learnt before the fresh report)."""
        miss = np.hypot(*(fresh_ne_m - predicted_ne_m).T)
        unc = prediction_uncertainty_m(manoeuvre_m_s2, silent_s)
        for r, s, m, u in zip(rows.tolist(), silent_s.tolist(), miss.tolist(), unc.tolist(), strict=True):
            self.returns.append(PredictionReturn(r, now_s, s, m, u))
