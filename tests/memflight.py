"""Fly a mission in-process: FlightRunner against sitl_stub's Fleet over in-memory links.

Deterministic and fast (no sockets, no wall clock): the runner's clock is the fleet's
manual clock, and "waiting" advances the simulated fleet to the deadline. The bytes are
real MAVLink frames, through the same router, sessions and fast path as ``fly``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from gcs_formation.logs import EventLog
from gcs_formation.mavlink.router import FleetRouter
from gcs_formation.mission.loader import load_mission
from gcs_formation.mission.schema import Mission
from gcs_formation.orchestrator.runner import FlightResult, FlightRunner
from sitl_stub.__main__ import build_parser, specs_from_args
from sitl_stub.faults import LinkFaults
from sitl_stub.fleet import Fleet

HOME = "--home=-35.363261,149.165230,584.0"


@dataclass
class MemFlight:
    mission: Mission
    fleet: Fleet
    runner: FlightRunner
    result: FlightResult
    events: list[dict]


def fly_in_memory(
    mission_path: Path,
    tmp: Path,
    *,
    mission: Mission | None = None,
    faults: dict[int, LinkFaults] | None = None,
    stub_args: tuple[str, ...] = (),
    before_fly: Callable[[FlightRunner, Fleet], None] | None = None,
    at_formation_start: Callable[[FlightRunner, Fleet, float], None] | None = None,
) -> MemFlight:
    """Fly ``mission_path`` (or ``mission``, written for the stub as ``mission_path``)."""
    import json

    mission = mission or load_mission(mission_path)
    f = mission.flight
    args = build_parser().parse_args(
        ["--mission", str(mission_path), "--autopilot", f.autopilot, HOME, "--warmup", f"{f.stub_warmup_s:g}",
         *stub_args]
    )
    specs = specs_from_args(args)
    hz = max(50.0, mission.timing.stream_rate_hz, f.telemetry_rate_hz)
    fleet = Fleet(f.autopilot, specs, transport="memory", physics_hz=hz, faults=faults,
                  allow_duplicate_ids=True)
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
    if at_formation_start is not None:
        formation = runner.formation

        def formation_with_hook() -> None:
            at_formation_start(runner, fleet, clock())
            formation()

        runner.formation = formation_with_hook  # type: ignore[method-assign]
    result = runner.fly()
    runner.events.close()
    events = [json.loads(line) for line in events_path.read_text().splitlines()]
    return MemFlight(mission, fleet, runner, result, events)
