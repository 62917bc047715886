"""A lossy UDP relay in front of real SITL instances, for ``flight.link_faults``.

Real SITL binaries cannot be given link faults, so ``fly`` starts ``python -m
sitl_stub.relay`` (one process for the fleet) between them and our links: each vehicle
sends to the relay's port for it, the relay applies the loss, latency and jitter and
forwards to the link we bound, and back. Like the embedded stub, the relay is run, never
imported.
"""

from __future__ import annotations

import json
import signal
import sys
import time
from pathlib import Path

from gcs_formation.errors import FormationError
from gcs_formation.mission.schema import LinkFaultsConfig
from gcs_formation.simulators.processes import ChildProcess

START_TIMEOUT_S = 15.0


def start_relay(
    vehicle_ports: list[int], gcs_ports: list[int], faults: LinkFaultsConfig, workdir: Path, speedup: float
) -> tuple[ChildProcess, list[int]]:
    """Start one relay: vehicle ``k`` sends to ``vehicle_ports[k]`` (0: any free port) and
    is relayed to our ``127.0.0.1:gcs_ports[k]``. Returns the process and the vehicle-side
    ports it bound, in order.

    ``faults`` times are simulated seconds, as for the embedded stub: the relay runs on
    wall time, so they are divided by the simulator's ``speedup``.

    Raises:
        FormationError: it did not start or print its ports within START_TIMEOUT_S.
    """
    args = [sys.executable, "-m", "sitl_stub.relay"]
    for vport, gport in zip(vehicle_ports, gcs_ports, strict=True):
        args += ["--pair", f"{vport}:127.0.0.1:{gport}"]
    args += [
        "--loss-up",
        f"{faults.loss_up_p:g}",
        "--loss-down",
        f"{faults.loss_down_p:g}",
        "--latency",
        f"{faults.latency_s / speedup:g}",
        "--jitter",
        f"{faults.jitter_s / speedup:g}",
        "--seed",
        str(faults.seed),
    ]
    child = ChildProcess(
        "the link-fault relay", args, workdir, workdir / "relay.log", stop_signal=signal.SIGTERM
    )
    child.start()
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        for line in child.log_path.read_text(encoding="utf-8", errors="replace").splitlines():
            if line.startswith("RELAY "):
                return child, [int(p) for p in json.loads(line[len("RELAY ") :])["ports"]]
        if child.exit_code() is not None:
            break
        time.sleep(0.02)
    child.stop()
    raise FormationError(f"the link-fault relay did not start: {child.log_tail()} (see {child.log_path})")
