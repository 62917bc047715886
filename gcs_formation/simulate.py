"""Offline run of a mission: vehicle models + leader + law, no MAVLink (fast, for sweeps).

Time base: law samples at t_k = k * T_s, k = 0..K with K = duration / T_s. At each sample
the law sees the (noisy) measured state, its setpoints go through the safety layer
(:class:`~gcs_formation.safety.SetpointShaper`: geofence, the vehicles' speed limits (Pi of
D3) and setpoint acceleration limits, the separation shield, which is told the measured
positions and velocities) and are held (zero-order hold) while the models integrate over
T_s in ``integration_step_s`` sub-steps.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from gcs_formation.comm import link_status
from gcs_formation.errors import SimulationError
from gcs_formation.laws import build_law
from gcs_formation.laws.base import FormationLaw, LawInput, LeaderSample, Recording
from gcs_formation.leader import ScriptedLeader, VirtualLeader
from gcs_formation.mission.schema import Mission
from gcs_formation.models import FleetModel, velocity_lag_s
from gcs_formation.recording import RecordingBuilder, run_metrics
from gcs_formation.safety import SetpointShaper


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
    """
    law = law or build_law(mission)
    timing = mission.timing
    period = timing.law_period_s
    step = timing.integration_step_s or period
    n_sub = max(1, round(period / step))
    n_samples = round(timing.duration_s / period) + 1
    ids = mission.vehicle_ids
    n = len(ids)
    fleet = FleetModel(list(mission.vehicles))

    leader_row: int | None = None
    scripted: ScriptedLeader | None = None
    virtual: VirtualLeader | None = None
    if mission.leader.vehicle_id is not None:
        leader_row = ids.index(mission.leader.vehicle_id)
        if mission.leader.profile is None:
            raise SimulationError(
                f"{mission.name}: the leader is external (flown by a pilot) and has no profile "
                "to stand in for the pilot offline; give leader.profile to simulate it"
            )
        lag = velocity_lag_s(mission.vehicles[leader_row])
        scripted = ScriptedLeader(mission.leader.profile, np.where(lag > 0, lag, period))
    else:
        assert mission.leader.virtual is not None
        virtual = VirtualLeader(mission.leader.virtual)
    follower_rows = np.array([r for r in range(n) if r != leader_row], dtype=int)

    noise = mission.faults.noise
    rng = np.random.default_rng(noise.seed if noise else 0)

    recorder = RecordingBuilder(ids, follower_rows)
    shaper = SetpointShaper(mission)
    all_rows = np.arange(n)
    report_every = max(1, n_samples // 100)

    for k in range(n_samples):
        t = k * period
        true_pos, true_vel = fleet.pos_ned_m, fleet.vel_ned_m_s
        if not (np.isfinite(true_pos).all() and np.isfinite(true_vel).all()):
            raise SimulationError(f"{mission.name}: non-finite vehicle state at t = {t:.3f} s")
        if virtual is not None:
            true_leader = virtual.sample()
        else:
            assert scripted is not None and leader_row is not None
            true_leader = LeaderSample(
                true_pos[leader_row], true_vel[leader_row], scripted.input_accel_ned_m_s2(t)
            )
        meas_pos, meas_vel = true_pos, true_vel
        relative = law.relative_measurement(true_pos, true_leader.pos_ned_m)
        if noise is not None:
            if noise.position_sigma_m > 0:
                meas_pos = true_pos + rng.normal(0.0, noise.position_sigma_m, true_pos.shape)
            if noise.velocity_sigma_m_s > 0:
                meas_vel = true_vel + rng.normal(0.0, noise.velocity_sigma_m_s, true_vel.shape)
            if relative is not None and relative.shape[-1] == 2:
                sigma = np.array([noise.range_sigma_m, np.deg2rad(noise.bearing_sigma_deg)])
                relative = relative + rng.normal(0.0, 1.0, relative.shape) * sigma
        leader_seen = true_leader
        if leader_row is not None:
            leader_seen = LeaderSample(meas_pos[leader_row], meas_vel[leader_row], true_leader.accel_ned_m_s2)
        leader_up, neighbor_up = link_status(mission, t)
        out = law.step(
            LawInput(
                t_s=t,
                pos_ned_m=meas_pos,
                vel_ned_m_s=meas_vel,
                leader=leader_seen,
                leader_link_up=leader_up,
                neighbor_link_up=neighbor_up,
                relative_measurement=relative,
            )
        )
        command = np.array(out.vel_sp_ned_m_s, dtype=float)
        if scripted is not None and leader_row is not None:
            command[leader_row] = scripted.command(t, true_pos[leader_row], true_vel[leader_row])
        if not np.isfinite(command).all():
            raise SimulationError(f"{mission.name}: law produced a non-finite setpoint at t = {t:.3f} s")
        command = shaper.shape(meas_pos, command, all_rows, meas_vel, out.accel_ff_ned_m_s2)
        # With the shield or an acceleration limit on, the feed-forward is in the setpoint.
        accel_ff = None if shaper.folds_feedforward else out.accel_ff_ned_m_s2

        recorder.append(
            t, true_pos, true_vel, command, true_leader.pos_ned_m, true_leader.vel_ned_m_s, out.diagnostics
        )
        if progress is not None and k % report_every == 0:
            progress(k / (n_samples - 1) if n_samples > 1 else 1.0)
        if k == n_samples - 1:
            break
        for _ in range(n_sub):
            fleet.step(command, step, accel_ff)
            if virtual is not None:
                virtual.advance(step)
    if progress is not None:
        progress(1.0)

    rec = recorder.build(law)
    metrics = run_metrics(rec, mission, law)
    metrics["separation_corrections"] = shaper.separation_corrections
    metrics["separation_uncertified_samples"] = shaper.separation_uncertified
    metrics["geofence_clamps"] = shaper.fence_clamps
    return SimulationResult(mission=mission, recording=rec, metrics=metrics)
