"""The seam between the formation laws and whoever runs them (simulate, fly).

A law is a plain object built from a :class:`~gcs_formation.mission.schema.Mission`. It is
pure in the sense of the architecture: no clock, no I/O; its state (filters, estimators)
lives in the object and advances only through :meth:`FormationLaw.step`.

Rows: every array has one row per fleet vehicle, in the mission's vehicle order. For a
fleet leader the law leaves the leader's row as NaN; the runner fills it from the leader's
scripted profile.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class LeaderSample:
    """What is known of the leader at one instant, NED, shared origin.

    ``accel_ned_m_s2`` is the planned acceleration (virtual leader) or zeros. ``yaw_rad``
    is the heading the leader reports [rad from North toward East; NaN: none reported, as
    for the offline models] and ``yaw_rate_rad_s`` its rate [rad/s], both at this instant.
    """

    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    accel_ned_m_s2: np.ndarray
    yaw_rad: float = float("nan")
    yaw_rate_rad_s: float = 0.0


@dataclass(frozen=True)
class LawInput:
    """One law sample's view of the world.

    Attributes:
        t_s: mission time [s].
        pos_ned_m, vel_ned_m_s: (n, 3) fleet state as measured.
        leader: the leader's broadcast state (a fleet leader's telemetry or the virtual leader).
        leader_link_up: (n,) True where a fresh leader message reached that row this sample.
        neighbor_link_up: (n, n) True where row i hears row j this sample.
        relative_measurement: law-specific onboard relative sensing, e.g. (n, 2) camera
            (range [m], bearing [rad]) of the leader for des_follower; None if unused.
    """

    t_s: float
    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    leader: LeaderSample
    leader_link_up: np.ndarray
    neighbor_link_up: np.ndarray
    relative_measurement: np.ndarray | None = None


@dataclass(frozen=True)
class LawOutput:
    """Velocity setpoints (n, 3) NED [m/s], optional acceleration feed-forward (n, 3) NED
    [m/s^2], optional yaw setpoints (n,) [rad from North toward East; NaN = let the
    autopilot hold yaw], and per-sample diagnostics (each an array) the paper metrics use."""

    vel_sp_ned_m_s: np.ndarray
    accel_ff_ned_m_s2: np.ndarray | None = None
    yaw_rad: np.ndarray | None = None
    diagnostics: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass(frozen=True)
class Recording:
    """A run, sampled at the law rate: K samples, n vehicles.

    Arrays: ``t_s`` (K,); ``pos_ned_m``, ``vel_ned_m_s``, ``vel_sp_ned_m_s`` (K, n, 3);
    ``leader_pos_ned_m``, ``leader_vel_ned_m_s`` (K, 3); ``formation_error_m`` (K, n);
    ``diagnostics`` name -> (K, ...). ``follower_rows`` are the rows that hold a formation.
    ``leader_yaw_rad`` (K,) is the leader's reported heading [rad] (NaN where none was), or
    None when nothing reported one.
    """

    vehicle_ids: tuple[int, ...]
    follower_rows: np.ndarray
    t_s: np.ndarray
    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    vel_sp_ned_m_s: np.ndarray
    leader_pos_ned_m: np.ndarray
    leader_vel_ned_m_s: np.ndarray
    formation_error_m: np.ndarray
    diagnostics: dict[str, np.ndarray]
    leader_yaw_rad: np.ndarray | None = None


class FormationLaw(Protocol):
    """What every law provides. A law's own paper metrics of a finished run are not part of
    it: :func:`gcs_formation.evaluation.law_metrics` computes them from the law and the
    :class:`Recording`."""

    name: str

    def step(self, inp: LawInput) -> LawOutput:
        """Advance the law by one sample and return the setpoints for every row."""
        ...

    def formation_error_m(
        self,
        t_s: np.ndarray,
        pos_ned_m: np.ndarray,
        vel_ned_m_s: np.ndarray,
        leader_pos_ned_m: np.ndarray,
        leader_vel_ned_m_s: np.ndarray,
        leader_yaw_rad: np.ndarray | None = None,
    ) -> np.ndarray:
        """Distance of each vehicle from its desired place, (K, n) [m], vectorised over K
        samples of true states (K, n, 3) and leader states (K, 3); 0 for a fleet leader.
        ``leader_yaw_rad`` (K,) is the leader's heading [rad] (NaN or None: not known); only
        a formation held in the leader's heading frame reads it."""
        ...

    def relative_measurement(self, pos_ned_m: np.ndarray, leader_pos_ned_m: np.ndarray) -> np.ndarray | None:
        """Noise-free onboard relative sensing from true positions, or None if unused."""
        ...


@runtime_checkable
class PhaseLaw(FormationLaw, Protocol):
    """A law a mission phase can fly: its slots can be read and re-assigned among the
    followers (the pigeon V, whose slots follow from its hierarchy, re-derives it).

    Slots are offsets of each vehicle from the leader, (n, 3) NED [m], in the law's
    formation frame (the leader's initial yaw: a 'course' frame, and the pigeon V, turn
    them with the leader's course); rows without a slot (a fleet leader) are NaN."""

    def slot_offsets_ned_m(self) -> np.ndarray:
        """The slots flown now, (n, 3) [m] (a copy)."""
        ...

    def take_slots(self, offsets_ned_m: np.ndarray) -> None:
        """Hold ``offsets_ned_m`` (n, 3) [m] from the next sample on, standing still."""
        ...


@runtime_checkable
class SlotLaw(PhaseLaw, Protocol):
    """A law whose slots can also move while it flies: a transition between phases is
    flown by one."""

    def move_slots(
        self, offsets_ned_m: np.ndarray, rates_ned_m_s: np.ndarray, accels_ned_m_s2: np.ndarray | None = None
    ) -> None:
        """Fly ``offsets_ned_m`` (n, 3) [m] from the next sample on, moving at
        ``rates_ned_m_s`` (n, 3) [m/s] (the feed-forward) and accelerating at
        ``accels_ned_m_s2`` (n, 3) [m/s^2] (None: 0; a law may feed it forward too); NaN
        rows are left as they are."""
        ...
