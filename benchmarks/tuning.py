"""Why the defaults are what they are: VF variants on a mission, VirFID's own best gains.

Runs the scripted mission of swarmctl.sim.mission (form, relocate 500 m, split 20 toward a
site 600 m beyond the edge, merge) on 6 seeds in a 5000 m x 4000 m field, and the paper
scenario's static EDR on 20 seeds, for the chosen configuration and for variants without
each of this project's two extensions to the paper (follow_root, damped) and with the
softer gains first tried. Then sweeps VirFID's gains with and without the no-overshoot
cap, so that the baseline runs at its own best settings (SPEC section 9). Prints markdown
tables (docs/tuning.md holds a copy).

    python benchmarks/tuning.py [--config configs/paper.yaml]
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.spatial import cKDTree

from swarmctl.config import load_config
from swarmctl.core.events import EventModel
from swarmctl.sim.mission import run_mission
from swarmctl.sim.runner import Simulation, simulate

VARIANTS = {
    "chosen (paper.yaml)": {},
    "without follow_root": {"vf.follow_root": False},
    "without damped": {"vf.damped": False},
    "soft gains (first try)": {
        "vf.eta_r": 0.1,
        "vf.eta_s": 0.5,
        "vf.c_max": 10.0,
        "vf.d_max_m": 2000.0,
    },
}
MISSION_SEEDS = range(6)


def formation(cfg) -> tuple[float, float, float]:
    """Median and minimum nearest-centre distance at 300 s, and p95 centre motion at rest."""
    sim = Simulation(cfg.with_overrides({"sim.duration_s": 320}), "vf", range(10))
    sim.run(300)
    nn = []
    for w in range(10):
        c = sim.swarm.centre[sim.swarm.rows_of(w)]
        nn.append(cKDTree(c).query(c, k=2)[0][:, 1])
    moves = []
    for _ in range(10):
        before = sim.swarm.centre.copy()
        sim.step()
        moves.append(np.linalg.norm(sim.swarm.centre - before, axis=1))
    nn = np.concatenate(nn)
    return float(np.median(nn)), float(nn.min()), float(np.percentile(moves, 95))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/paper.yaml")
    args = ap.parse_args()
    base = load_config(args.config)
    header = (
        "variant",
        "median / min centre spacing (m)",
        "centre jitter p95 (m/period)",
        "relocation: connected, members' centroid to root before -> after (m)",
        "split: gap (m), wrong side, both connected at end",
        "merge connected after (s)",
        "static EDR (20 seeds)",
    )
    print("| " + " | ".join(header) + " |")
    print("|---|---|---|---|---|---|---|")
    for name, overrides in VARIANTS.items():
        cfg = base.with_overrides(overrides)
        median, minimum, jitter = formation(cfg)
        log = run_mission(
            cfg.with_overrides({"field.x_size_m": 5000, "field.y_size_m": 4000}), MISSION_SEEDS
        )
        before = [log.root_offset(c) for c in log.formed]
        offsets = [log.root_offset(c) for c in log.relocated]
        gaps = [log.split_gap(w) for w in MISSION_SEEDS]
        wrong = sum(log.wrong_side(w) for w in MISSION_SEEDS)
        merge, dt = log.merge_connected, cfg.sim.dt_s
        first = [
            float(np.argmax(merge[:, w]) * dt) if merge[:, w].any() else None for w in MISSION_SEEDS
        ]
        edr = simulate(cfg, "vf", EventModel.STATIC, range(20)).result
        print(
            f"| {name} | {median:.0f} / {minimum:.0f} | {jitter:.2f} | "
            f"{100 * log.relocation_connected.all(axis=0).mean():.0f}% of seeds, "
            f"{np.mean(before):.0f} -> {np.mean(offsets):.0f} | {min(gaps):.0f}, {wrong}, "
            f"{int(log.split_connected[-1].sum())}/{len(MISSION_SEEDS)} | "
            f"{max((f for f in first if f is not None), default=float('nan'))}"
            f"{'' if None not in first else ' (some never)'} | "
            f"{edr.edr_mean:.3f} +/- {edr.edr_ci95:.3f} |",
            flush=True,
        )
    virfid_sweep(base)


def virfid_sweep(base) -> None:
    """Static and mobile EDR (20 seeds) and rest jitter for VirFID gain choices."""
    print()
    print(
        "| VirFID eta_a | eta_r | no-overshoot cap | static EDR | mobile EDR | "
        "jitter p95 at 600 s (m/period) |"
    )
    print("|---|---|---|---|---|---|")
    for damped in (False, True):
        for eta_a, eta_r in ((0.1, 0.5), (0.05, 1.0), (0.01, 1.0), (0.005, 5.0), (0.0, 5.0)):
            cfg = base.with_overrides(
                {
                    "baselines.virfid.eta_a": eta_a,
                    "baselines.virfid.eta_r": eta_r,
                    "baselines.virfid.damped": damped,
                }
            )
            edr = [
                simulate(cfg, "virfid", m, range(20)).result.edr_mean
                for m in (EventModel.STATIC, EventModel.MOBILE)
            ]
            sim = Simulation(cfg, "virfid", range(5))
            sim.run(600)
            before = sim.swarm.pos.copy()
            sim.step()
            jitter = np.percentile(np.linalg.norm(sim.swarm.pos - before, axis=1), 95)
            print(
                f"| {eta_a} | {eta_r} | {'yes' if damped else 'no'} | {edr[0]:.3f} | "
                f"{edr[1]:.3f} | {jitter:.2f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
