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
import signal
import sys
from collections.abc import Sequence
from pathlib import Path

from gcs_formation.errors import FormationError
from gcs_formation.mavlink.codec import fast_crc_active
from gcs_formation.simclock import SharedSimClock
from sitl_stub.options import fleet_from_args

_TRAFFIC = ("codec.frames_sent", "codec.bytes_sent", "codec.frames_received", "codec.bytes_received")
_INVALID = ("wrong_target", "sp_bad_frame", "sp_bad_mask", "sp_nonfinite", "cmd_bad_params", "param_unknown")
DEFAULT_HOME = "-35.363262,149.165237,584.0"  # ArduPilot SITL's default (CMAC)


def build_parser() -> argparse.ArgumentParser:
    """The ``sitl-stub`` options, in the order ``--help`` lists them."""
    p = argparse.ArgumentParser(prog="sitl-stub", description=__doc__.split("\n\n")[0])
    _add_vehicle_options(p)
    _add_network_options(p)
    _add_run_options(p)
    _add_fault_options(p)
    _add_wind_options(p)
    _add_signing_options(p)
    return p


def _add_vehicle_options(p: argparse.ArgumentParser) -> None:
    """Which vehicles, which autopilot, how fast, and where they start."""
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


def _add_network_options(p: argparse.ArgumentParser) -> None:
    """Where the vehicles stream to and which sockets they bind."""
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


def _add_run_options(p: argparse.ArgumentParser) -> None:
    """Warm-up, physics rate, parameter overrides, duration and the shared clock."""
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


def _add_fault_options(p: argparse.ArgumentParser) -> None:
    """Link faults: loss, latency, jitter, duplicates, reordering, blackouts, deaths."""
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


def _add_wind_options(p: argparse.ArgumentParser) -> None:
    """Mean wind and gusts, per vehicle or fleet-wide."""
    w = p.add_argument_group("wind (gusts deterministic under --seed)")
    w.add_argument(
        "--wind",
        action="append",
        default=[],
        metavar="SPEED[,FROM[,GUST[,TAU]]][@K]",
        help="mean wind [m/s] from FROM [deg], gust std [m/s] and correlation time [s], "
        "for vehicle K or all (repeatable)",
    )


def _add_signing_options(p: argparse.ArgumentParser) -> None:
    """MAVLink 2 signing: where the key comes from, and the policy."""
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
