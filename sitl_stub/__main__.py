"""``sitl-stub``: simulate N MAVLink vehicles over UDP, like N real SITL instances.

Examples::

    sitl-stub --vehicles 3                      # ArduCopter-like, streams to 14550/14560/14570
    sitl-stub --vehicles 2 --autopilot px4      # PX4-like, streams to 14540/14541
    sitl-stub --mission missions/diamond.yaml --speedup 5 --seed 1

Vehicle k has system id k, its own socket, and its own home (``--home`` plus an offset:
``--spacing`` metres East per vehicle, ``--offset K:N,E`` to override, or each mission
vehicle's initial North/East position). The port map is printed at start; the line that
starts with ``PORTMAP`` is the same as JSON.

Airframe speed (``SIM_SPEED_MAX``, see :mod:`sitl_stub.params`): ``--vehicles`` uses the
flavour's default (ArduPilot 11.5 m/s, the SITL quad at its 30 deg lean limit; PX4 none
beyond its MPC_* limits). ``--mission`` takes each vehicle's ``limits.max_speed_m_s``, and
no airframe limit when the mission gives none: a mission's model is the paper's plant
(point-mass or first-order, unbounded unless the mission bounds it), ``simulate`` flies it
so, and ``fly`` through the stub must not clip what that plant would fly (back-stepping
transients command ~130 m/s, unsaturated in the paper). The mission's per-axis bounds and
side-slip cone are the *formation's* constraint set, applied by the orchestrator to its
setpoints, not physics: an airframe can hover and climb outside it (a pigeon mission
demands vE >= 1 m/s). ``--param SIM_SPEED_MAX=...`` overrides both.

Wind: ``--wind SPEED[,FROM_DEG[,GUST_STD[,GUST_TAU]]][@K]`` (m/s, deg the wind blows from,
m/s, s; repeatable, ``@K`` for vehicle K only, which overrides the fleet-wide one), e.g.
``--wind 5,270,1.5`` (5 m/s from the West, 1.5 m/s gusts). It sets the vehicles'
``SIM_WIND_*`` parameters; the gusts are drawn from ``--seed`` (model: :mod:`sitl_stub.physics`).

MAVLink 2 signing: ``--signing-key-file F`` or ``--signing-key-env NAME`` (formats in
:mod:`gcs_formation.mavlink.signing`; never the key itself on the command line, which
``ps`` shows) makes every vehicle sign its telemetry and refuse frames with a bad or
replayed signature; ``--require-signing`` refuses unsigned frames too. Refusals are
counted (``rejected_*`` in the final STATS line) and answered with a STATUSTEXT.

A bad option value (an address, a home, an id that is not a vehicle, a port out of range)
ends the program before any socket is bound: one line ``sitl-stub: error: ...`` on stderr
naming the option, the value and what was expected, exit code 2.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
from collections.abc import Sequence
from pathlib import Path

from gcs_formation.errors import FormationError
from gcs_formation.geodesy import GeoPoint, ned_to_geodetic
from gcs_formation.mavlink.codec import fast_crc_active
from gcs_formation.mavlink.signing import SigningSetup, load_signing_key
from gcs_formation.simclock import SharedSimClock
from sitl_stub.faults import BlackoutWindow, LinkFaults, Wind
from sitl_stub.fleet import Fleet, default_gcs_port
from sitl_stub.vehicle import VehicleSpec

_TRAFFIC = ("codec.frames_sent", "codec.bytes_sent", "codec.frames_received", "codec.bytes_received")
_INVALID = ("wrong_target", "sp_bad_frame", "sp_bad_mask", "sp_nonfinite", "cmd_bad_params", "param_unknown")
DEFAULT_HOME = "-35.363262,149.165237,584.0"  # ArduPilot SITL's default (CMAC)


_HOME_FORM = "LAT,LON,ALT (3 numbers: deg, deg, m AMSL)"
_OFFSET_FORM = "K:N,E (vehicle id, North and East metres)"
_DIE_FORM = "K:T (vehicle id, simulated seconds >= 0)"
_GCS_FORM = "HOST:PORT[,HOST:PORT...] with PORT 1..65535"


def _floats(text: str, n: int, what: str, expected: str) -> list[float]:
    """``n`` comma-separated finite numbers; else FormationError ``{what}: expected {expected}``."""
    try:
        vals = [float(p) for p in text.split(",")]
    except ValueError:
        vals = []
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise FormationError(f"{what}: expected {expected}")
    return vals


def _addr(item: str, option_value: str) -> tuple[str, int]:
    """One ``HOST:PORT`` of ``--gcs`` (empty HOST = 127.0.0.1)."""
    host, _, port = item.rpartition(":")
    if not port.isdigit() or not 1 <= int(port) <= 65535:
        raise FormationError(f"--gcs {option_value!r}: expected {_GCS_FORM}, got {item!r}")
    return host or "127.0.0.1", int(port)


def _known_id(option: str, item: str, k: int, ids: Sequence[int]) -> int:
    if k not in ids:
        raise FormationError(f"{option} {item!r}: expected K one of the vehicle ids {list(ids)}, got {k}")
    return k


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sitl-stub", description=__doc__.split("\n\n")[0])
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--vehicles", type=int, metavar="N", help="number of vehicles (ids 1..N)")
    src.add_argument("--mission", metavar="FILE", help="vehicles, models and homes from a mission")
    p.add_argument("--autopilot", choices=("ardupilot", "px4"), default="ardupilot")
    p.add_argument(
        "--speedup",
        type=float,
        default=1.0,
        metavar="K",
        help="simulated seconds per wall second (physics, rates, timeouts)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of every random process")
    p.add_argument(
        "--home",
        default=DEFAULT_HOME,
        metavar="LAT,LON,ALT",
        help="home of vehicle 1 / the mission origin [deg, deg, m AMSL]",
    )
    p.add_argument(
        "--spacing",
        type=float,
        default=5.0,
        metavar="M",
        help="--vehicles: home k is (k-1)*M metres East of --home",
    )
    p.add_argument(
        "--offset",
        action="append",
        default=[],
        metavar="K:N,E",
        help="home of vehicle K at North,East metres from --home (repeatable)",
    )
    p.add_argument(
        "--gcs",
        metavar="HOST:PORT[,HOST:PORT...]",
        help="GCS address of vehicle 1 (others follow the flavour's port stride) or one address per vehicle",
    )
    p.add_argument("--bind", default="127.0.0.1", metavar="HOST", help="address vehicle sockets bind")
    p.add_argument(
        "--vehicle-port",
        type=int,
        default=None,
        metavar="BASE",
        help="vehicle k binds BASE+k-1 (0 = ephemeral); default px4 14580+, ardupilot 0",
    )
    p.add_argument(
        "--warmup",
        type=float,
        default=None,
        metavar="S",
        help="simulated seconds until arming is possible (default ardupilot 40 as ArduCopter SITL, px4 1)",
    )
    p.add_argument("--physics-hz", type=float, default=50.0)
    p.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="parameter override for every vehicle (repeatable)",
    )
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S simulated seconds")
    p.add_argument(
        "--clock-file",
        default=None,
        metavar="FILE",
        help="share simulated time with a cooperating GCS through this file "
        "(gcs-formation fly's embedded simulator; see gcs_formation.simclock)",
    )
    f = p.add_argument_group("faults (deterministic under --seed)")
    f.add_argument("--loss", type=float, default=0.0, help="loss probability, both directions")
    f.add_argument("--loss-up", type=float, default=None, help="GCS->vehicle loss probability")
    f.add_argument("--loss-down", type=float, default=None, help="vehicle->GCS loss probability")
    f.add_argument("--latency", type=float, default=0.0, metavar="S")
    f.add_argument("--jitter", type=float, default=0.0, metavar="S")
    f.add_argument("--duplicate", type=float, default=0.0, metavar="P")
    f.add_argument("--reorder", type=float, default=0.0, metavar="P")
    f.add_argument(
        "--blackout",
        action="append",
        default=[],
        metavar="START:END[:DIR][@K]",
        help="drop traffic in DIR (up/down/both) during [START, END) s, for vehicle K or all",
    )
    f.add_argument(
        "--die",
        action="append",
        default=[],
        metavar="K:T",
        help="vehicle K stops answering at T simulated seconds",
    )
    w = p.add_argument_group("wind (gusts deterministic under --seed)")
    w.add_argument(
        "--wind",
        action="append",
        default=[],
        metavar="SPEED[,FROM[,GUST[,TAU]]][@K]",
        help="mean wind [m/s] from FROM [deg], gust std [m/s] and correlation time [s], "
        "for vehicle K or all (repeatable)",
    )
    s = p.add_argument_group("MAVLink 2 signing (the key never goes on the command line)")
    key = s.add_mutually_exclusive_group()
    key.add_argument(
        "--signing-key-file",
        metavar="FILE",
        help="key file: 32 raw bytes, 64 hex digits or a passphrase line",
    )
    key.add_argument(
        "--signing-key-env", metavar="NAME", help="environment variable holding the key (same formats)"
    )
    s.add_argument(
        "--require-signing",
        action="store_true",
        help="refuse unsigned frames (needs a key); bad signatures are always refused",
    )
    s.add_argument(
        "--signing-link-id",
        type=int,
        default=0,
        metavar="ID",
        help="link id of the vehicles' signatures (0..255)",
    )
    return p


def signing_from_args(args: argparse.Namespace) -> SigningSetup | None:
    """The fleet's signing setup from the ``--signing-*`` options; None when off."""
    if args.signing_key_file is None and args.signing_key_env is None:
        if args.require_signing:
            raise FormationError("--require-signing needs --signing-key-file or --signing-key-env")
        return None
    if not 0 <= args.signing_link_id <= 255:
        raise FormationError("--signing-link-id must be 0..255")
    key = load_signing_key(file=args.signing_key_file, env=args.signing_key_env)
    return SigningSetup(key, link_id=args.signing_link_id, require_signed=args.require_signing)


def specs_from_args(args: argparse.Namespace) -> list[VehicleSpec]:
    """Vehicle specs from ``--vehicles``/``--mission``, ``--home`` and offsets."""
    lat, lon, alt = _floats(args.home, 3, f"--home {args.home!r}", _HOME_FORM)
    lat_text, lon_text, _ = (part.strip() for part in args.home.split(","))  # quoted as given
    if not -90.0 <= lat <= 90.0:
        raise FormationError(f"--home {args.home!r}: expected latitude in [-90, 90] deg, got {lat_text}")
    if not -180.0 <= lon <= 180.0:
        raise FormationError(f"--home {args.home!r}: expected longitude in [-180, 180] deg, got {lon_text}")
    origin = GeoPoint(lat, lon, alt)
    params: dict[str, float] = {}
    for item in args.param:
        name, sep, value = item.partition("=")
        if not sep:
            raise FormationError(f"--param {item!r}: expected NAME=VALUE")
        params[name.strip()] = float(value)
    offsets: dict[int, tuple[float, float]] = {}
    for item in args.offset:
        k, sep, ne = item.partition(":")
        if not sep or not k.isdigit():
            raise FormationError(f"--offset {item!r}: expected {_OFFSET_FORM}")
        n, e = _floats(ne, 2, f"--offset {item!r}", _OFFSET_FORM)
        offsets[int(k)] = (n, e)
    specs: list[VehicleSpec] = []
    if args.mission:
        from gcs_formation.mission.loader import load_mission
        from gcs_formation.mission.schema import FirstOrderModelConfig, PointMass3DOFModelConfig

        mission = load_mission(args.mission)
        _check_offset_ids(args.offset, [v.id for v in mission.vehicles])
        for v in mission.vehicles:
            n, e = offsets.get(v.id, v.initial.position_ned_m[:2])
            m = v.model
            if isinstance(m, FirstOrderModelConfig):
                tau = tuple(m.tau_s)
            elif isinstance(m, PointMass3DOFModelConfig):
                tau = (m.tau_speed_s,) * 3  # the stub flies it as a first-order lag
            else:
                tau = (0.0, 0.0, 0.0)
            # the airframe flies what the mission's plant flies (module docstring)
            vparams = {"SIM_SPEED_MAX": v.limits.max_speed_m_s or 0.0, **params}
            specs.append(
                VehicleSpec(
                    v.mavlink_system_id,
                    ned_to_geodetic((n, e, 0.0), origin),
                    tau,
                    vparams,
                    args.warmup,
                    v.initial.yaw_deg,
                )
            )
    else:
        if args.vehicles < 1 or args.vehicles > 254:
            raise FormationError("--vehicles must be 1..254")
        _check_offset_ids(args.offset, range(1, args.vehicles + 1))
        for k in range(1, args.vehicles + 1):
            n, e = offsets.get(k, (0.0, (k - 1) * args.spacing))
            specs.append(
                VehicleSpec(k, ned_to_geodetic((n, e, 0.0), origin), None, dict(params), args.warmup)
            )
    return specs


def _check_offset_ids(items: Sequence[str], ids: Sequence[int]) -> None:
    for item in items:
        _known_id("--offset", item, int(item.partition(":")[0]), ids)


def faults_from_args(args: argparse.Namespace, ids: Sequence[int]) -> dict[int, LinkFaults]:
    windows: dict[int | None, list[BlackoutWindow]] = {}
    for item in args.blackout:
        spec, _, who = item.partition("@")
        parts = spec.split(":")
        if len(parts) not in (2, 3):
            raise FormationError(f"--blackout {item!r}: expected START:END[:DIR][@K]")
        w = BlackoutWindow(float(parts[0]), float(parts[1]), parts[2] if len(parts) == 3 else "both")
        windows.setdefault(int(who) if who else None, []).append(w)
    deaths: dict[int, float] = {}
    for item in args.die:
        k, sep, t = item.partition(":")
        try:
            t_s = float(t)
        except ValueError:
            t_s = math.nan
        if not sep or not k.isdigit() or not 0.0 <= t_s < math.inf:
            raise FormationError(f"--die {item!r}: expected {_DIE_FORM}")
        deaths[_known_id("--die", item, int(k), ids)] = t_s
    out = {}
    for k in ids:
        out[k] = LinkFaults(
            loss_up=args.loss if args.loss_up is None else args.loss_up,
            loss_down=args.loss if args.loss_down is None else args.loss_down,
            latency_s=args.latency,
            jitter_s=args.jitter,
            duplicate=args.duplicate,
            reorder=args.reorder,
            blackouts=tuple(windows.get(None, []) + windows.get(k, [])),
            die_at_s=deaths.get(k),
        )
    return out


def wind_from_args(args: argparse.Namespace, ids: Sequence[int]) -> dict[int, Wind]:
    """Each vehicle's wind from ``--wind`` (a ``@K`` entry overrides the fleet-wide one)."""
    every: Wind | None = None
    by_id: dict[int, Wind] = {}
    for item in args.wind:
        spec, _, who = item.partition("@")
        if who and not who.isdigit():
            raise FormationError(f"--wind {item!r}: expected SPEED[,FROM[,GUST[,TAU]]][@K]")
        wind = Wind.parse(spec)
        if who:
            by_id[int(who)] = wind
        else:
            every = wind
    out: dict[int, Wind] = {}
    for k in ids:
        wind = by_id.get(k, every)
        if wind is not None:
            out[k] = wind
    return out


def fleet_from_args(args: argparse.Namespace) -> Fleet:
    specs = specs_from_args(args)
    gcs_addrs = None
    if args.gcs is not None:
        given = [_addr(a, args.gcs) for a in args.gcs.split(",")]
        if len(given) == len(specs):
            gcs_addrs = given
        elif len(given) == 1:
            host, port = given[0]
            base = default_gcs_port(args.autopilot, 1)
            strides = {s.sysid: default_gcs_port(args.autopilot, s.sysid) - base for s in specs}
            far = max(strides, key=strides.__getitem__)
            if port + strides[far] > 65535:
                raise FormationError(
                    f"--gcs {args.gcs!r}: expected PORT 1..{65535 - strides[far]} "
                    f"(vehicle {far} streams to PORT+{strides[far]})"
                )
            gcs_addrs = [(host, port + strides[s.sysid]) for s in specs]
        else:
            raise FormationError(
                f"--gcs {args.gcs!r}: expected 1 or {len(specs)} addresses, got {len(given)}"
            )
    ports = None
    if args.vehicle_port is not None:
        base, n = args.vehicle_port, len(specs)
        if not (base == 0 or 1 <= base <= 65536 - n):
            raise FormationError(
                f"--vehicle-port {base}: expected 0 (any free port) or 1..{65536 - n} "
                f"(vehicle k of {n} binds BASE+k-1)"
            )
        ports = [0 if base == 0 else base + i for i in range(n)]
    return Fleet(
        args.autopilot,
        specs,
        physics_hz=args.physics_hz,
        seed=args.seed,
        bind_host=args.bind,
        gcs_addrs=gcs_addrs,
        vehicle_ports=ports,
        faults=faults_from_args(args, [s.sysid for s in specs]),
        wind=wind_from_args(args, [s.sysid for s in specs]) or None,
        signing=signing_from_args(args),
    )


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        fleet = fleet_from_args(args)
    except (FormationError, KeyError, ValueError) as exc:
        print(f"sitl-stub: error: {exc}", file=sys.stderr)
        return 2
    rows = fleet.port_map()
    print(
        f"sitl-stub: {len(rows)} {args.autopilot} vehicle(s), speedup {args.speedup:g}, "
        f"seed {args.seed}, fast CRC {'on' if fast_crc_active() else 'OFF'}"
    )
    if fleet.signing is not None:
        print(f"sitl-stub: signing on: {fleet.signing.describe()}")
    for r in rows:
        print(f"  sysid {r['sysid']:>3}  socket {r['vehicle']:<21}  streams to {r['gcs']}")
    print("PORTMAP " + json.dumps(rows), flush=True)

    def _stop(signum: int, frame: object) -> None:
        fleet.stop()

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    shared = SharedSimClock(Path(args.clock_file), args.speedup) if args.clock_file else None
    try:
        stats = fleet.run(duration_s=args.duration, speedup=args.speedup, shared_clock=shared)
    finally:
        fleet.close()
    counts = fleet.invalid_counts()
    ignored = sum(v for k, v in counts.items() if k.startswith("codec.") and k not in _TRAFFIC)
    ignored += sum(v for k, v in counts.items() if not k.startswith("codec.") and k in _INVALID)
    print(
        f"sitl-stub: stopped at t={fleet.t:.2f} s simulated, {stats.steps} steps, "
        f"{stats.late_steps} late (worst {stats.max_lateness_s * 1e3:.1f} ms), "
        f"{ignored} invalid inputs ignored",
        flush=True,
    )
    print(
        "STATS "
        + json.dumps(
            {
                "t_s": fleet.t,
                "steps": stats.steps,
                "late_steps": stats.late_steps,
                "max_lateness_ms": round(stats.max_lateness_s * 1e3, 2),
                "steps_per_wake": fleet.steps_per_wake,
                "lag_steps": stats.lag_steps,
                "datagrams_in": stats.datagrams_in,
                "datagrams_out": stats.datagrams_out,
                **counts,
                **(shared.counters() if shared else {}),
            }
        ),
        flush=True,
    )
    if shared is not None:
        shared.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
