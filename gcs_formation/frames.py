"""Frame helpers. NED (x North, y East, z Down) everywhere; angles in radians.

A yaw/course angle ``delta`` is measured from North toward East (NED convention), so a
body FRD vector ``b`` maps to NED horizontal components by ``R(delta) @ b``.
"""

from __future__ import annotations

from typing import overload

import numpy as np


@overload
def wrap_angle(angle_rad: np.ndarray) -> np.ndarray: ...
@overload
def wrap_angle(angle_rad: float) -> float: ...
def wrap_angle(angle_rad: np.ndarray | float) -> np.ndarray | float:
    """Wrap an angle (or array) to (-pi, pi]."""
    return np.arctan2(np.sin(angle_rad), np.cos(angle_rad))


def rot2(delta_rad: float) -> np.ndarray:
    """2x2 rotation R(delta): body (forward, right) -> (North, East)."""
    c, s = np.cos(delta_rad), np.sin(delta_rad)
    return np.array([[c, -s], [s, c]])


def speed_course_fpa_to_vel_ned(
    speed_m_s: np.ndarray, course_rad: np.ndarray, flight_path_rad: np.ndarray
) -> np.ndarray:
    """(speed, course from North toward East, flight-path angle, + climbing) -> NED velocity."""
    cg = np.cos(flight_path_rad)
    return np.stack(
        [
            speed_m_s * cg * np.cos(course_rad),
            speed_m_s * cg * np.sin(course_rad),
            -speed_m_s * np.sin(flight_path_rad),
        ],
        axis=-1,
    )


def vel_ned_to_speed_course_fpa(vel_ned_m_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of :func:`speed_course_fpa_to_vel_ned` (course is 0 when horizontal speed is 0)."""
    vn, ve, vd = vel_ned_m_s[..., 0], vel_ned_m_s[..., 1], vel_ned_m_s[..., 2]
    horizontal = np.hypot(vn, ve)
    speed = np.hypot(horizontal, vd)
    return speed, np.arctan2(ve, vn), np.arctan2(-vd, horizontal)
