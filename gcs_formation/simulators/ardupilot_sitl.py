"""Real ArduCopter SITL, one instance per mission vehicle.

Instance ``i`` (the lowest free ones: ``-I i`` moves the instance's own UDP port 5501+10i)
of vehicle ``k`` runs in ``<out>/sitl/vehicle-k/`` (its ``eeprom.bin``, wiped at start so
no parameter of an earlier run survives; its console in ``arducopter.log``)::

    arducopter --model + --speedup S --defaults copter.parm,gcs-formation.parm -I i --wipe \\
        --sysid SYSID --home LAT,LON,ALT,YAW --serial0 udpclient:127.0.0.1:PORT \\
        --serial1 none|udpclient:127.0.0.1:OBSERVER_PORT --serial2 none

``PORT`` is a UDP port ``fly`` has bound for the vehicle (nothing fixed, so several fleets
and a GCS on 14550 do not meet). ``copter.parm`` is ArduPilot's own SITL default parameter
file (``Tools/autotest/default_params/copter.parm``), looked up next to the binary and in
the ArduPilot tree the binary was built in, or given by ``$GCS_FORMATION_ARDUPILOT_DEFAULTS``.
``gcs-formation.parm`` turns dataflash logging off (``LOG_BACKEND_TYPE 0``).

Facts used (observed on ArduCopter 4.7 SITL): it needs ~40 s of simulated time before its
EKF has an origin and it reports a position; it streams nothing but HEARTBEAT until asked;
it runs at up to S times wall time; it stops on SIGTERM.
"""

from __future__ import annotations

import os
import signal
from pathlib import Path
from typing import Any, cast

from gcs_formation.errors import FormationError
from gcs_formation.geodesy import GeoPoint
from gcs_formation.mavlink.link import Link, UdpLink
from gcs_formation.mission.schema import LinkFaultsConfig, Mission
from gcs_formation.simulators.base import (
    SimulatorRun,
    find_binary,
    mission_origin,
    udp_port_free,
    vehicle_homes,
)
from gcs_formation.simulators.processes import ChildProcess, stop_all
from gcs_formation.simulators.relay import start_relay

BINARY_ENV = "GCS_FORMATION_ARDUPILOT_SITL"
DEFAULTS_ENV = "GCS_FORMATION_ARDUPILOT_DEFAULTS"
#: ArduPilot SITL's default home (CMAC, Canberra): the mission origin when none is given
DEFAULT_ORIGIN = GeoPoint(-35.363261, 149.165230, 584.0)
HOW_TO_BUILD = (
    "build it in an ArduPilot tree with ./waf configure --board sitl && ./waf copter: "
    "build/sitl/bin/arducopter"
)
#: parameters of our own on top of ArduPilot's SITL defaults
EXTRA_PARAMS = {"LOG_BACKEND_TYPE": 0}
MAX_INSTANCES = 250


def find_defaults(binary: Path) -> Path:
    """ArduPilot's ``copter.parm`` for ``binary``.

    Raises:
        FormationError: not found (the message names where it looked).
    """
    given = os.environ.get(DEFAULTS_ENV)
    if given:
        path = Path(given).expanduser()
        if not path.is_file():
            raise FormationError(f"ArduCopter SITL: {DEFAULTS_ENV}={given!r} is not a file")
        return path
    candidates = [binary.parent / "copter.parm"]
    # build/sitl/bin/arducopter in an ArduPilot tree
    candidates += [p / "Tools" / "autotest" / "default_params" / "copter.parm" for p in binary.parents]
    for path in candidates:
        if path.is_file():
            return path
    raise FormationError(
        f"ArduCopter SITL: its default parameters (copter.parm) were not found next to {binary} "
        f"or in the ArduPilot tree above it: set {DEFAULTS_ENV} to "
        "Tools/autotest/default_params/copter.parm"
    )


def free_instances(count: int) -> list[int]:
    """The ``count`` lowest instance numbers whose own ports are free now."""
    found = [i for i in range(MAX_INSTANCES) if udp_port_free(5501 + 10 * i)][:count]
    if len(found) < count:
        raise FormationError(f"ArduCopter SITL: no {count} free instance numbers (UDP 5501+10i busy)")
    return found


def _command_line(
    exe: Path,
    defaults: str,
    speedup: float,
    instance: int,
    sysid: int,
    home: GeoPoint,
    yaw_deg: float,
    serial0_port: int,
    serial1: str,
) -> list[str]:
    return [
        str(exe), "--model", "+", "--speedup", f"{speedup:g}", "--defaults", defaults,
        "-I", str(instance), "--wipe", "--sysid", str(sysid),
        "--home", f"{home.lat_deg:.9f},{home.lon_deg:.9f},{home.alt_m:.3f},{yaw_deg:g}",
        "--serial0", f"udpclient:127.0.0.1:{serial0_port}", "--serial1", serial1, "--serial2", "none",
    ]  # fmt: skip


def _start_instance(vehicle_id: int, args: list[str], root: Path) -> ChildProcess:
    """One ArduCopter SITL process in its own working directory, its output in a log file."""
    workdir = root / f"vehicle-{vehicle_id}"
    child = ChildProcess(
        f"ArduCopter SITL of vehicle {vehicle_id}",
        args,
        workdir,
        workdir / "arducopter.log",
        stop_signal=signal.SIGTERM,
    )
    child.start()
    return child


def start(
    mission: Mission,
    out_dir: Path,
    speedup: float,
    *,
    binary: Path | str | None = None,
    origin: GeoPoint | None = None,
    observer: bool = False,
    link_faults: LinkFaultsConfig | None = None,
    serial0_ports: list[int] | None = None,
) -> SimulatorRun:
    """Start one ArduCopter SITL per mission vehicle, each streaming to a link we bind.

    Args:
        mission: the vehicles (system ids, initial positions and yaw).
        out_dir: working directories go under ``out_dir/sitl``.
        speedup: ArduPilot's ``--speedup``.
        binary: the arducopter binary (default ``$GCS_FORMATION_ARDUPILOT_SITL``).
        origin: the mission origin (default: ``flight.origin``, else ArduPilot's CMAC).
        observer: also give each vehicle a second link (SERIAL1) to a port we bind, for an
            independent observer (``info["observer_ports"]``, :attr:`SimulatorRun.observer_links`).
        link_faults: put a lossy relay (:mod:`.relay`) between each SERIAL0 and our link.
        serial0_ports: send vehicle ``k``'s SERIAL0 to the caller's 127.0.0.1 port
            ``serial0_ports[k]`` (a relay of its own) instead of a link bound here: the run's
            ``links`` are then empty.

    Raises:
        FormationError: no binary, no defaults file, or a process would not start.
    """
    exe = find_binary(binary, BINARY_ENV, "ArduCopter SITL", HOW_TO_BUILD)
    defaults = find_defaults(exe)
    origin = origin or mission_origin(mission) or DEFAULT_ORIGIN
    homes = vehicle_homes(mission, origin)
    root = out_dir / "sitl"
    extra = root / "gcs-formation.parm"
    root.mkdir(parents=True, exist_ok=True)
    extra.write_text("".join(f"{k} {v}\n" for k, v in EXTRA_PARAMS.items()), encoding="ascii")
    links: dict[int, Link] = {}
    observers: dict[int, Link] = {}
    children: list[ChildProcess] = []
    info: dict[str, Any] = {"binary": str(exe), "defaults": str(defaults)}
    try:
        if serial0_ports is None:
            for v in mission.vehicles:
                links[v.id] = UdpLink(("127.0.0.1", 0))
        ours = [cast(UdpLink, link).local_addr[1] for link in links.values()]
        serial0 = ours if serial0_ports is None else list(serial0_ports)
        if len(serial0) != len(mission.vehicles):
            raise FormationError(
                f"ArduCopter SITL: {len(serial0)} SERIAL0 ports for {len(mission.vehicles)} vehicles"
            )
        if link_faults is not None:
            relay, serial0 = start_relay([0] * len(ours), ours, link_faults, root, speedup)
            children.append(relay)
            info["relay"] = {"pid": relay.pid, "vehicle_ports": dict(zip(links, serial0, strict=True))}
        instances = free_instances(len(mission.vehicles))
        for v, inst, port in zip(mission.vehicles, instances, serial0, strict=True):
            serial1 = "none"
            if observer:
                observers[v.id] = UdpLink(("127.0.0.1", 0))
                serial1 = f"udpclient:127.0.0.1:{cast(UdpLink, observers[v.id]).local_addr[1]}"
            args = _command_line(
                exe,
                f"{defaults},{extra}",
                speedup,
                inst,
                v.mavlink_system_id,
                homes[v.id],
                v.initial.yaw_deg,
                port,
                serial1,
            )
            children.append(_start_instance(v.id, args, root))
    except (OSError, FormationError) as exc:
        stop_all(children)
        for link in [*links.values(), *observers.values()]:
            link.close()
        if isinstance(exc, FormationError):
            raise
        raise FormationError(f"ArduCopter SITL: cannot start {exe}: {exc}") from exc
    ids = [v.id for v in mission.vehicles]
    sitls = children[-len(ids) :]
    info.update(
        {
            "pids": {v: c.pid for v, c in zip(ids, sitls, strict=True)},
            "ports": dict(zip(ids, ours or serial0, strict=True)),  # where SERIAL0 lands
            "dirs": {v: str(c.workdir) for v, c in zip(ids, sitls, strict=True)},
        }
    )
    if observer:
        info["observer_ports"] = {v: cast(UdpLink, link).local_addr[1] for v, link in observers.items()}
    return SimulatorRun(
        "ardupilot_sitl", links, children, origin, speedup, info=info, observer_links=observers
    )
