"""Real PX4 SITL with its built-in SIH quadrotor physics, one instance per mission vehicle.

Instance ``i`` (the lowest free: no ``/tmp/px4_lock-i`` and its ports unbound) of vehicle
``k`` runs in ``<out>/sitl/vehicle-k/`` (wiped at start: PX4 keeps its parameters in
``parameters.bson`` there; its console in ``px4.log``)::

    PX4_SYS_AUTOSTART=10040 PX4_SIMULATOR=sihsim PX4_SIM_MODEL=sihsim_quadx HEADLESS=1 \\
    PX4_HOME_LAT=.. PX4_HOME_LON=.. PX4_HOME_ALT=.. [PX4_SIM_SPEED_FACTOR=K] \\
    PX4_PARAM_SDLOG_MODE=-1 px4 -i i -d <build>/etc < /dev/null

``<build>/etc`` is the ``etc`` beside the binary's ``bin`` (``build/px4_sitl_default``).
PX4 sends its offboard/API link to UDP 14540+i: we bind that port for the vehicle before
it starts. System id i + 1 is PX4's own choice; a mission vehicle whose system id differs
is given it with ``PX4_PARAM_MAV_SYS_ID``. Logging is off (``SDLOG_MODE -1``) unless
``PX4_PARAM_SDLOG_MODE`` is set in our environment.

Facts used (observed on PX4 SITL, May 2026 main): it does not exit when its parent dies
(we ask the kernel to send it SIGINT then) and leaves ``/tmp/px4_lock-i`` when killed;
SIGINT ends it cleanly; ``PX4_SIM_SPEED_FACTOR=K`` runs SIH K times faster.
"""

from __future__ import annotations

import os
import shutil
import signal
from collections.abc import Callable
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

BINARY_ENV = "GCS_FORMATION_PX4_SITL"
#: PX4's default SITL home (Zurich): the mission origin when none is given
DEFAULT_ORIGIN = GeoPoint(47.397742, 8.545594, 488.0)
HOW_TO_BUILD = "build it in a PX4-Autopilot tree with make px4_sitl_default: build/px4_sitl_default/bin/px4"
#: PX4 runs 10 instances on their own ports; from the 11th all share 14549
MAX_INSTANCES = 10
SIH_QUAD_AUTOSTART = "10040"


def _ports(i: int) -> tuple[int, ...]:
    """The UDP ports instance ``i`` binds or sends to (px4-rc.mavlink)."""
    return (14540 + i, 14580 + i, 18570 + i, 14280 + i, 13030 + i, 19450 + i)


def _lock_files(i: int) -> list[Path]:
    return [Path(f"/tmp/px4_lock-{i}"), Path(f"/tmp/px4-sock-{i}")]


def free_instances(count: int) -> list[int]:
    """The ``count`` lowest instance numbers with no lock file and their ports free."""
    if count > MAX_INSTANCES:
        raise FormationError(
            f"PX4 SITL: at most {MAX_INSTANCES} instances run on their own ports "
            f"(the mission has {count} vehicles)"
        )
    found = [
        i
        for i in range(MAX_INSTANCES)
        if not _lock_files(i)[0].exists() and all(udp_port_free(p) for p in _ports(i))
    ][:count]
    if len(found) < count:
        raise FormationError(
            f"PX4 SITL: no {count} free instances (another PX4 runs? /tmp/px4_lock-N files, UDP 14540+N busy)"
        )
    return found


def _remove_leftovers(i: int) -> None:
    for path in _lock_files(i):
        path.unlink(missing_ok=True)


def _environment(home: GeoPoint, speedup: float, sysid: int, instance: int) -> dict[str, str]:
    """PX4's start-up environment for one SIH quad instance (ours, plus its settings)."""
    env = dict(os.environ)
    env.update({
        "PX4_SYS_AUTOSTART": SIH_QUAD_AUTOSTART, "PX4_SIMULATOR": "sihsim", "PX4_SIM_MODEL": "sihsim_quadx",
        "HEADLESS": "1", "PX4_HOME_LAT": f"{home.lat_deg:.9f}", "PX4_HOME_LON": f"{home.lon_deg:.9f}",
        "PX4_HOME_ALT": f"{home.alt_m:.3f}",
    })  # fmt: skip
    env.setdefault("PX4_PARAM_SDLOG_MODE", "-1")
    if speedup != 1.0:
        env["PX4_SIM_SPEED_FACTOR"] = f"{speedup:g}"
    if sysid != instance + 1:
        env["PX4_PARAM_MAV_SYS_ID"] = str(sysid)
    return env


def start(
    mission: Mission,
    out_dir: Path,
    speedup: float,
    *,
    binary: Path | str | None = None,
    origin: GeoPoint | None = None,
    link_faults: LinkFaultsConfig | None = None,
) -> SimulatorRun:
    """Start one PX4 SIH SITL per mission vehicle, each streaming to a link we bind.

    Args:
        mission: the vehicles (system ids, initial positions).
        out_dir: working directories go under ``out_dir/sitl``.
        speedup: ``PX4_SIM_SPEED_FACTOR``.
        binary: the px4 binary (default ``$GCS_FORMATION_PX4_SITL``).
        origin: the mission origin (default: ``flight.origin``, else PX4's Zurich home).
        link_faults: put a lossy relay (:mod:`.relay`) on 14540+i in front of our link.

    Raises:
        FormationError: no binary or no ``etc`` beside it, no free instance, or a process
            would not start.
    """
    exe = find_binary(binary, BINARY_ENV, "PX4 SITL", HOW_TO_BUILD)
    etc = exe.parent.parent / "etc"
    if not (etc / "init.d-posix" / "rcS").is_file():
        raise FormationError(
            f"PX4 SITL: {etc} is not PX4's etc directory (no init.d-posix/rcS); "
            "the binary must be bin/px4 of a px4_sitl build"
        )
    origin = origin or mission_origin(mission) or DEFAULT_ORIGIN
    homes = vehicle_homes(mission, origin)
    root = out_dir / "sitl"
    root.mkdir(parents=True, exist_ok=True)
    links: dict[int, Link] = {}
    children: list[ChildProcess] = []
    info: dict[str, Any] = {"binary": str(exe)}
    try:
        instances = free_instances(len(mission.vehicles))
        api_ports = [14540 + i for i in instances]  # where PX4 sends its offboard/API link
        for v, port in zip(mission.vehicles, api_ports, strict=True):
            links[v.id] = UdpLink(("127.0.0.1", 0 if link_faults else port))
        if link_faults is not None:
            ours = [cast(UdpLink, link).local_addr[1] for link in links.values()]
            relay, _ = start_relay(api_ports, ours, link_faults, root, speedup)
            children.append(relay)
            info["relay"] = {"pid": relay.pid, "vehicle_ports": dict(zip(links, api_ports, strict=True))}
        for v, inst in zip(mission.vehicles, instances, strict=True):
            workdir = root / f"vehicle-{v.id}"
            shutil.rmtree(workdir, ignore_errors=True)  # no parameters.bson of an earlier run
            child = ChildProcess(
                f"PX4 SITL of vehicle {v.id}",
                [str(exe), "-i", str(inst), "-d", str(etc)],
                workdir,
                workdir / "px4.log",
                stop_signal=signal.SIGINT,
                env=_environment(homes[v.id], speedup, v.mavlink_system_id, inst),
                after_stop=cast("Callable[[], None]", lambda i=inst: _remove_leftovers(i)),
            )
            children.append(child)
            child.start()
    except (OSError, FormationError) as exc:
        stop_all(children)
        for link in links.values():
            link.close()
        if isinstance(exc, FormationError):
            raise
        raise FormationError(f"PX4 SITL: cannot start {exe}: {exc}") from exc
    sitls = children[-len(links) :]
    info.update(
        {
            "instances": dict(zip(links, instances, strict=True)),
            "pids": {v: c.pid for v, c in zip(links, sitls, strict=True)},
            "ports": {v: cast(UdpLink, link).local_addr[1] for v, link in links.items()},
            "dirs": {v: str(c.workdir) for v, c in zip(links, sitls, strict=True)},
        }
    )
    return SimulatorRun("px4_sitl", links, children, origin, speedup, info=info)
