"""Command line: thin. Parse arguments, call the library, map errors to exit codes.

Exit codes: 0 success; 1 a run failed (FormationError); 2 bad input (mission file or
arguments). Errors are one line on stderr, never a traceback.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

import click

from gcs_formation import __version__
from gcs_formation.errors import FormationError, MissionConfigError
from gcs_formation.mission.loader import load_mission

if TYPE_CHECKING:
    from gcs_formation.mission.schema import LinkFaultsConfig, Mission, SigningConfig
    from gcs_formation.orchestrator.runner import FlightResult

EXIT_RUN_FAILED = 1
EXIT_BAD_INPUT = 2


def _fail(message: str, code: int) -> NoReturn:
    click.echo(f"error: {message}", err=True)
    sys.exit(code)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="gcs-formation")
def cli() -> None:
    """gcs-formation: formation laws for MAVLink vehicles, offline or on the wire."""


def _load_or_exit(mission_file: Path) -> Mission:
    """The mission, or exit 2 with the loader's one line (file, key path, what was expected)."""
    try:
        return load_mission(mission_file)
    except MissionConfigError as exc:
        _fail(str(exc), EXIT_BAD_INPUT)


def _output_dir(out_dir: Path) -> Path:
    """``out_dir``, created; exit 2 if it cannot be."""
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        _fail(f"{out_dir}: cannot create the output directory: {exc.strerror}", EXIT_BAD_INPUT)
    return out_dir


@cli.command()
@click.argument("mission_file", type=click.Path(dir_okay=False, path_type=Path))
def validate(mission_file: Path) -> None:
    """Check MISSION_FILE against the mission schema (v1, or v2 with phases); exit 0 if good, 2 if not."""
    mission = _load_or_exit(mission_file)
    click.echo(
        f"{mission_file}: ok ({mission.formation.law}, {len(mission.vehicles)} vehicles, "
        f"{mission.timing.duration_s:g} s)"
    )


@cli.command()
@click.argument("mission_file", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Output directory (default: out/<mission name>-plan).",
)
@click.option("--no-plots", is_flag=True, help="Skip the PNG plots.")
def plan(mission_file: Path, out_dir: Path | None, no_plots: bool) -> None:
    """Check MISSION_FILE without flying: every transition planned separated, separation,
    geofence and speed limits over the whole planned flight, every phase formed. Writes
    plan.geojson and plan.kml (latitude/longitude about the mission origin), metrics.json
    and plots; exit 0 if the plan holds, 2 with each violation if not."""
    from gcs_formation.outputs import write_metrics_json
    from gcs_formation.preflight import planned_paths, violations, write_geojson, write_kml
    from gcs_formation.simulate import simulate as run_simulation

    mission = _load_or_exit(mission_file)
    out_dir = _output_dir(out_dir or Path("out") / f"{mission.name}-plan")
    try:
        result = run_simulation(mission)
    except FormationError as exc:
        _fail(str(exc), EXIT_RUN_FAILED)
    paths = planned_paths(mission, result.recording, result.metrics)
    write_geojson(paths, out_dir / "plan.geojson")
    write_kml(paths, out_dir / "plan.kml", mission.name)
    write_metrics_json(result.metrics, out_dir / "metrics.json")
    if mission.outputs.plots and not no_plots:
        from gcs_formation.plots import phase_boundaries, write_plots

        write_plots(
            result.recording,
            out_dir,
            f"{mission.name} (plan)",
            mission.timing.formation_tolerance_m,
            mission.outputs.snapshot_times_s,
            phase_boundaries(result.metrics),
        )
    for s in result.metrics.get("phases") or []:
        extra = (
            f"planned {s['plan']['duration_s']:.1f} s ({s['plan']['fallback'] or 'CAPT'}), "
            f"planned min separation {s['plan']['planned_min_separation_m']:.2f} m"
            if s["kind"] == "transition"
            else f"formed after {s['formation_time_s']} s"
        )
        click.echo(
            f"  {s['t_start_s']:7.1f} s  {s['name']}: {extra}, min separation {s['min_separation_m']:.2f} m"
        )
    found = violations(mission, result.recording, result.metrics)
    if found:
        _fail(
            f"{mission_file}: the plan breaks the mission's limits:\n"
            + "\n".join(f"  {mission_file}: {v}" for v in found),
            EXIT_BAD_INPUT,
        )
    click.echo(f"{mission_file}: plan ok; wrote {out_dir}/plan.geojson, plan.kml, metrics.json")


@cli.command()
@click.argument("mission_file", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Output directory (default: out/<mission name>).",
)
@click.option("--no-plots", is_flag=True, help="Skip the PNG plots.")
@click.option("--quiet", "-q", is_flag=True, help="No progress bar or summary.")
def simulate(mission_file: Path, out_dir: Path | None, no_plots: bool, quiet: bool) -> None:
    """Run MISSION_FILE offline (models + law, no MAVLink) and write its outputs."""
    from gcs_formation.outputs import write_metrics_json, write_timeseries_csv
    from gcs_formation.simulate import simulate as run_simulation

    mission = _load_or_exit(mission_file)
    out_dir = _output_dir(out_dir or Path("out") / mission.name)

    started = time.perf_counter()
    try:
        if quiet:
            result = run_simulation(mission)
        else:
            from rich.progress import Progress

            with Progress(transient=True) as bar:
                task = bar.add_task(f"simulating {mission.name}", total=1.0)
                result = run_simulation(mission, progress=lambda f: bar.update(task, completed=f))
    except FormationError as exc:
        _fail(str(exc), EXIT_RUN_FAILED)
    wall_s = time.perf_counter() - started
    result.metrics["wall_time_s"] = wall_s
    rows = write_timeseries_csv(
        result.recording, out_dir / "timeseries.csv", mission.outputs.timeseries_period_s
    )
    write_metrics_json(result.metrics, out_dir / "metrics.json")
    plots = []
    if mission.outputs.plots and not no_plots:
        from gcs_formation.plots import phase_boundaries, write_plots

        plots = write_plots(
            result.recording,
            out_dir,
            mission.name,
            mission.timing.formation_tolerance_m,
            mission.outputs.snapshot_times_s,
            phase_boundaries(result.metrics),
        )
    if not quiet:
        m = result.metrics
        t_form = m["formation_time_s"]
        click.echo(
            f"{mission.name}: {m['law']}, {m['duration_s']:g} s simulated in {wall_s:.1f} s; "
            f"formed at {'never' if t_form is None else f'{t_form:.1f} s'} "
            f"(tolerance {m['formation_tolerance_m']:g} m); final error "
            f"{m['final_formation_error_m']:.4f} m; min separation {m['min_separation_m']:.2f} m"
        )
        click.echo(
            f"wrote {out_dir}/timeseries.csv ({rows} rows), metrics.json"
            + "".join(f", {p.name}" for p in plots)
        )


def _link_faults(
    base: LinkFaultsConfig | None, loss: float | None, latency_s: float | None, seed: int | None
) -> LinkFaultsConfig | None:
    """The mission's ``flight.link_faults`` with the command line's overrides (None: none)."""
    from gcs_formation.mission.schema import LinkFaultsConfig

    if loss is None and latency_s is None and seed is None:
        return None  # fly_mission takes the mission's own
    update: dict[str, float | int | None] = {
        k: v for k, v in (("loss", loss), ("latency_s", latency_s), ("seed", seed)) if v is not None
    }
    if loss is not None:  # one loss each way, as the option says
        update.update(loss_up=None, loss_down=None)
    return (base or LinkFaultsConfig()).model_copy(update=update)


def _checked_url(option: str, item: str, url: str) -> str:
    """``url`` (given as ``item`` of ``option``), stripped; exits with EXIT_BAD_INPUT if it
    does not parse."""
    from gcs_formation.errors import LinkError
    from gcs_formation.mavlink.link import parse_connection_string

    try:
        parse_connection_string(url)
    except LinkError as exc:
        _fail(f"{option} {item!r}: {exc}", EXIT_BAD_INPUT)
    return url.strip()


def _connections(mission: Mission, connect: tuple[str, ...]) -> dict[int, str]:
    """``--connect ID=URL`` items as {vehicle id: URL}; each fully checked, in order, before
    anything is bound or started (exits 2 naming the bad item)."""
    connections: dict[int, str] = {}
    for item in connect:
        vid, sep, url = item.partition("=")
        if not sep or not vid.strip().isdigit() or int(vid) not in mission.vehicle_ids:
            _fail(
                f"--connect {item!r}: expected ID=URL with ID one of {list(mission.vehicle_ids)}",
                EXIT_BAD_INPUT,
            )
        url = _checked_url("--connect", item, url)
        if int(vid) in connections:
            _fail(f"--connect {int(vid)}=... given twice: expected one URL per vehicle", EXIT_BAD_INPUT)
        connections[int(vid)] = url
    return connections


def _signing_override(
    mission: Mission, signing_key_file: Path | None, signing_key_env: str | None
) -> SigningConfig | None:
    """The signing config the command line asks for (None: the mission's own)."""
    from pydantic import ValidationError

    from gcs_formation.mission.schema import SigningConfig

    if signing_key_file is not None and signing_key_env is not None:
        _fail("give --signing-key-file or --signing-key-env, not both", EXIT_BAD_INPUT)
    if signing_key_file is not None or signing_key_env is not None:
        base = mission.flight.signing
        try:  # the mission's link id and telemetry policy stay; only the key source changes
            return SigningConfig(
                key_file=None if signing_key_file is None else str(signing_key_file.resolve()),
                key_env=signing_key_env,
                link_id=base.link_id if base else 0,
                accept_unsigned_telemetry=base.accept_unsigned_telemetry if base else False,
            )
        except ValidationError:
            _fail(
                f"--signing-key-env {signing_key_env!r}: expected an environment variable name",
                EXIT_BAD_INPUT,
            )
    return None


def _separation_line(mission: Mission) -> str:
    """What keeps the vehicles apart in this flight, for the console (a warning when nothing)."""
    d_min_m = mission.safety.separation_m
    if d_min_m is None:
        why = "safety.separation: off" if mission.safety.separation == "off" else "no safety.min_separation_m"
        return f"warning: separation shield off ({why}): nothing but the law keeps the vehicles apart"
    return f"separation shield on: {d_min_m:g} m between any two vehicles (safety.min_separation_m)"


def _print_summary(mission: Mission, result: FlightResult, metrics: dict[str, Any], out_dir: Path) -> None:
    """One line per vehicle (how it ended), then the formation's figures."""
    for report_vid, rep in result.reports.items():
        click.echo(
            f"  vehicle {report_vid}: {rep.autopilot}, ended {rep.final_mode}, "
            f"{'armed' if rep.final_armed else 'disarmed'}" + (f"; error: {rep.error}" if rep.error else "")
        )
    if metrics.get("formation_time_s", "missing") != "missing":
        t_form = metrics["formation_time_s"]
        click.echo(
            f"{mission.name}: formed at {'never' if t_form is None else f'{t_form:.1f} s'}, final "
            f"error {metrics['final_formation_error_m']:.3f} m, min separation "
            f"{metrics['min_separation_m']:.2f} m; outputs in {out_dir}"
        )


@cli.command()
@click.argument("mission_file", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--speedup",
    type=float,
    default=None,
    help="Embedded simulator speed-up (default: the mission's flight.speedup).",
)
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Output directory (default: out/<mission name>-fly).",
)
@click.option(
    "--connect",
    "connect",
    multiple=True,
    metavar="ID=URL",
    help="Fly vehicle ID over URL (udpin:H:P, udpout:H:P, tcp:H:P, DEVICE,BAUD); repeatable.",
)
@click.option(
    "--gcs-forward",
    default=None,
    metavar="URL",
    help="Forward all telemetry to a GCS, e.g. udpout:127.0.0.1:14550.",
)
@click.option("--no-plots", is_flag=True, help="Skip the PNG plots.")
@click.option("--quiet", "-q", is_flag=True, help="No live view or summary.")
@click.option(
    "--signing-key-file",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Sign MAVLink 2 with the key in this file (32 raw bytes, 64 hex digits or a "
    "passphrase line); overrides flight.signing.",
)
@click.option(
    "--signing-key-env",
    default=None,
    metavar="NAME",
    help="Sign MAVLink 2 with the key in environment variable NAME (same formats).",
)
@click.option(
    "--simulator",
    type=click.Choice(["embedded", "ardupilot_sitl", "px4_sitl"]),
    default=None,
    help="Start this simulator under the mission (overrides flight.simulator).",
)
@click.option(
    "--sitl-binary",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="The arducopter / px4 SITL binary (default: $GCS_FORMATION_ARDUPILOT_SITL / "
    "$GCS_FORMATION_PX4_SITL).",
)
@click.option(
    "--link-loss",
    type=click.FloatRange(0.0, 1.0),
    default=None,
    metavar="P",
    help="Simulated link loss each way, 0..1 (overrides flight.link_faults.loss).",
)
@click.option(
    "--link-latency",
    type=click.FloatRange(0.0, 10.0),
    default=None,
    metavar="S",
    help="Simulated one-way link latency [s] (overrides flight.link_faults.latency_s).",
)
@click.option(
    "--fault-seed",
    type=click.IntRange(0),
    default=None,
    metavar="N",
    help="Seed of the simulated link faults (overrides flight.link_faults.seed).",
)
def fly(
    mission_file: Path,
    speedup: float | None,
    out_dir: Path | None,
    connect: tuple[str, ...],
    gcs_forward: str | None,
    no_plots: bool,
    quiet: bool,
    signing_key_file: Path | None,
    signing_key_env: str | None,
    simulator: str | None,
    sitl_binary: Path | None,
    link_loss: float | None,
    link_latency: float | None,
    fault_seed: int | None,
) -> None:
    """Fly MISSION_FILE on MAVLink vehicles (the embedded SITL stub by default).

    Exit 0 only if the mission completed and every vehicle ended as planned.
    """
    from gcs_formation.mavlink.signing import SigningKeyError
    from gcs_formation.orchestrator.fly import FlyOptions, fly_mission

    mission = _load_or_exit(mission_file)
    connections = _connections(mission, connect)
    if gcs_forward is not None:
        gcs_forward = _checked_url("--gcs-forward", gcs_forward, gcs_forward)
    if speedup is not None and speedup <= 0:
        _fail("--speedup must be > 0", EXIT_BAD_INPUT)
    signing = _signing_override(mission, signing_key_file, signing_key_env)
    if connections and simulator is not None:
        _fail("give --connect or --simulator, not both", EXIT_BAD_INPUT)
    link_faults = _link_faults(mission.flight.link_faults, link_loss, link_latency, fault_seed)
    opts = FlyOptions(
        out_dir=out_dir or Path("out") / f"{mission.name}-fly",
        speedup=speedup,
        connections=connections or None,
        gcs_forward=gcs_forward,
        quiet=quiet,
        plots=not no_plots,
        signing=signing,
        simulator=simulator,
        sitl_binary=sitl_binary,
        link_faults=link_faults,
    )
    if not quiet:
        click.echo(_separation_line(mission), err=True)
    try:
        if quiet:
            result, metrics = fly_mission(mission, mission_file, opts)
        else:
            from gcs_formation.orchestrator.view import LiveView

            with LiveView() as view:
                opts = dataclasses.replace(opts, alert=view.alert)
                result, metrics = fly_mission(mission, mission_file, opts, on_tick=view)
    except SigningKeyError as exc:  # bad input, found before anything started
        _fail(str(exc), EXIT_BAD_INPUT)
    except FormationError as exc:
        _fail(str(exc), EXIT_RUN_FAILED)
    if not quiet:
        _print_summary(mission, result, metrics, opts.out_dir)
    if not result.ok:
        _fail(f"mission not completed: {result.error}", EXIT_RUN_FAILED)


def main() -> None:
    """Console-script entry point."""
    cli(prog_name="gcs-formation")


if __name__ == "__main__":
    main()
