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


def small_figure(folder, figure=13, events="regional"):
    """A figure study with one point per axis (the real ones: tests/unit/sim)."""
    folder.mkdir(exist_ok=True)
    (folder / f"fig{figure}.yaml").write_text(
        f"base: {PAPER_YAML}\nevents: [{events}]\nsweeps:\n"
        "  - {name: uav_count, vary: {uav.count: [10]}}\n"
        "  - {name: speed, vary: {uav.speed_m_s: [15]}}\n"
        "  - {name: event_duration, vary: {events.dt_max_s: [30]}}\n"
    )
    return folder


def test_experiment_writes_csv_and_png(tmp_path):
    studies = small_figure(tmp_path / "studies")
    out = tmp_path / "out"
    args = ["experiment", *SHORT, "--figure", "13", "--seeds", "2", "--out", str(out),
            "--studies", str(studies), "--workers", "1"]  # fmt: skip
    result = run(*args)
    assert result.exit_code == 0, result.output
    lines = (out / "fig13.csv").read_text().splitlines()
    assert lines[0] == "figure,sweep,x,algorithm,edr_mean,edr_ci95,seeds" and len(lines) == 16
    assert lines[1].startswith("13,uav_count,10,vf,") and lines[1].endswith(",2")
    assert (out / "fig13.png").read_bytes()[:4] == b"\x89PNG"
    assert len((out / "fig13" / "runs.csv").read_text().splitlines()) == 1 + 15 * 2
    assert run(*args).exit_code == 0  # a second experiment replaces the first


def test_sweep_runs_a_study_and_refuses_to_mix_studies(tmp_path):
    study = small_figure(tmp_path / "studies", 11, "static") / "fig11.yaml"
    out = tmp_path / "out"
    result = run("sweep", str(study), "--seeds", "2", "--out", str(out), "--workers", "1")
    assert result.exit_code == 0, result.output
    assert "fig11: 3 points x 5 algorithms x 1 event models x 2 seeds" in result.output
    assert {p.name for p in out.iterdir()} == {"runs.csv", "summary.csv", "study.json",
                                               "fig11.png"}  # fmt: skip
    again = run("sweep", str(study), "--out", str(out))
    assert again.exit_code == 2 and "holds a study already; --resume finishes it" in again.output
    resumed = run("sweep", str(study), "--seeds", "2", "--out", str(out), "--resume")
    assert resumed.exit_code == 0, resumed.output  # nothing left to run: same files


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--cluster", "local:0"], "--cluster local:0: expected local:K with K >= 1 workers"),
        (["--seeds", "0"], "Invalid value for '--seeds'"),
    ],
)
def test_sweep_refuses_bad_values_before_making_anything(tmp_path, args, message):
    study = small_figure(tmp_path / "studies", 11, "static") / "fig11.yaml"
    out = tmp_path / "out"
    result = CliRunner().invoke(cli, ["sweep", str(study), "--out", str(out), *args])
    assert result.exit_code == 2 and message in result.output
    assert not out.exists()


def test_sweep_names_a_broken_study_in_one_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(f"base: {PAPER_YAML}\nsweeps: [{{name: a, vary: {{uav.count: [0]}}}}]\n")
    result = CliRunner().invoke(cli, ["sweep", str(bad), "--out", str(tmp_path / "o")])
    assert result.exit_code == 2
    assert result.output.startswith(f"Error: {bad}: sweep a, uav.count = 0: uav.count:")
    assert result.output.count("\n") == 1 and not (tmp_path / "o").exists()


def test_keys_init_writes_the_fleets_keys_once_and_refuses_to_overwrite(tmp_path):
    out = run("keys", "init", str(tmp_path / "k"))
    assert out.exit_code == 0, out.output
    assert sorted(p.name for p in (tmp_path / "k").iterdir()) == ["fleet.key", "gcs.key", "gcs.pub"]
    assert "ground stations only" in out.output
    again = run("keys", "init", str(tmp_path / "k"))
    assert again.exit_code == 2 and again.output.count("\n") == 1
    assert "already there; not overwriting" in again.output


def test_an_agent_without_the_ground_stations_public_key_does_not_start(tmp_path):
    (tmp_path / "fleet.key").write_text("ab" * 32)
    (tmp_path / "fleet.key").chmod(0o600)
    config = tmp_path / "live.yaml"
    config.write_text(LIVE_YAML.read_text())
    out = run("agent", "--id", "0", "--vehicle", "fake:", "--config", str(config))
    assert out.exit_code == 2 and out.output.count("\n") == 1, out.output
    assert "gcs.pub: cannot read the ground-station public key" in out.output


def test_gcs_detections_prints_the_stored_reports(tmp_path):
    """Without --follow: what the ground station's file holds, as lines or JSON, --since
    counting seconds back; a file it cannot open is one line and exit code 2."""
    import time

    from swarmctl.config import load_config
    from swarmctl.gcs.detections import DetectionStore
    from swarmctl.gossip.messages import Detection

    origin = load_config(LIVE_YAML).fleet.geo_origin
    store = DetectionStore(tmp_path / "d.sqlite", origin)
    for seq, received in ((1, time.time() - 3600), (2, time.time())):
        seen = Detection(node=4, t=received, pos=(0.0, 0.0), target=(120.0, 80.0), kind="fire",
                         seq=seq, confidence=0.75, sigma_m=5.0)  # fmt: skip
        store.take(seen, received)
    store.close()
    path = str(tmp_path / "d.sqlite")
    base = ["gcs", "--config", str(LIVE_YAML), "detections", "--store", path]
    lines = run(*base).output.splitlines()
    assert len(lines) == 2 and "drone 4 #1  fire (0.75)" in lines[0] and "+-5 m" in lines[0]
    out = run(*base, "--json", "--since", "600").output
    recent = [json.loads(line) for line in out.splitlines()]
    assert [(r["node"], r["seq"], r["east_m"]) for r in recent] == [(4, 2, 120.0)]
    (tmp_path / "taken").write_text("")
    bad = CliRunner().invoke(cli, [*base[:-1], str(tmp_path / "taken" / "d.sqlite")])
    assert bad.exit_code == 2 and bad.output.count("\n") == 1 and "detections file" in bad.output
