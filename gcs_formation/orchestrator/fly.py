"""``gcs-formation fly``: wire a mission to links (or the embedded simulator) and fly it.

With ``flight.simulator: embedded`` (and no ``--connect``) we bind one UDP port per vehicle
on 127.0.0.1, start ``python -m sitl_stub`` as a child process streaming to those ports,
fly, and stop it. Otherwise each vehicle's connection string (``--connect ID=URL`` or the
mission's ``flight.connections``) names its link; vehicles that share a string share a
link and are told apart by system id.

Signing (``flight.signing`` or ``FlyOptions.signing``): the key is loaded before anything
starts (a bad key fails fast, without showing it); every peer codec signs and verifies
with it (one timestamp clock for all). The embedded stub is told where the key is (the
file's path or the variable's name, which it inherits), never the key, since command lines
are public in ``ps``, and is made to require signatures.

Nothing lost in a crash: events.jsonl, flight.tlog and timeseries.csv (the rows of the
recording so far, see :class:`_LiveTimeseries`) are flushed together every
:data:`FLUSH_PERIOD_S` wall seconds and on every failsafe (both hang on the event log's
flush), so after a ``kill -9`` each file is readable up to about half a second before
it. The embedded stub runs in its own session and outlives us: its vehicles stop by
their own GUID_TIMEOUT / COM_OF_LOSS_T once our setpoints stop. At the end the files are
written whole from the full recording, as before.
"""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gcs_formation.errors import LinkError
from gcs_formation.geodesy import GeoPoint
from gcs_formation.logs import EventLog, TlogWriter, alert_line
from gcs_formation.mavlink.codec import MavCodec, fast_crc_active
from gcs_formation.mavlink.link import Link, open_link, parse_connection_string
from gcs_formation.mavlink.router import FleetRouter
from gcs_formation.mavlink.signing import SigningSetup, load_signing_key
from gcs_formation.mission.schema import LinkFaultsConfig, Mission, SigningConfig
from gcs_formation.orchestrator.core import FormationController
from gcs_formation.orchestrator.runner import FlightResult, FlightRunner, wall_clock
from gcs_formation.orchestrator.signals import StopRequested, stop_on_signals
from gcs_formation.orchestrator.timebase import FollowingClock
from gcs_formation.outputs import TimeseriesAppender, write_metrics_json, write_timeseries_csv
from gcs_formation.simulators import SimulatorRun, start_simulator

#: wall seconds between flushes of the live files (the issue asks for >= 1 per second;
#: half that keeps the promise through a slow loop iteration)
FLUSH_PERIOD_S = 0.5


@dataclass(frozen=True)
class FlyOptions:
    """Command-line choices of ``fly``."""

    out_dir: Path
    speedup: float | None = None
    connections: dict[int, str] | None = None
    gcs_forward: str | None = None
    quiet: bool = False
    plots: bool = True
    stub_args: tuple[str, ...] = ()
    signing: SigningConfig | None = None  # overrides the mission's flight.signing
    #: overrides flight.simulator ('embedded', 'ardupilot_sitl', 'px4_sitl', 'none')
    simulator: str | None = None
    #: the SITL binary (default: $GCS_FORMATION_ARDUPILOT_SITL / $GCS_FORMATION_PX4_SITL)
    sitl_binary: Path | None = None
    link_faults: LinkFaultsConfig | None = None  # overrides flight.link_faults
    #: prints one line per failsafe, link or leader event as it happens (default: stderr)
    alert: Callable[[str], None] | None = None


class _TeeLink:
    """Wraps a link so every datagram we send is also written to the tlog."""

    def __init__(self, inner: Link, tlog: TlogWriter) -> None:
        self.inner = inner
        self.tlog = tlog

    def send(self, data: bytes, addr: tuple[str, int] | None = None) -> None:
        self.tlog.write(data)
        self.inner.send(data, addr)

    def recv(self, max_datagrams: int = 64) -> list[tuple[bytes, tuple[str, int]]]:
        return self.inner.recv(max_datagrams)

    def close(self) -> None:
        self.inner.close()

    def fileno(self) -> int:
        return self.inner.fileno()


class _LiveTimeseries:
    """timeseries.csv while the formation flies: the controller's new recording samples,
    appended on every flush of the event log (see :class:`~gcs_formation.outputs.TimeseriesAppender`).

    Only the samples that go into the file are stacked (one in ``sample_step``), so a flush
    costs the control loop well under a millisecond. A write error disables it with a warning:
    the flight must not fail for its log (the final write still tries at the end).
    """

    def __init__(self, path: Path, period_s: float | None) -> None:
        self.path = path
        self.period_s = period_s
        self.appender: TimeseriesAppender | None = None
        self.closed = False

    def update(self, controller: FormationController | None) -> None:
        """Append what ``controller`` recorded since the last call, and flush."""
        if self.closed or controller is None:
            return
        rec = controller.recorder
        try:
            if self.appender is None:
                self.appender = TimeseriesAppender(self.path, rec.vehicle_ids, self.period_s)
            t_all = rec.times()
            due = self.appender.due(len(t_all), t_all[:2])
            if len(due):
                t, pos, vel, sp, lead_pos, lead_vel = rec.rows(slice(due.start, due.stop, due.step))
                # per-sample (vectorised over samples): the same numbers as on the whole recording
                lead_yaw = rec.leader_yaws(slice(due.start, due.stop, due.step))
                err = controller.formation_error_m(t, pos, vel, lead_pos, lead_vel, lead_yaw)
                self.appender.append(due, t, pos, vel, sp, err)
            self.appender.flush()
        except (OSError, ValueError) as exc:
            print(f"warning: live {self.path.name} stopped: {exc}", file=sys.stderr)
            self.close()

    def close(self) -> None:
        self.closed = True
        if self.appender is not None:
            self.appender.close()
            self.appender = None


class _SigningRouter(FleetRouter):
    """A :class:`FleetRouter` whose peer codecs all sign and verify with one setup."""

    def __init__(self, signing: SigningSetup, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.signing = signing

    def codec_for(self, link_index: int, addr: tuple[str, int] | None) -> MavCodec:
        codec = super().codec_for(link_index, addr)
        if codec.signer is None:  # new peer: set up before its first frame either way
            self.signing.apply(codec)
        return codec


def _signing(cfg: SigningConfig, mission_path: Path) -> tuple[SigningSetup, tuple[str, ...]]:
    """The setup of ``cfg`` (key loaded now) and the embedded stub's options for it.

    Raises:
        SigningKeyError: the key cannot be loaded (the message never shows key material).
    """
    if cfg.key_file is not None:
        path = Path(cfg.key_file).expanduser()
        if not path.is_absolute():
            path = mission_path.resolve().parent / path
        key = load_signing_key(file=path)
        where: tuple[str, ...] = ("--signing-key-file", str(path))
    else:
        assert cfg.key_env is not None
        key = load_signing_key(env=cfg.key_env)
        where = ("--signing-key-env", cfg.key_env)  # the child inherits our environment
    setup = SigningSetup(key, link_id=cfg.link_id, require_signed=not cfg.accept_unsigned_telemetry)
    return setup, (*where, "--require-signing")


def _plan(mission: Mission, opts: FlyOptions) -> tuple[str, dict[int, str], float]:
    """(simulator kind, connection strings, speed-up) of this flight.

    Raises:
        LinkError: a vehicle has no connection, or link faults are asked of real links.
    """
    f = mission.flight
    connections = dict(opts.connections or f.connections or {})
    kind = "none" if opts.connections else (opts.simulator or f.simulator)
    if kind != "none" and f.connections and not opts.simulator:
        kind = "none"  # the mission names its vehicles' links
    if kind == "none":
        missing = [v for v in mission.vehicle_ids if v not in connections]
        if missing:
            raise LinkError(
                f"no connection for vehicles {missing}: give --connect ID=URL or flight.connections"
            )
        if opts.link_faults or f.link_faults:
            raise LinkError(
                "flight.link_faults are simulated: they apply to a simulator "
                "(flight.simulator), never to --connect / flight.connections links"
            )
    # A simulator is flown at its speed-up; real vehicles at 1.
    speedup = opts.speedup or (f.speedup if kind != "none" else 1.0)
    return kind, connections, speedup


def fly_mission(
    mission: Mission,
    mission_path: Path,
    opts: FlyOptions,
    on_tick: Callable[[FlightRunner], None] | None = None,
) -> tuple[FlightResult, dict[str, Any]]:
    """Fly ``mission`` and write its outputs into ``opts.out_dir``; returns the result and metrics.

    SIGINT, SIGTERM, SIGHUP and SIGQUIT hold, then land the vehicles (see
    :mod:`gcs_formation.orchestrator.signals`); the outputs are written and every simulator
    process is stopped whatever ends the flight.

    Raises:
        LinkError: a connection string is bad or a port cannot be bound.
        SigningKeyError: signing is on and its key cannot be loaded (before anything starts).
        FormationError: a simulator could not be started.
    """
    started = time.monotonic()
    out = opts.out_dir
    out.mkdir(parents=True, exist_ok=True)
    f = mission.flight
    kind, connections, speedup = _plan(mission, opts)
    for url in (*connections.values(), *([opts.gcs_forward] if opts.gcs_forward else [])):
        parse_connection_string(url)  # every string checked before anything is opened
    signing_cfg = opts.signing or f.signing
    signing, stub_signing = _signing(signing_cfg, mission_path) if signing_cfg else (None, ())
    faults = opts.link_faults or f.link_faults
    alert = opts.alert or (lambda line: print(line, file=sys.stderr, flush=True))
    with contextlib.ExitStack() as resources:  # whatever happens, everything opened is closed
        events = EventLog(
            out / "events.jsonl",
            flush_period_s=FLUSH_PERIOD_S,
            on_alert=lambda record: alert(alert_line(record)),
        )
        resources.callback(events.close)
        tlog = TlogWriter(out / "flight.tlog", flush_period_s=FLUSH_PERIOD_S)
        resources.callback(tlog.close)
        live = _LiveTimeseries(out / "timeseries.csv", mission.outputs.timeseries_period_s)
        # one flush for all live files: periodic, and forced by every failsafe event
        events.flush_hooks.append(tlog.flush)
        forward = open_link(opts.gcs_forward) if opts.gcs_forward else None
        if forward is not None:
            resources.callback(forward.close)

        def on_raw(index: int, data: bytes, addr: tuple[str, int], now_s: float) -> None:
            if forward is not None:
                forward.send(data)

        router_kw: dict[str, Any] = {
            "on_raw": on_raw if forward else None,
            "on_frame": lambda fr, _t: tlog.write(fr),
        }
        router = FleetRouter(**router_kw) if signing is None else _SigningRouter(signing, **router_kw)
        resources.callback(router.close)
        events.write(
            "start",
            0.0,
            mission=mission.name,
            simulator=kind,
            embedded=kind == "embedded",
            speedup=speedup,
            fast_crc=fast_crc_active(),
            signing=signing.describe() if signing else None,
        )
        if not fast_crc_active():
            print(
                "warning: pymavlink's fast CRC (fastcrc) is not active: MAVLink encode/decode "
                "is several times slower; `pip install fastcrc`",
                file=sys.stderr,
            )
        result, simulation = _fly_on(
            mission,
            mission_path,
            opts,
            kind,
            connections,
            speedup,
            (*stub_signing, *opts.stub_args),
            faults,
            router,
            tlog,
            events,
            live,
            on_tick,
        )
        metrics = _write_outputs(mission, opts, result, kind, speedup, simulation, started)
        events.write("end", 0.0, ok=result.ok, error=result.error)
    return result, metrics


def _open_links(
    mission: Mission, connections: dict[int, str], router: FleetRouter, tlog: TlogWriter
) -> dict[int, int]:
    """One link per distinct connection string (vehicles that share one share the link,
    told apart by system id); returns each vehicle's link index."""
    link_of: dict[int, int] = {}
    by_url: dict[str, int] = {}
    for vid in mission.vehicle_ids:
        url = connections[vid]
        if url not in by_url:
            by_url[url] = router.add_link(_TeeLink(open_link(url), tlog))
        link_of[vid] = by_url[url]
    return link_of


def _loop_clock(
    sim: SimulatorRun | None, speedup: float, router: FleetRouter
) -> tuple[Callable[[], float], Callable[[float], None], FollowingClock | None]:
    """The runner's clock [simulated s] and its idle (wait on the sockets until a deadline),
    and the timebase when the clock follows the vehicles' own.

    The embedded stub shares its clock with us; anything else keeps its own, which ours
    follows (:class:`FollowingClock`)."""
    shared = sim.shared_clock if sim is not None else None
    timebase = FollowingClock(speedup) if shared is None else None
    if shared is not None:
        own_clock = wall_clock(speedup)
        clock: Callable[[], float] = lambda: shared.gcs_now_s(own_clock())  # noqa: E731
    else:
        assert timebase is not None
        clock = timebase

    def idle(deadline_s: float) -> None:
        if sim is not None:
            sim.check_alive()
        now_s = clock()
        if shared is None:
            assert timebase is not None
            wait_s = max(0.0, (deadline_s - now_s) / timebase.rate)
        else:  # the shared clock moves in the stub's steps
            wait_s = shared.wall_until(deadline_s, now_s)
            shared.promise(time.monotonic() + wait_s)
        router.wait(wait_s)

    return clock, idle, timebase


def _warn_unbounded(mission: Mission, kind: str, events: EventLog) -> None:
    """The stub flies the mission's own plant; real firmware flies an airframe the law was
    not tuned for: say, before anything flies, what nothing of ours bounds. Without
    ``safety.geofence`` a transient the law does not bound can reach the ground; a vehicle
    without ``limits.max_speed_m_s`` gets what its law's gains ask far from its slot (every
    setpoint is saturated to the mission's limits, and it has none)."""
    if mission.safety.geofence is None:
        events.write(
            "no_geofence",
            0.0,
            simulator=kind,
            why="no safety.geofence: nothing of ours keeps these vehicles above "
            "a floor or inside an area (the autopilots' own fences are theirs)",
        )
    unlimited = [v.id for v in mission.vehicles if v.limits.max_speed_m_s is None]
    if unlimited:
        events.write(
            "no_speed_limit",
            0.0,
            simulator=kind,
            vehicles=unlimited,
            why="no limits.max_speed_m_s: nothing of ours bounds these vehicles' velocity "
            "setpoints (the autopilots' own limits are theirs)",
        )


def _fly_on(
    mission: Mission,
    mission_path: Path,
    opts: FlyOptions,
    kind: str,
    connections: dict[int, str],
    speedup: float,
    stub_args: tuple[str, ...],
    faults: LinkFaultsConfig | None,
    router: FleetRouter,
    tlog: TlogWriter,
    events: EventLog,
    live: _LiveTimeseries,
    on_tick: Callable[[FlightRunner], None] | None,
) -> tuple[FlightResult, dict[str, float] | None]:
    """Start the simulator (if any), open the links and fly; the simulator is stopped and
    its temporary files removed however this ends. Returns the result and the embedded
    simulator's clock counters."""
    f = mission.flight
    link_of: dict[int, int] = {}
    sim: SimulatorRun | None = None
    simulation: dict[str, float] | None = None
    origin = GeoPoint(f.origin.lat_deg, f.origin.lon_deg, f.origin.alt_amsl_m) if f.origin else None

    def on_repeat(name: str) -> None:
        events.write("signal_ignored", 0.0, signal=name, why="the vehicles are being brought down")

    with stop_on_signals(on_repeat):
        if kind != "embedded":
            _warn_unbounded(mission, kind, events)
        try:
            if kind != "none":
                sim = start_simulator(
                    kind,
                    mission,
                    mission_path,
                    out_dir=opts.out_dir,
                    speedup=speedup,
                    binary=opts.sitl_binary,
                    stub_args=stub_args,
                    link_faults=faults,
                )
                for vid in mission.vehicle_ids:
                    link_of[vid] = router.add_link(_TeeLink(sim.links[vid], tlog))
                origin = origin or sim.origin
                events.write("simulator_started", 0.0, simulator=kind, **sim.info)
            else:
                link_of = _open_links(mission, connections, router, tlog)
            clock, idle, timebase = _loop_clock(sim, speedup, router)

            def tick(r: FlightRunner) -> None:
                # the loop's own events.maybe_flush() drives the live files; this is a second
                # driver at the view's ~2 Hz, should the loop ever stop calling it
                if on_tick is not None:
                    on_tick(r)
                events.maybe_flush()

            runner = FlightRunner(
                mission,
                router,
                link_of,
                clock=clock,
                idle=idle,
                events=events,
                on_tick=tick,
                speedup=speedup,
                timebase=timebase,
            )
            events.flush_hooks.append(lambda: live.update(runner.controller))
            if origin is not None:
                runner.origin = origin
            result = runner.fly()
        except StopRequested as exc:  # before the runner took over: nothing was armed by us
            events.write("interrupt", 0.0, phase="start", signal=exc.signal_name)
            result = FlightResult(False, None, {}, error=f"stopped by {exc.signal_name} before the flight")
        finally:
            if sim is not None and sim.shared_clock is not None:
                sim.shared_clock.release()  # never keep the simulator waiting for us
            live.close()
            if sim is not None:
                codes = sim.stop()
                simulation = sim.clock_counters
                events.write("simulator_stopped", 0.0, exit_codes=codes)
    return result, simulation


def _write_outputs(
    mission: Mission,
    opts: FlyOptions,
    result: FlightResult,
    kind: str,
    speedup: float,
    simulation: dict[str, float] | None,
    started_s: float,
) -> dict[str, Any]:
    """timeseries.csv, plots and metrics.json from the whole recording; the metrics."""
    out = opts.out_dir
    metrics: dict[str, Any] = {}
    if result.controller is not None and len(result.controller.recorder) > 0:
        rec = result.controller.recording()
        metrics = result.controller.metrics()
        if mission.leader.external:  # the error while its data was lost is an estimate
            metrics["leader_predicted"] = result.controller.leader_predicted_metrics(rec)
        write_timeseries_csv(rec, out / "timeseries.csv", mission.outputs.timeseries_period_s)
        if opts.plots and mission.outputs.plots:
            from gcs_formation.plots import phase_boundaries, write_plots

            write_plots(
                rec,
                out,
                f"{mission.name} (flown)",
                mission.timing.formation_tolerance_m,
                mission.outputs.snapshot_times_s,
                phase_boundaries(metrics),
            )
    metrics.update(
        {
            "mission": mission.name,
            "flown": True,
            "ok": result.ok,
            "error": result.error,
            "speedup": speedup,
            "simulator": kind,
            "embedded_simulator": kind == "embedded",
            "counters": result.counters,
            # how often the embedded simulator held time for us / slipped (gcs_formation.simclock)
            "simulation_clock": simulation,
            "vehicles": {str(v): r.__dict__ for v, r in result.reports.items()},
            "wall_time_s": round(time.monotonic() - started_s, 3),
        }
    )
    write_metrics_json(metrics, out / "metrics.json")
    return metrics
