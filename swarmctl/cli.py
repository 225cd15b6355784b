"""The ``swarmctl`` command.

User errors (bad config, bad values) end with one ``Error: ...`` line and exit code 2;
results go to stdout, progress and diagnostics to stderr.
"""

from __future__ import annotations

import contextlib
import json
import math
import signal
import sys
from pathlib import Path

import click

from swarmctl.cli_common import UserError, load
from swarmctl.core.events import EventModel
from swarmctl.sim.algorithms import ALGORITHMS, unusable

DEFAULT_CONFIG = Path("configs/paper.yaml")
LIVE_CONFIG = Path("configs/live.yaml")
ALGORITHM_NAMES = tuple(ALGORITHMS)
EVENT_MODELS = tuple(m.value for m in EventModel)
MAX_ID = 2**31 - 1  # node ids travel as NodeId (swarmctl.gossip.messages): below 2**31


def _prepare_output(path: Path, option: str) -> Path:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise UserError(f"{option} {path}: cannot create its folder ({err.strerror})") from None
    return path


config_option = click.option(
    "--config",
    "config_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=DEFAULT_CONFIG,
    show_default=True,
    help="YAML configuration file.",
)
live_config_option = click.option(
    "--config",
    "config_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=LIVE_CONFIG,
    show_default=True,
    help="Live-fleet configuration (field, fleet, agent, link, gossip, events).",
)
set_option = click.option(
    "--set",
    "overrides",
    multiple=True,
    metavar="KEY=VALUE",
    help="Override a config key, e.g. --set uav.count=80 (repeatable).",
)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="swarmctl")
def cli() -> None:
    """Virtual-force controller for large MAVLink drone swarms."""


@cli.command()
@config_option
@click.option("--algorithm", type=click.Choice(ALGORITHM_NAMES), default="vf", show_default=True)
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
    from swarmctl.sim.runner import TooLarge, check_size
    from swarmctl.sim.runner import simulate as run

    config = load(config_path, overrides)
    if plot is not None:
        if plot.suffix.lower() != ".png":
            raise UserError(f"--plot {plot}: expected a .png file name")
        _prepare_output(plot, "--plot")  # fail before a long run, not after it
    if record is not None:
        _check_record(record)
    if (why := unusable(config, algorithm)) is not None:
        raise UserError(f"--algorithm {algorithm}: {why}")
    seed_list = [config.seed + k for k in range(seeds)]
    try:
        check_size(config, seeds)
    except TooLarge as err:
        raise UserError(str(err)) from None
    model = EventModel(events_model)
    if record is None:
        outcome = run(config, algorithm, model, seed_list)
        r = outcome.result
    else:
        from swarmctl.sim.record import simulate_recorded

        try:
            r, recorded = simulate_recorded(
                config, algorithm, model, seed_list, record, config_path
            )
        except ValueError as err:  # the file appeared since _check_record looked
            raise UserError(f"--record {err}") from None
        outcome = recorded.outcome  # seed 0 of the run: what --plot draws
    if plot is not None:
        from swarmctl.sim.plot import plot_run

        try:
            plot_run(outcome, plot)
        except OSError as err:
            raise UserError(f"--plot {plot}: cannot write it ({err.strerror or err})") from None
    connected = sum(r.connected_fraction) / len(r.connected_fraction)
    if as_json:
        click.echo(
            json.dumps(
                {
                    "algorithm": r.algorithm,
                    "events": r.events,
                    "seeds": r.seeds,
                    "edr_mean": r.edr_mean,
                    "edr_ci95": r.edr_ci95,
                    "edr": r.edr,
                    "connected_fraction": connected,
                    "wall_s": r.wall_s,
                }
            )
        )
    else:
        n = len(r.seeds)
        spread = f" +/- {r.edr_ci95:.3f} (95% CI)" if n > 1 else " (one seed: no interval)"
        click.echo(
            f"{r.algorithm}, {r.events} events, {n} seed{'s' if n > 1 else ''} "
            f"({r.seeds[0]}..{r.seeds[-1]}): EDR {r.edr_mean:.3f}{spread}; "
            f"networks connected in {100 * connected:.1f}% of periods; {r.wall_s:.2f} s"
        )
        if plot is not None:
            click.echo(f"plot: {plot}")
    if record is not None:
        click.echo(f"recording: {record}", err=True)  # stdout stays the report


def _check_record(path: Path) -> None:
    """Refuse a --record file that cannot be a new recording, before a long run."""
    if path.suffix.lower() != ".jsonl":
        raise UserError(f"--record {path}: expected a .jsonl file name")
    _prepare_output(path, "--record")
    try:
        used = path.stat().st_size > 0
    except FileNotFoundError:
        return
    except OSError as err:
        raise UserError(f"--record {path}: cannot check it ({err.strerror})") from None
    if used:
        raise UserError(f"--record {path}: already exists and is not empty; not overwriting")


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


@cli.command()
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
    from swarmctl.sim.experiment import FIGURES, figure_rows, figure_study, write_csv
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
            write_csv(figure_rows(fig, study, summary), out_dir / f"fig{fig}.csv")
            _plot(study, summary, out_dir / f"fig{fig}.png")
        except OSError as err:
            raise UserError(f"--out {out_dir}: cannot write ({err.strerror or err})") from None
        click.echo(f"figure {fig}: {out_dir / f'fig{fig}.csv'}, {out_dir / f'fig{fig}.png'}")


@cli.command()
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

    try:
        study = load_study(study_path, seeds=seeds)
    except StudyError as err:
        raise UserError(str(err)) from None
    out_dir = out_dir or Path("sweeps") / study.name
    ((study, summary),) = _run_studies([study], [out_dir], workers, cluster, resume=resume)
    plot = out_dir / f"{study.name}.png"
    try:
        _plot(study, summary, plot)
    except OSError as err:
        raise UserError(f"--out {out_dir}: cannot write ({err.strerror or err})") from None
    points = sum(len(s.points) for s in study.sweeps)
    click.echo(
        f"{study.name}: {points} points x {len(study.algorithms)} algorithms x "
        f"{len(study.events)} event models x {len(study.seeds)} seeds; "
        f"{out_dir / 'runs.csv'}, {out_dir / 'summary.csv'}, {plot}"
    )


def _plot(study, summary, path: Path) -> None:
    from swarmctl.sim.plot import plot_study

    plot_study(study, summary, path)


def _run_studies(studies, out_dirs, workers, cluster, resume=False, fresh=False):
    """Run each study into its folder on one runner: [(study, summary), ...].

    Ctrl-C stops at once and says what was kept; errors are one line."""
    from tqdm import tqdm

    from swarmctl.sim.experiment import default_workers
    from swarmctl.sim.study import StudyError
    from swarmctl.sim.sweep import open_runner, run_study

    total = sum(len(s.run_keys()) for s in studies)
    kept = _kept_note(total, out_dirs, resumable=not fresh)
    results = []
    with _interruptible(), tqdm(total=total, desc="runs", unit="run", file=sys.stderr) as bar:
        try:
            with open_runner(cluster, workers or default_workers()) as run:
                for out_dir in out_dirs:  # once the runner is there: nothing made before
                    try:
                        out_dir.mkdir(parents=True, exist_ok=True)
                    except OSError as err:
                        raise UserError(
                            f"--out {out_dir}: cannot create it ({err.strerror})"
                        ) from None
                for study, out_dir in zip(studies, out_dirs, strict=True):
                    summary = run_study(study, out_dir, run, resume, fresh, bar.update)
                    results.append((study, summary))
        except UserError:
            raise
        except StudyError as err:
            raise UserError(str(err)) from None
        except OSError as err:
            raise UserError(f"cannot write the study's files ({err})") from None
        except KeyboardInterrupt:
            bar.close()
            raise UserError(f"interrupted: {kept(bar.n)}") from None
        except Exception as err:  # a task that failed in a worker, a worker lost
            bar.close()
            why = f"{type(err).__name__}: {err}".splitlines()[0]
            raise UserError(f"the study stopped, a task failed ({why}); {kept(bar.n)}") from None
    return results


@contextlib.contextmanager
def _interruptible():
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


def _kept_note(total: int, out_dirs, resumable: bool):
    def kept(n: int) -> str:
        where = ", ".join(str(d / "runs.csv") for d in out_dirs)
        return f"{n} of {total} runs kept in {where}" + (
            "; --resume runs the rest" if resumable else ""
        )

    return kept


@cli.command()
@click.option(
    "--listen",
    multiple=True,
    metavar="ENDPOINT",
    help="Endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable) "
    "[default: from --config, else tcp/127.0.0.1:7447, loopback only].",
)
@click.option(
    "--config",
    "config_path",
    type=click.Path(path_type=Path),
    default=None,
    help="Zenoh JSON5 configuration, e.g. configs/zenoh/router.json5.",
)
@click.option(
    "--connect",
    multiple=True,
    metavar="ENDPOINT",
    help="Another router to mesh with, e.g. tcp/10.0.0.2:7447 (repeatable; replaces the "
    "file's list); retried in the background while it is down.",
)
def router(listen: tuple[str, ...], config_path: Path | None, connect: tuple[str, ...]) -> None:
    """Run a Zenoh router for drones and ground stations until SIGINT/SIGTERM."""
    from swarmctl.router import RouterError, serve

    try:
        serve(listen, config_path, click.echo, connect)
    except RouterError as err:
        raise UserError(str(err)) from None


zenoh_options = [
    click.option(
        "--zenoh",
        "zenoh_file",
        type=click.Path(exists=True, dir_okay=False),
        default=None,
        help="Zenoh JSON5 configuration (configs/zenoh/); default: a peer, scouting off.",
    ),
    click.option(
        "--connect", multiple=True, metavar="ENDPOINT", help="Zenoh endpoint to connect to."
    ),
    click.option(
        "--listen", multiple=True, metavar="ENDPOINT", help="Zenoh endpoint to listen on."
    ),
    click.option("--mode", type=click.Choice(["peer", "client"]), default=None, help="Zenoh mode."),
    click.option("--log-json", is_flag=True, help="Log one JSON object per line on stderr."),
]


def _with(options):
    def wrap(fn):
        for option in reversed(options):
            fn = option(fn)
        return fn

    return wrap


def _fly(
    config_path, overrides, ids, vehicles, zenoh_file, connect, listen, mode, log_json,
    processes=1,
):  # fmt: skip
    """Run agents (in ``processes`` processes) until SIGINT/SIGTERM; user errors as one line."""
    import asyncio

    from swarmctl.agent.launch import AgentsFailed, LaunchError, ZenohOptions, launch
    from swarmctl.agent.processes import launch_processes
    from swarmctl.logs import setup_logging

    config = load(config_path, overrides, live=True)
    if max(ids) >= config.fleet.size:
        what = "--id" if len(ids) == 1 else "--first-id + --count - 1:"
        raise UserError(f"{what} {max(ids)}: must be below fleet.size ({config.fleet.size})")
    if config.uav.root_id >= config.fleet.size:
        raise UserError(f"uav.root_id {config.uav.root_id}: must be below fleet.size")
    setup_logging(as_json=log_json)
    zenoh = ZenohOptions(zenoh_file, mode, tuple(connect), tuple(listen))
    try:
        if processes > 1:
            launch_processes(config, ids, vehicles, zenoh, processes, log_json)
        else:
            asyncio.run(launch(config, ids, vehicles, zenoh, freeze=True))
    except LaunchError as err:
        raise UserError(str(err)) from None
    except AgentsFailed as err:
        raise click.ClickException(str(err)) from None  # exit code 1


@cli.command()
@click.option("--id", "node_id", type=click.IntRange(0, MAX_ID), required=True, help="Node id.")
@click.option("--vehicle", required=True, help="Vehicle connection, e.g. udpout:127.0.0.1:14540.")
@config_option
@set_option
@_with(zenoh_options)
def agent(node_id, vehicle, config_path, overrides, zenoh_file, connect, listen, mode, log_json):
    """Fly one drone: the VF control loop on its autopilot, gossiping over Zenoh."""
    _fly(config_path, overrides, [node_id], [vehicle], zenoh_file, connect, listen, mode, log_json)


@cli.command()
@click.option("--count", type=click.IntRange(min=1, max=1000), required=True)
@click.option(
    "--vehicle-template",
    default="udpout:127.0.0.1:{port}",
    show_default=True,
    help="Vehicle connection with {port} (base-port + i) and/or {id}.",
)
@click.option("--base-port", type=click.IntRange(1, 65535), default=14540, show_default=True)
@click.option("--first-id", type=click.IntRange(0, MAX_ID), default=0, show_default=True)
@click.option(
    "--processes",
    type=click.IntRange(min=1),
    default=None,
    help="Processes to spread the agents over [default: one per core, at most COUNT].",
)
@config_option
@set_option
@_with(zenoh_options)
def launch(
    count,
    vehicle_template,
    base_port,
    first_id,
    processes,
    config_path,
    overrides,
    zenoh_file,
    connect,
    listen,
    mode,
    log_json,
):
    """Run COUNT agents (mock and SITL fleets), each on its own vehicle link, spread over
    --processes processes; the agents of one process share one Zenoh session."""
    from swarmctl.agent.processes import default_processes

    if processes is not None and processes > count:
        raise UserError(f"--processes {processes}: more processes than agents ({count})")
    processes = processes or default_processes(count)
    if first_id + count - 1 > MAX_ID:
        raise UserError(f"--first-id {first_id} + --count {count} runs past node id {MAX_ID}")
    if base_port + count - 1 > 65535:
        raise UserError(f"--base-port {base_port} + --count {count} runs past port 65535")
    ids = list(range(first_id, first_id + count))
    try:
        vehicles = [vehicle_template.format(port=base_port + i, id=n) for i, n in enumerate(ids)]
    except (KeyError, IndexError, ValueError) as err:
        raise UserError(f"--vehicle-template {vehicle_template!r}: {err}") from None
    if count > 1 and len(set(vehicles)) < count:
        raise UserError(f"--vehicle-template {vehicle_template!r}: gives one vehicle for all")
    if processes > 1:
        from swarmctl.agent.launch import ZenohOptions

        zenoh = ZenohOptions(zenoh_file, mode, tuple(connect), tuple(listen))
        if fixed := zenoh.fixed_listen():
            where = "--listen" if listen else f"--zenoh {zenoh_file}"
            raise UserError(
                f"{where}: the sessions of {processes} processes cannot all listen on "
                f"{fixed[0]}; use --processes 1"
            )
    _fly(
        config_path, overrides, ids, vehicles, zenoh_file, connect, listen, mode, log_json,
        processes,
    )  # fmt: skip


@cli.command()
@click.option(
    "--drones",
    type=click.IntRange(3, 100),
    default=None,
    help="Drones to fly [default: 20; with --coverage 25, a full 5 x 5 block].",
)
@click.option(
    "--duration",
    type=click.FloatRange(min=0),
    default=None,
    help="Seconds each formation is held before the next phase [default: 20]; with "
    "--coverage, seconds of monitoring recorded [default: 180].",
)
@click.option(
    "--coverage",
    is_flag=True,
    help="Fly coverage mode (agent.formation: coverage) on a field sized for the fleet "
    "(it sets uav.count, the field and uav.deploy_square_m): take off, record the "
    "monitoring, land; then its EDR beside the simulator's.",
)
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=Path("demo-out"))
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@click.option(
    "--web", is_flag=True, help="Serve the live map while it flies; save its picture (map.png)."
)
@click.option(
    "--listen", default="127.0.0.1:8080", show_default=True, metavar="HOST:PORT",
    help="Where --web serves the map (port 0: a free one).",
)  # fmt: skip
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object at the end.")
@live_config_option
@set_option
def demo(
    drones, duration, coverage, out, seed, web, listen, as_json, config_path, overrides
) -> None:
    """Fly the whole system on this machine: router, mock fleet, agents, ground station
    and recorder; take off, form, relocate, split, merge, return; then the flight's EDR."""
    import asyncio
    import logging

    from swarmctl.config import ConfigError
    from swarmctl.gcs.demo import coverage_config, run_demo
    from swarmctl.gcs.web.run import check_free, parse_listen
    from swarmctl.gcs.web.server import ListenError
    from swarmctl.logs import setup_logging

    config = load(config_path, overrides, live=True)
    try:
        where = parse_listen(listen) if web else None
        if where is not None:
            check_free(where)
    except ListenError as err:
        raise UserError(f"--listen: {err}") from None
    except ValueError as err:
        raise UserError(str(err)) from None
    duration = duration if duration is not None else 180.0 if coverage else 20.0
    drones = drones if drones is not None else 25 if coverage else 20
    if coverage:
        if duration < 10 * config.sim.dt_s:
            raise UserError(f"--duration {duration:g}: must be at least {10 * config.sim.dt_s:g} s"
                            " with --coverage (10 periods)")  # fmt: skip
        try:
            config = coverage_config(config, drones)
        except (ConfigError, ValueError) as err:
            raise UserError(f"--coverage: {err}") from None
    elif config.agent.formation == "coverage":
        raise UserError("agent.formation: coverage: fly it with swarmctl demo --coverage")
    _prepare_output(out / "flight.jsonl", "--out")
    setup_logging(level=logging.WARNING)

    def say(line: str) -> None:
        click.echo(line, err=as_json)

    try:
        result = asyncio.run(run_demo(config, drones, duration, out, seed, say, where))
    except ListenError as err:
        raise UserError(f"--listen: {err}") from None
    except KeyboardInterrupt:
        click.echo("interrupted: everything stopped", err=True)
        sys.exit(130)
    if as_json:
        click.echo(json.dumps(result.to_dict()))
    else:
        for name, path in result.files.items():
            click.echo(f"{name}: {path}")
    if not result.ok:
        failed = [p.name for p in result.phases if not p.ok]
        raise click.ClickException(f"demo phases failed: {', '.join(failed)}")


@cli.command()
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
    from swarmctl.gcs import analyze as flight
    from swarmctl.gcs.recording import read_recording

    if (events_file is None) == (events_model is None):
        raise UserError("give exactly one of --events FILE and --events-model MODEL --seed S")
    if events_model is not None and seed is None:
        raise UserError("--events-model needs --seed S")
    try:
        rec = read_recording(recording)
        if events_file is not None:
            events, t0 = flight.load_events(events_file)
        else:
            t0 = rec.header.started
            start, duration = flight.flight_window(rec, t0)
            events = flight.events_for(
                load(config_path, ()), EventModel(events_model), seed, start,
                max(duration, 1.0), field=rec.header.field,
            )  # fmt: skip
        result = flight.analyze(rec, events, t0=t0)
    except ValueError as err:
        raise UserError(str(err)) from None
    if plot is not None:
        try:
            flight.plot_flight(result, _prepare_output(plot, "--plot"))
        except (OSError, ValueError) as err:
            raise UserError(f"--plot {plot}: {err}") from None
    if as_json:
        click.echo(
            json.dumps(
                {
                    "edr": result.edr if math.isfinite(result.edr) else None,
                    "delivered_edr": result.delivered_edr
                    if math.isfinite(result.delivered_edr)
                    else None,
                    "drones": len(result.drones),
                    "duration_s": result.duration,
                    "counts": result.counts,
                    "in_field": result.in_field if math.isfinite(result.in_field) else None,
                    "plot": str(plot) if plot else None,
                }
            )
        )
    else:
        c = result.counts
        click.echo(
            f"EDR {result.edr:.4f}, delivered EDR {result.delivered_edr:.4f} "
            f"({c['detected']} of {c['counted']} events seen; {len(result.drones)} drones, "
            f"{result.duration:.0f} s, {result.in_field:.0%} of their samples in the field)"
        )
        if not result.in_field >= 0.5:
            x0, y0, x1, y1 = result.header.field
            click.echo(
                f"note: the drones flew mostly outside the recorded field ({x0:g},{y0:g})-"
                f"({x1:g},{y1:g}) m, where the events are: check fleet.origin and the homes",
                err=True,
            )


from swarmctl.gcs.cli import gcs  # noqa: E402 - registered last, imports the fleet stack

cli.add_command(gcs)


def main() -> None:
    cli(prog_name="swarmctl")


if __name__ == "__main__":
    main()
