"""How a stub vehicle flies on its own: holds, climbs, landings, return-to-launch, arming.

:class:`VehicleGuidance` (a layer of :class:`~sitl_stub.vehicle_handlers.SimVehicle` over
:class:`~sitl_stub.vehicle_telemetry.VehicleTelemetry`) writes per-axis guidance (position,
velocity or acceleration targets, local NED about home) into the vehicle's row of
:class:`sitl_stub.physics.FleetPhysics`, and on every :meth:`~VehicleGuidance.tick` (~10 Hz
of simulated time) detects take-off and touch-down, advances the task in progress (takeoff,
land, RTL climb / return / land) and runs the flavour's timers (``_tick_flavour``: GUID_TIMEOUT,
DISARM_DELAY, COM_OF_LOSS_T, COM_DISARM_*). Arming and disarming change its state here.
"""

from __future__ import annotations

import math
from typing import Any

from sitl_stub import physics as ph
from sitl_stub.vehicle_telemetry import VehicleTelemetry


class VehicleGuidance(VehicleTelemetry):
    """Guidance helpers, the periodic tick and its tasks (a layer of SimVehicle)."""

    def _set_axes(
        self, modes: tuple[int, int, int], pos_t: Any = None, vel_t: Any = None, acc_t: Any = None
    ) -> None:
        ph_ = self.phys
        r = self.row
        ph_.axis_mode[r] = modes
        ph_.pos_t_moves[r] = False
        ph_.pos_t[r] = self._pos() if pos_t is None else pos_t
        ph_.vel_t[r] = (0.0, 0.0, 0.0) if vel_t is None else vel_t
        ph_.acc_t[r] = (0.0, 0.0, 0.0) if acc_t is None else acc_t

    def hold(self) -> None:
        """Hold position at the stopping point (position + velocity * tau), keep yaw."""
        r = self.row
        if self.landed:
            self._set_axes((ph.IDLE, ph.IDLE, ph.IDLE))
        else:
            stop = self.phys.pos_ned_m[r] + self.phys.vel_ned_m_s[r] * self.phys.model.tau_s[r]
            self._set_axes((ph.POS, ph.POS, ph.POS), pos_t=stop)
        self.phys.yaw_mode[r] = 0

    def _start_climb(self, alt_m: float, task: str) -> None:
        x, y, _ = self._pos()
        self._set_axes((ph.POS, ph.POS, ph.POS), pos_t=(x, y, -alt_m))
        self.task, self.task_alt_m = task, alt_m
        self.phys.hold_ground[self.row] = False

    def _start_land(self, xy: tuple[float, float] | None = None) -> None:
        x, y = xy if xy is not None else self._pos()[:2]
        self._set_axes((ph.POS, ph.POS, ph.VEL), pos_t=(x, y, 0.0))
        self.task = "land"
        self._update_land_speed()

    def _update_land_speed(self) -> None:
        alt = -self._pos()[2]
        self.phys.vel_t[self.row, 2] = self._land_speed(alt)

    def _land_speed(self, alt_m: float) -> float:
        raise NotImplementedError

    def _start_rtl(self, return_alt_m: float, min_dist_m: float = 0.0) -> None:
        x, y, z = self._pos()
        alt = -z
        if math.hypot(x, y) < min_dist_m:
            return_alt_m = alt
        self._start_climb(max(alt, return_alt_m), "rtl_climb")

    # ------------------------------------------------------------ periodic
    def tick(self, now: float) -> None:
        """Timeouts and task progress; the fleet calls it at ~10 Hz of simulated time."""
        if not self.alive:
            return
        self.now = now
        if self._sig_last is not None:  # refusals held back by the rate limit
            self._report_signing()
        r = self.row
        on_ground = bool(self.phys.on_ground[r])
        z = float(self.phys.pos_ned_m[r, 2])
        if self.landed and z < -0.3:
            self.landed = False
            self.took_off = True
            self.phys.hold_ground[r] = False
        elif not self.landed and on_ground and self.phys.vel_sp[r, 2] >= 0.0:
            self._touchdown(now)
        self._tick_tasks(now)
        self._tick_flavour(now)
        if self.disarm_at is not None and now >= self.disarm_at:
            self.disarm_at = None
            if self.armed and self.landed:
                self._do_disarm()

    def _touchdown(self, now: float) -> None:
        self.landed = True
        self.landed_since = now
        self.phys.hold_ground[self.row] = True
        self._set_axes((ph.IDLE, ph.IDLE, ph.IDLE))
        if self.task == "land":
            self.task = ""
            self._landed_after_land(now)

    def _landed_after_land(self, now: float) -> None:
        raise NotImplementedError

    def _tick_tasks(self, now: float) -> None:
        r = self.row
        x, y, z = self._pos()
        if self.task == "takeoff" and -z >= self.task_alt_m - 0.1:
            self.task = ""
            self._takeoff_complete()
        elif self.task == "rtl_climb" and abs(-z - self.task_alt_m) < 0.5:
            self.task = "rtl_return"
            self._set_axes((ph.POS, ph.POS, ph.POS), pos_t=(0.0, 0.0, z))
        elif (
            self.task == "rtl_return"
            and math.hypot(x, y) < 1.0
            and float(self.phys.vel_ned_m_s[r, 0] ** 2 + self.phys.vel_ned_m_s[r, 1] ** 2) < 0.04
        ):
            self._start_land((0.0, 0.0))
        elif self.task == "land":
            self._update_land_speed()

    def _takeoff_complete(self) -> None:
        """Flavour hook: ArduPilot holds in GUIDED, PX4 switches to Hold."""

    def _tick_flavour(self, now: float) -> None:
        raise NotImplementedError

    def _do_arm(self) -> None:
        self.armed = True
        self.armed_at = self.now
        self.took_off = False
        self.phys.armed[self.row] = True
        self.landed_since = self.now

    def _do_disarm(self) -> None:
        self.armed = False
        self.phys.armed[self.row] = False
        self.task = ""
        self.disarm_at = None
        if self.landed:
            self._set_axes((ph.IDLE, ph.IDLE, ph.IDLE))
            self.phys.hold_ground[self.row] = True
