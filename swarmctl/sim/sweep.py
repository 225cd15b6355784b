"""Run a study: tasks on a local process pool or a Dask cluster, results kept as they come.

Each finished task appends its seeds' rows to ``runs.csv`` at once (flushed), so an
interrupted study keeps what it finished and ``resume`` runs only the rest. At the end
runs.csv is rewritten in the study's canonical order and ``summary.csv`` (mean and 95%
interval per point) is written: the same bytes whoever ran the tasks, since each seed's
numbers do not depend on the batch, the worker or the order (tests/unit/sim/test_sweep.py).
"""

from __future__ import annotations

import contextlib
import csv
import io
import logging
import multiprocessing
import os
import signal
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import msgspec
import numpy as np

from swarmctl.sim.runner import ci95_halfwidth, simulate
from swarmctl.sim.study import METRICS, RunKey, Study, StudyError, Task

RUNS, SUMMARY, IDENTITY = "runs.csv", "summary.csv", "study.json"


@dataclass(frozen=True)
class Run:
    key: RunKey
    values: tuple  # the point's parameter values, as in the study
    edr: float
    connected_fraction: float


@dataclass(frozen=True)
class Summary:
    key: tuple[str, int, str, str]  # (sweep, point, algorithm, events)
    values: tuple
    seeds: int
    mean: dict[str, float]  # per metric
    ci95: dict[str, float]


def run_task(task: Task) -> list[Run]:
    """One simulator batch (what a worker runs): one Run per seed."""
    r = simulate(task.point.config, task.algorithm, task.events, task.seeds).result
    p = task.point
    return [
        Run((p.sweep, p.index, task.algorithm, task.events.value, seed), p.values, e, c)
        for seed, e, c in zip(task.seeds, r.edr, r.connected_fraction, strict=True)
    ]


TaskRunner = Callable[[Sequence[Task]], Iterator[list[Run]]]


@contextlib.contextmanager
def open_runner(cluster: str | None, workers: int) -> Iterator[TaskRunner]:
    """Where tasks run: ``cluster`` (a Dask scheduler's address, or ``local:K`` for a
    K-worker LocalCluster on loopback), else ``workers`` spawned processes (1: here)."""
    if cluster is not None:
        with _dask_runner(cluster) as run:
            yield run
    elif workers <= 1:
        yield lambda tasks: map(run_task, tasks)
    else:
        # spawn, not fork: a forked child inherits whatever threads the parent runs
        spawn = multiprocessing.get_context("spawn")
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=spawn, initializer=_no_sigint)
        try:

            def run(tasks: Sequence[Task]) -> Iterator[list[Run]]:
                futures = [pool.submit(run_task, t) for t in tasks]
                try:
                    for future in as_completed(futures):
                        yield future.result()
                finally:  # a failed task, Ctrl-C or the caller stopping: not the rest
                    for future in futures:
                        future.cancel()

            yield run
        finally:  # tasks already running finish in the workers; nothing waits for them
            pool.shutdown(wait=False, cancel_futures=True)


def _no_sigint() -> None:
    """Workers leave Ctrl-C to the parent, which stops the study and says what it kept."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@contextlib.contextmanager
def _dask_runner(cluster: str) -> Iterator[TaskRunner]:
    from distributed import Client, LocalCluster
    from distributed import as_completed as dask_completed

    with contextlib.ExitStack() as stack:
        if cluster.startswith("local:"):
            count = cluster.removeprefix("local:")
            if not count.isdigit() or int(count) < 1:
                raise StudyError(f"--cluster {cluster}: expected local:K with K >= 1 workers")
            try:
                local = LocalCluster(
                    n_workers=int(count), threads_per_worker=1, processes=True,
                    host="127.0.0.1", scheduler_port=0, dashboard_address=None,
                    silence_logs=logging.ERROR,
                )  # fmt: skip
            except (OSError, RuntimeError, TimeoutError) as err:
                raise StudyError(f"--cluster {cluster}: cannot start it ({err})") from None
            client = stack.enter_context(Client(stack.enter_context(local)))
        else:
            try:
                client = stack.enter_context(Client(cluster, timeout="10s"))
            except (OSError, TimeoutError, ValueError) as err:
                raise StudyError(
                    f"--cluster {cluster}: cannot reach the scheduler ({err})"
                ) from None

        def run(tasks: Sequence[Task]) -> Iterator[list[Run]]:
            # the first tasks (the longest) get the highest priority
            futures = [
                client.submit(run_task, t, pure=False, priority=len(tasks) - k)
                for k, t in enumerate(tasks)
            ]
            try:
                for future in dask_completed(futures):
                    yield future.result()
            finally:
                client.cancel(futures)

        yield run


def run_study(
    study: Study,
    out_dir: Path,
    runner: TaskRunner,
    resume: bool = False,
    fresh: bool = False,
    on_runs: Callable[[int], None] | None = None,
) -> list[Summary]:
    """Run what ``out_dir`` does not hold yet, then write the ordered runs and the summary.

    A folder with a study in it is refused unless ``resume`` (same study, else refused) or
    ``fresh`` (it is replaced). ``on_runs(n)`` is told each time n more runs are kept."""
    out_dir.mkdir(parents=True, exist_ok=True)
    runs_path, identity_path = out_dir / RUNS, out_dir / IDENTITY
    identity = msgspec.json.encode(study.identity())
    if fresh:
        for name in (RUNS, SUMMARY, IDENTITY):
            (out_dir / name).unlink(missing_ok=True)
    kept: dict[RunKey, Run] = {}
    if identity_path.exists() or runs_path.exists():
        if not resume:
            raise StudyError(
                f"--out {out_dir}: holds a study already; --resume finishes it "
                "(or choose another folder)"
            )
        if not identity_path.exists() or identity_path.read_bytes() != identity:
            raise StudyError(
                f"--resume: {out_dir} holds a different study (its base config, sweeps, "
                "algorithms, event models or swarmctl version differ); choose another folder"
            )
        kept = {r.key: r for r in read_runs(runs_path, study)}
    else:
        tmp = identity_path.with_name(IDENTITY + ".tmp")
        tmp.write_bytes(identity)
        os.replace(tmp, identity_path)
    columns = run_columns(study)
    tasks = study.tasks(set(kept))
    if on_runs and kept:
        on_runs(sum(1 for k in study.run_keys() if k in kept))  # kept from before
    new_file = not runs_path.exists() or runs_path.stat().st_size == 0
    with runs_path.open("a", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        if new_file:
            writer.writerow(columns)
            fh.flush()
        for runs in runner(tasks):
            writer.writerows(_row(study, r) for r in runs)
            fh.flush()
            kept.update((r.key, r) for r in runs)
            if on_runs:
                on_runs(len(runs))
    ordered = sorted(kept.values(), key=_order(study))
    _write_atomic(runs_path, [columns, *(_row(study, r) for r in ordered)])
    summary = summarize(study, ordered)
    _write_atomic(out_dir / SUMMARY, [summary_columns(study), *(_summary_row(s) for s in summary)])
    return summary


def default_workers() -> int:
    """Local worker processes when none are asked for: the cores, at most 4."""
    return max(1, min(4, os.cpu_count() or 1))


def run_studies(
    studies: Sequence[Study],
    out_dirs: Sequence[Path],
    cluster: str | None = None,
    workers: int | None = None,
    resume: bool = False,
    fresh: bool = False,
    on_runs: Callable[[int], None] | None = None,
) -> list[tuple[Study, list[Summary]]]:
    """Run each study into its folder (``run_study``) on one runner, opened first so that
    nothing is made before it is there. Whatever stops them (a task that failed in a
    worker, a worker lost, the disk, Ctrl-C) is one StudyError saying what was kept."""
    total = sum(len(s.run_keys()) for s in studies)
    done = 0

    def count(n: int) -> None:
        nonlocal done
        done += n
        if on_runs is not None:
            on_runs(n)

    def kept() -> str:
        where = ", ".join(str(d / RUNS) for d in out_dirs)
        again = "" if fresh else "; --resume runs the rest"
        return f"{done} of {total} runs kept in {where}{again}"

    try:
        with open_runner(cluster, workers or default_workers()) as run:
            for out_dir in out_dirs:
                try:
                    out_dir.mkdir(parents=True, exist_ok=True)
                except OSError as err:
                    why = f"--out {out_dir}: cannot create it ({err.strerror})"
                    raise StudyError(why) from None
            return [
                (study, run_study(study, out_dir, run, resume, fresh, count))
                for study, out_dir in zip(studies, out_dirs, strict=True)
            ]
    except StudyError:
        raise
    except OSError as err:
        raise StudyError(f"cannot write the study's files ({err})") from None
    except KeyboardInterrupt:
        raise StudyError(f"interrupted: {kept()}") from None
    except Exception as err:  # a task that failed in a worker, a worker lost
        why = f"{type(err).__name__}: {err}".splitlines()[0]
        raise StudyError(f"the study stopped, a task failed ({why}); {kept()}") from None


def run_columns(study: Study) -> list[str]:
    return ["sweep", "point", *study.keys, "algorithm", "events", "seed", *METRICS]


def summary_columns(study: Study) -> list[str]:
    stats = [f"{m}_{s}" for m in METRICS for s in ("mean", "ci95")]
    return ["sweep", "point", *study.keys, "algorithm", "events", "seeds", *stats]


def _params(study: Study, values: tuple) -> list[object]:
    given = dict(values)
    return [given.get(k, "") for k in study.keys]


def _row(study: Study, r: Run) -> list[object]:
    sweep, point, algorithm, events, seed = r.key
    return [sweep, point, *_params(study, r.values), algorithm, events, seed,
            repr(r.edr), repr(r.connected_fraction)]  # fmt: skip


def _summary_row(s: Summary) -> list[object]:
    sweep, point, algorithm, events = s.key
    return [sweep, point, *s.values, algorithm, events, s.seeds,
            *(repr(x) for m in METRICS for x in (s.mean[m], s.ci95[m]))]  # fmt: skip


def _order(study: Study) -> Callable[[Run], tuple]:
    sweeps = {s.name: k for k, s in enumerate(study.sweeps)}
    algorithms = {a: k for k, a in enumerate(study.algorithms)}
    events = {e.value: k for k, e in enumerate(study.events)}

    def key(r: Run) -> tuple:
        sweep, point, algorithm, ev, seed = r.key
        return sweeps[sweep], point, algorithms[algorithm], events[ev], seed

    return key


def summarize(study: Study, runs: Sequence[Run]) -> list[Summary]:
    """Mean and 95% t-interval per (sweep, point, algorithm, events) over the study's seeds
    (a resumed folder may hold more seeds than asked for: they stay in runs.csv)."""
    seeds = set(study.seeds)
    groups: dict[tuple, list[Run]] = {}
    for r in sorted(runs, key=_order(study)):
        if r.key[4] in seeds:
            groups.setdefault(r.key[:4], []).append(r)
    out = []
    for key, members in groups.items():
        metric = {"edr": [r.edr for r in members],
                  "connected_fraction": [r.connected_fraction for r in members]}  # fmt: skip
        mean = {m: float(np.mean(v)) for m, v in metric.items()}
        ci95 = {m: ci95_halfwidth(v) for m, v in metric.items()}
        values = tuple(_params(study, members[0].values))
        out.append(Summary(key, values, len(members), mean, ci95))
    return out


def read_runs(path: Path, study: Study) -> list[Run]:
    """The runs a folder kept; a last line torn by an interruption is cut off the file."""
    if not path.exists():
        return []
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        data = data[: data.rfind(b"\n") + 1]
        with path.open("r+b") as fh:
            fh.truncate(len(data))
    try:
        rows = list(csv.reader(io.StringIO(data.decode("utf-8"), newline="")))
    except (UnicodeDecodeError, csv.Error) as err:
        raise StudyError(f"{path}: not a runs file ({err})") from None
    if not rows:
        return []
    columns = run_columns(study)
    if rows[0] != columns:
        raise StudyError(f"{path}: columns {rows[0]} are not this study's {columns}")
    points = {(p.sweep, p.index): p for s in study.sweeps for p in s.points}
    out = []
    for n, row in enumerate(rows[1:], start=2):
        try:
            rec = dict(zip(columns, row, strict=True))
            key = (rec["sweep"], int(rec["point"]), rec["algorithm"], rec["events"],
                   int(rec["seed"]))  # fmt: skip
            point = points[key[:2]]
            out.append(Run(key, point.values, float(rec["edr"]),
                           float(rec["connected_fraction"])))  # fmt: skip
        except (ValueError, KeyError):
            raise StudyError(f"{path}: line {n} is not a run of this study") from None
    return out


def _write_atomic(path: Path, rows: Sequence[Sequence[object]]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="", encoding="utf-8") as fh:
        csv.writer(fh, lineterminator="\n").writerows(rows)
    os.replace(tmp, path)
