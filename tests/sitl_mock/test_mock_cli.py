"""The ``sitl-mock`` command as a subprocess: argument errors, endpoints, clean shutdown."""

from __future__ import annotations

import re
import signal
import socket
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from importlib.metadata import entry_points
from pathlib import Path

import pytest

ORIGIN = "47.397742,8.545594,488"
BASE = [sys.executable, "-m", "sitl_mock"]
LINE = re.compile(
    r"^sysid=(\d+) endpoint=udp://127\.0\.0\.1:(\d+) home=(-?[\d.]+),(-?[\d.]+),"
    r"(-?[\d.]+)$"
)


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*BASE, *args], capture_output=True, text=True, timeout=30)


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--count", "2", "--personality", "px4", "--origin", "47.3,8.5"], "--origin"),
        (["--count", "2", "--personality", "px4", "--origin", "95,8.5,400"], "--origin"),
        (["--count", "2", "--personality", "px4", "--origin", "a,b,c"], "--origin"),
        (["--count", "0", "--personality", "px4", "--origin", ORIGIN], "--count"),
        (["--count", "-3", "--personality", "px4", "--origin", ORIGIN], "--count"),
        (["--count", "256", "--personality", "px4", "--origin", ORIGIN], "--count"),
        (
            ["--count", "10", "--personality", "px4", "--origin", ORIGIN, "--base-port", "65530"],
            "overflows",
        ),
        (["--count", "2", "--personality", "inav", "--origin", ORIGIN], "--personality"),
        (
            ["--count", "2", "--personality", "px4", "--origin", ORIGIN, "--spacing", "-1"],
            "--spacing",
        ),
        (
            [
                "--count",
                "2",
                "--personality",
                "px4",
                "--origin",
                ORIGIN,
                "--scenario",
                "/nonexistent",
            ],
            "cannot read scenario",
        ),
    ],
)
def test_bad_arguments_exit_2_with_one_line(args: list[str], needle: str) -> None:
    result = run_cli(*args)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("sitl-mock: error:") and needle in lines[0]


def test_invalid_scenario_names_the_key(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("events:\n  - at: 3\n    fault: packet_loss\n    percent: 400\n")
    result = run_cli(
        "--count", "2", "--personality", "px4", "--origin", ORIGIN, "--scenario", str(bad)
    )
    assert result.returncode == 2
    assert "events[0].percent" in result.stderr and str(bad) in result.stderr


def test_console_script_points_at_cli_main() -> None:
    (script,) = [e for e in entry_points(group="console_scripts") if e.name == "sitl-mock"]
    assert script.value == "sitl_mock.cli:main"


@contextmanager
def mock_process(*args: str) -> Iterator[tuple[subprocess.Popen[str], list[str]]]:
    proc = subprocess.Popen(
        [*BASE, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout is not None
        lines = []
        while True:
            line = proc.stdout.readline()
            assert line, f"mock exited early: {proc.stderr.read() if proc.stderr else ''}"
            if "ready" in line:
                break
            lines.append(line.strip())
        yield proc, lines
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)
        for stream in (proc.stdout, proc.stderr):
            if stream is not None:
                stream.close()


@pytest.mark.timeout(60)
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_prints_endpoints_and_exits_0_with_sockets_closed(sig: signal.Signals) -> None:
    with mock_process(
        "--count",
        "3",
        "--personality",
        "arducopter",
        "--origin",
        ORIGIN,
        "--base-port",
        "0",
        "--spacing",
        "10",
    ) as (proc, lines):
        parsed = [LINE.match(line) for line in lines]
        assert all(parsed) and len(parsed) == 3, lines
        sysids = [int(m.group(1)) for m in parsed if m]
        ports = [int(m.group(2)) for m in parsed if m]
        lons = [float(m.group(4)) for m in parsed if m]
        assert sysids == [1, 2, 3]
        assert len(set(ports)) == 3
        assert len(set(lons)) > 1  # homes differ
        proc.send_signal(sig)
        assert proc.wait(timeout=20) == 0
    for port in ports:  # every socket was released
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", port))


@pytest.mark.timeout(60)
def test_port_in_use_is_a_clear_error() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        port = busy.getsockname()[1]
        result = run_cli(
            "--count", "1", "--personality", "px4", "--origin", ORIGIN, "--base-port", str(port)
        )
    assert result.returncode == 1
    assert "cannot bind" in result.stderr and len(result.stderr.strip().splitlines()) == 1
