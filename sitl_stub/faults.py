"""Link faults as configuration, deterministic under a seed.

Directions: ``up`` is GCS -> vehicle, ``down`` is vehicle -> GCS. For each datagram a
:class:`FaultInjector` returns the list of delivery delays [s, simulated time]: empty =
lost, two entries = duplicated; a reordered datagram gets an extra delay so that later
ones overtake it. A blackout window drops everything in its direction(s) during
``[start_s, end_s)``; ``die_at_s`` makes the vehicle stop answering and streaming for good:
its link dies (radio, companion computer), both ways, and what was in flight on it is lost.
The autopilot itself flies on alone and its own timeouts act (GUID_TIMEOUT, COM_OF_LOSS_T):
a vehicle flying its last velocity setpoint for ever is what no real autopilot does.

:class:`Wind` is the other disturbance a fleet can be given per vehicle (not a link fault,
but configured the same way and as deterministic: its gusts come from the fleet's seed).
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field

from gcs_formation.errors import FormationError


@dataclass(frozen=True)
class BlackoutWindow:
    """No datagram passes in ``direction`` (up, down or both) during [start_s, end_s)."""

    start_s: float
    end_s: float
    direction: str = "both"

    def __post_init__(self) -> None:
        if self.direction not in ("up", "down", "both"):
            raise FormationError(f"blackout direction must be up, down or both, not {self.direction!r}")
        if not self.end_s > self.start_s:
            raise FormationError("blackout end_s must be after start_s")

    def blocks(self, direction: str, t_s: float) -> bool:
        return self.start_s <= t_s < self.end_s and self.direction in (direction, "both")


@dataclass(frozen=True)
class LinkFaults:
    """Faults of one vehicle's link. Probabilities in [0, 1], times in simulated seconds."""

    loss_up: float = 0.0
    loss_down: float = 0.0
    latency_s: float = 0.0
    jitter_s: float = 0.0  # uniform extra delay in [0, jitter_s]
    duplicate: float = 0.0  # probability a datagram is delivered twice
    reorder: float = 0.0  # probability a datagram is held back by reorder_delay_s
    reorder_delay_s: float = 0.05
    blackouts: tuple[BlackoutWindow, ...] = field(default_factory=tuple)
    die_at_s: float | None = None

    def __post_init__(self) -> None:
        for name in ("loss_up", "loss_down", "duplicate", "reorder"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise FormationError(f"fault {name} must be a probability in [0, 1], got {v}")
        for name in ("latency_s", "jitter_s", "reorder_delay_s"):
            if getattr(self, name) < 0:
                raise FormationError(f"fault {name} must be >= 0")

    @property
    def is_clean(self) -> bool:
        return self == LinkFaults()


class FaultInjector:
    """Applies :class:`LinkFaults` to one link; its RNG is seeded from (seed, sysid)."""

    def __init__(self, faults: LinkFaults, seed: int, sysid: int) -> None:
        self.faults = faults
        self._rng = random.Random((seed << 16) ^ (sysid * 7919) ^ 0x5EED)
        self.dropped = {"up": 0, "down": 0}
        self.duplicated = {"up": 0, "down": 0}
        self.reordered = {"up": 0, "down": 0}

    def dead(self, t_s: float) -> bool:
        d = self.faults.die_at_s
        return d is not None and t_s >= d

    def delays(self, direction: str, t_s: float) -> list[float]:
        """Delivery delays [s] for one datagram sent at ``t_s`` in ``direction``."""
        f = self.faults
        rng = self._rng
        if self.dead(t_s) or any(b.blocks(direction, t_s) for b in f.blackouts):
            self.dropped[direction] += 1
            return []
        loss = f.loss_up if direction == "up" else f.loss_down
        if loss and rng.random() < loss:
            self.dropped[direction] += 1
            return []
        copies = 2 if f.duplicate and rng.random() < f.duplicate else 1
        if copies == 2:
            self.duplicated[direction] += 1
        out = []
        for _ in range(copies):
            d = f.latency_s + (rng.uniform(0.0, f.jitter_s) if f.jitter_s else 0.0)
            if f.reorder and rng.random() < f.reorder:
                d += f.reorder_delay_s
                self.reordered[direction] += 1
            out.append(d)
        return out


@dataclass(frozen=True)
class Wind:
    """Wind at one vehicle: a mean wind plus gusts (the physics is in :mod:`sitl_stub.physics`).

    ``speed_m_s`` [m/s] blowing *from* ``from_deg`` [deg, 0 = North, 90 = East, as a weather
    report]; gusts: a Gauss-Markov process of standard deviation ``gust_std_m_s`` [m/s]
    (horizontal; 30 % vertically) and correlation time ``gust_tau_s`` [s], drawn from the
    fleet's seeded RNG. It is the vehicle's ``SIM_WIND_SPD`` / ``SIM_WIND_DIR`` /
    ``SIM_WIND_TURB`` / ``SIM_WIND_T`` parameters (ranges as theirs), so a GCS sees it there.
    """

    speed_m_s: float = 0.0
    from_deg: float = 0.0
    gust_std_m_s: float = 0.0
    gust_tau_s: float = 3.0

    def __post_init__(self) -> None:
        for name, lo, hi in (
            ("speed_m_s", 0.0, 50.0),
            ("from_deg", -360.0, 360.0),
            ("gust_std_m_s", 0.0, 20.0),
            ("gust_tau_s", 0.1, 600.0),
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and lo <= v <= hi):
                raise FormationError(f"wind {name} must be in [{lo:g}, {hi:g}], got {v}")

    @classmethod
    def parse(cls, text: str) -> Wind:
        """``SPEED[,FROM_DEG[,GUST_STD[,GUST_TAU]]]`` (m/s, deg, m/s, s), e.g. ``5,270,1.5``."""
        try:
            vals = [float(x) for x in text.split(",")]
        except ValueError:
            vals = []
        if not 1 <= len(vals) <= 4:
            raise FormationError(f"wind {text!r}: expected SPEED[,FROM_DEG[,GUST_STD[,GUST_TAU]]]")
        return cls(*vals)

    def params(self) -> dict[str, float]:
        """The stub parameters that carry this wind."""
        return {
            "SIM_WIND_SPD": self.speed_m_s,
            "SIM_WIND_DIR": self.from_deg,
            "SIM_WIND_TURB": self.gust_std_m_s,
            "SIM_WIND_T": self.gust_tau_s,
        }

    @property
    def is_calm(self) -> bool:
        return self.speed_m_s == 0.0 and self.gust_std_m_s == 0.0
