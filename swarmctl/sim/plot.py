"""Figures: one run's picture (tracks, centres, events) and the experiment panels."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; no display on drones, CI or ground laptops by default
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Circle, Rectangle

from swarmctl.sim.runner import Outcome
from swarmctl.sim.study import Study
from swarmctl.sim.sweep import Summary

_STYLE = {
    "vf": dict(color="tab:blue", marker="o"),
    "vf-coverage": dict(color="tab:red", marker="D"),
    "virfid": dict(color="tab:orange", marker="s"),
    "rw": dict(color="tab:green", marker="^"),
    "rw-correlated": dict(color="tab:gray", marker="v", linestyle="--"),
}
_LINES = ("-", "--", ":")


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


def plot_study(study: Study, summary: Sequence[Summary], path: Path) -> None:
    """One panel per sweep: the study's metric (mean, 95% CI bars) against the sweep's x
    key, a curve per algorithm (and event model, and value of any other varied key)."""
    sweeps = study.sweeps
    fig, axes = plt.subplots(1, len(sweeps), figsize=(5 * len(sweeps), 4.5), sharey=True)
    axes = np.atleast_1d(axes)
    metric = study.metric
    for ax, sweep in zip(axes, sweeps, strict=True):
        x_col = study.keys.index(sweep.x)
        curves: dict[tuple, list[Summary]] = {}
        for s in summary:
            if s.key[0] == sweep.name:
                others = tuple(  # zipped keys move with x: they do not split curves
                    f"{k}={s.values[study.keys.index(k)]}"
                    for k in sweep.keys
                    if k != sweep.x and sweep.combine == "product"
                )
                curves.setdefault((s.key[2], s.key[3], others), []).append(s)
        xs = [s.values[x_col] for pts in curves.values() for s in pts]
        numeric = all(isinstance(v, int | float) and not isinstance(v, bool) for v in xs)
        ticks = list(dict.fromkeys(xs))  # a key of words (circle_phase: locked, free)
        for (alg, events, others), pts in curves.items():
            pts = sorted(pts, key=lambda s: ticks.index(s.values[x_col]))
            if numeric:
                pts = sorted(pts, key=lambda s: float(s.values[x_col]))
            label = ", ".join([alg, *([events] if len(study.events) > 1 else []), *others])
            style = dict(_STYLE.get(alg, {}))
            if len(study.events) > 1:  # one colour per algorithm, one line style per model
                style["linestyle"] = _LINES[[e.value for e in study.events].index(events) % 3]
            x = [float(s.values[x_col]) if numeric else ticks.index(s.values[x_col]) for s in pts]
            ax.errorbar(
                x, [s.mean[metric] for s in pts],
                yerr=[s.ci95[metric] for s in pts], capsize=3, label=label, **style,
            )  # fmt: skip
        if not numeric:
            ax.set_xticks(range(len(ticks)), [str(t) for t in ticks])
        ax.set_xlabel(sweep.label)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel(metric.replace("edr", "event detection ratio").replace("_", " "))
    axes[0].set_ylim(0, 1)
    axes[0].legend(loc="lower right", fontsize=8)
    fig.suptitle(f"{study.title} ({len(study.seeds)} seeds, 95% CI)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
