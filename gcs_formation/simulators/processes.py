"""Child processes of ``fly``: started in their own session, stopped by their pid.

Every simulator instance ``fly`` starts is a :class:`ChildProcess`. It runs in a session of
its own (a Ctrl-C at the terminal reaches ``fly``, which then lands the vehicles, not the
simulators under them), and it is told by the kernel to stop when ``fly`` dies, even by
``kill -9`` (Linux ``PR_SET_PDEATHSIG``): PX4 SITL does not exit with its parent, and a
simulator left running would keep its ports, lock files and CPU.

:meth:`ChildProcess.stop` sends the process its own clean-exit signal (ArduPilot SITL:
SIGTERM; PX4: SIGINT, which also removes its lock file), waits, and kills the group if it
hangs. It never raises: stopping is what runs in ``finally`` blocks.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

_PR_SET_PDEATHSIG = 1


def _die_with_parent(sig: int) -> Callable[[], None] | None:
    """A ``preexec_fn`` asking the kernel to send ``sig`` to the child when we die (Linux)."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(None, use_errno=True)
    except OSError:
        return None

    def preexec() -> None:
        libc.prctl(_PR_SET_PDEATHSIG, sig, 0, 0, 0)

    return preexec


@dataclass
class ChildProcess:
    """One simulator process: what it is, where it runs and logs, how it stops.

    Args:
        name: for messages ("ArduCopter SITL of vehicle 2").
        args: the command line.
        workdir: its working directory (created).
        log_path: its stdout and stderr.
        stop_signal: the signal it exits cleanly on.
        env: its whole environment (None: ours).
        after_stop: called once it has exited (e.g. remove a lock file it may have left).
        die_with_parent: the kernel stops it when we die, even by ``kill -9``.
    """

    name: str
    args: Sequence[str]
    workdir: Path
    log_path: Path
    stop_signal: int = signal.SIGTERM
    env: dict[str, str] | None = None
    after_stop: Callable[[], None] | None = None
    die_with_parent: bool = True
    proc: subprocess.Popen[bytes] | None = field(default=None, init=False)

    def start(self) -> None:
        """Start it (stdin from /dev/null, output to :attr:`log_path`).

        Raises:
            OSError: the program cannot be executed.
        """
        self.workdir.mkdir(parents=True, exist_ok=True)
        with self.log_path.open("wb") as log:
            self.proc = subprocess.Popen(
                list(self.args),
                cwd=self.workdir,
                env=self.env,
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                preexec_fn=_die_with_parent(self.stop_signal) if self.die_with_parent else None,
            )

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid

    def exit_code(self) -> int | None:
        """Its exit code once it has exited, else None."""
        return None if self.proc is None else self.proc.poll()

    def stop(self, grace_s: float = 10.0) -> int | None:
        """Stop it by its pid: its clean-exit signal, then SIGKILL to its process group
        after ``grace_s`` wall seconds. Returns the exit code (None: never started)."""
        proc = self.proc
        if proc is None:
            return None
        if proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(proc.pid, self.stop_signal)
            try:
                proc.wait(timeout=grace_s)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)  # its own session: group id = pid
                with contextlib.suppress(subprocess.TimeoutExpired):
                    proc.wait(timeout=5.0)
        # whatever it started in its session goes with it (PX4 runs its start-up script's
        # commands as client processes)
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(proc.pid, signal.SIGKILL)
        if self.after_stop is not None:
            with contextlib.suppress(OSError):
                self.after_stop()
            self.after_stop = None
        return proc.returncode

    def log_tail(self, lines: int = 5) -> str:
        """The last ``lines`` lines of its log, one string (for error messages)."""
        try:
            text = self.log_path.read_text(encoding="utf-8", errors="replace")
        except OSError:
            return ""
        return " | ".join(line.strip() for line in text.strip().splitlines()[-lines:])


def stop_all(children: Sequence[ChildProcess], grace_s: float = 10.0) -> dict[str, int | None]:
    """Stop every child (signals first to all, so they shut down in parallel); their exit
    codes by name."""
    for child in children:
        proc = child.proc
        if proc is not None and proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(proc.pid, child.stop_signal)
    deadline = time.monotonic() + grace_s
    codes: dict[str, int | None] = {}
    for child in children:
        codes[child.name] = child.stop(max(0.1, deadline - time.monotonic()))
    return codes
