"""The paper's evaluation (Figs. 11-13) as three studies: configs/studies/fig11.yaml ...

Each figure sweeps the UAV count, speed and event duration for every algorithm on one
event model; ``swarmctl experiment`` runs the three studies on the config it is given
(``swarmctl sweep`` runs any one of them, or any other study). The same seeds are used at
every point, so curves are compared on common random numbers, and the numbers do not
depend on who runs the tasks.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path

from swarmctl.config import Config
from swarmctl.core.events import EventModel
from swarmctl.sim.study import Study, StudyError, load_study
from swarmctl.sim.sweep import Summary

FIGURES: dict[int, EventModel] = {
    11: EventModel.STATIC,
    12: EventModel.MOBILE,
    13: EventModel.REGIONAL,
}
STUDIES = Path("configs/studies")
CSV_COLUMNS = ("figure", "sweep", "x", "algorithm", "edr_mean", "edr_ci95", "seeds")


def figure_study(figure: int, config: Config, seeds: int, studies: Path = STUDIES) -> Study:
    """Figure ``figure``'s study on ``config`` with ``seeds`` seeds, checked."""
    study = load_study(studies / f"fig{figure}.yaml", base=config, seeds=seeds)
    if study.events != (FIGURES[figure],):
        raise StudyError(
            f"{studies / f'fig{figure}.yaml'}: events: Fig. {figure} is about "
            f"{FIGURES[figure].value} events"
        )
    return study


def figure_rows(figure: int, study: Study, summary: Sequence[Summary]) -> list[dict]:
    """The figure's table: one row per point and algorithm, x the sweep's plotted key."""
    sweeps = {s.name: s for s in study.sweeps}
    return [
        {
            "figure": figure,
            "sweep": s.key[0],
            "x": s.values[study.keys.index(sweeps[s.key[0]].x)],
            "algorithm": s.key[2],
            "edr_mean": round(s.mean["edr"], 6),
            "edr_ci95": round(s.ci95["edr"], 6),
            "seeds": s.seeds,
        }
        for s in summary
    ]


def write_csv(rows: Sequence[dict], path: Path) -> None:
    with path.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=CSV_COLUMNS)
        writer.writeheader()
        writer.writerows(rows)


def write_figure(
    figure: int, study: Study, summary: Sequence[Summary], out_dir: Path
) -> list[Path]:
    """``figN.csv`` and ``figN.png`` of a finished figure study, in ``out_dir``."""
    from swarmctl.sim.plot import plot_study  # matplotlib: only when a figure is drawn

    table, picture = out_dir / f"fig{figure}.csv", out_dir / f"fig{figure}.png"
    write_csv(figure_rows(figure, study, summary), table)
    plot_study(study, summary, picture)
    return [table, picture]
