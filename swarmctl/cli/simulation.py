"""``swarmctl simulate | experiment | sweep | analyze``: the batch simulator and the
scoring of recorded flights."""

from __future__ import annotations

import contextlib
import json
import signal
import sys
from collections.abc import Iterator
from pathlib import Path

import click

from swarmctl.cli.common import (
    UserError,
    config_option,
    live_config_option,
    load,
    prepare_output,
    set_option,
)
from swarmctl.core.events import EventModel
from swarmctl.sim.algorithms import ALGORITHMS, unusable

EVENT_MODELS = tuple(m.value for m in EventModel)


@click.command()
@config_option
@click.option("--algorithm", type=click.Choice(tuple(ALGORITHMS)), default="vf", show_default=True)
@click.option(
    "--events", "events_model", type=click.Choice(EVENT_MODELS), default="static", show_default=True
)
@click.option(
    "--seeds",
    type=click.IntRange(min=1),
    default=20,
    show_default=True,
    help="Number of seeds: config seed, seed+1, ...",
)
@set_option
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of text.")
@click.option(
    "--plot",
    type=click.Path(dir_okay=False, path_type=Path),
    help="Write a PNG of seed 0: tracks, circle centres, events detected/missed.",
)
@click.option(
    "--record",
    type=click.Path(dir_okay=False, path_type=Path),
    help="Write the first seed's run as a flight recording (.jsonl, as gcs record "
    "writes): analyze and replay it like a real flight.",
)
def simulate(
    config_path: Path,
    algorithm: str,
    events_model: str,
    seeds: int,
    overrides: tuple[str, ...],
    as_json: bool,
    plot: Path | None,
    record: Path | None,
) -> None:
    """Run the paper's scenario in the batch simulator and report the EDR."""
    from swarmctl.recording.format import check_new
    from swarmctl.sim import record as recorded
    from swarmctl.sim.runner import TooLarge, check_size

    config = load(config_path, overrides)
    if plot is not None:
        if plot.suffix.lower() != ".png":
            raise UserError(f"--plot {plot}: expected a .png file name")
        prepare_output(plot, "--plot")  # fail before a long run, not after it
    try:
        if record is not None:
            check_new(record)
    except ValueError as err:
        raise UserError(f"--record {err}") from None
    if (why := unusable(config, algorithm)) is not None:
        raise UserError(f"--algorithm {algorithm}: {why}")
    seed_list = [config.seed + k for k in range(seeds)]
    try:
        check_size(config, seeds)
    except TooLarge as err:
        raise UserError(str(err)) from None
    try:
        result, outcome = recorded.run(
            config, algorithm, EventModel(events_model), seed_list, record, config_path
        )
    except ValueError as err:  # the --record file appeared since check_new looked
        if record is None:
            raise
        raise UserError(f"--record {err}") from None
    if plot is not None:
        from swarmctl.sim.plot import plot_run

        try:
            plot_run(outcome, plot)
        except OSError as err:
            raise UserError(f"--plot {plot}: cannot write it ({err.strerror or err})") from None
    if as_json:
        click.echo(json.dumps(result.report()))
    else:
        click.echo(result.summary())
        if plot is not None:
            click.echo(f"plot: {plot}")
    if record is not None:
        click.echo(f"recording: {record}", err=True)  # stdout stays the report


workers_option = click.option(
    "--workers",
    type=click.IntRange(min=1),
    default=None,
    help="Local worker processes [default: number of cores, at most 4].",
)
cluster_option = click.option(
    "--cluster",
    default=None,
    metavar="ADDRESS",
    help="Run the tasks on a Dask cluster: a scheduler address (tcp://host:port), or "
    "local:K for a K-worker LocalCluster on loopback [default: local processes].",
)


@click.command()
@config_option
@click.option(
    "--figure",
    type=click.Choice(["11", "12", "13", "all"]),
    default="all",
    show_default=True,
    help="11 static, 12 mobile, 13 regional events.",
)
@click.option("--seeds", type=click.IntRange(min=1), default=20, show_default=True)
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    required=True,
    help="Folder for figN.csv and figN.png (and each figure's study in figN/).",
)
@click.option(
    "--studies",
    "studies_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=Path("configs/studies"),
    show_default=True,
    help="Folder of the figures' studies, fig11.yaml ... fig13.yaml.",
)
@workers_option
@cluster_option
@set_option
def experiment(
    config_path: Path,
    figure: str,
    seeds: int,
    out_dir: Path,
    studies_dir: Path,
    workers: int | None,
    cluster: str | None,
    overrides: tuple[str, ...],
) -> None:
    """Reproduce Figs. 11-13: EDR vs UAV count, speed and event duration."""
    from swarmctl.sim.experiment import FIGURES, figure_study, write_figure
    from swarmctl.sim.study import StudyError

    config = load(config_path, overrides)
    figures = sorted(FIGURES) if figure == "all" else [int(figure)]
    try:  # every point of every figure must be a valid config before any runs
        studies = [figure_study(f, config, seeds, studies_dir) for f in figures]
    except StudyError as err:
        raise UserError(str(err)) from None
    dirs = [out_dir / f"fig{f}" for f in figures]
    done = _run_studies(studies, dirs, workers, cluster, fresh=True)
    for fig, (study, summary) in zip(figures, done, strict=True):
        try:
            table, picture = write_figure(fig, study, summary, out_dir)
        except OSError as err:
            raise UserError(f"--out {out_dir}: cannot write ({err.strerror or err})") from None
        click.echo(f"figure {fig}: {table}, {picture}")


@click.command()
@click.argument("study_path", metavar="STUDY.yaml", type=click.Path(path_type=Path))
@click.option("--seeds", type=click.IntRange(min=1), default=None,
              help="Seeds per point (the config's seed and the next ones) [default: the "
              "study's].")  # fmt: skip
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Folder for runs.csv, summary.csv and the plot [default: sweeps/<study name>].",
)
@click.option("--resume", is_flag=True, help="Finish the study the --out folder holds.")
@workers_option
@cluster_option
def sweep(
    study_path: Path,
    seeds: int | None,
    out_dir: Path | None,
    resume: bool,
    workers: int | None,
    cluster: str | None,
) -> None:
    """Run a parameter study: every point x algorithm x event model x seed.

    Writes runs.csv (one row per point and seed, kept as tasks finish), summary.csv
    (mean and 95% interval per point) and <study>.png (the metric against each sweep's
    key). An interrupted study keeps what it finished: run it again with --resume.
    """
    from swarmctl.sim.study import StudyError, load_study
    from swarmctl.sim.sweep import RUNS, SUMMARY

    try:
        study = load_study(study_path, seeds=seeds)
    except StudyError as err:
        raise UserError(str(err)) from None
    out_dir = out_dir or Path("sweeps") / study.name
    ((study, summary),) = _run_studies([study], [out_dir], workers, cluster, resume=resume)
    from swarmctl.sim.plot import plot_study  # matplotlib: once the study has run

    plot = out_dir / f"{study.name}.png"
    try:
        plot_study(study, summary, plot)
    except OSError as err:
        raise UserError(f"--out {out_dir}: cannot write ({err.strerror or err})") from None
    click.echo(f"{study.name}: {study.size()}; {out_dir / RUNS}, {out_dir / SUMMARY}, {plot}")


def _run_studies(studies, out_dirs, workers, cluster, resume=False, fresh=False):
    """``sim.sweep.run_studies`` with a progress bar on stderr; Ctrl-C (or SIGTERM) stops
    it at once, and what stopped it is one line."""
    from tqdm import tqdm

    from swarmctl.sim.study import StudyError
    from swarmctl.sim.sweep import run_studies

    total = sum(len(s.run_keys()) for s in studies)
    with _interruptible(), tqdm(total=total, desc="runs", unit="run", file=sys.stderr) as bar:
        try:
            return run_studies(studies, out_dirs, cluster, workers, resume, fresh, bar.update)
        except StudyError as err:
            bar.close()
            raise UserError(str(err)) from None


@contextlib.contextmanager
def _interruptible() -> Iterator[None]:
    """Ctrl-C and SIGTERM stop a study (what it finished is kept), also when it was
    started with SIGINT ignored, as a background job of a script is."""

    def stop(signum, frame):
        raise KeyboardInterrupt

    before = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, stop)
    try:
        yield
    finally:
        for sig, handler in before.items():
            signal.signal(sig, handler)


@click.command()
@click.argument("recording", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option(
    "--events", "events_file", type=click.Path(exists=True, dir_okay=False, path_type=Path)
)
@click.option("--events-model", type=click.Choice(EVENT_MODELS), default=None)
@click.option("--seed", type=click.IntRange(min=0), default=None)
@click.option("--plot", type=click.Path(dir_okay=False, path_type=Path), default=None)
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
@live_config_option
def analyze(recording, events_file, events_model, seed, plot, as_json, config_path) -> None:
    """EDR of a recorded flight (the simulator's detection code), and delivered EDR
    (detections by drones connected to their root at that moment)."""
    from swarmctl.recording import analyze as flight
    from swarmctl.recording.format import read_recording

    if (events_file is None) == (events_model is None):
        raise UserError("give exactly one of --events FILE and --events-model MODEL --seed S")
    if events_model is not None and seed is None:
        raise UserError("--events-model needs --seed S")
    try:
        rec = read_recording(recording)
        if events_file is not None:
            events, t0 = flight.load_events(events_file)
        else:
            config = load(config_path, ())
            events, t0 = flight.flight_events(rec, config, EventModel(events_model), seed)
        result = flight.analyze(rec, events, t0=t0)
    except ValueError as err:
        raise UserError(str(err)) from None
    if plot is not None:
        try:
            flight.plot_flight(result, prepare_output(plot, "--plot"))
        except (OSError, ValueError) as err:
            raise UserError(f"--plot {plot}: {err}") from None
    if as_json:
        click.echo(json.dumps(result.report(plot)))
    else:
        click.echo(result.summary())
        if (note := result.field_note()) is not None:
            click.echo(note, err=True)


COMMANDS = (simulate, experiment, sweep, analyze)
