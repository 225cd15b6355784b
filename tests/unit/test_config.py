"""Typed config: the paper file loads; every kind of mistake is one line naming file and key."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from swarmctl.config import ConfigError, load_config, parse_overrides

from ..conftest import PAPER_YAML


def test_paper_config_is_table_1(paper):
    assert (paper.sim.duration_s, paper.sim.dt_s) == (1000, 1.0)
    assert (paper.uav.count, paper.uav.speed_m_s) == (50, 15)
    assert (paper.uav.sensing_range_m, paper.uav.comm_range_m) == (100, 200)
    assert (paper.field.x_size_m, paper.field.y_size_m) == (1500, 1500)
    assert (paper.events.count, paper.events.dt_min_s, paper.events.dt_max_s) == (100, 5, 30)
    assert paper.vf.circle_radius_m == 40 and paper.events.lam == 1
    p = paper.vf_params()
    assert p.s_max == p.s_uav == 15 and p.phase_locked


def test_every_constant_has_a_comment():
    for line in PAPER_YAML.read_text().splitlines():
        stripped = line.strip()
        if stripped and not stripped.startswith("#") and not stripped.endswith(":"):
            assert "#" in line, f"uncommented constant: {line!r}"


def write(tmp_path: Path, mutate) -> Path:
    raw = yaml.safe_load(PAPER_YAML.read_text())
    mutate(raw)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


@pytest.mark.parametrize(
    ("mutate", "expected"),
    [
        (lambda r: r["uav"].update(colour="red"), "uav.colour: unknown key"),
        (lambda r: r["uav"].update(count="many"), "uav.count: expected `int`, got `str`"),
        (lambda r: r["uav"].update(count=-5), "uav.count: expected `int` >= 1"),
        (lambda r: r["events"].update(count=0), "events.count: expected `int` >= 1"),
        (lambda r: r["vf"].update(circle_radius_m=120), "vf.circle_radius_m: must not exceed"),
        (lambda r: r["vf"].update(rho_m=200), "vf.rho_m: must be below uav.comm_range_m"),
        (lambda r: r["vf"].pop("eta_s"), "vf.eta_s: missing required key"),
        (lambda r: r["vf"].update(circle_phase="wobbly"), "vf.circle_phase: expected one of"),
        (lambda r: r["events"].update(dt_min_s=40), "events.dt_min_s: must not exceed dt_max_s"),
        (
            lambda r: r["events"]["regional"].update(alpha=0.9),
            "events.regional.alpha: alpha + beta",
        ),
        (lambda r: r["vf"].update(relocate_speed_m_s=9), "vf.relocate_speed_m_s: must not exceed"),
        (lambda r: r.update(extra={}), "extra: unknown key"),
        (lambda r: r["vf"].update(eta_r=float("inf")), "vf.eta_r: must be a finite number"),
        (lambda r: r["sim"].update(dt_s=2000), "sim.dt_s: must not exceed sim.duration_s"),
        (lambda r: r["sim"].update(dt_s=6), "sim.dt_s: must not exceed events.dt_min_s"),
        (lambda r: r["uav"].update(comm_range_m=0.001), "field.x_size_m: the field spans"),
        (
            lambda r: r["coverage"].update(orbit_radius_m=150),
            "coverage.orbit_radius_m: must not exceed uav.sensing_range_m",
        ),
        (
            lambda r: r["coverage"].update(link_margin=0),
            "coverage.link_margin: expected `float` > 0",
        ),
        (
            lambda r: r["coverage"].update(link_margin=1),
            "coverage.link_margin: expected `float` < 1",
        ),
        (lambda r: r["coverage"].pop("spread_rate_m_s"), "coverage.spread_rate_m_s: missing"),
        (
            lambda r: r.setdefault("agent", {}).update(formation="hex"),
            "agent.formation: expected one of",
        ),
        (
            lambda r: (r.setdefault("agent", {}).update(formation="coverage"), r.pop("coverage")),
            "agent.formation: coverage needs a coverage section",
        ),
        (  # paper.yaml's gossip cells (200 m) are narrower than two of its 199 m steps
            lambda r: r.setdefault("agent", {}).update(formation="coverage"),
            "gossip.cell_m: must be at least 398 m in coverage mode",
        ),
    ],
)
def test_bad_values_are_named_with_file_and_key(tmp_path, mutate, expected):
    path = write(tmp_path, mutate)
    with pytest.raises(ConfigError) as err:
        load_config(path)
    message = str(err.value)
    assert message.startswith(f"{path}: ") and expected in message
    assert "\n" not in message


def test_unreadable_and_malformed_files(tmp_path):
    with pytest.raises(ConfigError, match="cannot read config"):
        load_config(tmp_path / "missing.yaml")
    broken = tmp_path / "broken.yaml"
    broken.write_text("uav: [1, 2\n")
    with pytest.raises(ConfigError, match="invalid YAML at line"):
        load_config(broken)
    twice = tmp_path / "twice.yaml"
    twice.write_text("seed: 0\nseed: 1\n")
    with pytest.raises(ConfigError, match="line 2: duplicate key 'seed'"):
        load_config(twice)
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ConfigError, match="not UTF-8"):
        load_config(binary)
    listy = tmp_path / "list.yaml"
    listy.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="mapping of sections"):
        load_config(listy)


def test_overrides_replace_any_key_and_are_validated():
    cfg = load_config(PAPER_YAML, parse_overrides(["uav.count=80", "vf.circle_phase=free"]))
    assert cfg.uav.count == 80 and not cfg.vf_params().phase_locked
    assert cfg.with_overrides({"uav.speed_m_s": 25}).uav.speed_m_s == 25
    assert parse_overrides(["uav.speed_m_s=1e1"]) == {"uav.speed_m_s": 10.0}  # YAML 1.1 gap
    with pytest.raises(ConfigError, match=r"\(with --set\): uav\.cont: unknown key"):
        load_config(PAPER_YAML, parse_overrides(["uav.cont=3"]))
    with pytest.raises(ConfigError, match="expected key=value"):
        parse_overrides(["uav.count"])
    with pytest.raises(ConfigError, match=r"uav\.count is not a section"):
        load_config(PAPER_YAML, parse_overrides(["uav.count.x=1"]))


@pytest.mark.parametrize(
    ("overrides", "expected"),
    [
        ({"agent.detections.listen": "tcp://127.0.0.1:14600"}, "use udp://HOST:PORT"),
        ({"agent.detections.listen": "udp://127.0.0.1:99999"}, "the port must be 1-65535"),
        ({"agent.detections.source": "camera"}, "agent.detections.source: expected one of"),
        ({"agent.detections.max_rate_hz": 0}, "agent.detections.max_rate_hz"),
    ],
)
def test_the_detector_settings_are_checked_at_load(overrides, expected):
    live = Path(__file__).resolve().parents[2] / "configs" / "live.yaml"
    with pytest.raises(ConfigError) as err:
        load_config(live, overrides)
    message = str(err.value)
    assert expected in message and "\n" not in message, message
