"""The synchronous orchestrator core, closed over the vehicle models with a manual clock."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import MISSIONS

from gcs_formation.mission.loader import load_mission
from gcs_formation.models import FleetModel
from gcs_formation.orchestrator.core import FleetObservation, FormationController
from gcs_formation.simulate import simulate


def _fly_in_memory(mission, tick_s: float, fleet_age_s=None):  # type: ignore[no-untyped-def]
    controller = FormationController(mission)
    plant = FleetModel(list(mission.vehicles))
    controller.start(0.0)
    now = 0.0
    ids = list(mission.vehicle_ids)
    while not controller.finished:
        age = np.zeros(len(ids)) if fleet_age_s is None else fleet_age_s(now)
        setpoints = controller.tick(now, FleetObservation(plant.pos_ned_m, plant.vel_ned_m_s, age))
        command = plant.vel_ned_m_s.copy()
        for sp in setpoints:
            command[ids.index(sp.vehicle_id)] = sp.vel_ned_m_s
        plant.step(command, tick_s)
        now += tick_s
    return controller


def test_core_at_20_hz_reproduces_simulate_for_pigeon() -> None:
    mission = load_mission(MISSIONS / "pigeon_v5.yaml")
    offline = simulate(mission).recording
    controller = _fly_in_memory(mission, tick_s=0.05)
    online = controller.recording()
    assert online.t_s.size == offline.t_s.size
    # ZOH of the law output over 10 ticks of an exact model equals one ZOH step offline.
    assert np.abs(online.pos_ned_m - offline.pos_ned_m).max() < 1e-9
    assert np.abs(online.formation_error_m - offline.formation_error_m).max() < 1e-9
    assert controller.skipped_law_samples == 0


def test_core_catches_up_and_counts_skipped_samples() -> None:
    mission = load_mission(MISSIONS / "pigeon_v5.yaml")
    controller = FormationController(mission, max_catchup_s=2.0)
    plant = FleetModel(list(mission.vehicles))
    controller.start(10.0)
    obs = FleetObservation(plant.pos_ned_m, plant.vel_ned_m_s, np.zeros(5))
    first = controller.tick(10.0, obs)
    assert len(first) == 5 and controller.next_sample == 1
    controller.tick(13.0, obs)  # 3 s late at T_s = 0.5 s: samples 1..6 due, 4 run, 2 skipped
    assert controller.next_sample == 7
    assert controller.skipped_law_samples == 2
    assert len(controller.recorder) == 5


def test_the_shield_certifies_only_the_sample_each_tick_sends(monkeypatch: pytest.MonkeyPatch) -> None:
    """The diamond's DES runs at 100 Hz; ticks at 20 Hz send the last of 5 samples. The
    shield certifies that one (from the setpoint sent before it), not the 4 no vehicle
    flies: certified as if flown, they let the closest pair of a turning diamond come to
    1.18 m on the stub (2 m asked). A catch-up of 3 ticks still certifies one sample."""
    from gcs_formation.safety.shield import SeparationShield

    mission = load_mission(MISSIONS / "diamond.yaml")
    assert mission.timing.law_period_s == 0.01 and mission.safety.separation_m == 2.0
    calls: list[int] = []
    apply = SeparationShield.apply

    def counted(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        calls.append(1)
        return apply(self, *args, **kwargs)

    monkeypatch.setattr(SeparationShield, "apply", counted)
    controller = FormationController(mission, sends_feedforward=True)
    plant = FleetModel(list(mission.vehicles))
    controller.start(0.0)
    obs = FleetObservation(plant.pos_ned_m, plant.vel_ned_m_s, np.zeros(4))
    per_tick = []
    for now in (0.0, 0.05, 0.10, 0.25):
        before = controller.next_sample
        calls.clear()
        controller.tick_arrays(now, obs)
        per_tick.append((controller.next_sample - before, len(calls)))
    assert per_tick == [(1, 1), (5, 1), (5, 1), (15, 1)]
    offline = FormationController(mission)  # simulate's use: every sample is flown
    calls.clear()
    for _ in range(5):
        offline.run_law_sample(obs)
    assert len(calls) == 5


def test_setpoints_are_saturated_to_vehicle_limits() -> None:
    mission = load_mission(MISSIONS / "pigeon_v5.yaml")
    controller = FormationController(mission)
    plant = FleetModel(list(mission.vehicles))
    controller.start(0.0)
    pos = plant.pos_ned_m.copy()
    pos[1:, 0] += 200.0  # followers far off: the law asks for far more than the limits
    for sp in controller.tick(0.0, FleetObservation(pos, plant.vel_ned_m_s, np.zeros(5))):
        vn, ve, vd = sp.vel_ned_m_s
        assert abs(vn) <= 0.35 + 1e-12 and 1.0 - 1e-12 <= ve <= 5.0 + 1e-12 and abs(vd) <= 0.4 + 1e-12


def test_unheard_superior_is_treated_as_a_lost_link() -> None:
    mission = load_mission(MISSIONS / "pigeon_v5.yaml")
    # The leader (row 0) goes silent from 60 s: followers hold its last data.
    lost = _fly_in_memory(mission, 0.05, lambda now: np.array([np.inf if now >= 60 else 0.0, 0, 0, 0, 0]))
    heard = _fly_in_memory(mission, 0.05)
    k = int(np.searchsorted(heard.recording().t_s, 61.0))
    assert np.abs(lost.recording().pos_ned_m[:k] - heard.recording().pos_ned_m[:k]).max() < 1e-9
    assert np.abs(lost.recording().pos_ned_m[-1] - heard.recording().pos_ned_m[-1]).max() > 0.1


@pytest.mark.parametrize("tick_s", [0.05, 0.1])
def test_setpoint_count_per_tick(tick_s: float) -> None:
    mission = load_mission(MISSIONS / "pigeon_v5.yaml")
    controller = _fly_in_memory(mission, tick_s)
    assert len(controller.recorder) == round(mission.timing.duration_s / mission.timing.law_period_s) + 1
