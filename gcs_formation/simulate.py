"""Offline run of a mission: vehicle models + leader + law, no MAVLink (fast, for sweeps).

The law samples run in :class:`~gcs_formation.orchestrator.core.FormationController`, the
engine ``fly`` ticks, given the models' true states instead of telemetry. Time base: law
samples at t_k = k * T_s, k = 0..K with K = round(duration / T_s). At each sample the law
sees the state measured through the mission's noise (``faults.noise``,
:class:`~gcs_formation.orchestrator.sensing.MeasurementNoise`), its setpoints go through the
safety layer (:class:`~gcs_formation.safety.SetpointShaper`: geofence, the vehicles' speed
limits (Pi of D3) and setpoint acceleration limits, the separation shield, which is told
the measured positions and velocities) and are held (zero-order hold) while the models and
a virtual leader integrate over T_s in ``integration_step_s`` sub-steps. The recording has
the true states and the true leader.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from gcs_formation.errors import SimulationError
from gcs_formation.laws import build_law
from gcs_formation.laws.base import FormationLaw, Recording
from gcs_formation.mission.schema import Mission
from gcs_formation.models import FleetModel
from gcs_formation.orchestrator.core import FormationController
from gcs_formation.orchestrator.sensing import FleetObservation, MeasurementNoise


@dataclass(frozen=True)
class SimulationResult:
    """A finished offline run: its recording and its metrics (as written to metrics.json)."""

    mission: Mission
    recording: Recording
    metrics: dict[str, Any]


def simulate(
    mission: Mission,
    *,
    law: FormationLaw | None = None,
    progress: Callable[[float], None] | None = None,
) -> SimulationResult:
    """Run ``mission`` offline and return the recording and metrics.

    ``progress`` (optional) is called with the fraction done, about 100 times per run.

    Raises:
        SimulationError: an external leader without a profile, a non-finite vehicle state or
            a non-finite setpoint.
    """
    law = law or build_law(mission)
    timing = mission.timing
    period = timing.law_period_s
    step = timing.integration_step_s or period
    n_sub = max(1, round(period / step))
    n_samples = round(timing.duration_s / period) + 1
    fleet = FleetModel(list(mission.vehicles))
    if mission.leader.vehicle_id is not None and mission.leader.profile is None:
        raise SimulationError(
            f"{mission.name}: the leader is external (flown by a pilot) and has no profile "
            "to stand in for the pilot offline; give leader.profile to simulate it"
        )
    controller = FormationController(
        mission,
        law=law,
        sensing=MeasurementNoise(mission.faults.noise),
        leader_step_s=step,
        script_external_leader=True,
        refuse_non_finite=True,
    )
    shaper = controller.shaper
    heard_now = np.zeros(len(mission.vehicles))  # the models' states are never stale
    report_every = max(1, n_samples // 100)

    for k in range(n_samples):
        true_pos, true_vel = fleet.pos_ned_m, fleet.vel_ned_m_s
        if not (np.isfinite(true_pos).all() and np.isfinite(true_vel).all()):
            raise SimulationError(f"{mission.name}: non-finite vehicle state at t = {k * period:.3f} s")
        out, command = controller.run_law_sample(FleetObservation(true_pos, true_vel, heard_now))
        # With the shield or an acceleration limit on, the feed-forward is in the setpoint.
        accel_ff = None if shaper.folds_feedforward else out.accel_ff_ned_m_s2
        if progress is not None and k % report_every == 0:
            progress(k / (n_samples - 1) if n_samples > 1 else 1.0)
        if k == n_samples - 1:
            break
        for _ in range(n_sub):
            fleet.step(command, step, accel_ff)
    if progress is not None:
        progress(1.0)

    rec = controller.recording()
    metrics = controller.metrics(rec)
    metrics["separation_corrections"] = shaper.separation_corrections
    metrics["separation_uncertified_samples"] = shaper.separation_uncertified
    metrics["geofence_clamps"] = shaper.fence_clamps
    return SimulationResult(mission=mission, recording=rec, metrics=metrics)
