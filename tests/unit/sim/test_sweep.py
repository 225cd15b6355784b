"""Studies: expanded and checked at load; an interrupted study resumes with only the rest.
(The same bytes on a process pool and a Dask LocalCluster, and Ctrl-C on the command:
tests/integration/test_sweep_workers.py.)"""

from __future__ import annotations

import itertools
import math
import re

import pytest
import yaml

from swarmctl.sim.study import StudyError, load_study
from swarmctl.sim.sweep import RUNS, SUMMARY, open_runner, run_study
from tests.conftest import REPO

STUDY = {
    "base": str(REPO / "configs" / "paper.yaml"),
    "title": "small",
    "set": {"sim.duration_s": 60},
    "algorithms": ["vf", "rw"],
    "events": ["static", "mobile"],
    "seeds": 3,
    "batch": 2,
    "sweeps": [
        {"name": "count", "vary": {"uav.count": {"start": 10, "stop": 20, "step": 5}}},
        {
            "name": "both",
            "combine": "zip",
            "vary": {"uav.speed_m_s": [5, 10.5], "events.dt_max_s": [20, 40]},
        },
    ],
}


def write_study(tmp_path, name="small", **changes):
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump({**STUDY, **changes}, sort_keys=False))
    return path


def test_a_study_expands_ranges_zips_and_products_into_checked_configs(tmp_path):
    study = load_study(write_study(tmp_path))
    count, both = study.sweeps
    assert [p.values for p in count.points] == [
        (("uav.count", 10),),
        (("uav.count", 15),),
        (("uav.count", 20),),
    ]
    assert [p.config.uav.count for p in count.points] == [10, 15, 20]
    assert [dict(p.values) for p in both.points] == [
        {"uav.speed_m_s": 5, "events.dt_max_s": 20},
        {"uav.speed_m_s": 10.5, "events.dt_max_s": 40},
    ]
    assert both.points[1].config.uav.speed_m_s == 10.5
    assert all(p.config.sim.duration_s == 60 for s in study.sweeps for p in s.points)
    assert study.seeds == (0, 1, 2) and study.keys == (
        "uav.count",
        "uav.speed_m_s",
        "events.dt_max_s",
    )
    assert len(study.run_keys()) == 5 * 2 * 2 * 3
    tasks = study.tasks()
    assert sorted(len(t.seeds) for t in tasks) == [1] * 20 + [2] * 20  # 3 seeds in 2s
    costs = [t.cost for t in tasks]
    assert costs == sorted(costs, reverse=True)  # the longest first (50 drones, 2 seeds)
    assert tasks[0].point.config.uav.count == 50 and len(tasks[0].seeds) == 2
    product = load_study(
        write_study(
            tmp_path,
            sweeps=[{"name": "grid", "vary": {"uav.count": [10, 20], "uav.speed_m_s": [5, 9]}}],
        ),
        seeds=4,
    )
    assert len(product.sweeps[0].points) == 4 and product.seeds == (0, 1, 2, 3)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"sweep": []}, "small.yaml: sweep: unknown key"),
        ({"sweeps": [{"vary": {"uav.count": [10]}}]}, "sweeps[0].name: missing"),
        ({"algorithms": ["vf", "nope"]}, "algorithms: unknown algorithm 'nope'"),
        ({"events": ["seismic"]}, "events[0]: invalid enum value 'seismic'"),
        ({"seeds": 0}, "seeds: must be at least 1"),
        ({"batch": 0}, "batch: must be at least 1"),
        ({"set": {"uav.cnt": 3}}, "set: uav.cnt: unknown key"),
        ({"base": "missing.yaml"}, "base: "),
        (
            {"sweeps": [{"name": "a", "vary": {"uav.count": [10, -1]}}]},
            "sweep a, uav.count = -1: uav.count: ",
        ),
        (
            {
                "sweeps": [{"name": "a", "vary": {"events.dt_max_s": [10]}}],
                "set": {"events.dt_min_s": 15},
            },
            "sweep a, events.dt_max_s = 10: events.dt_min_s: must not exceed dt_max_s",
        ),
        (
            {
                "sweeps": [
                    {
                        "name": "a",
                        "combine": "zip",
                        "vary": {"uav.count": [10, 20], "uav.speed_m_s": [5]},
                    }
                ]
            },
            "sweep a: zipped keys need as many values each",
        ),
        (
            {"sweeps": [{"name": "a", "vary": {"uav.count": {"start": 10, "stop": 5, "step": 1}}}]},
            "sweep a, uav.count: a range needs finite values, step > 0 and stop >= start",
        ),
        (
            {"sweeps": [{"name": "a", "vary": {"uav.count": {"start": 0, "stop": math.inf,
                                                             "step": 1}}}]},
            "sweep a, uav.count: a range needs finite values",
        ),
        (
            {"sweeps": [{"name": "a", "vary": {"uav.count": {"start": 0, "stop": 1e308,
                                                             "step": 1e-300}}}]},
            "sweep a, uav.count: the range has more than 10000 values",
        ),
        (
            {
                "sweeps": [
                    {"name": "a", "vary": {"uav.count": [10]}},
                    {"name": "a", "vary": {"uav.count": [20]}},
                ]
            },
            "sweeps: names must be unique",
        ),
        (
            {"sweeps": [{"name": "a", "x": "uav.speed_m_s", "vary": {"uav.count": [10]}}]},
            "sweep a: x 'uav.speed_m_s' is not one of its keys",
        ),
    ],
)
def test_a_bad_study_is_refused_with_one_line_naming_the_problem(tmp_path, changes, message):
    path = write_study(tmp_path, **changes)
    with pytest.raises(StudyError) as err:
        load_study(path)
    assert message in str(err.value) and str(err.value).startswith(str(path))
    assert "\n" not in str(err.value)


def _files(out):
    return (out / RUNS).read_bytes(), (out / SUMMARY).read_bytes()


def test_an_interrupted_study_keeps_its_runs_and_resume_runs_only_the_rest(tmp_path):
    study = load_study(write_study(tmp_path))
    with open_runner(None, 1) as run:
        run_study(study, tmp_path / "whole", run)
    out = tmp_path / "cut"
    executed = []

    def stops_after_three(tasks):
        yield from itertools.islice(run_counted(tasks), 3)
        raise KeyboardInterrupt

    def run_counted(tasks):
        with open_runner(None, 1) as run:
            for task_runs in run(tasks):
                executed.append(task_runs)
                yield task_runs

    with pytest.raises(KeyboardInterrupt):
        run_study(study, out, stops_after_three)
    kept = (out / RUNS).read_text().splitlines()
    assert len(kept) == 1 + sum(len(r) for r in executed)  # header + every finished run
    with (out / RUNS).open("a") as fh:
        fh.write("count,0,10,,,vf,sta")  # a line torn by the interruption
    with pytest.raises(StudyError, match="holds a study already; --resume finishes it"):
        run_study(study, out, run_counted)
    before = len(executed)
    run_study(study, out, run_counted, resume=True)
    resumed = sum(len(r) for r in executed[before:])
    assert resumed == 60 - (len(kept) - 1)  # only the rest ran
    assert _files(out) == _files(tmp_path / "whole")
    other = load_study(write_study(tmp_path, algorithms=["vf"]))
    with pytest.raises(StudyError, match="holds a different study"):
        run_study(other, out, run_counted, resume=True)
    more = load_study(write_study(tmp_path), seeds=4)  # more seeds: only the new ones run
    before = len(executed)
    summary = run_study(more, out, run_counted, resume=True)
    assert sum(len(r) for r in executed[before:]) == 20
    assert {s.seeds for s in summary} == {4}


def test_the_example_study_of_docs_paper_md_loads(tmp_path):
    text = (REPO / "docs" / "paper.md").read_text()
    example = re.search(r"```yaml\n(base: \.\./paper\.yaml.*?)```", text, re.S)[1]
    path = tmp_path / "example.yaml"
    path.write_text(example.replace("../paper.yaml", str(REPO / "configs" / "paper.yaml")))
    study = load_study(path)
    assert [len(s.points) for s in study.sweeps] == [10, 3]
    assert len(study.run_keys()) == 13 * 3 * 2 * 50


def test_a_key_of_words_is_plotted_as_categories(tmp_path):
    from swarmctl.sim.plot import plot_study

    study = load_study(
        write_study(
            tmp_path, seeds=2, algorithms=["vf"], events=["static"],
            sweeps=[{"name": "phase", "vary": {"vf.circle_phase": ["locked", "free"]}}],
        )
    )  # fmt: skip
    with open_runner(None, 1) as run:
        summary = run_study(study, tmp_path / "out", run)
    assert [s.values for s in summary] == [("locked",), ("free",)]
    plot_study(study, summary, tmp_path / "phase.png")
    assert (tmp_path / "phase.png").read_bytes()[:4] == b"\x89PNG"
