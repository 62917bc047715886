"""What a stub vehicle is told to fly: SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT.

:class:`VehicleSetpoints` (a layer of :class:`~sitl_stub.vehicle_handlers.SimVehicle` over
:class:`~sitl_stub.vehicle_guidance.VehicleGuidance`) validates a setpoint (frame, type mask,
finite values; each refusal counted in :class:`~sitl_stub.vehicle_core.VehicleCounters`),
converts it to the vehicle's local NED about home (LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED,
BODY_OFFSET_NED; global frames AMSL or relative to home) and writes it into the guidance
row, per axis: position > velocity > acceleration > hold. Whether a setpoint is taken in the
current mode is the flavour's rule (``_on_setpoint``).
"""

from __future__ import annotations

import math
from typing import Any

from gcs_formation.geodesy import GeoPoint, geodetic_to_ned
from gcs_formation.mavlink.messages import MASK_FORCE, MASK_YAW, MASK_YAW_RATE
from sitl_stub import physics as ph
from sitl_stub.vehicle_guidance import VehicleGuidance
from sitl_stub.wire import _finite


class VehicleSetpoints(VehicleGuidance):
    """Setpoint validation, frame conversion and application (a layer of SimVehicle)."""

    def _frame_to_local(
        self,
        frame: int,
        pos: tuple[float, float, float] | None,
        vel: tuple[float, float, float] | None,
        acc: tuple[float, float, float] | None,
    ) -> tuple[Any, Any, Any]:
        """Convert a local-frame setpoint into the vehicle's LOCAL_NED (ArduPilot semantics).

        LOCAL_NED (1): position from the EKF origin. LOCAL_OFFSET_NED (7): position offset from
        the current position, NED. BODY_NED (8) and BODY_OFFSET_NED (9): position offset from the
        current position rotated by the current yaw; velocity/acceleration rotated by yaw.
        """
        yaw = float(self.phys.yaw_rad[self.row])
        c, s = math.cos(yaw), math.sin(yaw)

        def rot(v: tuple[float, float, float]) -> tuple[float, float, float]:
            return (c * v[0] - s * v[1], s * v[0] + c * v[1], v[2])

        body = frame in (8, 9)
        if pos is not None and frame != 1:
            cur = self._pos()
            off = rot(pos) if body else pos
            pos = (cur[0] + off[0], cur[1] + off[1], cur[2] + off[2])
        if body:
            vel = rot(vel) if vel is not None else None
            acc = rot(acc) if acc is not None else None
        return pos, vel, acc

    def _global_to_local(self, frame: int, lat: float, lon: float, alt: float) -> tuple[float, float, float]:
        amsl = alt if frame in (0, 5) else self.home.alt_m + alt  # 3/6 relative; 10/11 flat terrain
        n, e, d = geodetic_to_ned(GeoPoint(lat, lon, amsl), self.home)
        return float(n), float(e), float(d)

    def _parse_setpoint(self, msg: Any, is_global: bool) -> dict[str, Any] | None:
        """Validate a SET_POSITION_TARGET_* message. None (counted) when it must be ignored."""
        frame = msg.coordinate_frame
        mask = msg.type_mask
        if frame not in (self.GLOBAL_FRAMES if is_global else self.LOCAL_FRAMES):
            self.counters.sp_bad_frame += 1
            return None
        if mask & MASK_FORCE:  # force setpoints: not supported by either copter
            self.counters.sp_bad_mask += 1
            return None
        if is_global:
            pos_raw = (msg.lat_int / 1e7, msg.lon_int / 1e7, msg.alt)
        else:
            pos_raw = (msg.x, msg.y, msg.z)
        groups: dict[str, tuple[tuple[bool, bool, bool], tuple[float, float, float]]] = {}
        for name, shift, vals in (
            ("pos", 0, pos_raw),
            ("vel", 3, (msg.vx, msg.vy, msg.vz)),
            ("acc", 6, (msg.afx, msg.afy, msg.afz)),
        ):
            used = tuple(not (mask >> (shift + i)) & 1 for i in range(3))
            if any(used):
                if not _finite(*(v for v, u in zip(vals, used, strict=True) if u)):
                    self.counters.sp_nonfinite += 1
                    return None
                groups[name] = (used, vals)  # type: ignore[assignment]
        use_yaw = not mask & MASK_YAW
        use_rate = not mask & MASK_YAW_RATE
        if (use_yaw and not _finite(msg.yaw)) or (use_rate and not _finite(msg.yaw_rate)):
            self.counters.sp_nonfinite += 1
            return None
        if not groups and not use_yaw and not use_rate:
            self.counters.sp_bad_mask += 1
            return None
        if not self._mask_acceptable(groups):
            self.counters.sp_bad_mask += 1
            return None
        pos = groups.get("pos")
        vel = groups.get("vel")
        acc = groups.get("acc")
        p = pos[1] if pos else None
        if is_global and p is not None:
            p = self._global_to_local(frame, *p)
            frame_local = 1
        else:
            frame_local = 1 if is_global else frame
        lp, lv, la = self._frame_to_local(frame_local, p, vel[1] if vel else None, acc[1] if acc else None)
        return {
            "pos": lp,
            "pos_used": pos[0] if pos else (False,) * 3,
            "vel": lv,
            "vel_used": vel[0] if vel else (False,) * 3,
            "acc": la,
            "acc_used": acc[0] if acc else (False,) * 3,
            "yaw": msg.yaw if use_yaw else None,
            "yaw_rate": msg.yaw_rate if use_rate else None,
        }

    #: does a position target sent with a velocity move on by it until the next setpoint?
    #: (ArduCopter: yes; PX4 holds the last trajectory setpoint as sent)
    POS_TARGET_MOVES = False

    def _mask_acceptable(self, groups: dict[str, Any]) -> bool:
        return True

    def _apply_setpoint(self, sp: dict[str, Any]) -> None:
        """Write a parsed setpoint into the guidance row, per axis: pos > vel > acc > hold."""
        r = self.row
        cur = self._pos()
        modes = []
        pos_t, vel_t, acc_t = list(cur), [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
        for i in range(3):
            if sp["pos_used"][i]:
                modes.append(ph.POS)
                pos_t[i] = sp["pos"][i]
                if sp["vel_used"][i]:
                    vel_t[i] = sp["vel"][i]
                if sp["acc_used"][i]:
                    acc_t[i] = sp["acc"][i]
            elif sp["vel_used"][i]:
                modes.append(ph.VEL)
                vel_t[i] = sp["vel"][i]
                if sp["acc_used"][i]:
                    acc_t[i] = sp["acc"][i]
            elif sp["acc_used"][i]:
                modes.append(ph.ACC)
                vel_t[i] = float(self.phys.vel_ned_m_s[r, i])
                acc_t[i] = sp["acc"][i]
            else:  # axis not commanded: hold it (keep an earlier position target)
                modes.append(ph.POS)
                if self.phys.axis_mode[r, i] == ph.POS:
                    pos_t[i] = float(self.phys.pos_t[r, i])
        self._limit_velocity(vel_t)
        self.phys.axis_mode[r] = modes
        self.phys.pos_t_moves[r] = self.POS_TARGET_MOVES and any(
            p and v for p, v in zip(sp["pos_used"], sp["vel_used"], strict=True)
        )
        self.phys.pos_t[r] = pos_t
        self.phys.vel_t[r] = vel_t
        self.phys.acc_t[r] = acc_t
        if sp["yaw"] is not None:
            self.phys.yaw_mode[r] = 1
            self.phys.yaw_t_rad[r] = sp["yaw"]
        elif sp["yaw_rate"] is not None:
            self.phys.yaw_mode[r] = 2
            self.phys.yaw_rate_t[r] = sp["yaw_rate"]
        else:
            self.phys.yaw_mode[r] = 0
        self.counters.sp_applied += 1

    def _limit_velocity(self, vel: list[float]) -> None:
        """Flavour hook: PX4 clamps offboard velocity to its MPC limits."""

    def _on_sp_local(self, msg: Any) -> None:
        self._on_setpoint(msg, False)

    def _on_sp_global(self, msg: Any) -> None:
        self._on_setpoint(msg, True)

    def _on_setpoint(self, msg: Any, is_global: bool) -> None:
        raise NotImplementedError
