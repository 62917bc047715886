"""PNG plots of a run, in the style of the papers' figures.

Map views put East on the horizontal axis and North on the vertical one (North up), so a
plot reads like a map; altitude is shown as height (-down).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # headless; we only write files
import matplotlib.pyplot as plt
import numpy as np

from gcs_formation.laws.base import Recording


def _labels(rec: Recording) -> list[str]:
    followers = set(rec.follower_rows.tolist())
    return [f"UAV {vid}" + ("" if r in followers else " (leader)") for r, vid in enumerate(rec.vehicle_ids)]


def plot_trajectories(rec: Recording, path: Path, title: str) -> None:
    """Horizontal trajectories (map view) with start (o) and end (x) markers."""
    fig, ax = plt.subplots(figsize=(7, 6))
    for r, label in enumerate(_labels(rec)):
        ax.plot(rec.pos_ned_m[:, r, 1], rec.pos_ned_m[:, r, 0], label=label, lw=1.2, color=f"C{r % 10}")
        ax.plot(rec.pos_ned_m[0, r, 1], rec.pos_ned_m[0, r, 0], "o", color=ax.lines[-1].get_color())
        ax.plot(rec.pos_ned_m[-1, r, 1], rec.pos_ned_m[-1, r, 0], "x", color=ax.lines[-1].get_color())
    if rec.follower_rows.size == len(rec.vehicle_ids):  # no fleet leader: show the virtual one
        ax.plot(rec.leader_pos_ned_m[:, 1], rec.leader_pos_ned_m[:, 0], "k--", lw=1, label="virtual leader")
    ax.set_xlabel("East [m]")
    ax.set_ylabel("North [m]")
    ax.set_title(f"{title}: trajectories")
    ax.axis("equal")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_snapshots(rec: Recording, path: Path, title: str, times_s: list[float]) -> None:
    """The formation at chosen times, each panel centred on the leader."""
    times = times_s or list(np.linspace(rec.t_s[0], rec.t_s[-1], 5))
    fig, axes = plt.subplots(1, len(times), figsize=(3.2 * len(times), 3.4), squeeze=False)
    for ax, t in zip(axes[0], times, strict=True):
        k = int(np.argmin(np.abs(rec.t_s - t)))
        ref = rec.leader_pos_ned_m[k]
        ax.plot(0.0, 0.0, "k*", ms=12)
        for r, label in enumerate(_labels(rec)):
            e, n = rec.pos_ned_m[k, r, 1] - ref[1], rec.pos_ned_m[k, r, 0] - ref[0]
            ax.plot([0.0, e], [0.0, n], color="0.8", lw=0.8, zorder=0)
            ax.plot(e, n, "o", label=label, color=f"C{r % 10}")
        v = rec.leader_vel_ned_m_s[k]
        scale = 5.0 / max(float(np.hypot(v[0], v[1])), 1e-9)
        ax.arrow(0, 0, v[1] * scale, v[0] * scale, width=0.2, color="k", alpha=0.5)
        ax.set_title(f"t = {rec.t_s[k]:.1f} s", fontsize=9)
        ax.set_xlabel("East from leader [m]")
        ax.axis("equal")
        ax.grid(True, alpha=0.3)
    axes[0][0].set_ylabel("North from leader [m]")
    axes[0][0].legend(fontsize=7)
    fig.suptitle(f"{title}: formation snapshots (star: leader, arrow: its velocity)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_errors_and_velocities(
    rec: Recording, path: Path, title: str, tolerance_m: float, boundaries: Sequence[tuple[float, str]] = ()
) -> None:
    """Formation error (log scale) and NED velocities against time; ``boundaries`` (mission
    time [s], name) mark where each phase or transition starts."""
    fig, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    for t_start_s, name in boundaries:
        for ax in axes:
            ax.axvline(t_start_s, color="0.4", ls="--", lw=0.8)
        axes[0].annotate(
            name,
            (t_start_s, 1.0),
            xycoords=("data", "axes fraction"),
            fontsize=7,
            rotation=90,
            va="top",
            ha="right",
        )
    labels = _labels(rec)
    for r in rec.follower_rows:
        axes[0].semilogy(
            rec.t_s, np.maximum(rec.formation_error_m[:, r], 1e-6), label=labels[r], color=f"C{r % 10}"
        )
    axes[0].axhline(tolerance_m, color="k", ls=":", lw=1, label="tolerance")
    axes[0].set_ylabel("formation error [m]")
    axes[0].legend(fontsize=7, ncol=3)
    for axis, name in enumerate(("v North", "v East", "v Down")):
        for r, label in enumerate(labels):
            axes[axis + 1].plot(rec.t_s, rec.vel_ned_m_s[:, r, axis], label=label, lw=1, color=f"C{r % 10}")
        axes[axis + 1].set_ylabel(f"{name} [m/s]")
    axes[-1].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    fig.suptitle(f"{title}: formation error and velocities")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def phase_boundaries(metrics: dict[str, Any]) -> list[tuple[float, str]]:
    """(start [s], name) of each phase and transition in ``metrics`` (none without phases)."""
    return [(float(p["t_start_s"]), str(p["name"])) for p in metrics.get("phases") or []]


def write_plots(
    rec: Recording,
    out_dir: Path,
    title: str,
    tolerance_m: float,
    snapshot_times_s: list[float] | None,
    boundaries: Sequence[tuple[float, str]] = (),
) -> list[Path]:
    """Write every plot into ``out_dir``; returns their paths. ``boundaries``: phase starts."""
    paths = [out_dir / "trajectories.png", out_dir / "snapshots.png", out_dir / "errors_velocities.png"]
    plot_trajectories(rec, paths[0], title)
    plot_snapshots(rec, paths[1], title, snapshot_times_s or [])
    plot_errors_and_velocities(rec, paths[2], title, tolerance_m, boundaries)
    return paths
