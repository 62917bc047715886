"""Runs N stub vehicles on one loop: real time (scaled by ``speedup``) over UDP, or
in-process with a manual clock over in-memory links.

Time: everything (physics, stream rates, timeouts) runs in simulated seconds. Physics steps
at ``physics_hz`` (default 50 Hz); each vehicle's state machine ticks every 0.1 s (the
vehicles' ticks are spread over the steps of that period, so a large fleet does not tick
all at once).

Real time (:meth:`Fleet.run`): step k is due at wall time ``k * dt / speedup``. The loop
wakes, reads what has arrived, runs every step that is due (reading again after every
``MAX_UNREAD_SIM_S`` of steps, so a loop that is behind still takes in setpoints), and
sleeps until the next batch is due: on ``epoll`` (millisecond resolution, waking for
datagrams) while that is more than a couple of milliseconds away, then with a precise
``time.sleep``. Each wake-up costs a cold start (a context switch, cold caches) that at
high speed-ups would cost more than a step, so wake-ups are at least ``MIN_WAKE_S`` (1 ms)
apart: at 40x (0.5 ms steps) the loop runs 2 steps per wake-up, at 60x 3. Steps run back
to back like this (or to catch up after a stall) are still integrated with the same
``dt``, so the physics is exactly that of an on-time run (zero-order hold); what changes is
only when their telemetry leaves and when input that arrived meanwhile is applied.

With ``fly``'s shared clock (``--clock-file``, :mod:`gcs_formation.simclock`) the loop
publishes its time before every step, slips its clock instead of catching up after a stall
of its own, and holds time while ``fly`` is overdue (at most 0.5 wall s per pause).

A step is *late* when it runs more than ``late_after_steps`` wake periods (one step
period, or ``steps_per_wake`` of them at high speed-up) after it was due: beyond the
loop's own time granularity, the stub then adds latency. Long-lived objects are frozen out
of the garbage collector's scans (``gc.freeze``) before the loop starts, so a full
collection cannot stall it.

Streams and timers (:mod:`sitl_stub.fleet_schedule`) and the links, with their coalescing,
addressing and faults (:mod:`sitl_stub.fleet_links`), are the fleet's two base classes;
this module holds its construction and its stepping, in real time or on demand.
"""

from __future__ import annotations

import gc
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from gcs_formation.mavlink.link import Addr, MemoryLink
from gcs_formation.mavlink.signing import SigningSetup
from gcs_formation.simclock import COOP_SLACK_WALL_S, COOP_SLIP_AFTER_WALL_S, SharedSimClock
from sitl_stub.faults import FaultInjector, LinkFaults, Wind
from sitl_stub.fleet_links import FleetLinks
from sitl_stub.fleet_schedule import FleetSchedule
from sitl_stub.physics import FleetPhysics
from sitl_stub.vehicle import make_vehicle
from sitl_stub.vehicle_core import VehicleSpec
from sitl_stub.vehicle_handlers import SimVehicle

TICK_PERIOD_S = 0.1
#: Real time: the loop sleeps at least this long [s, wall] between batches of steps. Each
#: wake-up costs a cold start (caches, a context switch) that at high speed-ups would cost
#: more than the step itself.
MIN_WAKE_S = 0.001
#: Real time: steps run back to back take in what arrived at least this often [s, simulated]
#: (a tenth of ArduCopter's GUID_TIMEOUT, a fifth of PX4's COM_OF_LOSS_T).
MAX_UNREAD_SIM_S = 0.2


def _lag_bucket(periods: int) -> str:
    if periods < 2:
        return str(periods)
    lo = 1 << (periods.bit_length() - 1)
    return f"{lo}-{2 * lo - 1}"


#: pauses and slips of the shared clock this long are written to the stub's log [wall s]
HICCUP_LOG_WALL_S = 0.02


@dataclass
class FleetStats:
    """Counters of :meth:`Fleet.run` / :meth:`Fleet.advance` (lateness only in real time)."""

    steps: int = 0
    late_steps: int = 0
    max_lateness_s: float = 0.0  # wall seconds a step ran after it was due, worst case
    catchup_steps: int = 0  # steps run back to back because the loop was behind
    #: real-time steps by how many step periods late they ran: "0" (< 1), "1", "2-3", "4-7", ...
    lag_steps: dict[str, int] = field(default_factory=dict)
    datagrams_in: int = 0
    datagrams_out: int = 0
    wall_s: float = 0.0
    busy_s: float = 0.0  # CPU time the loop's thread used


@dataclass(frozen=True)
class _Pace:
    """How one :meth:`Fleet.run` paces its steps [s, wall]."""

    period_s: float  # one step
    per_wake: int  # steps run per wake-up
    late_after_s: float  # a step this late is counted late
    promise_slack_wall_s: float  # a fly this overdue is waited for
    slip_after_wall_s: float  # we this late slip the shared clock instead of catching up


def _log_hiccup(t_s: float, what: str, wall_s: float) -> None:
    """One stub.log line per long pause or slip of the shared clock (why a run was slow)."""
    if wall_s >= HICCUP_LOG_WALL_S:
        print(f"sitl-stub: t={t_s:.2f} s {what} {wall_s * 1e3:.0f} ms wall", flush=True)


class Fleet(FleetLinks, FleetSchedule):
    """N vehicles of one flavour.

    Args:
        flavour: ``ardupilot`` or ``px4``.
        specs: one :class:`VehicleSpec` per vehicle (system ids must be distinct).
        transport: ``udp`` (sockets bound on ``bind_host``) or ``memory`` (see
            :meth:`client_link`; time only moves with :meth:`advance`).
        gcs_addrs: per-vehicle GCS address (udp); None = the flavour's default ports.
        vehicle_ports: per-vehicle local port (udp); 0 = ephemeral; None = flavour default.
        faults: one :class:`LinkFaults` for all vehicles, or a dict by system id. A link
            that dies (``die_at_s``) carries nothing more, either way; the vehicle's autopilot
            flies on alone, so its own timeouts act (ArduPilot GUID_TIMEOUT brakes, PX4
            COM_OF_LOSS_T runs COM_OBL_RC_ACT), as a real one's do when its radio dies.
        memory_latency_s: base latency of the in-memory links (faults come on top).
        allow_duplicate_ids: MAVLink ids stop at 255; fleets larger than that (benchmarks)
            repeat ids, each vehicle still on its own socket.
        late_after_steps: real time: a step is counted late when it runs more than this
            many wake periods after it was due (see the module docstring).
        signing: MAVLink 2 signing of every vehicle (one key and clock for the fleet;
            see :mod:`sitl_stub.vehicle`); None = off.
        wind: one :class:`Wind` for all vehicles, or a dict by system id (others calm); it
            sets the vehicles' ``SIM_WIND_*`` parameters. Gusts come from ``seed``.

    ``on_step``: None, or called with the fleet after every physics step (e.g. to record the
    true states; one attribute test per step when unset).
    """

    def __init__(
        self,
        flavour: str,
        specs: Sequence[VehicleSpec],
        *,
        transport: str = "udp",
        physics_hz: float = 50.0,
        seed: int = 0,
        bind_host: str = "127.0.0.1",
        gcs_addrs: Sequence[Addr] | None = None,
        vehicle_ports: Sequence[int] | None = None,
        faults: LinkFaults | dict[int, LinkFaults] | None = None,
        memory_latency_s: float = 0.0,
        allow_duplicate_ids: bool = False,
        late_after_steps: float = 1.0,
        signing: SigningSetup | None = None,
        wind: Wind | dict[int, Wind] | None = None,
    ) -> None:
        ids = [s.sysid for s in specs]
        if not allow_duplicate_ids and len(set(ids)) != len(ids):
            raise ValueError(f"system ids must be distinct, got {ids}")
        if transport not in ("udp", "memory"):
            raise ValueError("transport must be 'udp' or 'memory'")
        self.flavour = flavour
        self.transport = transport
        self.dt_s = 1.0 / physics_hz
        self._tick_every = max(1, round(TICK_PERIOD_S / self.dt_s))
        self.late_after_steps = late_after_steps
        self.steps_per_wake = 1
        self.min_wake_s = MIN_WAKE_S
        self.t = 0.0
        self.seed = seed
        self.signing = signing
        self.stats = FleetStats()
        n = len(specs)
        self.phys = FleetPhysics(n, np.ones((n, 3)), seed=seed)
        self._coalesce = flavour == "ardupilot"
        self._outbox: list[list[bytes]] = [[] for _ in range(n)]
        self._dirty: list[int] = []
        self._timers = []
        self._tseq = 0
        self._make_vehicles(specs, seed, signing, time.time())
        if wind is not None:
            for row, spec in enumerate(specs):
                w = wind if isinstance(wind, Wind) else wind.get(spec.sysid)
                if w is not None:
                    self.set_wind(row, w)
        self.on_step: Callable[[Fleet], None] | None = None
        # vehicle rows ticking on each step of a tick period
        self._tick_rows = [list(range(k, n, self._tick_every)) for k in range(self._tick_every)]
        self._init_faults(specs, faults, seed)
        self._streams = []
        self._sseq = 0
        self._gen = {}
        self._open_links(specs, bind_host, gcs_addrs, vehicle_ports, memory_latency_s, seed)
        self._start_streams()
        self._stop = threading.Event()

    def _make_vehicles(
        self, specs: Sequence[VehicleSpec], seed: int, signing: SigningSetup | None, wall_epoch: float
    ) -> None:
        """One vehicle per spec, row by row, sending through this fleet's links."""
        self.vehicles: list[SimVehicle] = []
        for row, spec in enumerate(specs):
            send = (
                (lambda data, row=row: self._queue(row, data))
                if self._coalesce
                else (lambda data, row=row: self._emit(row, data))
            )
            v = make_vehicle(
                self.flavour, spec, self.phys, row, send, seed=seed, wall_epoch_s=wall_epoch, signing=signing
            )
            v.on_interval_change = self._interval_changed
            v.call_at = self._call_at
            self.vehicles.append(v)

    def _init_faults(
        self, specs: Sequence[VehicleSpec], faults: LinkFaults | dict[int, LinkFaults] | None, seed: int
    ) -> None:
        """Each vehicle's link faults (one for all, or by system id; clean otherwise)."""
        if isinstance(faults, LinkFaults) or faults is None:
            fmap = {s.sysid: faults or LinkFaults() for s in specs}
        else:
            fmap = {s.sysid: faults.get(s.sysid, LinkFaults()) for s in specs}
        self.faults = [FaultInjector(fmap[s.sysid], seed, s.sysid) for s in specs]
        self._clean = [fmap[s.sysid].is_clean for s in specs]
        self._delayed = []
        self._dseq = 0

    # ------------------------------------------------------------------ info
    def vehicle(self, sysid: int) -> SimVehicle:
        for v in self.vehicles:
            if v.sysid == sysid:
                return v
        raise KeyError(sysid)

    def client_link(self, sysid: int) -> MemoryLink:
        """Memory transport: the GCS-side endpoint joined to vehicle ``sysid``."""
        return self._client[self.vehicles.index(self.vehicle(sysid))]

    def inject_faults(self, row: int, faults: LinkFaults, seed: int = 0) -> None:
        """Replace vehicle row ``row``'s link faults from now on (times stay absolute)."""
        self.faults[row] = FaultInjector(faults, seed, self.vehicles[row].sysid)
        self._clean[row] = faults.is_clean

    def set_wind(self, row: int, wind: Wind) -> None:
        """Vehicle row ``row``'s wind from now on (its ``SIM_WIND_*`` parameters). A change
        in flight is a gust front: the vehicle is pushed by it (see :mod:`sitl_stub.physics`)."""
        v = self.vehicles[row]
        for name, value in wind.params().items():
            v.params.set(name, value)
        v.apply_params()

    def invalid_counts(self) -> dict[str, int]:
        """Everything the fleet counted and ignored, summed over vehicles."""
        out: dict[str, int] = {}
        for v in self.vehicles:
            for name, value in vars(v.codec.stats).items():
                out["codec." + name] = out.get("codec." + name, 0) + value
            for name, value in vars(v.counters).items():
                out[name] = out.get(name, 0) + value
        return out

    # ------------------------------------------------------------------ stepping
    def _step_once(self) -> None:
        """One physics step of ``dt_s``: input, due datagrams and timers, physics, the ticks
        of this step's vehicle rows, due streams, then everything sent goes out."""
        stats = self.stats
        stats.steps += 1
        self.t = t = stats.steps * self.dt_s
        if self.clock is not None:
            self._recv_memory(t)
        self._release_delayed(t)
        self._run_timers(t)
        self.phys.step(self.dt_s)
        vehicles = self.vehicles
        for row in self._tick_rows[stats.steps % self._tick_every]:
            vehicles[row].tick(t)
        self._run_streams()
        self._flush()
        if self.on_step is not None:
            self.on_step(self)

    def advance(self, dt_s: float) -> None:
        """Memory or UDP transport without real time: run ``dt_s`` simulated seconds now."""
        n = max(1, round(dt_s / self.dt_s))
        for _ in range(n):
            if self._epoll is not None:
                self._read(0.0)
            self._step_once()

    def _wait(self, until: float, clock: Callable[[], float]) -> None:
        """Sleep until wall time ``until``, taking in datagrams while it is far away."""
        while True:
            remaining = until - clock()
            if remaining <= 1e-9:
                return
            whole_ms = int(remaining * 1000.0) - 1  # epoll rounds up to whole milliseconds
            if whole_ms >= 1:
                self._read(whole_ms / 1000.0 - 1e-6)
            else:
                time.sleep(remaining)  # sub-millisecond: clock_nanosleep
                return

    def stop(self) -> None:
        """Ask :meth:`run` (possibly in another thread) to return."""
        self._stop.set()

    def run(
        self,
        duration_s: float | None = None,
        speedup: float = 1.0,
        shared_clock: SharedSimClock | None = None,
    ) -> FleetStats:
        """Real time x ``speedup`` over UDP until :meth:`stop` or ``duration_s`` simulated s.

        The loop wakes every :attr:`steps_per_wake` steps (at least :attr:`min_wake_s` of
        wall time apart) and runs the steps due, then sleeps (see the module docstring).
        With ``shared_clock`` (``fly``'s embedded simulator) it publishes its time there,
        slips instead of catching up when it was late, and waits for a ``fly`` that broke
        its promise to be running (see :mod:`gcs_formation.simclock`).
        """
        if self.transport != "udp":
            raise RuntimeError("run() needs the udp transport; use advance() with memory links")
        gc.collect()
        gc.freeze()  # everything built so far lives for the whole run: never scan it again
        stats = self.stats
        clock = time.monotonic  # CLOCK_MONOTONIC: the shared clock's wall base
        pace = self._pace(speedup)
        steps0 = stats.steps
        end_steps = None if duration_s is None else steps0 + round(duration_s / self.dt_s)
        wall0 = clock()
        cpu0 = time.thread_time()
        if shared_clock is not None:
            shared_clock.publish(self.t, wall0)
        try:
            while not self._stop.is_set():
                self._read(0.0)
                k = stats.steps - steps0  # steps done
                now = clock()
                if shared_clock is not None:
                    wall0 = self._hold_then_rebase(shared_clock, pace, clock, wall0, k)
                    now = clock()
                k, wall0 = self._run_due_steps(pace, k, wall0, now, clock, shared_clock, end_steps)
                if end_steps is not None and stats.steps >= end_steps:
                    break
                # next wake: when the next batch of steps is all due
                self._wait(wall0 + (k + pace.per_wake) * pace.period_s, clock)
        finally:
            gc.unfreeze()
        stats.wall_s += clock() - wall0
        stats.busy_s += time.thread_time() - cpu0
        return stats

    def _pace(self, speedup: float) -> _Pace:
        """Step period, steps per wake-up (also :attr:`steps_per_wake`) and thresholds of a run."""
        period = self.dt_s / speedup
        per_wake = max(1, math.ceil(self.min_wake_s / period - 1e-9))
        self.steps_per_wake = per_wake
        return _Pace(
            period_s=period,
            per_wake=per_wake,
            late_after_s=self.late_after_steps * per_wake * period,
            # a broken promise, or our own lateness, beyond these is a hiccup, not loop jitter
            promise_slack_wall_s=max(COOP_SLACK_WALL_S, per_wake * period),
            slip_after_wall_s=max(COOP_SLIP_AFTER_WALL_S, per_wake * period),
        )

    def _run_due_steps(
        self,
        pace: _Pace,
        k: int,
        wall0: float,
        now: float,
        clock: Callable[[], float],
        shared_clock: SharedSimClock | None,
        end_steps: int | None,
    ) -> tuple[int, float]:
        """Run the steps due at wall time ``now`` (step k+1 is due at ``wall0 + (k+1) period``),
        counting their lateness; the new ``k`` (steps done) and ``wall0`` (moved by a slip)."""
        stats = self.stats
        hist = stats.lag_steps
        period = pace.period_s
        per_wake = pace.per_wake
        late_after = pace.late_after_s
        read_every = max(per_wake, round(MAX_UNREAD_SIM_S / self.dt_s))
        slip_after_wall_s = pace.slip_after_wall_s
        ran = 0
        while (k + 1) * period <= now - wall0 + 1e-9:
            lateness = now - wall0 - (k + 1) * period
            if shared_clock is not None and lateness > slip_after_wall_s:
                # we were descheduled: time stood still, no burst of missed steps
                shared_clock.count(slipped_wall_s=lateness)
                _log_hiccup(self.t, "slipped", lateness)
                wall0 += lateness
                lateness = 0.0
            if shared_clock is not None:
                # before the step sends anything stamped with its time: fly's clock
                # must never be behind a time_boot_ms it receives (BootClock keeps the
                # smallest receive-minus-stamp offset; one 40 ms too small was 1.2 cm
                # of B-T3 error for 20 s)
                shared_clock.publish(self.t + self.dt_s, wall0 + (k + 1) * period)
            if lateness > late_after:
                stats.late_steps += 1
            if lateness > stats.max_lateness_s:
                stats.max_lateness_s = lateness
            bucket = _lag_bucket(int(lateness / period))
            hist[bucket] = hist.get(bucket, 0) + 1
            ran += 1
            if ran > per_wake:
                stats.catchup_steps += 1
            self._step_once()
            k += 1
            if end_steps is not None and stats.steps >= end_steps:
                break
            if ran % read_every == 0:
                # a loop that never catches up (a host too slow for the speed-up) ran on
                # without reading: setpoints sent meanwhile waited 3 simulated s and
                # GUID_TIMEOUT braked the fleet (D-T1 at 25x). Read this rarely, an on-time
                # loop is as before (reading after every batch flew B-T1 at 0.009-0.016 m
                # against 0.007-0.008 m, 3 runs each at 16x: within the host's noise, but
                # not better).
                self._read(0.0)
            now = clock()
        return k, wall0

    def _hold_then_rebase(
        self,
        shared_clock: SharedSimClock,
        pace: _Pace,
        clock: Callable[[], float],
        wall0: float,
        k: int,
    ) -> float:
        """Wait for an overdue ``fly`` (:meth:`_hold_for_gcs`); if that made step k+1 late,
        simulated time stood still meanwhile: the wall base ``wall0`` moves by the delay."""
        if self._hold_for_gcs(shared_clock, pace.promise_slack_wall_s, clock) > 0:
            lateness = clock() - wall0 - (k + 1) * pace.period_s
            if lateness > 0:  # simulated time stood still while we waited
                wall0 += lateness
                shared_clock.publish(self.t, wall0 + k * pace.period_s)
        return wall0

    def _hold_for_gcs(
        self, shared_clock: SharedSimClock, slack_wall_s: float, clock: Callable[[], float]
    ) -> float:
        """Wall seconds spent waiting for a ``fly`` whose promise to be running is broken
        (by more than ``slack_wall_s``, for at most the clock's wait cap), taking in
        datagrams meanwhile; 0.0 when it kept its promise."""
        start = clock()
        cap = shared_clock.wait_cap_wall_s
        overdue = shared_clock.gcs_overdue_wall_s(start)
        if not slack_wall_s < overdue < slack_wall_s + cap:
            return 0.0
        while not self._stop.is_set():
            self._read(0.001)
            overdue = shared_clock.gcs_overdue_wall_s(clock())
            if not slack_wall_s < overdue < slack_wall_s + cap:
                break
        held = clock() - start
        shared_clock.count(paused_wall_s=held)
        _log_hiccup(self.t, "held time for the GCS", held)
        return held
