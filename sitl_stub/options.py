"""From parsed ``sitl-stub`` options to a fleet: vehicle specs, link faults, wind, signing.

Each ``*_from_args`` takes the :class:`argparse.Namespace` of
:func:`sitl_stub.__main__.build_parser` (option semantics in :mod:`sitl_stub.__main__`).
A bad value (an address, a home, an id that is not a vehicle, a port out of range) raises
:class:`~gcs_formation.errors.FormationError` naming the option, the value and what was
expected, before any socket is bound; ``main`` prints it as ``sitl-stub: error: ...``.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence

from gcs_formation.errors import FormationError
from gcs_formation.geodesy import GeoPoint, ned_to_geodetic
from gcs_formation.mavlink.signing import SigningSetup, load_signing_key
from sitl_stub.faults import BlackoutWindow, LinkFaults, Wind
from sitl_stub.fleet import Fleet
from sitl_stub.fleet_links import default_gcs_port
from sitl_stub.vehicle_core import VehicleSpec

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
