"""Estimators used by the formation laws (pure numpy, vectorised over signals/followers).

* :mod:`~gcs_formation.estimation.des`: Holt double exponential smoothing, laws.md (B1)-(B4).
* :mod:`~gcs_formation.estimation.leader_model`: first-order leader model, (B12)-(B16).
* :mod:`~gcs_formation.estimation.kalman`: constant-velocity filterpy Kalman leader estimator.

The Kalman names are imported on first use: filterpy pulls in scipy, which costs about a
second at import and is needed only for the 'kalman' estimator.
"""

from __future__ import annotations

from typing import Any

from gcs_formation.estimation.des import HoltDes, holt_forecast, holt_update
from gcs_formation.estimation.leader_model import LeaderModelEstimator

__all__ = [
    "HoltDes",
    "KalmanLeaderEstimator",
    "LeaderModelEstimator",
    "constant_velocity_filter",
    "holt_forecast",
    "holt_update",
]

_LAZY = {"KalmanLeaderEstimator", "constant_velocity_filter"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        from gcs_formation.estimation import kalman

        return getattr(kalman, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
