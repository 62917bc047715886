"""Start ``sitl-stub`` as a child process and read its port map (for tests and tools)."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence

BASE_PORT_ENV = "SITL_STUB_TEST_BASE_PORT"
_port_lock = threading.Lock()
_next_port: int | None = None


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port free on ``host`` now.

    With ``$SITL_STUB_TEST_BASE_PORT`` set, ports are handed out upward from it (skipping
    busy ones) so parallel suites can be kept apart; otherwise the kernel picks one.
    """
    global _next_port
    base = os.environ.get(BASE_PORT_ENV)
    if base is None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind((host, 0))
            return int(s.getsockname()[1])
    with _port_lock:
        if _next_port is None:
            _next_port = int(base)
        while True:
            port = _next_port
            _next_port += 1
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                try:
                    s.bind((host, port))
                except OSError:
                    continue
            return port


class StubProcess:
    """A running ``python -m sitl_stub``; :attr:`port_map` is its PORTMAP line."""

    def __init__(self, args: Sequence[str], timeout_s: float = 20.0) -> None:
        self.args = list(args)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sitl_stub", *self.args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.lines: list[str] = []
        self.port_map: list[dict[str, object]] = []
        deadline = time.monotonic() + timeout_s
        assert self.proc.stdout is not None
        while time.monotonic() < deadline:
            line = self.proc.stdout.readline()
            if not line:
                break
            self.lines.append(line.rstrip("\n"))
            if line.startswith("PORTMAP "):
                self.port_map = json.loads(line[len("PORTMAP ") :])
                break
        if not self.port_map:
            self.stop()
            err = self.proc.stderr.read() if self.proc.stderr else ""
            raise RuntimeError(f"sitl-stub did not start: {self.lines} {err}")
        # keep draining stdout so the child never blocks on a full pipe
        self._reader = threading.Thread(target=self._drain, daemon=True)
        self._reader.start()

    def _drain(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def vehicle_addr(self, sysid: int) -> tuple[str, int]:
        for row in self.port_map:
            if row["sysid"] == sysid:
                host, _, port = str(row["vehicle"]).rpartition(":")
                return host, int(port)
        raise KeyError(sysid)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout_s: float = 10.0) -> int:
        """SIGTERM, wait, SIGKILL if needed; returns the exit code."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout_s)
        return int(self.proc.returncode)

    def __enter__(self) -> StubProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
