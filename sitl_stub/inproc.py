"""Fly a mission in-process: FlightRunner against sitl_stub's Fleet over in-memory links.

Deterministic and fast (no sockets, no wall clock): the runner's clock is the fleet's
manual clock, and "waiting" advances the simulated fleet to the deadline. The bytes are
real MAVLink frames, through the same router, sessions and fast path as ``fly``.

Optionally (``record_truth``) the stub's *true* states of every vehicle are recorded after
every physics step, in the mission frame: what the vehicles really did, whatever the GCS saw
(under a blackout the runner's recording holds its predictions, not the truth).

The stub may import gcs_formation (it flies its missions); gcs_formation never imports the
stub.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gcs_formation.geodesy import geodetic_to_ned
from gcs_formation.logs import EventLog
from gcs_formation.mavlink.router import FleetRouter
from gcs_formation.mission.loader import load_mission
from gcs_formation.mission.schema import Mission
from gcs_formation.orchestrator.runner import FlightResult, FlightRunner
from sitl_stub.__main__ import build_parser
from sitl_stub.faults import LinkFaults, Wind
from sitl_stub.fleet import Fleet
from sitl_stub.options import specs_from_args, wind_from_args

HOME = "--home=-35.363261,149.165230,584.0"


@dataclass
class Truth:
    """True states of every vehicle (rows in mission order), after every physics step.

    ``t_s`` is the fleet's clock (K,) [s, simulated]; ``pos_ned_m`` (K, n, 3) [m] and
    ``vel_ned_m_s`` (K, n, 3) [m/s] are in the mission frame (NED about the runner's origin,
    lifted by ``flight.frame_height_m`` as the runner's observations are); ``t0_s`` is the
    clock at formation start (mission time 0), None if the formation never started.
    """

    t_s: np.ndarray
    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    t0_s: float | None

    @property
    def mission_t_s(self) -> np.ndarray:
        """Mission time of each sample [s] (negative before the formation); NaN if it never started."""
        return self.t_s - (self.t0_s if self.t0_s is not None else np.nan)

    def pair_distances_m(self) -> tuple[np.ndarray, list[tuple[int, int]]]:
        """3-D distance of every pair of rows at every sample, (K, P) [m], and the pairs."""
        n = self.pos_ned_m.shape[1]
        pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
        if not pairs:
            return np.zeros((self.t_s.size, 0)), pairs
        i, j = np.array(pairs).T
        return np.linalg.norm(self.pos_ned_m[:, i] - self.pos_ned_m[:, j], axis=2), pairs


@dataclass
class _TruthRecorder:
    """Collects the fleet's local states at each step; converted to the mission frame at the end."""

    t: list[float] = field(default_factory=list)
    pos: list[np.ndarray] = field(default_factory=list)
    vel: list[np.ndarray] = field(default_factory=list)
    t0: float | None = None

    def __call__(self, fleet: Fleet) -> None:
        self.t.append(fleet.t)
        self.pos.append(fleet.phys.pos_ned_m.copy())  # each row in its own home's NED
        self.vel.append(fleet.phys.vel_ned_m_s.copy())

    def truth(self, fleet: Fleet, runner: FlightRunner) -> Truth:
        origin = runner.origin if runner.origin is not None else fleet.vehicles[0].home
        # why: homes are metres apart, so the local NED frames are parallel: a shift each
        offsets = np.array([geodetic_to_ned(v.home, origin) for v in fleet.vehicles], dtype=float)
        offsets[:, 2] += runner.frame_height_m
        n = len(fleet.vehicles)
        pos = np.array(self.pos).reshape(-1, n, 3) + offsets
        vel = np.array(self.vel).reshape(-1, n, 3)
        return Truth(np.array(self.t), pos, vel, self.t0)


@dataclass
class MemFlight:
    """One in-memory flight: the mission, the stub fleet, the runner and what came out.

    ``events`` are the runner's events.jsonl lines; ``truth`` the stub's true states (None
    unless ``record_truth``).
    """

    mission: Mission
    fleet: Fleet
    runner: FlightRunner
    result: FlightResult
    events: list[dict]
    truth: Truth | None = None

    def true_formation_error_m(self) -> tuple[np.ndarray, np.ndarray]:
        """Mission time (K,) [s] and the law's formation error of the *true* states (K, n) [m]
        (0 for the leader, NaN outside a promoted formation), over the whole recorded
        flight. Needs ``record_truth``, a formation that started, and a vehicle as the fleet
        leader (the error is measured from it)."""
        truth = self.truth
        controller = self.result.controller
        if truth is None or controller is None or truth.t0_s is None or self.mission.leader.virtual:
            raise ValueError("needs record_truth, a started formation and a vehicle leader")
        t = truth.mission_t_s
        # each sample by the law of its epoch, from its leader's true state (after a
        # promotion: the new leader's; NaN for vehicles out of that formation)
        return t, controller.formation_error_m(t, truth.pos_ned_m, truth.vel_ned_m_s)


def fly_in_memory(
    mission_path: Path,
    tmp: Path,
    *,
    mission: Mission | None = None,
    faults: dict[int, LinkFaults] | None = None,
    wind: Wind | dict[int, Wind] | None = None,
    stub_args: tuple[str, ...] = (),
    before_fly: Callable[[FlightRunner, Fleet], None] | None = None,
    at_formation_start: Callable[[FlightRunner, Fleet, float], None] | None = None,
    record_truth: bool = False,
) -> MemFlight:
    """Fly ``mission_path`` (or ``mission``, written for the stub as ``mission_path``).

    ``faults``/``wind`` by system id (``wind`` also from ``--wind`` in ``stub_args``; the
    argument wins); ``at_formation_start(runner, fleet, t0)`` runs as the formation starts
    (``t0``: fleet clock [s] at mission time 0), e.g. to inject faults then. The event log
    goes to ``tmp/events.jsonl``.
    """
    mission = mission or load_mission(mission_path)
    f = mission.flight
    args = build_parser().parse_args(
        [
            "--mission",
            str(mission_path),
            "--autopilot",
            f.autopilot,
            HOME,
            "--warmup",
            f"{f.stub_warmup_s:g}",
            *stub_args,
        ]
    )
    specs = specs_from_args(args)
    if wind is None:
        wind = wind_from_args(args, [s.sysid for s in specs]) or None
    hz = max(50.0, mission.timing.stream_rate_hz, f.telemetry_rate_hz)
    fleet = Fleet(
        f.autopilot,
        specs,
        transport="memory",
        physics_hz=hz,
        faults=faults,
        allow_duplicate_ids=True,
        seed=args.seed,
        wind=wind,
    )
    recorder = _TruthRecorder() if record_truth else None
    fleet.on_step = recorder
    router = FleetRouter()
    link_of = {v.id: router.add_link(fleet.client_link_of_row(r)) for r, v in enumerate(mission.vehicles)}
    assert fleet.clock is not None
    clock = fleet.clock.now

    def idle(deadline_s: float) -> None:
        fleet.advance(max(deadline_s - clock(), fleet.dt_s))

    events_path = tmp / "events.jsonl"
    runner = FlightRunner(mission, router, link_of, clock=clock, idle=idle, events=EventLog(events_path))
    if before_fly is not None:
        before_fly(runner, fleet)
    if at_formation_start is not None or recorder is not None:
        formation = runner.formation

        def formation_with_hook() -> None:
            if recorder is not None:
                recorder.t0 = clock()
            if at_formation_start is not None:
                at_formation_start(runner, fleet, clock())
            formation()

        runner.formation = formation_with_hook  # type: ignore[method-assign]
    result = runner.fly()
    runner.events.close()
    events = [json.loads(line) for line in events_path.read_text().splitlines()]
    truth = recorder.truth(fleet, runner) if recorder is not None else None
    return MemFlight(mission, fleet, runner, result, events, truth)
