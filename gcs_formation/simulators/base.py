"""What every simulator backend gives ``fly``: bound links, child processes, an origin.

A backend (:mod:`~gcs_formation.simulators.embedded`, :mod:`~gcs_formation.simulators.
ardupilot_sitl`, :mod:`~gcs_formation.simulators.px4_sitl`) starts one simulated vehicle
per mission vehicle, standing where the mission puts it (its home is the mission's initial
North/East about the origin, on the origin's ground), and hands back a
:class:`SimulatorRun`: one link per vehicle, already bound on 127.0.0.1, that the vehicle
streams to. ``fly`` flies those links exactly as it flies ``--connect`` links.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import socket
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gcs_formation.errors import FormationError
from gcs_formation.geodesy import GeoPoint, ned_to_geodetic
from gcs_formation.mavlink.link import Link
from gcs_formation.mission.schema import Mission
from gcs_formation.simclock import SharedSimClock
from gcs_formation.simulators.processes import ChildProcess, stop_all


@dataclass
class SimulatorRun:
    """A running simulated fleet.

    Attributes:
        kind: ``embedded``, ``ardupilot_sitl`` or ``px4_sitl``.
        links: vehicle id -> the link it streams to (ours, bound, open).
        children: the processes behind them.
        origin: the mission frame's geodetic origin the homes were placed about.
        speedup: simulated seconds per wall second asked of the simulator.
        shared_clock: the embedded stub's shared simulated clock (None for real SITL).
        info: what the event log records of it (pids, ports, working directories).
    """

    kind: str
    links: dict[int, Link]
    children: list[ChildProcess]
    origin: GeoPoint
    speedup: float
    shared_clock: SharedSimClock | None = None
    info: dict[str, Any] = field(default_factory=dict)
    #: vehicle id -> a second, independent link of the vehicle (when asked for)
    observer_links: dict[int, Link] = field(default_factory=dict)
    #: the shared clock's holds and slips, read when the simulator stopped
    clock_counters: dict[str, float] | None = None
    _cleanups: list[Callable[[], None]] = field(default_factory=list)

    def check_alive(self) -> None:
        """Raises FormationError if a simulator process has exited."""
        for child in self.children:
            code = child.exit_code()
            if code is not None:
                tail = child.log_tail()
                raise FormationError(
                    f"{child.name} exited with code {code} (see {child.log_path}"
                    + (f"; it said: {tail}" if tail else "")
                    + ")"
                )

    def stop(self) -> dict[str, int | None]:
        """Stop every process by its pid and remove temporary files; the exit codes.
        Idempotent; never raises. The links stay open (``fly`` closes them)."""
        codes = stop_all(self.children)
        for cleanup in self._cleanups:
            with contextlib.suppress(OSError):
                cleanup()
        self._cleanups.clear()
        return codes


def mission_origin(mission: Mission) -> GeoPoint | None:
    """``flight.origin`` as a GeoPoint (None: not given)."""
    o = mission.flight.origin
    return None if o is None else GeoPoint(o.lat_deg, o.lon_deg, o.alt_amsl_m)


def vehicle_homes(mission: Mission, origin: GeoPoint) -> dict[int, GeoPoint]:
    """Each vehicle's home: its initial North/East [m] about ``origin``, on its ground."""
    homes = {}
    for v in mission.vehicles:
        p = ned_to_geodetic((v.initial.position_ned_m[0], v.initial.position_ned_m[1], 0.0), origin)
        homes[v.id] = GeoPoint(p.lat_deg, p.lon_deg, origin.alt_m)  # the ground, not the tangent plane
    return homes


def udp_port_free(port: int, host: str = "127.0.0.1") -> bool:
    """Can ``port`` be bound on ``host`` now? (A probe: the socket is closed at once.)"""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def find_binary(given: Path | str | None, env_var: str, what: str, how_to_build: str) -> Path:
    """The simulator binary: ``given`` (``--sitl-binary``), else ``$env_var``.

    Raises:
        FormationError: neither names an executable file (the message says how to give one).
    """
    source = "--sitl-binary"
    if given is None:
        given, source = os.environ.get(env_var) or None, env_var
    if given is None:
        raise FormationError(
            f"{what}: no binary given: pass --sitl-binary PATH or set {env_var} ({how_to_build})"
        )
    path = Path(given).expanduser()
    if path.is_dir() or not os.access(path, os.X_OK):
        found = shutil.which(str(path)) if not path.is_dir() else None
        if found is None:
            raise FormationError(f"{what}: {source} {str(given)!r} is not an executable file")
        path = Path(found)
    return path.resolve()
