"""The per-vehicle failsafe ladder as a pure state machine (``mission.failsafe``).

ok -> predict -> hold -> land / RTL, by how long the vehicle has been silent (a vehicle we
only observe also by how uncertain its prediction has grown, where the mission says): up to
``flight.link_timeout_s`` nothing; then *predict* (the law carries on with the vehicle's
state extrapolated); after ``hold_after_s`` the vehicle leaves the formation and is told to
hold; after ``final_after_s`` it is told to land or return. From hold on a vehicle is
latched: it never comes back into the formation, even if heard again. A geofence breach
enters a rung directly.

Pure: no I/O and no clock of its own. It is told each vehicle's silence [s] and returns
:class:`RungUpdate` s; the flight (:mod:`~gcs_formation.orchestrator.failsafes`) enters each
one it acts on (:meth:`Ladder.enter`), writes the event, sends the rung's command and
handles the loss of a leader or a follower.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from gcs_formation.mission.schema import FailsafeConfig

#: a rung's mode command is repeated this often [s] until the vehicle reports the mode: the
#: link may be one-way or lossy, and once a second is what an operator's GCS would do
COMMAND_REPEAT_S = 1.0


class Rung(StrEnum):
    """A rung of the ladder; the values are what the event log and metrics.json say."""

    OK = "ok"
    PREDICT = "predict"
    HOLD = "hold"
    LAND = "land"
    RTL = "rtl"

    @property
    def out_of_formation(self) -> bool:
        """From hold on, the vehicle no longer flies in the formation (latched)."""
        return self in (Rung.HOLD, Rung.LAND, Rung.RTL)

    @property
    def event(self) -> str:
        """The event written when a vehicle enters this rung."""
        return {Rung.OK: "link_restored", Rung.PREDICT: "link_lost"}.get(self, f"failsafe_{self.value}")


@dataclass(frozen=True)
class RungUpdate:
    """Where one vehicle stands on the ladder after a look at its silence.

    ``previous`` -> ``rung`` (equal: no change); ``silent_s`` [s] since its newest report
    (0 for a geofence breach); ``lost``: the vehicle just left the formation, so the
    runner's leader/follower loss handling runs.
    """

    vehicle_id: int
    previous: Rung
    rung: Rung
    silent_s: float
    lost: bool = False
    #: the prediction's uncertainty [m] (an observed vehicle's; NaN: not predicted that way)
    uncertainty_m: float = math.nan

    @property
    def changed(self) -> bool:
        return self.rung != self.previous


class Ladder:
    """Every vehicle's rung, and the rule that moves it.

    Args:
        failsafe: the mission's failsafe section (the ladder of each vehicle).
        vehicle_ids: the fleet, in mission row order.
        link_timeout_s: silence [s] beyond which a vehicle is predicted (``flight.link_timeout_s``).
    """

    def __init__(self, failsafe: FailsafeConfig, vehicle_ids: Sequence[int], link_timeout_s: float) -> None:
        self.ids = tuple(vehicle_ids)
        self.link_timeout_s = link_timeout_s
        self._ladders = {vid: failsafe.ladder_for(vid) for vid in self.ids}
        self.rung: dict[int, Rung] = {vid: Rung.OK for vid in self.ids}
        self._row = {vid: r for r, vid in enumerate(self.ids)}
        self._on_ladder: set[int] = set()  # rows not OK: a fleet of thousands is not walked
        self._commanded_at_s: dict[int, float] = {}

    def want(self, vehicle_id: int, silent_s: float, uncertainty_m: float = math.nan) -> Rung:
        """The rung a vehicle silent for ``silent_s`` [s], predicted with an uncertainty of
        ``uncertainty_m`` [m] (NaN: unknown), belongs on, from where it is."""
        ladder = self._ladders[vehicle_id]
        rung = self.rung[vehicle_id]
        if silent_s > ladder.final_after_s:
            return Rung(ladder.final_action)
        limit_m = ladder.max_prediction_uncertainty_m
        untrusted = limit_m is not None and silent_s > self.link_timeout_s and uncertainty_m > limit_m
        if silent_s > ladder.hold_after_s or rung.out_of_formation or untrusted:
            return Rung.HOLD if rung in (Rung.OK, Rung.PREDICT, Rung.HOLD) else rung  # latched from hold on
        if silent_s > self.link_timeout_s:
            return Rung.PREDICT
        return Rung.OK

    def assess(self, silent_s: np.ndarray, uncertainty_m: np.ndarray | None = None) -> list[RungUpdate]:
        """One look at the fleet: ``silent_s`` (n,) [s] per row in mission order, and each
        row's prediction uncertainty (n,) [m] (NaN or None: not known).

        Returns an update, in mission order, for every vehicle that is quiet (beyond the link
        timeout) or already on the ladder: the fleet-wide pass is one comparison, only those
        are looked at one by one. Nothing changes until :meth:`enter`."""
        quiet_rows = np.flatnonzero(silent_s > self.link_timeout_s).tolist()
        rows = sorted({*quiet_rows, *self._on_ladder})
        updates = []
        for r in rows:
            vid, previous = self.ids[r], self.rung[self.ids[r]]
            quiet = float(silent_s[r])
            unc = math.nan if uncertainty_m is None else float(uncertainty_m[r])
            rung = self.want(vid, quiet, unc)
            # leaving the formation, whichever rung it lands on: a vehicle silent past
            # final_after_s at the first look (an external leader never heard) is lost too
            lost = rung.out_of_formation and not previous.out_of_formation
            updates.append(RungUpdate(vid, previous, rung, quiet, lost, unc))
        return updates

    def breach(self, vehicle_id: int, action: Rung) -> RungUpdate:
        """A vehicle found outside the geofence goes straight to ``action`` (and is lost)."""
        return RungUpdate(vehicle_id, self.rung[vehicle_id], action, 0.0, lost=True)

    def enter(self, update: RungUpdate) -> None:
        """The runner acted on ``update``: the vehicle is on its rung."""
        self.rung[update.vehicle_id] = update.rung
        row = self._row[update.vehicle_id]
        (self._on_ladder.discard if update.rung == Rung.OK else self._on_ladder.add)(row)

    def command_due(self, vehicle_id: int, now_s: float) -> bool:
        """Whether a vehicle on hold or beyond, not yet in its rung's mode, is due its mode
        command at ``now_s`` [s] (then counted as sent): once per :data:`COMMAND_REPEAT_S`."""
        if now_s - self._commanded_at_s.get(vehicle_id, -math.inf) < COMMAND_REPEAT_S:
            return False
        self._commanded_at_s[vehicle_id] = now_s
        return True

    def lost(self) -> list[int]:
        """Vehicles that left the formation (on hold or beyond), in mission order."""
        return [vid for vid, r in self.rung.items() if r.out_of_formation]
