"""The swarmctl command: results on stdout, one-line errors with exit code 2."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import yaml
from click.testing import CliRunner

from swarmctl.cli import cli

from ..conftest import LIVE_YAML, PAPER_YAML, REPO

SHORT = ["--config", str(PAPER_YAML), "--set", "sim.duration_s=200"]


def run(*args):
    return CliRunner().invoke(cli, list(args), catch_exceptions=False)


def test_simulate_json_is_exactly_one_object_on_stdout():
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "swarmctl.cli",
            "simulate",
            *SHORT,
            "--seeds",
            "3",
            "--algorithm",
            "virfid",
            "--events",
            "mobile",
            "--json",
        ],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=120,
        check=True,
    )
    out = json.loads(proc.stdout)
    assert set(out) == {
        "algorithm",
        "events",
        "seeds",
        "edr_mean",
        "edr_ci95",
        "edr",
        "connected_fraction",
        "wall_s",
    }
    assert out["algorithm"] == "virfid" and out["events"] == "mobile"
    assert out["seeds"] == [0, 1, 2] and len(out["edr"]) == 3
    assert out["edr_mean"] == pytest.approx(sum(out["edr"]) / 3)
    assert 0 <= out["connected_fraction"] <= 1 and out["wall_s"] > 0


def test_simulate_text_and_plot(tmp_path):
    png = tmp_path / "deep" / "run.png"
    result = run("simulate", *SHORT, "--seeds", "2", "--plot", str(png))
    assert result.exit_code == 0
    assert "EDR" in result.output and "95% CI" in result.output
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--set", "uav.count=-1"], "uav.count: expected `int` >= 1"),
        (["--set", "vf.rho_m=250"], "vf.rho_m: must be below"),
        (["--set", "nonsense"], "expected key=value"),
        (["--config", "/nonexistent.yaml"], "cannot read config"),
        (["--plot", "out.jpg"], "expected a .png"),
        (["--seeds", "0"], "0 is not in the range"),
        (["--algorithm", "teleport"], "Invalid value for '--algorithm'"),
    ],
)
def test_user_errors_are_one_line_with_exit_code_2(args, needle):
    base = [] if "--config" in args else ["--config", str(PAPER_YAML)]
    result = CliRunner().invoke(cli, ["simulate", *base, *args])
    assert result.exit_code == 2
    assert needle in result.output
    assert "Traceback" not in result.output


def test_coverage_mode_without_a_coverage_section_is_a_one_line_error(tmp_path):
    raw = yaml.safe_load(LIVE_YAML.read_text())
    del raw["coverage"]
    bare = tmp_path / "bare.yaml"
    bare.write_text(yaml.safe_dump(raw))
    result = CliRunner().invoke(cli, ["simulate", "--config", str(bare), "--algorithm",
                                      "vf-coverage"])  # fmt: skip
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert "--algorithm vf-coverage: vf-coverage needs a coverage section" in result.output
    result = CliRunner().invoke(cli, ["demo", "--config", str(bare), "--coverage"])
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert "--coverage: the config has no coverage section" in result.output


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--coverage", "--duration", "5"], "--duration 5: must be at least 10 s with --coverage"),
        (
            ["--coverage", "--set", "gossip.cell_m=60"],
            "--coverage: <overrides>: gossip.cell_m: must be at least 114 m in coverage mode",
        ),
        (
            ["--set", "agent.formation=coverage"],
            "agent.formation: coverage: fly it with swarmctl demo --coverage",
        ),
    ],
)
def test_demo_refuses_what_it_cannot_fly_before_it_starts(tmp_path, args, needle):
    result = CliRunner().invoke(cli, ["demo", "--out", str(tmp_path / "out"), *args])
    assert result.exit_code == 2 and "Traceback" not in result.output, result.output
    assert needle in result.output and "\n" not in result.output.strip()
    assert not (tmp_path / "out").exists()  # refused before anything was made


def test_simulate_refuses_batches_that_cannot_fit_and_unwritable_plots():
    result = CliRunner().invoke(cli, ["simulate", *SHORT, "--set", "uav.count=100000000"])
    assert result.exit_code == 2 and "GiB" in result.output
    result = CliRunner().invoke(
        cli, ["simulate", *SHORT, "--seeds", "1", "--plot", "/proc/no/run.png"]
    )
    assert result.exit_code == 2 and "--plot /proc/no/run.png: cannot" in result.output


def test_experiment_checks_every_sweep_point_before_running(tmp_path):
    # dT_max sweeps from 10 s: a dT_min of 15 s makes those points invalid
    result = CliRunner().invoke(
        cli, ["experiment", *SHORT, "--set", "events.dt_min_s=15", "--out", str(tmp_path)]
    )
    assert result.exit_code == 2
    assert "events.dt_max_s = 10: events.dt_min_s: must not exceed dt_max_s" in result.output
    assert not list(tmp_path.iterdir())  # nothing half-done


def test_experiment_writes_csv_and_png(tmp_path, monkeypatch):
    from swarmctl.sim import experiment
    from swarmctl.sim.experiment import Sweep

    monkeypatch.setattr(
        experiment,
        "SWEEPS",
        (
            Sweep("uav_count", "uav.count", "n", (10,)),
            Sweep("speed", "uav.speed_m_s", "v", (15,)),
            Sweep("event_duration", "events.dt_max_s", "d", (30,)),
        ),
    )
    result = run(
        "experiment",
        *SHORT,
        "--figure",
        "13",
        "--seeds",
        "2",
        "--out",
        str(tmp_path),
        "--workers",
        "1",
    )
    assert result.exit_code == 0, result.output
    lines = (tmp_path / "fig13.csv").read_text().splitlines()
    assert lines[0] == "figure,sweep,x,algorithm,edr_mean,edr_ci95,seeds" and len(lines) == 16
    assert (tmp_path / "fig13.png").read_bytes()[:4] == b"\x89PNG"
