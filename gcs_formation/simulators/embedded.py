"""The bundled SITL stub (``python -m sitl_stub``), one child process for the whole fleet.

We bind one UDP port per vehicle on 127.0.0.1 and start the stub streaming to those ports,
with the mission's vehicles, models and homes, and one simulated clock shared with us
(:mod:`gcs_formation.simclock`). ``gcs_formation`` never imports the stub: it runs it.
"""

from __future__ import annotations

import os
import signal
import sys
import tempfile
from pathlib import Path

from gcs_formation.errors import FormationError, LinkError
from gcs_formation.geodesy import GeoPoint
from gcs_formation.mavlink.link import Link, UdpLink
from gcs_formation.mission.schema import LinkFaultsConfig, Mission
from gcs_formation.simclock import SharedSimClock
from gcs_formation.simulators.base import SimulatorRun, mission_origin
from gcs_formation.simulators.processes import ChildProcess

#: ArduPilot SITL's default home (CMAC, Canberra): the mission origin when none is given
DEFAULT_ORIGIN = GeoPoint(-35.363261, 149.165230, 584.0)


def physics_hz(mission: Mission) -> float:
    """The stub's physics rate: it applies setpoints and emits streams once per physics
    step, so never slower than either."""
    return max(50.0, mission.timing.stream_rate_hz, mission.flight.telemetry_rate_hz)


def link_faults_args(faults: LinkFaultsConfig | None) -> tuple[str, ...]:
    """The stub's options for ``flight.link_faults`` (its times are simulated seconds)."""
    if faults is None:
        return ()
    return (
        "--loss-up",
        f"{faults.loss_up_p:g}",
        "--loss-down",
        f"{faults.loss_down_p:g}",
        "--latency",
        f"{faults.latency_s:g}",
        "--jitter",
        f"{faults.jitter_s:g}",
        "--seed",
        str(faults.seed),
    )


def start(
    mission: Mission,
    mission_path: Path,
    out_dir: Path,
    speedup: float,
    *,
    link_faults: LinkFaultsConfig | None = None,
    extra_args: tuple[str, ...] = (),
) -> SimulatorRun:
    """Start the stub for ``mission`` (origin ``flight.origin`` or CMAC).

    Args:
        link_faults: loss and latency the stub injects on every vehicle's link.
        extra_args: more ``sitl-stub`` options (signing, parameters, other faults).

    Raises:
        FormationError: the stub cannot be started.
    """
    if len({v.mavlink_system_id for v in mission.vehicles}) != len(mission.vehicles):
        raise LinkError(
            "the embedded simulator needs distinct system ids (vehicles[].system_id); "
            "vehicles sharing one are flown on separate links with --connect"
        )
    f = mission.flight
    origin = mission_origin(mission) or DEFAULT_ORIGIN
    links: dict[int, Link] = {}
    ports: list[int] = []
    for vid in mission.vehicle_ids:
        link = UdpLink(("127.0.0.1", 0))
        links[vid] = link
        ports.append(link.local_addr[1])
    fd, name = tempfile.mkstemp(prefix="gcs-formation-clock-")
    os.close(fd)
    clock = SharedSimClock.create(Path(name), speedup)
    args = [
        sys.executable,
        "-m",
        "sitl_stub",
        "--mission",
        str(mission_path.resolve()),
        "--autopilot",
        f.autopilot,
        "--speedup",
        f"{speedup:g}",
        f"--home={origin.lat_deg:.9f},{origin.lon_deg:.9f},{origin.alt_m:.3f}",  # '=': lat may be < 0
        "--gcs",
        ",".join(f"127.0.0.1:{p}" for p in ports),
        # ephemeral vehicle sockets: the PX4 flavour's own 14580+ would let only one embedded
        # PX4 flight run on a machine (we learn each vehicle's address from its datagrams)
        "--vehicle-port",
        "0",
        "--warmup",
        f"{f.stub_warmup_s:g}",
        "--physics-hz",
        f"{physics_hz(mission):g}",
        "--clock-file",
        str(clock.path),
        *link_faults_args(link_faults),
        *extra_args,
    ]
    # the stub stops on SIGTERM and prints its STATS line
    # it outlives a kill -9 of ours, as a real vehicle would: its autopilots' own timeouts
    # then stop the vehicles
    child = ChildProcess(
        "the embedded simulator",
        args,
        Path.cwd(),
        out_dir / "stub.log",
        stop_signal=signal.SIGTERM,
        die_with_parent=False,
    )
    run = SimulatorRun("embedded", links, [child], origin, speedup, shared_clock=clock, info={"ports": ports})

    def remove_clock() -> None:
        run.clock_counters = clock.counters()
        clock.close()
        clock.path.unlink(missing_ok=True)

    run._cleanups.append(remove_clock)
    try:
        child.start()
    except OSError as exc:
        run.stop()
        for vehicle_link in links.values():
            vehicle_link.close()
        raise FormationError(f"cannot start the embedded simulator: {exc}") from exc
    run.info["pid"] = child.pid
    return run
