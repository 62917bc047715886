"""What a stub vehicle tells: its message streams and the messages they carry.

:class:`VehicleTelemetry` (a layer of :class:`~sitl_stub.vehicle_handlers.SimVehicle` over
:class:`~sitl_stub.vehicle_core.VehicleCore`) keeps the per-message stream intervals
(SET_MESSAGE_INTERVAL, legacy REQUEST_DATA_STREAM groups; the fleet schedules them), answers
the stream commands (GET_MESSAGE_INTERVAL, REQUEST_MESSAGE and its legacy forms), and builds
every message it sends from the true state of its physics row: HEARTBEAT, SYS_STATUS,
SYSTEM_TIME, GPS_RAW_INT, ATTITUDE, LOCAL_POSITION_NED, GLOBAL_POSITION_INT (positions with
``SIM_POS_NOISE``), VFR_HUD, HOME_POSITION, EXTENDED_SYS_STATE, EKF_STATUS_REPORT and
AUTOPILOT_VERSION. Frames: local NED about the vehicle's home; geodetic around that home.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from gcs_formation.autopilots.mavlink_ids import MAV_CMD_REQUEST_MESSAGE as CMD_REQUEST_MESSAGE
from gcs_formation.autopilots.mavlink_ids import MAV_CMD_SET_MESSAGE_INTERVAL as CMD_SET_MESSAGE_INTERVAL
from gcs_formation.autopilots.mavlink_ids import MSG_EXTENDED_SYS_STATE as ID_EXTENDED_SYS_STATE
from gcs_formation.autopilots.mavlink_ids import MSG_GLOBAL_POSITION_INT as ID_GLOBAL_POSITION_INT
from gcs_formation.autopilots.mavlink_ids import MSG_GPS_RAW_INT as ID_GPS_RAW_INT
from gcs_formation.autopilots.mavlink_ids import MSG_HOME_POSITION as ID_HOME_POSITION
from gcs_formation.autopilots.mavlink_ids import MSG_LOCAL_POSITION_NED as ID_LOCAL_POSITION_NED
from gcs_formation.autopilots.mavlink_ids import MSG_SYS_STATUS as ID_SYS_STATUS
from gcs_formation.geodesy import ned_to_geodetic
from sitl_stub.vehicle_core import VehicleCore
from sitl_stub.wire import (
    _C,
    _GPS_BIT,
    _SENSORS,
    CMD_GET_HOME_POSITION,
    CMD_GET_MESSAGE_INTERVAL,
    CMD_REQUEST_AUTOPILOT_CAPABILITIES,
    EKF_CONST_POS_MODE,
    EKF_READY_FLAGS,
    ID_ATTITUDE,
    ID_AUTOPILOT_VERSION,
    ID_EKF_STATUS_REPORT,
    ID_HEARTBEAT,
    ID_SYSTEM_TIME,
    ID_VFR_HUD,
    LANDED_IN_AIR,
    LANDED_LANDING,
    LANDED_ON_GROUND,
    LANDED_TAKEOFF,
    MAV_STATE_ACTIVE,
    MAV_STATE_CRITICAL,
    MAV_STATE_STANDBY,
    MAV_TYPE_QUADROTOR,
    PREARM_BIT,
    RESULT_ACCEPTED,
    RESULT_DENIED,
    RESULT_FAILED,
    RESULT_UNSUPPORTED,
    _finite,
)

#: the commands :meth:`VehicleTelemetry._stream_command` answers
STREAM_COMMANDS = frozenset(
    {
        CMD_SET_MESSAGE_INTERVAL,
        CMD_GET_MESSAGE_INTERVAL,
        CMD_REQUEST_MESSAGE,
        CMD_REQUEST_AUTOPILOT_CAPABILITIES,
        CMD_GET_HOME_POSITION,
    }
)
#: the messages SET_MESSAGE_INTERVAL may stream (the ones the builders below produce)
STREAMABLE = frozenset(
    {
        ID_HEARTBEAT,
        ID_SYS_STATUS,
        ID_SYSTEM_TIME,
        ID_GPS_RAW_INT,
        ID_ATTITUDE,
        ID_LOCAL_POSITION_NED,
        ID_GLOBAL_POSITION_INT,
        ID_VFR_HUD,
        ID_HOME_POSITION,
        ID_EXTENDED_SYS_STATE,
        ID_EKF_STATUS_REPORT,
    }
)


class VehicleTelemetry(VehicleCore):
    """Stream intervals, stream commands and message builders (a layer of SimVehicle)."""

    # ------------------------------------------------------------ stream intervals
    def _on_request_data_stream(self, msg: Any) -> None:
        """Legacy stream groups; PX4 does not implement it (overridden there)."""
        groups = {
            2: (ID_SYS_STATUS, ID_GPS_RAW_INT),  # EXTENDED_STATUS
            6: (ID_GLOBAL_POSITION_INT, ID_LOCAL_POSITION_NED),  # POSITION
            10: (ID_ATTITUDE,),  # EXTRA1
            11: (ID_VFR_HUD,),  # EXTRA2
            12: (ID_EKF_STATUS_REPORT, ID_SYSTEM_TIME, ID_EXTENDED_SYS_STATE),  # EXTRA3
        }
        ids = (
            [i for g in groups.values() for i in g]
            if msg.req_stream_id == 0
            else list(groups.get(msg.req_stream_id, ()))
        )
        rate = msg.req_message_rate
        for mid in ids:
            self._set_interval(mid, 1.0 / rate if (msg.start_stop and rate > 0) else 0.0)

    def _set_interval(self, msg_id: int, interval_s: float) -> None:
        if interval_s <= 0:
            self.intervals.pop(msg_id, None)
        else:
            self.intervals[msg_id] = max(interval_s, 0.001)
        if self.on_interval_change is not None:
            self.on_interval_change(self, msg_id)

    # ------------------------------------------------------------ stream commands
    def _stream_command(self, cmd: int, p: tuple[float, ...], src: Any) -> None:
        """SET_MESSAGE_INTERVAL, GET_MESSAGE_INTERVAL, REQUEST_MESSAGE and its legacy forms
        (REQUEST_AUTOPILOT_CAPABILITIES, GET_HOME_POSITION): ACK, then any message asked for."""
        if cmd == CMD_SET_MESSAGE_INTERVAL:
            mid, us = p[0], p[1]
            if not _finite(mid, us) or int(mid) not in STREAMABLE:
                self.ack(cmd, RESULT_UNSUPPORTED if _finite(mid) else RESULT_DENIED, src)
                return
            mid = int(mid)
            if us < 0:
                self._set_interval(mid, 0.0)
            elif us == 0:
                self._set_interval(mid, self.DEFAULT_INTERVALS.get(mid, 0.0))
            else:
                self._set_interval(mid, us / 1e6)
            self.ack(cmd, RESULT_ACCEPTED, src)
        elif cmd == CMD_GET_MESSAGE_INTERVAL:
            if not _finite(p[0]):
                self.ack(cmd, RESULT_DENIED, src)
                return
            iv = self.intervals.get(int(p[0]))
            self.ack(cmd, RESULT_ACCEPTED, src)
            self.send_msg(_C["MESSAGE_INTERVAL"](int(p[0]) & 0xFFFF, -1 if iv is None else int(iv * 1e6)))
        else:  # REQUEST_MESSAGE, REQUEST_AUTOPILOT_CAPABILITIES, GET_HOME_POSITION
            mid = {
                CMD_REQUEST_AUTOPILOT_CAPABILITIES: ID_AUTOPILOT_VERSION,
                CMD_GET_HOME_POSITION: ID_HOME_POSITION,
            }.get(cmd, p[0])
            if not _finite(mid):
                self.ack(cmd, RESULT_DENIED, src)
                return
            msg = self.build(int(mid))
            if msg is None:
                self.ack(cmd, self._unsupported_result(), src)
                return
            self.ack(cmd, RESULT_ACCEPTED, src)
            self.send_msg(msg)

    def _unsupported_result(self) -> int:
        return RESULT_FAILED

    # ------------------------------------------------------------ telemetry
    def time_boot_ms(self) -> int:
        return int(self.now * 1000) & 0xFFFFFFFF

    def _noisy_pos(self) -> tuple[float, float, float]:
        x, y, z = self._pos()
        sigma = self._pos_noise_m
        if sigma > 0:
            g = self.rng.gauss
            return x + g(0, sigma), y + g(0, sigma), z + g(0, sigma)
        return x, y, z

    def system_status(self) -> int:
        if self.failsafe:
            return MAV_STATE_CRITICAL
        return MAV_STATE_ACTIVE if self.armed else MAV_STATE_STANDBY

    def landed_state(self) -> int:
        if self.landed:
            return LANDED_ON_GROUND
        if self.task == "takeoff":
            return LANDED_TAKEOFF
        if self.task == "land":
            return LANDED_LANDING
        return LANDED_IN_AIR

    def build(self, msg_id: int) -> Any | None:
        """The message ``msg_id`` as of now, or None if we do not produce it (yet)."""
        builder = _BUILDERS.get(msg_id)
        return None if builder is None else builder(self)

    def _b_heartbeat(self) -> Any:
        return _C["HEARTBEAT"](
            MAV_TYPE_QUADROTOR, self.AUTOPILOT, self.base_mode(), self.custom_mode(), self.system_status(), 3
        )

    def sensor_bits(self) -> tuple[int, int, int]:
        """SYS_STATUS (present, enabled, health) sensor bits."""
        health = _SENSORS & ~(0 if self.gps_fix else _GPS_BIT)
        prearm = PREARM_BIT if self.ready else 0
        return _SENSORS | PREARM_BIT, _SENSORS | PREARM_BIT, health | prearm

    def _b_sys_status(self) -> Any:
        return _C["SYS_STATUS"](*self.sensor_bits(), 150, 12600, 120, 95, 0, 0, 0, 0, 0, 0)

    def _b_system_time(self) -> Any:
        return _C["SYSTEM_TIME"](int((self.wall_epoch_s + self.now) * 1e6), self.time_boot_ms())

    def _b_extended_sys_state(self) -> Any:
        return _C["EXTENDED_SYS_STATE"](0, self.landed_state())

    def _b_attitude(self) -> Any:
        r = self.row
        yaw = float(self.phys.yaw_rad[r])
        a = self.phys.accel_ned[r]
        c, s = math.cos(yaw), math.sin(yaw)
        fwd, right = c * a[0] + s * a[1], -s * a[0] + c * a[1]
        rate = self.phys.yaw_rate_t[r] if self.phys.yaw_mode[r] == 2 else 0.0
        return _C["ATTITUDE"](
            self.time_boot_ms(),
            math.atan2(right, 9.80665),
            -math.atan2(fwd, 9.80665),
            yaw,
            0.0,
            0.0,
            float(rate),
        )

    def _b_ekf_status_report(self) -> Any:
        flags = EKF_READY_FLAGS if self.ready else (1 | EKF_CONST_POS_MODE)
        var = 0.02 if self.ready else 0.8
        return _C["EKF_STATUS_REPORT"](flags, var, var, var, var, 0.0)

    def _estimate(self) -> tuple[float, float, float, float, float, float]:
        """Position (noisy) and velocity as the EKF reports them, local NED."""
        x, y, z = self._noisy_pos()
        vn, ve, vd = self.phys.vel_ned_m_s[self.row].tolist()
        return x, y, z, vn, ve, vd

    def _b_local_position_ned(self) -> Any | None:
        if not self.gps_fix:
            return None  # no origin yet: no position
        return _C["LOCAL_POSITION_NED"](self.time_boot_ms(), *self._estimate())

    def _b_global_position_int(self) -> Any | None:
        if not self.gps_fix:
            return None
        x, y, z, vn, ve, vd = self._estimate()
        g = ned_to_geodetic((x, y, z), self.home)
        hdg_cdeg = round(math.degrees(float(self.phys.yaw_rad[self.row])) * 100) % 36000
        return _C["GLOBAL_POSITION_INT"](
            self.time_boot_ms(),
            round(g.lat_deg * 1e7),
            round(g.lon_deg * 1e7),
            round(g.alt_m * 1000),
            round(-z * 1000),
            _cm(vn),
            _cm(ve),
            _cm(vd),
            hdg_cdeg,
        )

    def _b_gps_raw_int(self) -> Any:
        if not self.gps_fix:
            return _C["GPS_RAW_INT"](int(self.now * 1e6), 1, 0, 0, 0, 9999, 9999, 0, 0, 0)
        x, y, z, vn, ve, _ = self._estimate()
        g = ned_to_geodetic((x, y, z), self.home)
        gs = math.hypot(vn, ve)
        cog = round(math.degrees(math.atan2(ve, vn)) * 100) % 36000 if gs > 0.1 else 0
        return _C["GPS_RAW_INT"](
            int(self.now * 1e6),
            3,
            round(g.lat_deg * 1e7),
            round(g.lon_deg * 1e7),
            round(g.alt_m * 1000),
            121,
            200,
            round(gs * 100),
            cog,
            10,
        )

    def _b_vfr_hud(self) -> Any | None:
        if not self.gps_fix:
            return None
        x, y, z, vn, ve, vd = self._estimate()
        g = ned_to_geodetic((x, y, z), self.home)
        yaw = float(self.phys.yaw_rad[self.row])
        return _C["VFR_HUD"](
            math.hypot(vn, ve),
            math.hypot(vn, ve),
            int(math.degrees(yaw)) % 360,
            50 if self.armed else 0,
            g.alt_m,
            -vd,
        )

    def _b_home_position(self) -> Any | None:
        if not self.gps_fix:
            return None  # no origin yet: no home
        h = self.home
        return _C["HOME_POSITION"](
            round(h.lat_deg * 1e7),
            round(h.lon_deg * 1e7),
            round(h.alt_m * 1000),
            0.0,
            0.0,
            0.0,
            (1.0, 0.0, 0.0, 0.0),
            0.0,
            0.0,
            0.0,
            int(self.now * 1e6),
        )

    def _b_autopilot_version(self) -> Any:
        return self._autopilot_version()

    def _autopilot_version(self) -> Any:
        raise NotImplementedError


def _cm(v_m_s: float) -> int:
    return max(-32768, min(32767, round(v_m_s * 100)))


_BUILDERS: dict[int, Callable[[VehicleTelemetry], Any | None]] = {
    ID_HEARTBEAT: VehicleTelemetry._b_heartbeat,
    ID_SYS_STATUS: VehicleTelemetry._b_sys_status,
    ID_SYSTEM_TIME: VehicleTelemetry._b_system_time,
    ID_GPS_RAW_INT: VehicleTelemetry._b_gps_raw_int,
    ID_ATTITUDE: VehicleTelemetry._b_attitude,
    ID_LOCAL_POSITION_NED: VehicleTelemetry._b_local_position_ned,
    ID_GLOBAL_POSITION_INT: VehicleTelemetry._b_global_position_int,
    ID_VFR_HUD: VehicleTelemetry._b_vfr_hud,
    ID_AUTOPILOT_VERSION: VehicleTelemetry._b_autopilot_version,
    ID_EKF_STATUS_REPORT: VehicleTelemetry._b_ekf_status_report,
    ID_HOME_POSITION: VehicleTelemetry._b_home_position,
    ID_EXTENDED_SYS_STATE: VehicleTelemetry._b_extended_sys_state,
}
