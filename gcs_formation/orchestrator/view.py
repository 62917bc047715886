"""Live terminal view of a flight (rich): per vehicle mode, armed, link age, altitude, formation
error, and its role (leader, follower, or out of the formation with its failsafe)."""

from __future__ import annotations

import math

import numpy as np
from rich.console import Console
from rich.live import Live
from rich.table import Table

from gcs_formation.orchestrator.runner import FlightRunner


class LiveView:
    """A rich ``Live`` table refreshed by the runner's ``on_tick`` callback."""

    def __init__(self, console: Console | None = None) -> None:
        self.console = console or Console(stderr=True)
        self.live = Live(Table(), console=self.console, refresh_per_second=4, transient=False)

    def __enter__(self) -> LiveView:
        self.live.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        self.live.__exit__(None, None, None)

    def __call__(self, runner: FlightRunner) -> None:
        self.live.update(self.table(runner))

    def alert(self, line: str) -> None:
        """Print an event line above the live table (plain text: no rich markup in it)."""
        self.console.print(line, markup=False, highlight=False)

    @staticmethod
    def table(runner: FlightRunner) -> Table:
        now = runner.clock()
        ctrl = runner.controller
        t = ""
        if ctrl is not None and ctrl.t0_s is not None and runner.phase == "formation":
            duration = runner.mission.timing.duration_s
            done = min(max((now - ctrl.t0_s) / duration, 0.0), 1.0)
            bar = "█" * round(30 * done) + "·" * (30 - round(30 * done))
            t = f"  {bar} {100 * done:3.0f} %  t = {now - ctrl.t0_s:6.1f} / {duration:g} s"
            if ctrl.phases is not None:
                t += f"  phase: {ctrl.phases.name}"
        table = Table(title=f"{runner.mission.name}: {runner.phase}{t}")
        for col in (
            "vehicle",
            "autopilot",
            "mode",
            "armed",
            "age (s)",
            "alt (m)",
            "error (m)",
            "role",
        ):
            table.add_column(col, justify="right")
        errors: dict[int, float] = {}
        if ctrl is not None and len(ctrl.recorder) > 0 and runner.phase == "formation":
            obs = runner.observe(now)
            lead_pos, lead_vel, lead_yaw = ctrl.recorder.latest_leader()
            last = ctrl.formation_error_m(
                np.array([ctrl.mission_time_s(now)]),
                obs.pos_ned_m[None],
                obs.vel_ned_m_s[None],
                lead_pos[None],
                lead_vel[None],
                np.array([lead_yaw]),
            )
            errors = {vid: float(last[0, r]) for r, vid in enumerate(runner.ids)}
        for vid in runner.ids:
            s = runner.sessions.get(vid)
            rep = runner.reports[vid]
            if vid in runner.out_of_formation:
                role = f"out ({rep.failsafe})"
            else:
                role = "leader" if vid == runner.leader_id else "follower"
                if rep.failsafe != "ok":
                    role = f"{role} ({rep.failsafe})"
            if s is None:
                table.add_row(str(vid), "-", "-", "-", "-", "-", "-", role)
                continue
            age = now - max(s.local_at_s, s.global_at_s)
            alt = s.altitude_above_home_m()
            err = errors.get(vid)
            table.add_row(
                str(vid),
                rep.autopilot,
                runner.adapters[vid].mode_name(s.custom_mode or 0) if vid in runner.adapters else "?",
                "yes" if s.armed else "no",
                f"{age:.2f}" if math.isfinite(age) else "-",
                f"{alt:.1f}" if alt is not None else "-",
                f"{err:.3f}" if err is not None and math.isfinite(err) else "-",
                role,
            )
        return table
