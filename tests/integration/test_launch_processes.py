"""``swarmctl launch --processes 2`` as an operator runs it: four agents in two processes
fly four mock PX4 vehicles over a Zenoh router on 127.0.0.1 as one network; a slice
SIGKILLed mid-flight is reported, its drones fall to their autopilots' offboard-loss Hold
and the other slice flies on; Ctrl-C (SIGINT) then holds the rest and exits 0. Also the
start-up error of a slice as one line, with nothing left running."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from sitl_mock.fleet import FleetConfig
from sitl_mock.modes import Personality
from sitl_mock.server import FleetThread, MockServer
from swarmctl.config import load_config
from swarmctl.demo.local_fleet import consecutive_udp_ports, mock_origin
from swarmctl.gossip.hub import GossipHub
from swarmctl.gossip.node import GossipNode
from swarmctl.gossip.security import FleetKey
from swarmctl.gossip.zenoh_transport import ZenohTransport, zenoh_config
from tests.integration.test_agent_process import REPO, live_config, router  # noqa: F401
from tests.live import LoopThread

pytestmark = pytest.mark.timeout(240)
N = 4
UP = re.compile(r"agents (\d+)-(\d+): process (\d+) up")


class Stderr:
    """A process's stderr, read on a thread so its pipe never fills."""

    def __init__(self, proc: subprocess.Popen[str]) -> None:
        self.lines: list[str] = []
        self._thread = threading.Thread(target=self._read, args=(proc,), daemon=True)
        self._thread.start()

    def _read(self, proc: subprocess.Popen[str]) -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            self.lines.append(line.rstrip("\n"))

    def wait_for(self, pattern: re.Pattern[str], count: int, timeout_s: float) -> list[re.Match]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            found = [m for line in list(self.lines) if (m := pattern.search(line))]
            if len(found) >= count:
                return found
            time.sleep(0.2)
        raise AssertionError(f"{pattern.pattern!r} x{count} not logged: {self.lines[-20:]}")

    @property
    def text(self) -> str:
        return "\n".join(self.lines)


@pytest.fixture
def mock_fleet(live_config: Path) -> Iterator[FleetThread]:  # noqa: F811
    origin = mock_origin(load_config(live_config))
    base = consecutive_udp_ports(N)
    fleet = FleetThread(MockServer(FleetConfig(N, Personality.PX4, origin), base_port=base))
    fleet.start()
    try:
        yield fleet
    finally:
        fleet.stop()


def launch_command(config: Path, base: int, endpoint: str, *extra: str) -> list[str]:
    return [
        sys.executable, "-m", "swarmctl.cli", "launch", "--count", str(N), "--processes", "2",
        "--base-port", str(base), "--config", str(config),
        "--set", "agent.auto_takeoff=true", "--set", "agent.altitude_m=5",
        "--set", "agent.layer_step_m=2", "--set", f"fleet.size={N}",
        "--mode", "client", "--connect", endpoint, *extra,
    ]  # fmt: skip


def test_two_processes_fly_one_network_and_a_dead_one_is_reported(
    live_config: Path,  # noqa: F811
    router: str,  # noqa: F811
    mock_fleet: FleetThread,
):
    loop = LoopThread()
    config = load_config(live_config)
    hub: GossipHub | None = None
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(
        launch_command(live_config, mock_fleet.server.base_port, router),
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env, cwd=REPO,
    )  # fmt: skip
    log = Stderr(proc)
    try:
        session = zenoh_config(mode="client", connect=[router], multicast_scouting=False)
        transport = loop.run(ZenohTransport.open(session))
        hub = GossipHub(transport, config.gossip, FleetKey.from_file(config.fleet.key_file))
        observer = GossipNode.on(hub, None)
        loop.run(observer.start())
        ups = log.wait_for(UP, 2, 120)
        pids = {(int(m[1]), int(m[2])): int(m[3]) for m in ups}
        assert set(pids) == {(0, 1), (2, 3)} and os.getpid() not in pids.values()

        def states():
            return {s.id: s for s in loop.run(_call(observer.neighbours))}

        def wait(condition, timeout_s: float) -> None:
            deadline = time.monotonic() + timeout_s
            while not condition(states()):
                assert proc.poll() is None, log.text
                assert time.monotonic() < deadline, (states(), log.text[-3000:])
                time.sleep(0.3)

        # one network across the two processes: one root, every drone monitoring in it
        wait(lambda s: len(s) == N and all(x.phase == "monitoring" for x in s.values()), 150)
        assert {x.channel for x in states().values()} == {0}
        assert sum(x.role == "root" for x in states().values()) == 1

        os.kill(pids[(2, 3)], signal.SIGKILL)
        log.wait_for(re.compile(r"agents 2-3 \(process \d+\) ended: killed by SIGKILL"), 1, 10)
        killed = time.monotonic()
        ap = lambda i: mock_fleet.server.fleet.vehicles[i].ap  # noqa: E731
        mode = lambda i: ap(i).rules.mode_name(ap(i).custom_mode)  # noqa: E731
        while not all("LOITER" in mock_fleet.call(lambda i=i: mode(i)) for i in (2, 3)):
            assert time.monotonic() - killed < 5.0, [mock_fleet.call(lambda: mode(2))]
            time.sleep(0.1)
        assert all(mock_fleet.call(lambda i=i: ap(i).failsafe) == "offboard signal lost"
                   for i in (2, 3))  # fmt: skip
        # the other process flies on: its vehicles still get setpoints, still offboard
        count = lambda: [mock_fleet.call(lambda i=i: ap(i).counters.setpoints) for i in (0, 1)]  # noqa: E731
        before = count()
        time.sleep(2.0)
        assert all(b - a >= 20 for a, b in zip(before, count(), strict=True))
        assert all("OFFBOARD" in mock_fleet.call(lambda i=i: mode(i)) for i in (0, 1))
        assert proc.poll() is None

        proc.send_signal(signal.SIGINT)  # Ctrl-C: the live slice holds its drones, exit 0
        assert proc.wait(timeout=30) == 0, log.text
        assert all("LOITER" in mock_fleet.call(lambda i=i: mode(i)) for i in (0, 1))
        assert all(not _alive(pid) for pid in pids.values())
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=30)
        if hub is not None:
            loop.run(hub.close(), 30)
        loop.stop()


async def _call(fn):
    return fn()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return Path(f"/proc/{pid}").exists() and "zombie" not in _state(pid)


def _state(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/status").read_text().split("State:")[1].split("\n")[0].lower()
    except (OSError, IndexError):
        return "gone"


def test_a_slice_that_cannot_start_stops_the_launch_with_one_line(
    live_config: Path,  # noqa: F811
):
    dead = f"tcp/127.0.0.1:{consecutive_udp_ports(1)}"  # nobody listens there: no router
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    result = subprocess.run(
        launch_command(live_config, 14540, dead), capture_output=True, text=True,
        timeout=120, env=env, cwd=REPO,
    )  # fmt: skip
    assert result.returncode == 2, result.stderr
    error = [line for line in result.stderr.splitlines() if line.startswith("Error:")]
    assert len(error) == 1 and "cannot open a zenoh session" in error[0], result.stderr
    assert "Traceback" not in result.stderr


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--count", "2", "--processes", "3"], "--processes 3: more processes than agents (2)"),
        (["--count", "4", "--processes", "2", "--listen", "tcp/127.0.0.1:9"],
         "--listen: the sessions of 2 processes cannot all listen on tcp/127.0.0.1:9; "
         "use --processes 1"),
        (["--count", "4", "--processes", "2", "--zenoh", str(REPO / "configs/zenoh/peer.json5")],
         "cannot all listen on"),
        (["--count", "2", "--processes", "0"], "--processes"),
    ],
)  # fmt: skip
def test_launch_options_are_checked_before_anything_starts(live_config, args, expected):  # noqa: F811
    from click.testing import CliRunner

    from swarmctl.cli import cli

    result = CliRunner().invoke(cli, ["launch", "--config", str(live_config), *args])
    assert result.exit_code == 2 and expected in result.output, result.output
