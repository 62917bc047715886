"""Parameter tables of the two flavours: a small, realistic subset, and the stub's own SIM_*.

Units follow each autopilot: ArduPilot speeds are cm/s and RTL_ALT is cm (as in ArduCopter),
PX4 speeds are m/s. The SIM_* parameters belong to the stub (the real SITLs have their own
SIM_/SIH_ tables): velocity time constants [s], warm-up [s], position gain [1/s], the
airframe's top speed [m/s], wind and noise. Changing any of them over PARAM_SET changes
behaviour at the next physics step.

Speed limits, as on the real autopilots (defaults and ranges are theirs):

* ArduCopter: WPNAV_SPEED / WPNAV_SPEED_UP / WPNAV_SPEED_DN (1000 / 250 / 150 cm/s) bound
  the *position* controller (position targets, takeoff, RTL, LAND above 10 m). GUIDED
  *velocity* targets are not clamped by them: Copter 4.x feeds them to
  ``AC_PosControl::input_vel_accel_NE/U`` with ``limit_output = false``, which only shapes
  acceleration and jerk; what bounds the speed is the airframe (the lean-angle limit,
  ANGLE_MAX / ATC_ANGLE_MAX = 30 deg by default, against drag), i.e. SIM_SPEED_MAX here.
* PX4: MPC_XY_VEL_MAX / MPC_Z_VEL_MAX_UP / MPC_Z_VEL_MAX_DN (12 / 3 / 1.5 m/s) are the
  absolute maxima of every velocity-controlled mode, offboard included: larger setpoints
  are truncated. Auto modes fly at MPC_XY_CRUISE (5 m/s).
* SIM_SPEED_MAX [m/s]: the airframe's top 3-D speed, 0 = none (only the physics' sanity
  bound). ArduPilot default 11.5 m/s: SITL's default quad frame reaches 15.08 m/s at 45 deg
  of lean (``SIM_Frame`` refSpd/refAngle), so with drag ~ v^2 about
  15.08 * sqrt(tan 30 deg / tan 45 deg) = 11.5 m/s at ArduCopter's 30 deg lean limit.
  PX4 default 0: MPC_* already bound every velocity it flies. ``--mission`` sets it per
  vehicle from the mission (see ``sitl_stub.__main__``).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

# MAV_PARAM_TYPE
INT32 = 6
REAL32 = 9

#: ArduPilot flavour's SIM_SPEED_MAX default [m/s] (see the module docstring).
ARDUPILOT_SPEED_MAX_M_S = 11.5


@dataclass
class Param:
    name: str
    value: float
    ptype: int  # MAV_PARAM_TYPE: INT32 or REAL32
    lo: float = -math.inf
    hi: float = math.inf


def _p(name: str, value: float, ptype: int = REAL32, lo: float = -math.inf, hi: float = math.inf) -> Param:
    return Param(name, float(value), ptype, lo, hi)


def _sim_params(
    tau_xy_s: float, tau_z_s: float, warmup_s: float, pos_kp: float, speed_max_m_s: float
) -> list[Param]:
    return [
        _p("SIM_TAU_N", tau_xy_s, lo=0.0, hi=30.0),  # velocity lag per NED axis [s]; 0 = perfect
        _p("SIM_TAU_E", tau_xy_s, lo=0.0, hi=30.0),
        _p("SIM_TAU_D", tau_z_s, lo=0.0, hi=30.0),
        _p("SIM_WARMUP", warmup_s, lo=0.0, hi=600.0),  # boot until EKF/GPS ready [s]
        _p("SIM_POS_KP", pos_kp, lo=0.01, hi=10.0),  # position-hold gain [1/s]
        _p("SIM_SPEED_MAX", speed_max_m_s, lo=0.0, hi=1000.0),  # airframe top speed [m/s]; 0 = none
        _p("SIM_WIND_SPD", 0.0, lo=0.0, hi=50.0),  # constant wind [m/s]
        _p("SIM_WIND_DIR", 0.0, lo=-360.0, hi=360.0),  # direction the wind comes FROM [deg]
        _p("SIM_WIND_TURB", 0.0, lo=0.0, hi=20.0),  # gust std [m/s]
        _p("SIM_WIND_T", 3.0, lo=0.1, hi=600.0),  # gust correlation time [s]
        _p("SIM_POS_NOISE", 0.0, lo=0.0, hi=100.0),  # white noise on reported position [m]
    ]


def ardupilot_params(
    sysid: int, tau_s: tuple[float, float, float] = (0.5, 0.5, 0.5), warmup_s: float = 40.0
) -> list[Param]:
    """ArduCopter subset. Defaults as ArduCopter 4.7 SITL: 40 s of EKF/GPS warm-up, a GUIDED
    velocity step 95 % done after 1.6 s (tau 0.5 s; tests/real_sitl/test_wire_facts.py)."""
    return [
        _p("SYSID_THISMAV", sysid, INT32, 1, 255),
        _p("GUID_TIMEOUT", 3.0, lo=0.1, hi=5.0),  # s, velocity target lifetime
        _p("WPNAV_SPEED", 1000.0, lo=10, hi=2000),  # cm/s, horizontal position-control speed
        _p("WPNAV_SPEED_UP", 250.0, lo=10, hi=1000),  # cm/s, climb
        _p("WPNAV_SPEED_DN", 150.0, lo=10, hi=500),  # cm/s, descent
        _p("LAND_SPEED", 50.0, lo=30, hi=200),  # cm/s, final descent below 10 m
        _p("RTL_ALT", 1500.0, lo=200, hi=300000),  # cm above home
        _p("DISARM_DELAY", 10, INT32, 0, 127),  # s landed & armed before auto-disarm
        _p("ARMING_CHECK", 1, INT32, 0, 0x7FFFFFFF),  # 0 = skip pre-arm checks
        _p("FS_GCS_ENABLE", 0, INT32, 0, 7),
        _p("FS_GCS_TIMEOUT", 5.0, lo=2, hi=120),
        *_sim_params_tau(tau_s, warmup_s, 0.4, ARDUPILOT_SPEED_MAX_M_S),
    ]


def _sim_params_tau(
    tau_s: tuple[float, float, float], warmup_s: float, kp: float, speed_max_m_s: float
) -> list[Param]:
    out = _sim_params(tau_s[0], tau_s[2], warmup_s, kp, speed_max_m_s)
    out[1].value = float(tau_s[1])
    return out


def px4_params(
    sysid: int, tau_s: tuple[float, float, float] = (2.5, 2.5, 1.0), warmup_s: float = 1.0
) -> list[Param]:
    """PX4 subset; the SIH quad answers offboard velocity with a ~2-3 s time constant."""
    return [
        _p("MAV_SYS_ID", sysid, INT32, 1, 255),
        _p("COM_OF_LOSS_T", 1.0, lo=0.0, hi=60.0),  # s, offboard signal lost after
        # 0 Position, 1 Altitude, 2 Manual (all need RC: without RC they become Return),
        # 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm
        _p("COM_OBL_RC_ACT", 0, INT32, 0, 7),
        _p("MIS_TAKEOFF_ALT", 2.5, lo=0.0, hi=1000.0),  # m above home
        _p("MPC_XY_VEL_MAX", 12.0, lo=0.0, hi=20.0),  # m/s, truncates every velocity setpoint
        _p("MPC_XY_CRUISE", 5.0, lo=3.0, hi=20.0),  # m/s, horizontal speed of auto modes
        _p("MPC_Z_VEL_MAX_UP", 3.0, lo=0.5, hi=8.0),  # m/s
        _p("MPC_Z_VEL_MAX_DN", 1.5, lo=0.5, hi=4.0),  # m/s
        _p("MPC_TKO_SPEED", 1.5, lo=1.0, hi=5.0),  # m/s
        _p("MPC_LAND_SPEED", 0.7, lo=0.6, hi=2.0),  # m/s
        _p("RTL_RETURN_ALT", 60.0, lo=0.0, hi=150.0),  # m above home
        _p("RTL_MIN_DIST", 10.0, lo=0.5, hi=100.0),  # m: closer than this, return at current alt
        _p("COM_DISARM_LAND", 2.0, lo=-1.0, hi=20.0),  # s after landing
        _p("COM_DISARM_PRFLT", 10.0, lo=-1.0, hi=20.0),  # s armed without takeoff
        *_sim_params_tau(tau_s, warmup_s, 0.3, 0.0),
    ]


class ParamTable:
    """Ordered parameters with MAVLink wire encoding.

    ``bytewise`` selects PX4's encoding of integers (the int32 bits reinterpreted as the
    float field, MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE); ArduPilot casts the value
    to float (PARAM_ENCODE_C_CAST).
    """

    def __init__(self, params: list[Param], *, bytewise: bool) -> None:
        self._list = params
        self._by_name = {p.name: p for p in params}
        self.bytewise = bytewise

    def __len__(self) -> int:
        return len(self._list)

    def __contains__(self, name: str) -> bool:
        return name in self._by_name

    def __getitem__(self, name: str) -> float:
        return self._by_name[name].value

    def get(self, name: str) -> Param | None:
        return self._by_name.get(name)

    def index(self, name: str) -> int:
        return self._list.index(self._by_name[name])

    def at(self, index: int) -> Param | None:
        return self._list[index] if 0 <= index < len(self._list) else None

    def set(self, name: str, value: float) -> bool:
        """Set a parameter (clipped to its range, integers rounded). False if unknown/NaN."""
        p = self._by_name.get(name)
        if p is None or not math.isfinite(value):
            return False
        v = min(max(float(value), p.lo), p.hi)
        p.value = float(round(v)) if p.ptype == INT32 else v
        return True

    def wire_value(self, p: Param) -> float:
        """The float sent in PARAM_VALUE.param_value."""
        if p.ptype == INT32 and self.bytewise:
            return struct.unpack("<f", struct.pack("<i", int(p.value)))[0]
        return p.value

    def from_wire(self, p: Param, raw: float, ptype: int) -> float:
        """Decode PARAM_SET.param_value for parameter ``p``."""
        if self.bytewise and ptype in (1, 2, 3, 4, 5, 6):
            return float(struct.unpack("<i", struct.pack("<f", raw))[0])
        return float(raw)
