"""Interop: MAVProxy (from PyPI, installed with --no-deps; this test installs nothing)
connects non-interactively to the stub and shows the vehicle's mode and arming state."""

from __future__ import annotations

import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from gcs_formation.mavlink.link import UdpLink
from sitl_stub.client import GcsClient
from sitl_stub.launch import StubProcess, free_udp_port

pytestmark = pytest.mark.network


def _mavproxy() -> list[str]:
    exe = shutil.which("mavproxy.py") or str(Path(sys.executable).with_name("mavproxy.py"))
    try:
        import MAVProxy  # noqa: F401
    except ImportError:
        pytest.skip(
            "MAVProxy is not installed (pip install --no-deps mavproxy pyserial "
            "pynmeagps defusedxml); it is kept out of the dependencies"
        )
    if not Path(exe).exists():
        pytest.skip("MAVProxy module found but no mavproxy.py script")
    return [sys.executable, exe]


def test_mavproxy_shows_mode_and_arming(tmp_path):
    cmd = _mavproxy()
    port = free_udp_port()
    stub = StubProcess(["--vehicles", "1", "--gcs", f"127.0.0.1:{port}", "--warmup", "1", "--speedup", "2"])
    proc = subprocess.Popen(
        [*cmd, f"--master=udpin:127.0.0.1:{port}", "--non-interactive", f"--state-basedir={tmp_path}"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        text=True,
    )
    lines: list[str] = []

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)

    threading.Thread(target=read, daemon=True).start()

    def wait_for(text: str, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if any(text in ln for ln in lines):
                return
            time.sleep(0.05)
        raise AssertionError(f"MAVProxy never printed {text!r}: {''.join(lines)[-2000:]}")

    link = UdpLink()
    try:
        wait_for("Detected vehicle 1:1", 30)
        wait_for("Mode STABILIZE", 15)
        # a second GCS (ours) changes the vehicle's state; MAVProxy must show it
        gcs = GcsClient(link, 1, addr=stub.vehicle_addr(1))
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and not any("ARMED" in ln for ln in lines):
            gcs.command(176, 1, 4)
            gcs.command(400, 1)
            time.sleep(0.3)
        wait_for("Mode GUIDED", 10)
        wait_for("ARMED", 10)
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
        link.close()
        assert stub.stop() == 0
