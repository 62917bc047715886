"""Running ``gcs-formation fly`` as a subprocess in tests: commands, polling its files,
stopping its orphaned stub. Every wait has a deadline."""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest


def fly_command(*args: str) -> list[str]:
    """``gcs-formation ARGS`` from this venv (the console script, else the module)."""
    script = shutil.which("gcs-formation", path=str(Path(sys.executable).parent))
    return [script, *args] if script else [sys.executable, "-m", "gcs_formation.cli", *args]


def read_events(path: Path) -> list[dict[str, Any]]:
    """Every whole line of events.jsonl, parsed (a line still being written is left out
    while the writer runs; after the kill the test asserts there is none)."""
    if not path.exists():
        return []
    text = path.read_text(encoding="utf-8")
    return [json.loads(line) for line in text[: text.rfind("\n") + 1].splitlines()]


def first_event(path: Path, name: str) -> dict[str, Any] | None:
    """The first ``name`` record of events.jsonl so far (None: not yet)."""
    return next((e for e in read_events(path) if e["event"] == name), None)


def start_quick_start(tmp_path: Path, root: Path, *extra: str) -> tuple[subprocess.Popen[bytes], Path]:
    """The README quick start as a user types it (plus ``extra`` options), in its own
    process group (so a test can kill the whole of it), writing into ``tmp_path/out`` and
    its console into ``fly.log``."""
    out = tmp_path / "out"
    with (tmp_path / "fly.log").open("wb") as log:
        proc = subprocess.Popen(
            fly_command("fly", "missions/diamond.yaml", "--out", str(out), "--quiet", *extra),
            cwd=root,
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )
    return proc, out


def end_fly(proc: subprocess.Popen[bytes], out: Path, sim: dict[str, Any] | None) -> None:
    """Kill ``fly`` if it still runs, then its stub if it was orphaned (``sim``: its
    ``simulator_started`` record, looked up in ``out`` if the test never saw it)."""
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    stop_stub(sim or first_event(out / "events.jsonl", "simulator_started"))


def last_csv_time_s(path: Path) -> float:
    """Mission time of the newest whole row of timeseries.csv [s] (-inf: none yet)."""
    if not path.exists():
        return -math.inf
    with path.open("rb") as f:  # the tail only: a poll loop reads this hundreds of times
        size = f.seek(0, os.SEEK_END)
        f.seek(max(0, size - 8192))
        text = f.read().decode("utf-8", errors="replace")
    lines = text[: text.rfind("\n") + 1].splitlines()
    rows = lines[1:]  # the header, or a line the seek cut
    return float(rows[-1].split(",")[0]) if rows else -math.inf


def wait_for(
    what: str,
    predicate: Any,
    timeout_s: float,
    proc: subprocess.Popen[bytes] | None = None,
    poll_s: float = 0.05,
) -> Any:
    """Poll ``predicate()`` until it is truthy (returned) or ``timeout_s`` passes (fail)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        if proc is not None and proc.poll() is not None:
            pytest.fail(f"fly exited with {proc.returncode} while waiting for {what}")
        time.sleep(poll_s)
    pytest.fail(f"{what}: not seen within {timeout_s:g} s")


def process_gone(pid: int) -> bool:
    """True once ``pid`` has exited (a zombie counts: nobody of ours reaps an orphan)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return True
    return "\nState:\tZ" in status


def is_our_stub(pid: int, ports: list[int]) -> bool:
    """Is ``pid`` still the stub this flight started (streaming to its ports), not a
    recycled pid?"""
    try:
        args = Path(f"/proc/{pid}/cmdline").read_bytes().decode().split("\0")
    except (FileNotFoundError, ProcessLookupError):
        return False
    gcs = ",".join(f"127.0.0.1:{p}" for p in ports)
    return "sitl_stub" in args and gcs in args and not process_gone(pid)


def stop_stub(started: dict[str, Any] | None) -> None:
    """Stop the stub of a ``simulator_started`` event: SIGTERM (it prints its STATS line
    and exits), SIGKILL if it does not."""
    if started is None or not is_our_stub(int(started["pid"]), started["ports"]):
        return
    pid = int(started["pid"])
    for sig in (signal.SIGTERM, signal.SIGKILL):
        with contextlib.suppress(ProcessLookupError):
            os.killpg(pid, sig)  # its own session: its group id is its pid
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and not process_gone(pid):
            time.sleep(0.05)
        if process_gone(pid):
            return
