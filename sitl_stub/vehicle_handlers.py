"""The message handlers both flavours share, and :class:`SimVehicle`, the top shared layer.

:class:`SimVehicle` (over :class:`~sitl_stub.vehicle_setpoints.VehicleSetpoints`) answers
HEARTBEAT (a GCS seen), TIMESYNC, MISSION_REQUEST_LIST (no missions: 0 items), the parameter
protocol (PARAM_REQUEST_LIST / _READ, PARAM_SET echoing the value in force) and
COMMAND_LONG / COMMAND_INT, whose flight commands (DO_SET_MODE, ARM_DISARM, NAV_TAKEOFF,
NAV_LAND, NAV_RETURN_TO_LAUNCH) go to the flavour's rules in
:mod:`sitl_stub.vehicle_ardupilot` and :mod:`sitl_stub.vehicle_px4`. ``SimVehicle._HANDLERS``,
filled at the end of this module, routes each message type to its handler.
"""

from __future__ import annotations

from typing import Any

from gcs_formation.autopilots.mavlink_ids import FORCE_ARM_MAGIC as FORCE_MAGIC
from gcs_formation.autopilots.mavlink_ids import MAV_CMD_COMPONENT_ARM_DISARM as CMD_COMPONENT_ARM_DISARM
from gcs_formation.autopilots.mavlink_ids import MAV_CMD_DO_SET_MODE as CMD_DO_SET_MODE
from gcs_formation.autopilots.mavlink_ids import MAV_CMD_NAV_LAND as CMD_NAV_LAND
from gcs_formation.autopilots.mavlink_ids import MAV_CMD_NAV_RETURN_TO_LAUNCH as CMD_NAV_RTL
from gcs_formation.autopilots.mavlink_ids import MAV_CMD_NAV_TAKEOFF as CMD_NAV_TAKEOFF
from sitl_stub.vehicle_setpoints import VehicleSetpoints
from sitl_stub.vehicle_telemetry import STREAM_COMMANDS
from sitl_stub.wire import _C, RESULT_DENIED, RESULT_UNSUPPORTED, SEV_WARNING, _finite


class SimVehicle(VehicleSetpoints):
    """Shared machinery of both flavours. Subclasses define modes, arming and setpoints."""

    # ------------------------------------------------------------ message handlers
    def _on_heartbeat(self, msg: Any) -> None:
        if msg.type == 6:  # MAV_TYPE_GCS
            self.gcs_seen_at = self.now

    def _on_timesync(self, msg: Any) -> None:
        if msg.tc1 == 0:  # a request: answer with our clock [ns]
            self.send_msg(_C["TIMESYNC"](int(self.now * 1e9), msg.ts1))

    def _on_mission_request_list(self, msg: Any) -> None:
        # no missions on the stub: answer "0 items" so GCS tools finish their sync
        self.send_msg(
            _C["MISSION_COUNT"](
                msg.get_srcSystem(), msg.get_srcComponent(), 0, getattr(msg, "mission_type", 0)
            )
        )

    # ------------------------------------------------------------ parameters
    def _param_value(self, index: int) -> None:
        p = self.params.at(index)
        if p is None:
            return
        self.send_msg(
            _C["PARAM_VALUE"](p.name.encode(), self.params.wire_value(p), p.ptype, len(self.params), index)
        )

    def _on_param_request_list(self, msg: Any) -> None:
        for i in range(len(self.params)):
            self._param_value(i)

    def _param_name(self, raw: Any) -> str:
        if isinstance(raw, bytes):
            raw = raw.decode("ascii", "replace")
        return str(raw).rstrip("\x00")

    def _on_param_request_read(self, msg: Any) -> None:
        if msg.param_index >= 0:
            if self.params.at(msg.param_index) is None:
                self.counters.param_unknown += 1
                return
            self._param_value(msg.param_index)
            return
        name = self._param_name(msg.param_id)
        if name not in self.params:
            self.counters.param_unknown += 1
            return
        self._param_value(self.params.index(name))

    def _on_param_set(self, msg: Any) -> None:
        name = self._param_name(msg.param_id)
        p = self.params.get(name)
        if p is None:
            self.counters.param_unknown += 1
            return
        value = self.params.from_wire(p, msg.param_value, msg.param_type)
        if not self.params.set(name, value):
            self.counters.cmd_bad_params += 1
        else:
            self.apply_params()
            self._on_param_changed(name)
        self._param_value(self.params.index(name))  # echo the value now in force

    def _on_param_changed(self, name: str) -> None:
        """Flavour hook (e.g. SYSID_THISMAV changes the system id)."""

    # ------------------------------------------------------------ commands
    def _on_command_long(self, msg: Any) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(msg.command, params, msg)

    def _on_command_int(self, msg: Any) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x / 1e7, msg.y / 1e7, msg.z)
        self._command(msg.command, params, msg)

    def _command(self, cmd: int, p: tuple[float, ...], src: Any) -> None:
        result: int | None  # the flavour's MAV_RESULT (None: an arming ACKed when it completes)
        if cmd in STREAM_COMMANDS:
            self._stream_command(cmd, p, src)
        elif cmd == CMD_DO_SET_MODE:
            if not _finite(p[0], p[1]):
                self.counters.cmd_bad_params += 1
                self.ack(cmd, RESULT_DENIED, src)
                return
            result, text = self._set_mode_command(p)
            self.ack(cmd, result, src, text, SEV_WARNING)
        elif cmd == CMD_COMPONENT_ARM_DISARM:
            if not _finite(p[0]) or p[0] not in (0.0, 1.0):
                self.counters.cmd_bad_params += 1
                self.ack(cmd, RESULT_DENIED, src)
                return
            force = _finite(p[1]) and int(p[1]) == FORCE_MAGIC
            if p[0] == 1.0:
                result, text = self._arm(force, src)
                if result is None:
                    return  # accepted, answered when the arming completes
            else:
                result, text = self._disarm(force)
            self.ack(cmd, result, src, text)
        elif cmd == CMD_NAV_TAKEOFF:
            result, text = self._takeoff(p)
            self.ack(cmd, result, src, text)
        elif cmd == CMD_NAV_LAND:
            result, text = self._mode_land()
            self.ack(cmd, result, src, text, SEV_WARNING)
        elif cmd == CMD_NAV_RTL:
            result, text = self._mode_rtl()
            self.ack(cmd, result, src, text, SEV_WARNING)
        else:
            self.counters.cmd_unsupported += 1
            self.ack(cmd, RESULT_UNSUPPORTED, src)

    # ------------------------------------------------------------ flavour hooks
    def _on_set_mode(self, msg: Any) -> None:
        raise NotImplementedError

    def _set_mode_command(self, p: tuple[float, ...]) -> tuple[int, str | None]:
        """DO_SET_MODE with finite params: (MAV_RESULT, refusal text or None)."""
        raise NotImplementedError

    def _arm(self, force: bool, src: Any) -> tuple[int | None, str | None]:
        """(MAV_RESULT, refusal text); result None: accepted, ACKed when the arming completes."""
        raise NotImplementedError

    def _disarm(self, force: bool) -> tuple[int, str | None]:
        raise NotImplementedError

    def _takeoff(self, p: tuple[float, ...]) -> tuple[int, str | None]:
        raise NotImplementedError

    def _mode_land(self) -> tuple[int, str | None]:
        raise NotImplementedError

    def _mode_rtl(self) -> tuple[int, str | None]:
        raise NotImplementedError


SimVehicle._HANDLERS = {
    "HEARTBEAT": SimVehicle._on_heartbeat,
    "TIMESYNC": SimVehicle._on_timesync,
    "MISSION_REQUEST_LIST": SimVehicle._on_mission_request_list,
    "PARAM_REQUEST_LIST": SimVehicle._on_param_request_list,
    "PARAM_REQUEST_READ": SimVehicle._on_param_request_read,
    "PARAM_SET": SimVehicle._on_param_set,
    "COMMAND_LONG": SimVehicle._on_command_long,
    "COMMAND_INT": SimVehicle._on_command_int,
    "REQUEST_DATA_STREAM": SimVehicle._on_request_data_stream,
    "SET_POSITION_TARGET_LOCAL_NED": SimVehicle._on_sp_local,
    "SET_POSITION_TARGET_GLOBAL_INT": SimVehicle._on_sp_global,
    "SET_MODE": lambda self, msg: self._on_set_mode(msg),
}
