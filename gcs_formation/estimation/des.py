"""Holt double exponential smoothing (DES), laws.md §2.2 (B1)-(B4), vectorised over signals.

Per signal y sampled every ``T_e`` (units of y are kept: metres for a range, radians for an
unwrapped bearing)::

    (B1) S_n = alpha * y_n + (1 - alpha) * (S_{n-1} + b_{n-1})      level
    (B2) b_n = lambda * (S_n - S_{n-1}) + (1 - lambda) * b_{n-1}    trend, per *sample*
    (B3) F_{n+m} = S_n + m * b_n                                     m-step forecast
    (B4) S_1 = y_1, b_1 = y_2 - y_1  (so S_2 = y_2, b_2 = y_2 - y_1)

(B4) needs the second sample, so a causal filter reaches it in two steps: after the first
sample the level is y_1 and the trend 0 (unknown yet, the forecast is flat); the second
sample sets b = y_2 - y_1 and S = y_2, which is exactly what (B1)/(B2) give from (B4). The
recursion (B1)/(B2) runs from the third sample on.

This is algebraically filterpy's ``GHFilter(g=alpha, h=alpha * lambda)`` with the trend
read per sample: ``b = dx * dt`` (GHFilter's ``dx`` is a rate per unit time).
"""

from __future__ import annotations

import numpy as np


def holt_update(
    level: np.ndarray,
    trend: np.ndarray,
    y: np.ndarray,
    alpha: np.ndarray | float,
    lam: np.ndarray | float,
) -> tuple[np.ndarray, np.ndarray]:
    """One (B1)/(B2) step: return the new ``(level, trend)``; inputs are not modified.

    ``level`` and ``y`` share units; ``trend`` is per sample (units of y per sample).
    """
    new_level = alpha * y + (1.0 - alpha) * (level + trend)
    new_trend = lam * (new_level - level) + (1.0 - lam) * trend
    return new_level, new_trend


def holt_forecast(level: np.ndarray, trend: np.ndarray, steps: float) -> np.ndarray:
    """(B3): the forecast ``steps`` samples ahead, ``S + m b`` (units of y)."""
    return level + steps * trend


class HoltDes:
    """Holt DES over ``k`` independent signals, each with its own alpha and lambda.

    Attributes:
        level: (k,) S_n, units of each signal.
        trend: (k,) b_n, units of each signal per sample.
        samples_seen: (k,) finite samples each signal has received, counted up to 2 (the
            (B4) start; past it the count is not kept, which keeps a sample cheap).

    A NaN sample (a missing measurement) coasts that signal on its trend,
    ``S <- S + b``, which is the DES one-step forecast; it does not count toward (B4).
    """

    def __init__(self, alpha: np.ndarray | float, lam: np.ndarray | float, k: int | None = None) -> None:
        alpha_arr = np.atleast_1d(np.asarray(alpha, dtype=float))
        lam_arr = np.atleast_1d(np.asarray(lam, dtype=float))
        size = k if k is not None else max(alpha_arr.size, lam_arr.size)
        self.alpha = np.broadcast_to(alpha_arr, (size,)).copy()
        self.lam = np.broadcast_to(lam_arr, (size,)).copy()
        if np.any((self.alpha <= 0) | (self.alpha > 1) | (self.lam <= 0) | (self.lam > 1)):
            raise ValueError("alpha and lambda must lie in (0, 1]")
        self.level = np.zeros(size)
        self.trend = np.zeros(size)
        self.samples_seen = np.zeros(size, dtype=int)
        self._ready = False  # every signal is past (B4): take the plain recursion

    @property
    def size(self) -> int:
        return int(self.level.size)

    def update(self, y: np.ndarray) -> None:
        """Feed one sample per signal, (k,) in each signal's units (NaN = missing)."""
        y = np.asarray(y, dtype=float)
        if self._ready and not np.isnan(y).any():
            self.level, self.trend = holt_update(self.level, self.trend, y, self.alpha, self.lam)
            return
        seen = ~np.isnan(y)
        first = seen & (self.samples_seen == 0)
        second = seen & (self.samples_seen == 1)
        steady = seen & (self.samples_seen >= 2)
        coast = ~seen & (self.samples_seen >= 1)
        y_seen = np.where(seen, y, 0.0)
        level, trend = holt_update(self.level, self.trend, y_seen, self.alpha, self.lam)
        new_level = np.where(steady, level, self.level)
        new_trend = np.where(steady, trend, self.trend)
        new_level = np.where(first, y, new_level)
        new_trend = np.where(first, 0.0, new_trend)
        # (B4): b = y_2 - y_1 and S_2 = y_2
        new_trend = np.where(second, y - self.level, new_trend)
        new_level = np.where(second, y, new_level)
        new_level = np.where(coast, self.level + self.trend, new_level)
        self.level, self.trend = new_level, new_trend
        self.samples_seen = np.minimum(self.samples_seen + seen, 2)
        self._ready = bool(np.all(self.samples_seen >= 2))

    def forecast(self, steps: float) -> np.ndarray:
        """(B3) forecast ``steps`` samples ahead, (k,); the level until a trend exists."""
        return holt_forecast(self.level, self.trend, steps)

    def reset(self) -> None:
        """Forget every sample: the next one restarts (B4)."""
        self.level = np.zeros(self.size)
        self.trend = np.zeros(self.size)
        self.samples_seen = np.zeros(self.size, dtype=int)
        self._ready = False
