"""``swarmctl gcs web`` and ``demo --web`` refuse bad input in one line, exit code 2,
before anything starts."""

from __future__ import annotations

import socket

import pytest
from click.testing import CliRunner

from swarmctl.cli import cli
from swarmctl.gossip.messages import NodeState, Role
from swarmctl.recording.format import Recorder

from ...conftest import LIVE_YAML, REPO


def run(*args: str):
    return CliRunner().invoke(cli, list(args), catch_exceptions=False)


def one_line_error(result, *parts: str) -> None:
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: "), result.output
    for part in parts:
        assert part in lines[0], lines[0]


@pytest.fixture
def recording(tmp_path):
    path = tmp_path / "r.jsonl"
    with Recorder.open(path, fleet="t", field=(0, 0, 100, 100), sensing_range_m=10,
                       comm_range_m=20, dt_s=1.0) as rec:  # fmt: skip
        state = NodeState(0, 0, Role.ROOT, 1.0, 1, (5.0, 5.0), (5.0, 5.0), (0.0, 0.0), 5.0,
                          0.0, 0.5, "guided")  # fmt: skip
        rec.write(state, 1.0)
    return path


def gcs(*args: str):
    return run("gcs", "--config", str(LIVE_YAML), *args)


def test_a_bad_listen_address_is_refused(recording):
    for bad in ("nonsense", "127.0.0.1:99999", "127.0.0.1:"):
        one_line_error(gcs("web", "--replay", str(recording), "--listen", bad), "--listen")
    one_line_error(run("demo", "--web", "--listen", "x"), "--listen 'x': expected HOST:PORT")


def test_a_port_in_use_is_refused(recording):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        result = gcs("web", "--replay", str(recording), "--listen", f"127.0.0.1:{port}")
        demo = run("demo", "--web", "--listen", f"127.0.0.1:{port}", "--out", str(recording.parent))
    one_line_error(result, f"--listen: cannot listen on 127.0.0.1:{port}")
    one_line_error(demo, f"--listen: cannot listen on 127.0.0.1:{port}")  # before any fleet


def test_a_file_that_is_no_recording_or_holds_no_drone_is_refused(tmp_path):
    junk = tmp_path / "junk.jsonl"
    junk.write_text("hello\n")
    one_line_error(gcs("web", "--replay", str(junk)), "--replay", "not a flight recording")
    empty = tmp_path / "empty.jsonl"
    Recorder.open(empty, fleet="t", field=(0, 0, 1, 1), sensing_range_m=1, comm_range_m=1,
                  dt_s=1.0).close()  # fmt: skip
    one_line_error(gcs("web", "--replay", str(empty)), "no drone state")
    result = gcs("web", "--replay", str(tmp_path / "missing.jsonl"))
    assert result.exit_code == 2 and "does not exist" in result.output


def test_a_live_map_without_the_fleet_key_that_signs_states_is_refused(tmp_path):
    result = gcs("--set", f"fleet.key_file={tmp_path / 'none.key'}", "web")
    one_line_error(result, "none.key")


def test_a_short_configured_token_is_refused(tmp_path, recording):
    token = tmp_path / "token"
    token.write_text("short")
    result = gcs("--set", f"web.token_file={token}", "web")
    one_line_error(result, "web.token_file", "at least 16 characters")


def test_a_tile_url_the_page_cannot_use_is_refused_at_load(recording):
    for url, why in [
        ("ftp://tiles/{z}/{x}/{y}.png", "expected an http(s) URL"),
        ("https://tiles/{z}/{x}.png", "expected an http(s) URL"),
        ("https://{s}.tiles/{z}/{x}/{y}.png", "name one host instead of {s}"),
    ]:
        result = gcs("--set", f"web.tile_url={url}", "web", "--replay", str(recording))
        one_line_error(result, "web: tile_url", why)


def test_a_config_named_for_the_map_is_checked_like_any(tmp_path, recording):
    result = gcs("web", "--replay", str(recording), "--config", str(tmp_path / "none.yaml"))
    one_line_error(result, "none.yaml")
    result = gcs("web", "--config", str(REPO / "configs" / "paper.yaml"))  # live: needs a fleet
    one_line_error(result, "fleet: missing section")
