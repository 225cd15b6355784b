"""Figures: one run's picture (tracks, centres, events) and the experiment panels."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; no display on drones, CI or ground laptops by default
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Circle, Rectangle

from swarmctl.sim.experiment import ALGORITHMS_PLOTTED, FIGURES, SWEEPS, Point
from swarmctl.sim.runner import Outcome

_STYLE = {
    "vf": dict(color="tab:blue", marker="o"),
    "vf-coverage": dict(color="tab:red", marker="D"),
    "virfid": dict(color="tab:orange", marker="s"),
    "rw": dict(color="tab:green", marker="^"),
    "rw-correlated": dict(color="tab:gray", marker="v", linestyle="--"),
}


def plot_run(outcome: Outcome, path: Path, world: int = 0) -> None:
    """Seed ``world``: drone tracks, final circle centres and circles, events seen/missed."""
    sim, cfg = outcome.sim, outcome.sim.config
    tracks = sim.tracks[:, world]
    rows = sim.swarm.rows_of(world)
    centres = sim.swarm.centre[rows]
    events, seen = outcome.events[world], outcome.detected[world]
    fig, ax = plt.subplots(figsize=(8, 8))
    ax.add_patch(Rectangle((0, 0), cfg.field.x_size_m, cfg.field.y_size_m, fill=False, lw=1.5))
    for i in range(tracks.shape[1]):
        ax.plot(tracks[:, i, 0], tracks[:, i, 1], lw=0.3, alpha=0.5, color="tab:blue")
    if outcome.result.algorithm == "vf":
        for c in centres:
            ax.add_patch(Circle(tuple(c), cfg.vf.circle_radius_m, fill=False, lw=0.6, color="k"))
        ax.scatter(centres[:, 0], centres[:, 1], s=8, color="k", label="circle centres (end)")
    ax.scatter(*events.origin[seen].T, s=18, color="tab:green", label=f"detected ({seen.sum()})")
    ax.scatter(
        *events.origin[~seen].T,
        s=22,
        color="tab:red",
        marker="x",
        label=f"missed ({(~seen).sum()})",
    )
    r = outcome.result
    ax.set_title(f"{r.algorithm}, {r.events} events, seed {r.seeds[world]}: EDR {r.edr[world]:.2f}")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_figure(points: Sequence[Point], figure: int, path: Path) -> None:
    """Three panels (UAV count, speed, event duration), EDR mean with 95% CI bars."""
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5), sharey=True)
    for ax, sweep in zip(axes, SWEEPS, strict=True):
        for alg in ALGORITHMS_PLOTTED:
            pts = sorted(
                (
                    p
                    for p in points
                    if p.job.figure == figure
                    and p.job.sweep == sweep.name
                    and p.job.algorithm == alg
                ),
                key=lambda p: p.job.x,
            )
            if not pts:
                continue
            x = np.array([p.job.x for p in pts])
            y = np.array([p.result.edr_mean for p in pts])
            e = np.array([p.result.edr_ci95 for p in pts])
            ax.errorbar(x, y, yerr=e, capsize=3, label=alg, **_STYLE[alg])
        ax.set_xlabel(sweep.label)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("event detection ratio")
    axes[0].set_ylim(0, 1)
    axes[0].legend(loc="lower right")
    seeds = points[0].result.seeds if points else []
    fig.suptitle(f"Fig. {figure}: {FIGURES[figure].value} events ({len(seeds)} seeds, 95% CI)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
