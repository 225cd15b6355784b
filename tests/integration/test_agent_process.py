"""``swarmctl agent`` as its own process: it flies, and when it is SIGKILLed the autopilot's
failsafe, set by the agent at connect, stops the drone (PX4: offboard loss -> Hold,
COM_OF_LOSS_T 0.5 s and COM_OBL_RC_ACT 5; ArduCopter: the GUIDED velocity timeout,
GUID_TIMEOUT 0.4 s). Also its one-line errors for bad input."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from sitl_mock.fleet import FleetConfig
from sitl_mock.modes import Personality
from sitl_mock.server import FleetThread, MockServer
from swarmctl.config import load_config
from swarmctl.demo.local_fleet import consecutive_udp_ports, free_port, mock_origin
from swarmctl.gossip.keyfiles import init_keys
from swarmctl.gossip.router import router_config

pytestmark = pytest.mark.timeout(120)
REPO = Path(__file__).resolve().parents[2]
LIVE = REPO / "configs" / "live.yaml"


def agent_command(config: Path, port: int, endpoint: str, *extra: str) -> list[str]:
    return [
        sys.executable, "-m", "swarmctl.cli", "agent", "--id", "0",
        "--vehicle", f"udpout:127.0.0.1:{port}", "--config", str(config),
        "--set", "agent.auto_takeoff=true", "--set", "agent.altitude_m=5",
        "--set", "fleet.size=1", "--mode", "client", "--connect", endpoint, *extra,
    ]  # fmt: skip


@pytest.fixture
def live_config(tmp_path: Path) -> Path:
    """configs/live.yaml next to freshly made fleet keys (``swarmctl keys init``)."""
    init_keys(tmp_path)
    config = tmp_path / "live.yaml"
    config.write_text(LIVE.read_text())
    return config


@pytest.fixture
def router() -> str:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = zenoh.open(router_config([endpoint])[0])
    try:
        yield endpoint
    finally:
        session.close()


@pytest.mark.parametrize("personality", [Personality.PX4, Personality.ARDUCOPTER])
def test_a_killed_agent_process_leaves_the_drone_to_its_failsafe(live_config, router, personality):
    origin = mock_origin(load_config(live_config))
    fleet = FleetThread(MockServer(FleetConfig(1, personality, origin), base_port=0))
    fleet.start()
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(
        agent_command(live_config, fleet.ports[0], router),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        vehicle = lambda: fleet.server.fleet.vehicles[0].ap  # noqa: E731
        speed = lambda: math.hypot(*vehicle().kin.vel[:2])  # noqa: E731
        deadline = time.monotonic() + 60
        while fleet.call(speed) < 3.0:  # a lone root circles at S_max / 2 = 5 m/s
            assert proc.poll() is None, proc.stderr.read()
            assert time.monotonic() < deadline, "the agent never flew"
            time.sleep(0.2)
        assert fleet.call(lambda: vehicle().counters.max_setpoint_speed_h) <= 10.0 + 1e-6
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        killed = time.monotonic()
        param = lambda name: fleet.call(lambda: vehicle().params.get(name))  # noqa: E731
        if personality is Personality.PX4:  # offboard loss after 0.5 s: Hold
            assert (param("COM_OF_LOSS_T"), param("COM_OBL_RC_ACT")) == (0.5, 5)  # the agent's
            mode = lambda: vehicle().rules.mode_name(vehicle().custom_mode)  # noqa: E731
            while "LOITER" not in fleet.call(mode):
                assert time.monotonic() - killed < 0.5 + 3.0
                time.sleep(0.1)
            assert fleet.call(lambda: vehicle().failsafe) == "offboard signal lost"
        else:  # GUIDED velocity timeout (0.4 s, set by the agent): the copter stops
            assert param("GUID_TIMEOUT") == pytest.approx(0.4)
            while fleet.call(speed) > 0.3:
                assert time.monotonic() - killed < 0.4 + 3.0
                time.sleep(0.1)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)
        fleet.stop()


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run(
        [sys.executable, "-m", "swarmctl.cli", *args],
        capture_output=True, text=True, timeout=60, env=env, cwd=REPO,
    )  # fmt: skip


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--config", "configs/paper.yaml"], "fleet: missing section"),
        (["--config", "{live}", "--id", "12"], "--id 12: must be below fleet.size (10)"),
        (["--config", "{missing_key}"], "cannot read fleet key"),
        (["--config", "{live}", "--vehicle", "bogus:1"], "unknown scheme"),
    ],
)
def test_agent_errors_are_one_line(tmp_path, live_config, args, expected):
    missing = tmp_path / "nokey" / "live.yaml"
    missing.parent.mkdir()
    missing.write_text(LIVE.read_text())
    args = [a.format(live=live_config, missing_key=missing) for a in args]
    base = {"--id": "0", "--vehicle": "udpout:127.0.0.1:9"}
    for flag, value in base.items():
        if flag not in args:
            args += [flag, value]
    result = run_cli("agent", *args, "--mode", "client", "--connect", "tcp/127.0.0.1:9")
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0], result.stderr


def test_launch_flies_several_agents_and_ctrl_c_holds_them(live_config, router):
    count = 2
    origin = mock_origin(load_config(live_config))
    base = consecutive_udp_ports(count)
    fleet = FleetThread(MockServer(FleetConfig(count, Personality.PX4, origin), base_port=base))
    fleet.start()
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    command = [
        sys.executable, "-m", "swarmctl.cli", "launch", "--count", str(count),
        "--base-port", str(base), "--config", str(live_config),
        "--set", "agent.auto_takeoff=true", "--set", "agent.altitude_m=5",
        "--set", f"fleet.size={count}", "--mode", "client", "--connect", router,
    ]  # fmt: skip
    proc = subprocess.Popen(
        command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env
    )
    try:
        ap = lambda i: fleet.server.fleet.vehicles[i].ap  # noqa: E731
        speed = lambda i: math.hypot(*ap(i).kin.vel[:2])  # noqa: E731
        deadline = time.monotonic() + 60
        while min(fleet.call(speed, i) for i in range(count)) < 3.0:
            assert proc.poll() is None, proc.stderr.read()
            assert time.monotonic() < deadline, "the agents never flew"
            time.sleep(0.2)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 0, proc.stderr.read()
        for i in range(count):  # held by the agent on its way out, not by a failsafe
            assert "LOITER" in fleet.call(lambda i=i: ap(i).rules.mode_name(ap(i).custom_mode))
            assert not fleet.call(lambda i=i: ap(i).failsafe)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)
        fleet.stop()
