"""Planning (pure numpy/scipy, no I/O, no clock): transitions between formation shapes."""

from __future__ import annotations

from gcs_formation.planning.transition import (
    BetaProfile,
    TransitionPlan,
    assign_slots,
    capt_min_time_s,
    min_time_s,
    plan_transition,
)

__all__ = [
    "BetaProfile",
    "TransitionPlan",
    "assign_slots",
    "capt_min_time_s",
    "min_time_s",
    "plan_transition",
]
