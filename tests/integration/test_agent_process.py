"""``swarmctl agent`` as its own process: it flies, and when it is SIGKILLed the autopilot's
failsafe, set by the agent at connect, stops the drone (PX4: offboard loss -> Hold,
COM_OF_LOSS_T 0.5 s and COM_OBL_RC_ACT 5; ArduCopter: the GUIDED velocity timeout,
GUID_TIMEOUT 0.4 s); restarted, it takes back only what its death left. Also its one-line
errors for bad input."""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import sqlite3
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import pymap3d
import pytest
import zenoh

from sitl_mock.fleet import FleetConfig
from sitl_mock.modes import Personality
from sitl_mock.server import FleetThread, MockServer
from swarmctl.config import load_config
from swarmctl.demo.local_fleet import consecutive_udp_ports, free_port, mock_origin
from swarmctl.gossip.keyfiles import init_keys
from swarmctl.gossip.router import router_config
from swarmctl.vehicle.pymavlink_link import mavutil  # MAVLink 2, the agent's dialect, first

pytestmark = pytest.mark.timeout(120)
REPO = Path(__file__).resolve().parents[2]
LIVE = REPO / "configs" / "live.yaml"
M = mavutil.mavlink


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


class Router:
    """A Zenoh router on ``endpoint`` that can die and come back on the same address."""

    def __init__(self, endpoint: str) -> None:
        self.endpoint, self._session = endpoint, None

    def start(self) -> None:
        self._session = zenoh.open(router_config([self.endpoint])[0])

    def stop(self) -> None:
        if self._session is not None:
            self._session.close()
            self._session = None


@pytest.fixture
def router_at() -> Callable[[str], Iterator[Router]]:
    @contextmanager
    def running(endpoint: str) -> Iterator[Router]:
        r = Router(endpoint)
        r.start()
        try:
            yield r
        finally:
            r.stop()

    return running


@contextmanager
def desk(live: Path, endpoint: str, store: Path) -> Iterator[subprocess.Popen]:
    """The ground station's ``gcs detections --follow`` into ``store``; ended on the way
    out (SIGINT, as Ctrl-C), killed if it does not end."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "swarmctl.cli", "gcs", "--config", str(live), "--set",
         "fleet.size=1", "--mode", "client", "--connect", endpoint, "detections", "--store",
         str(store), "--follow"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )  # fmt: skip
    try:
        assert proc.stderr is not None
        line = proc.stderr.readline()
        assert "taking detections into" in line, line + proc.stderr.read()
        yield proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)


@contextmanager
def agent(
    live: Path, port: int, endpoint: str, log: Path, *extra: str
) -> Iterator[subprocess.Popen]:
    """One ``swarmctl agent`` on vehicle 0, its log in ``log``; killed on the way out."""
    with log.open("a") as out:
        proc = subprocess.Popen(
            agent_command(live, port, endpoint, *extra), stdout=subprocess.DEVNULL, stderr=out,
            env={**os.environ, "PYTHONPATH": str(REPO)},
        )  # fmt: skip
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)


def until(what: Callable[[], object], timeout_s: float, why: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not what():
        assert time.monotonic() < deadline, f"not within {timeout_s:g} s: {why}"
        time.sleep(0.1)


# someone else's hold: ArduCopter BRAKE (17), PX4 AUTO.LOITER "Hold" (main 4, sub 3)
SOMEONE_ELSES_HOLD = {Personality.ARDUCOPTER: (17.0, 0.0), Personality.PX4: (4.0, 3.0)}


@pytest.mark.parametrize("personality", [Personality.PX4, Personality.ARDUCOPTER])
def test_a_dead_agents_drone_is_its_failsafes_then_a_restart_takes_back_only_that(
    live_config, router, personality, tmp_path
):
    """SIGKILLed, the agent leaves its drone to the autopilot's failsafe it set at connect;
    the agent restarted on it takes it back and flies. A hold that a second ground station
    (on the autopilot's other link) chose is left alone by the live agent and by one
    restarted on it (docs/agent.md, "Who is in charge"; real autopilots: tests/sitl)."""
    origin = mock_origin(load_config(live_config))
    fleet = FleetThread(MockServer(FleetConfig(1, personality, origin), base_port=0))
    fleet.start()
    port, log = fleet.ports[0], tmp_path / "agent.log"
    ap = lambda: fleet.server.fleet.vehicles[0].ap  # noqa: E731
    mode = lambda: fleet.call(lambda: ap().rules.mode_name(ap().custom_mode))  # noqa: E731
    speed = lambda: fleet.call(lambda: math.hypot(*ap().kin.vel[:2]))  # noqa: E731
    param = lambda name: fleet.call(lambda: ap().params.get(name))  # noqa: E731
    guided = "OFFBOARD" if personality is Personality.PX4 else "GUIDED"
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=250)
    try:
        with agent(live_config, port, router, log) as first:
            until(lambda: speed() > 3.0, 60, "the agent flies (a lone root at S_max / 2)")
            assert fleet.call(lambda: ap().counters.max_setpoint_speed_h) <= 10.0 + 1e-6
            first.send_signal(signal.SIGKILL)
            first.wait(10)
        killed = time.monotonic()
        if personality is Personality.PX4:  # offboard loss after 0.5 s: Hold
            assert (param("COM_OF_LOSS_T"), param("COM_OBL_RC_ACT")) == (0.5, 5)  # the agent's
            assert (param("MPC_ACC_HOR"), param("MPC_JERK_AUTO")) == (5.0, 30.0)
            until(lambda: "LOITER" in mode(), 0.5 + 3.0, "PX4's offboard-loss Hold")
            assert fleet.call(lambda: ap().failsafe) == "offboard signal lost"
        else:  # GUIDED velocity timeout (0.4 s, set by the agent): the copter stops
            assert param("GUID_TIMEOUT") == pytest.approx(0.4)
            until(lambda: speed() < 0.3, 0.4 + 3.0, "stopped by GUID_TIMEOUT")
            assert mode() == "GUIDED"
        assert time.monotonic() - killed < 6.0
        with agent(live_config, port, router, log):
            until(lambda: mode() == guided and speed() > 3.0, 40, "taken back and flown")
            main, sub = SOMEONE_ELSES_HOLD[personality]
            for _ in range(3):
                gcs.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                gcs.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0,
                                          M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub,
                                          0, 0, 0, 0)  # fmt: skip
                time.sleep(0.2)
            until(lambda: mode() != guided, 5.0, "the other station's hold")
            held = mode()
            until(lambda: "hands off" in log.read_text(), 10.0, "the live agent lets go")
            time.sleep(3.0)
            assert mode() == held, "the live agent took the drone back"
        with agent(live_config, port, router, log):
            until(lambda: log.read_text().count("hands off") >= 2, 40, "the restart lets go")
            time.sleep(5.0)
            assert mode() == held, "the restarted agent took the drone back"
        assert "why=hold chosen by someone else" in log.read_text()
    finally:
        gcs.close()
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


def test_detections_wait_out_a_router_outage_and_a_sigkill(live_config, router_at, tmp_path):
    """Real processes: an agent on a mock PX4 with a UDP detector, the ground station's
    desk (``gcs detections --follow``), a Zenoh router. Three sightings made while the
    router is down arrive once it is back; five made while no desk runs stay on the
    drone's disk through a SIGKILL and arrive after its restart. Each exactly once."""
    origin = mock_origin(load_config(live_config))
    fleet = FleetThread(MockServer(FleetConfig(1, Personality.PX4, origin), base_port=0))
    fleet.start()
    port, log = fleet.ports[0], tmp_path / "agent.log"
    detector, endpoint = consecutive_udp_ports(1), f"tcp/127.0.0.1:{free_port()}"
    store, queue = tmp_path / "gcs.sqlite", tmp_path / "drone" / "detections-0.sqlite"
    sets = ["--set", "agent.detections.source=udp", "--set", "agent.auto_takeoff=false",
            "--set", f"agent.detections.listen=udp://127.0.0.1:{detector}",
            "--set", f"agent.state_dir={tmp_path / 'drone'}"]  # fmt: skip
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sent = 0

    def see(count: int) -> None:
        nonlocal sent
        for _ in range(count):
            sent += 1
            lat, lon, _ = pymap3d.enu2geodetic(300.0 + sent, 300.0, 0.0, *origin)
            udp.sendto(json.dumps({"kind": "fire", "confidence": 0.8, "lat": lat,
                                   "lon": lon}).encode(), ("127.0.0.1", detector))  # fmt: skip

    def queued() -> int:
        with sqlite3.connect(queue) as db:
            return db.execute("SELECT COUNT(*) FROM pending").fetchone()[0]

    def stored() -> list[int]:
        if not store.exists():
            return []
        with sqlite3.connect(store) as db:
            return [s for (s,) in db.execute("SELECT seq FROM reports ORDER BY seq")]

    def ready() -> bool:
        return "new=on_ground" in log.read_text() if log.exists() else False

    try:
        with router_at(endpoint) as up, agent(live_config, port, endpoint, log, *sets) as first:
            with desk(live_config, endpoint, store):
                until(ready, 40, "the agent on its drone")
                see(2)
                until(lambda: stored() == [1, 2], 20, "two sightings stored")
                up.stop()  # the router dies for 10 s
                see(3)
                time.sleep(10.0)
                up.start()
                until(lambda: stored() == [1, 2, 3, 4, 5], 40, "the outage's three arrive")
            until(lambda: queued() == 0, 10, "all acknowledged")
            see(5)  # no desk runs
            until(lambda: queued() == 5, 10, "five queued on the drone's disk")
            first.send_signal(signal.SIGKILL)
            first.wait(10)
        assert queued() == 5
        with (
            router_at(endpoint), agent(live_config, port, endpoint, log, *sets),
            desk(live_config, endpoint, store),
        ):  # fmt: skip
            until(lambda: stored() == list(range(1, 11)), 40, "the five after the restart")
            until(lambda: queued() == 0, 15, "all acknowledged")
        with sqlite3.connect(store) as db:
            counted = db.execute("SELECT COUNT(*), COUNT(DISTINCT seq) FROM reports").fetchone()
        assert counted == (10, 10)
    finally:
        udp.close()
        fleet.stop()
