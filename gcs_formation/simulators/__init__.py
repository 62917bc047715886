"""Simulators ``fly`` can start under a mission, chosen by ``flight.simulator``:

* ``embedded``: the bundled pure-Python SITL stub (:mod:`.embedded`);
* ``ardupilot_sitl``: real ArduCopter SITL binaries, one per vehicle (:mod:`.ardupilot_sitl`);
* ``px4_sitl``: real PX4 SITL with SIH physics, one per vehicle (:mod:`.px4_sitl`);
* ``none``: nothing is started; ``--connect`` / ``flight.connections`` name the vehicles.

Each returns a :class:`~gcs_formation.simulators.base.SimulatorRun` whose links ``fly``
flies like any other; every process is stopped by its pid when the flight ends, however it
ends.
"""

from __future__ import annotations

from pathlib import Path

from gcs_formation.errors import FormationError
from gcs_formation.mission.schema import LinkFaultsConfig, Mission
from gcs_formation.simulators import ardupilot_sitl, embedded, px4_sitl
from gcs_formation.simulators.base import SimulatorRun

__all__ = ["SIMULATORS", "SimulatorRun", "start_simulator"]

SIMULATORS = ("embedded", "ardupilot_sitl", "px4_sitl", "none")


def start_simulator(
    kind: str,
    mission: Mission,
    mission_path: Path,
    out_dir: Path,
    speedup: float,
    *,
    binary: Path | str | None = None,
    stub_args: tuple[str, ...] = (),
    link_faults: LinkFaultsConfig | None = None,
) -> SimulatorRun:
    """Start simulator ``kind`` for ``mission`` (see the module docstring).

    Raises:
        FormationError: unknown kind, missing binary, or a process would not start.
    """
    if kind == "embedded":
        return embedded.start(
            mission, mission_path, out_dir, speedup, link_faults=link_faults, extra_args=stub_args
        )
    if kind == "ardupilot_sitl":
        return ardupilot_sitl.start(mission, out_dir, speedup, binary=binary, link_faults=link_faults)
    if kind == "px4_sitl":
        return px4_sitl.start(mission, out_dir, speedup, binary=binary, link_faults=link_faults)
    raise FormationError(f"unknown simulator {kind!r} (one of {', '.join(SIMULATORS[:-1])})")
