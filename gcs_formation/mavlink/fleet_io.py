"""The fleet at once: every vehicle's position in one array read, every setpoint in one pass.

The hot path of ``fly``: :func:`mission_states` reads the sessions' unpacked
LOCAL_POSITION_NED fields into arrays (mission NED frame), :func:`send_velocity_setpoints`
sends one SET_POSITION_TARGET_LOCAL_NED per vehicle through its templated encoder, bytes
identical to :meth:`~gcs_formation.mavlink.vehicle.VehicleSession.send_setpoint`.
"""

from __future__ import annotations

import math

import numpy as np

from gcs_formation.mavlink.messages import (
    MASK_ACCEL,
    MASK_ALL,
    MASK_POSITION,
    MASK_VELOCITY,
    MASK_YAW,
    Setpoint,
)
from gcs_formation.mavlink.vehicle import VehicleSession

_MASK_VEL = MASK_ALL & ~MASK_VELOCITY


def send_velocity_setpoints(
    sessions: list[VehicleSession | None],
    vel_ned_m_s: np.ndarray,
    accel_ff_ned_m_s2: np.ndarray | None = None,
    yaw_rad: np.ndarray | None = None,
    time_boot_ms: int = 0,
    pos_ned_m: np.ndarray | None = None,
) -> None:
    """Send row r of the arrays to ``sessions[r]`` (None rows are skipped), for a fleet tick.

    The frames are those of ``sessions[r].send_setpoint(Setpoint(vel_ned_m_s=vel[r],
    pos=pos[r], accel_ff_ned_m_s2=accel[r], yaw_rad=yaw[r]), time_boot_ms)`` (LOCAL_NED),
    where an all-NaN ``accel_ff_ned_m_s2`` or ``pos_local_ned_m`` row and a non-finite
    ``yaw_rad`` mean "not sent" (None), without building a Setpoint per vehicle. Arrays:
    (n, 3) NED [m/s], (n, 3) [m/s^2], (n,) [rad], and position targets (n, 3) [m] in the
    frame of :func:`mission_states`, sent in each vehicle's own LOCAL_POSITION_NED frame
    (shifted by its cached home offset; a vehicle whose offset is not known yet gets the
    velocity only).
    """
    vel = vel_ned_m_s.tolist()
    pos = None if pos_ned_m is None else pos_ned_m.tolist()
    acc = None if accel_ff_ned_m_s2 is None else accel_ff_ned_m_s2.tolist()
    yaw = None if yaw_rad is None else yaw_rad.tolist()
    t_ms = int(time_boot_ms) & 0xFFFFFFFF
    for r, s in enumerate(sessions):
        if s is None:
            continue
        vx, vy, vz = vel[r]
        mask = _MASK_VEL
        ax = ay = az = y = px = py = pz = 0.0
        if pos is not None:
            px, py, pz = pos[r]
            off = s.local_offset_xyz()
            if off is not None and px == px and py == py and pz == pz:  # finite (NaN: velocity only)
                mask &= ~MASK_POSITION
                px, py, pz = px - off[0], py - off[1], pz - off[2]
            else:
                px = py = pz = 0.0
        if acc is not None:
            ax, ay, az = acc[r]
            if ax == ax or ay == ay or az == az:  # not all NaN
                mask &= ~MASK_ACCEL
            else:
                ax = ay = az = 0.0
        if yaw is not None:
            y = yaw[r]
            if math.isfinite(y):
                mask &= ~MASK_YAW
                y = y or 0.0  # as setpoint_fields: -0.0 -> 0.0
            else:
                y = 0.0
        enc = s._sp_encoder
        if (
            not s.fast_path
            or enc is None
            or enc.codec is not s.codec
            or enc.target_system != s.system_id
            or enc.target_component != s.component_id
        ):
            s.send_setpoint(
                Setpoint(
                    vel_ned_m_s=(vx, vy, vz),
                    pos=(px, py, pz) if not mask & MASK_POSITION else None,
                    accel_ff_ned_m_s2=(ax, ay, az) if not mask & MASK_ACCEL else None,
                    yaw_rad=y if not mask & MASK_YAW else None,
                ),
                t_ms,
            )
            continue
        s.link.send(enc.encode(t_ms, mask, 1, px, py, pz, vx, vy, vz, ax, ay, az, y, 0.0), s.addr)
        s.setpoints_sent += 1


def mission_states(sessions: list[VehicleSession | None]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:meth:`VehicleSession.mission_state` of many vehicles at once, as arrays.

    Returns position (n, 3) [m, mission frame], velocity (n, 3) [m/s] and the time each
    was sampled (n,) [s]: the same numbers, row by row, as calling ``mission_state()``, with
    NaN rows and time ``-inf`` where it would return None (or the session is None).
    Vehicles with LOCAL_POSITION_NED and a known home (the usual case) cost one numpy
    conversion for the whole fleet instead of two small arrays each.
    """
    n = len(sessions)
    fields: list[tuple[float, ...]] = []
    offsets: list[tuple[float, float, float]] = []
    heard: list[float] = []
    rows: list[int] = []
    pos = np.full((n, 3), np.nan)
    vel = np.full((n, 3), np.nan)
    at = np.full(n, -math.inf)
    for r, s in enumerate(sessions):
        if s is None:
            continue
        f = s._local_fields
        off = None if f is None else s.local_offset_xyz()
        if f is not None and off is not None:
            fields.append(f)
            offsets.append(off)
            heard.append(s.local_sampled_s)
            rows.append(r)
            continue
        state = s.mission_state()
        if state is not None:
            pos[r], vel[r], at[r] = state
    if rows:
        f_arr = np.array(fields, dtype=float)
        pos[rows] = f_arr[:, 1:4] + np.array(offsets, dtype=float)
        vel[rows] = f_arr[:, 4:7]
        at[rows] = heard
    return pos, vel, at


def mission_headings(sessions: list[VehicleSession | None]) -> tuple[np.ndarray, np.ndarray]:
    """Each vehicle's heading from its newest GLOBAL_POSITION_INT (``hdg``) [rad from North
    toward East, in [0, 2 pi)] and when it was sampled (n,) [s]; NaN and ``-inf`` where
    none was received or the autopilot sent UINT16_MAX (heading unknown)."""
    n = len(sessions)
    yaw = np.full(n, np.nan)
    at = np.full(n, -math.inf)
    for r, s in enumerate(sessions):
        f = None if s is None else s._global_fields
        if s is not None and f is not None and f[8] != 65535:
            yaw[r] = math.radians(f[8] / 100.0)
            at[r] = s.global_sampled_s
    return yaw, at
