"""Leader references: scripted fleet leaders and the virtual leader (laws.md Z2).

Pure math, no clock: callers pass the mission time.
"""

from __future__ import annotations

import math

import numpy as np

from gcs_formation.laws.base import LeaderSample
from gcs_formation.mission.schema import (
    CircleProfile,
    LeaderStage,
    StagesProfile,
    StraightLinesProfile,
    VirtualLeaderConfig,
)


class ScriptedLeader:
    """Velocity setpoints for a fleet leader flying a scripted profile.

    Acceleration stages use rule (S1) of laws.md: ``v_sp = v + tau_ap * a`` where ``tau_ap``
    (3,) is the leader's velocity lag; this is (D5) ``l = V + (tau/m) F`` with m = 1.
    """

    def __init__(
        self, profile: StagesProfile | CircleProfile | StraightLinesProfile, tau_ap_s: np.ndarray
    ) -> None:
        self.profile = profile
        self.tau_ap_s = np.asarray(tau_ap_s, dtype=float)
        self._waypoint = 0

    @property
    def next_waypoint(self) -> int:
        """Straight lines: index of the waypoint flown to now (0 for other profiles)."""
        return self._waypoint

    def stage_at(self, t_s: float) -> LeaderStage:
        assert isinstance(self.profile, StagesProfile)
        for stage in self.profile.stages:
            if stage.until_s is None or t_s < stage.until_s:
                return stage
        return self.profile.stages[-1]

    def input_accel_ned_m_s2(self, t_s: float) -> np.ndarray:
        """The scripted acceleration input at ``t_s`` (zeros for velocity stages)."""
        if not isinstance(self.profile, StagesProfile):
            return np.zeros(3)
        stage = self.stage_at(t_s)
        if stage.accel_ned_m_s2 is not None:
            return np.asarray(stage.accel_ned_m_s2, dtype=float)
        if stage.accel_sine is not None:
            s = stage.accel_sine
            return np.asarray(s.amplitude_ned_m_s2) * math.sin(2 * math.pi * t_s / s.period_s + s.phase_rad)
        return np.zeros(3)

    def command(self, t_s: float, pos_ned_m: np.ndarray, vel_ned_m_s: np.ndarray) -> np.ndarray:
        """NED velocity setpoint [m/s] for the leader at ``t_s`` given its state."""
        p = self.profile
        if isinstance(p, StagesProfile):
            stage = self.stage_at(t_s)
            if stage.velocity_ned_m_s is not None:
                return np.asarray(stage.velocity_ned_m_s, dtype=float)
            if stage.velocity_sine is not None:
                s = stage.velocity_sine
                phase = 2 * math.pi * t_s / s.period_s + s.phase_rad
                return np.asarray(s.base_ned_m_s) + np.asarray(s.amplitude_ned_m_s) * math.sin(phase)
            return np.asarray(vel_ned_m_s, dtype=float) + self.tau_ap_s * self.input_accel_ned_m_s2(t_s)
        if isinstance(p, CircleProfile):
            rel = np.asarray(pos_ned_m[:2], dtype=float) - np.asarray(p.center_ne_m)
            radius = float(np.hypot(*rel))
            radial = rel / radius if radius > 1e-9 else np.array([1.0, 0.0])
            # Map-view ccw with North up, East right: tangent = radial rotated by -90 deg in NE.
            tangent = (
                np.array([radial[1], -radial[0]])
                if p.direction == "ccw"
                else np.array([-radial[1], radial[0]])
            )
            v_ne = p.speed_m_s * tangent + p.radial_gain_1_s * (p.radius_m - radius) * radial
            return np.array([v_ne[0], v_ne[1], 0.0])
        # straight lines
        assert isinstance(p, StraightLinesProfile)
        while self._waypoint < len(p.waypoints):
            wp = p.waypoints[self._waypoint]
            gap = np.asarray(wp.position_ned_m) - np.asarray(pos_ned_m)
            dist = float(np.linalg.norm(gap))
            if dist > p.acceptance_radius_m:
                return gap / dist * min(wp.speed_m_s, dist)
            self._waypoint += 1
        return np.zeros(3)


class VirtualLeader:
    """Virtual leader of laws.md (Z2), integrated with RK4.

    State: NED position, speed v_r, flight-path gamma_r (+ up), course chi_r. Constant
    accelerations: dv/dt = a_v, dgamma/dt = a_gamma / v, dchi/dt = a_chi / (v cos gamma).
    """

    def __init__(self, cfg: VirtualLeaderConfig) -> None:
        self.cfg = cfg
        self.state = np.array(
            [*cfg.position_ned_m, cfg.speed_m_s, cfg.flight_path_rad, cfg.course_rad], dtype=float
        )

    def _derivative(self, s: np.ndarray) -> np.ndarray:
        v, g, c = s[3], s[4], s[5]
        cg = math.cos(g)
        return np.array(
            [
                v * cg * math.cos(c),
                v * cg * math.sin(c),
                -v * math.sin(g),
                self.cfg.tangential_accel_m_s2,
                self.cfg.flight_path_accel_m_s2 / v,
                self.cfg.course_accel_m_s2 / (v * cg),
            ]
        )

    def advance(self, dt_s: float) -> None:
        s = self.state
        k1 = self._derivative(s)
        k2 = self._derivative(s + 0.5 * dt_s * k1)
        k3 = self._derivative(s + 0.5 * dt_s * k2)
        k4 = self._derivative(s + dt_s * k3)
        self.state = s + dt_s / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)

    def sample(self) -> LeaderSample:
        """Position, velocity and acceleration, NED: p'' = v' e_v + a_gamma e_gamma + a_chi e_chi."""
        n, e, d, v, g, c = self.state
        cg, sg, cc, sc = math.cos(g), math.sin(g), math.cos(c), math.sin(c)
        e_v = np.array([cg * cc, cg * sc, -sg])  # NED (the spec's Up component negated)
        e_gamma = np.array([-sg * cc, -sg * sc, -cg])
        e_chi = np.array([-sc, cc, 0.0])
        accel = (
            self.cfg.tangential_accel_m_s2 * e_v
            + self.cfg.flight_path_accel_m_s2 * e_gamma
            + self.cfg.course_accel_m_s2 * e_chi
        )
        return LeaderSample(np.array([n, e, d]), v * e_v, accel)
