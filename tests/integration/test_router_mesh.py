"""A fleet across two meshed ``swarmctl router`` processes is one fleet, and survives
losing one of them.

Routers A and B (``--connect`` each other) run as processes on 127.0.0.1; four agents
fly four sitl_mock PX4 vehicles: agent 0 is a client of A only, agent 1 of A with a
standby S listed second, agents 2 and 3 of B. The ground station (an observer and a
``swarmctl gcs`` process) connects to B only. First the fleet must be one network with
one root (drone 0, on A), states, beacons, liveliness and commands crossing the routers.
Then A is SIGKILLed: B's drones keep flying (monitoring, setpoints streaming) and see A's
drones leave; a standby router S comes up and agent 1 moves to it; A restarts on its port
and agent 0 comes back through it; the fleet is again one network with one root.
Multicast scouting is off everywhere; every process is ended by its own handle.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import msgspec
import pytest

from sitl_mock.fleet import FleetConfig
from sitl_mock.modes import Personality
from sitl_mock.server import FleetThread, MockServer
from swarmctl.agent.launch import run_agent, start_agents
from swarmctl.agent.phases import Phase
from swarmctl.agent.runtime import Agent
from swarmctl.config import Config, load_config
from swarmctl.demo.local_fleet import free_port, mock_origin
from swarmctl.gcs.station import GroundStation
from swarmctl.gossip.messages import Action
from swarmctl.gossip.node import GossipNode
from swarmctl.gossip.router import RECONNECT, RouterError, router_config
from swarmctl.gossip.security import CommandKey, FleetKey
from swarmctl.gossip.session import ZenohOptions
from tests.keys import key_args, write_keys

REPO = Path(__file__).resolve().parents[2]
LIVE = REPO / "configs" / "live.yaml"
SWARMCTL = [sys.executable, "-m", "swarmctl.cli"]
ENV = {**os.environ, "PYTHONPATH": str(REPO)}
LINE = re.compile(r"^zenoh router zid=([0-9a-f]+) listening on (.+?)(?:; connecting to (.+))?$")
N = 4
OVERRIDES = {"agent.auto_takeoff": True, "agent.altitude_m": 8, "agent.layer_step_m": 2}


# --- router processes ------------------------------------------------------------------
@dataclass
class Router:
    name: str
    proc: asyncio.subprocess.Process
    zid: str
    peers: list[str]


async def start_router(name: str, log: Path, *args: str) -> Router:
    """A ``swarmctl router`` process, once it printed its line; ended again if it did not."""
    with log.open("wb") as err:  # the child keeps its own handle on the file
        proc = await asyncio.create_subprocess_exec(
            *SWARMCTL, "router", *args, cwd=REPO, env=ENV,
            stdout=asyncio.subprocess.PIPE, stderr=err,
        )  # fmt: skip
    try:
        assert proc.stdout is not None
        line = (await asyncio.wait_for(proc.stdout.readline(), 30)).decode().rstrip("\n")
        m = LINE.match(line)
        assert m, f"router {name}: {line!r} {log.read_text()}"
        return Router(name, proc, m[1], m[3].split(", ") if m[3] else [])
    except BaseException:
        await end(proc)
        raise


async def end(proc: asyncio.subprocess.Process, sig: signal.Signals = signal.SIGTERM) -> int:
    """End one process by its handle: ``sig``, then SIGKILL if it takes over 5 s."""
    if proc.returncode is None:
        with contextlib.suppress(ProcessLookupError):
            proc.send_signal(sig)
        try:
            await asyncio.wait_for(proc.wait(), 5)
        except TimeoutError:
            with contextlib.suppress(ProcessLookupError):
                proc.kill()
            await asyncio.wait_for(proc.wait(), 10)
    assert proc.returncode is not None
    return proc.returncode


# --- waiting ---------------------------------------------------------------------------
async def until(what: Callable[[], bool], timeout_s: float, why: str) -> float:
    """Seconds until ``what()`` held; AssertionError naming ``why`` at the deadline."""
    start = time.monotonic()
    while not what():
        if time.monotonic() - start > timeout_s:
            raise AssertionError(f"not within {timeout_s:g} s: {why}")
        await asyncio.sleep(0.2)
    return time.monotonic() - start


def heard(node: GossipNode, ids: Iterable[int]) -> bool:
    """Fresh states of every one of ``ids``, and their liveliness tokens."""
    ids = set(ids)
    return ids <= {s.id for s in node.neighbours()} and ids <= node.alive


def one_network(agents: list[Agent], station: GroundStation) -> bool:
    """Every agent monitoring on channel 0 behind the same single root, and the ground
    station sees exactly that: one network with every drone in it."""
    roots = {a.node_id for a in agents if a.membership.is_root}
    followed = {a.membership.root_id for a in agents}
    if len(roots) != 1 or followed != roots:
        return False
    if any(a.phase is not Phase.MONITORING or a.membership.channel != 0 for a in agents):
        return False
    view = station.view()
    return [(n.channel, n.root, list(n.members)) for n in view.networks] == [
        (0, next(iter(roots)), list(range(N)))
    ]


# --- the fleet -------------------------------------------------------------------------
def fleet_config(tmp: Path) -> Config:
    return load_config(LIVE).with_overrides({**OVERRIDES, **write_keys(tmp), "fleet.size": N})


def client(*routers: str) -> ZenohOptions:
    """What ``swarmctl agent --mode client --connect R1 --connect R2`` opens."""
    return ZenohOptions(mode="client", connect=routers)


@pytest.mark.timeout(150)
def test_a_fleet_across_meshed_routers_is_one_fleet_and_survives_losing_a_router(
    tmp_path: Path,
) -> None:
    asyncio.run(asyncio.wait_for(_fly_across_routers(tmp_path), 130))


async def _fly_across_routers(tmp: Path) -> None:
    started = time.monotonic()
    a, b, s = (f"tcp/127.0.0.1:{free_port()}" for _ in range(3))
    config = fleet_config(tmp)
    # routers on the outer stack, the fleet on the inner one: the fleet stops first
    async with contextlib.AsyncExitStack() as procs, contextlib.AsyncExitStack() as stack:
        routers: dict[str, Router] = {}

        async def router(name: str, *args: str) -> Router:
            routers[name] = r = await start_router(name, tmp / f"router-{name}.log", *args)
            procs.push_async_callback(end, r.proc)
            return r

        await router("A", "--listen", a, "--connect", b)
        await router("B", "--listen", b, "--connect", a)
        assert routers["A"].peers == [b] and routers["B"].peers == [a]

        mock_config = FleetConfig(N, Personality.PX4, mock_origin(config), spacing_m=20.0)
        mock = FleetThread(MockServer(mock_config, base_port=0))
        mock.start()
        stack.push_async_callback(asyncio.to_thread, mock.stop)
        vehicles = [f"udpout:127.0.0.1:{port}" for port in mock.ports]

        agents: list[Agent] = []
        tasks: list[asyncio.Task[None]] = []

        async def stop_agents() -> None:
            for task in tasks:
                task.cancel()
            if tasks:
                await asyncio.wait(tasks, timeout=15)

        stack.push_async_callback(stop_agents)
        for ids, zenoh in (([0], client(a)), ([1], client(a, s)), ([2, 3], client(b))):
            batch = await start_agents(config, ids, [vehicles[i] for i in ids], zenoh)
            agents += batch
            tasks += [asyncio.create_task(run_agent(x), name=f"agent {x.node_id}") for x in batch]

        assert config.fleet is not None
        key = FleetKey.from_file(config.fleet.key_file)
        signing = CommandKey.from_file(config.fleet.command_secret_file, private=True)
        observer = GossipNode(await client(b).open(), config.gossip, key, None, fleet_size=N,
                              commands=signing)  # fmt: skip
        stack.push_async_callback(observer.close)
        await observer.start()
        station = GroundStation(observer, config)

        # 1. one fleet across the routers
        formed = await until(lambda: one_network(agents, station), 60, "one network via A+B")
        assert agents[0].membership.is_root  # the root flies on A; B's drones follow it
        for x in agents:
            assert {n.id for n in x.gossip.neighbours()} == set(range(N)) - {x.node_id}
            assert x.gossip.alive >= set(range(N)) - {x.node_id}
        assert observer.alive == set(range(N))
        assert (beacon := observer.beacon(0)) is not None and beacon.root == 0
        gcs = await asyncio.create_subprocess_exec(
            *SWARMCTL, "gcs", "--config", str(LIVE), *key_args(config.fleet),
            "--set", f"fleet.size={N}", "--connect", b, "resume", "--all",
            cwd=REPO, env=ENV, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
        )  # fmt: skip
        try:
            out, err = await asyncio.wait_for(gcs.communicate(), 60)
        finally:
            await end(gcs, signal.SIGKILL)
        assert gcs.returncode == 0, err.decode()
        answers = out.decode().splitlines()
        assert answers == [f"drone {i}: ok already monitoring" for i in range(N)], answers

        # 2. router A dies: B's drones fly on and see A's drones leave
        setpoints = lambda: [mock.server.fleet.vehicles[i].ap.counters.setpoints for i in (2, 3)]  # noqa: E731
        counts = setpoints()
        routers["A"].proc.kill()
        assert await asyncio.wait_for(routers["A"].proc.wait(), 10) == -signal.SIGKILL
        killed = time.monotonic()
        left = await until(lambda: observer.alive == {2, 3}, 8, "A's drones' tokens gone")
        end_of_outage = killed + 4.0
        while time.monotonic() < end_of_outage:
            assert all(agents[i].phase is Phase.MONITORING for i in (2, 3)), "B's drones stopped"
            await asyncio.sleep(0.2)
        outage = time.monotonic() - killed
        gained = [now - before for now, before in zip(setpoints(), counts, strict=True)]
        assert all(g >= 5 * outage for g in gained), (gained, outage)  # >= 5 Hz throughout
        assert not heard(observer, [0]) and not heard(observer, [1])
        for me, other in ((2, 3), (3, 2)):  # each still has the other, and only the other
            assert {n.id for n in agents[me].gossip.neighbours()} == {other}

        # 3. a standby comes up: agent 1 (A, then S) moves to it; then A is back for agent 0
        await router("S", "--listen", s, "--connect", b)
        standby = await until(lambda: heard(observer, [1]), 15, "drone 1 via the standby")
        assert not heard(observer, [0])  # A is still down: drone 1 came through S
        await router("A2", "--listen", a, "--connect", b)
        restart = await until(lambda: heard(observer, [0]), 15, "drone 0 via the restarted A")
        rejoined = await until(lambda: one_network(agents, station), 30, "one network again")
        outcome = await station.broadcast(Action.RESUME, None)
        assert outcome.ok and sorted(outcome.acks) == list(range(N)), outcome

        print(
            f"\nformed {formed:.1f} s; A's drones left {left:.1f} s after the kill; "
            f"drone 1 via standby {standby:.1f} s; drone 0 via restarted A {restart:.1f} s; "
            f"one network {rejoined:.1f} s later; root now {agents[0].membership.root_id}; "
            f"total {time.monotonic() - started:.0f} s"
        )
        await stack.aclose()  # agents, observer, mock
        for name in ("B", "S", "A2"):  # the routers still up stop cleanly on SIGTERM
            assert await end(routers[name].proc) == 0, (tmp / f"router-{name}.log").read_text()


# --- options ---------------------------------------------------------------------------
def test_router_config_meshes_and_retries_peers_in_the_background() -> None:
    config, endpoints = router_config(["tcp/127.0.0.1:7447"], connect=["tcp/10.0.0.2:7447"])
    get = lambda key: msgspec.json.decode(config.get_json(key))  # noqa: E731
    assert endpoints == ["tcp/127.0.0.1:7447"]
    assert get("connect/endpoints") == ["tcp/10.0.0.2:7447"]
    assert get("connect/timeout_ms") == -1 and get("connect/exit_on_failure") is False
    assert get("connect/retry") == {k: float(v) if k.endswith("factor") else v
                                    for k, v in RECONNECT.items()}  # fmt: skip


BAD_CONNECT = {  # case: (--connect, a fragment of the error); {own}: the --listen endpoint
    "syntax": ("nonsense", "--connect 'nonsense': Endpoints must be"),
    "no port": ("tcp/127.0.0.1", "--connect 'tcp/127.0.0.1': expected tcp/<host>:<port>"),
    "port out of range": ("tcp/127.0.0.1:99999", "invalid port '99999' (1-65535)"),
    "port 0": ("tcp/127.0.0.1:0", "invalid port '0'"),
    "itself": ("{own}", "that is this router's own listen endpoint"),
}


@pytest.mark.parametrize("case", list(BAD_CONNECT))
def test_bad_connect_endpoints_are_refused_before_the_router_starts(case: str) -> None:
    """zenoh would take these and retry them silently forever."""
    own = f"tcp/127.0.0.1:{free_port()}"
    endpoint, expected = BAD_CONNECT[case]
    with pytest.raises(RouterError, match=re.escape(expected)):
        router_config([own], connect=[endpoint.format(own=own)])


@pytest.mark.timeout(60)
def test_a_bad_connect_endpoint_is_one_error_line_and_exit_2() -> None:
    proc = subprocess.run(
        [*SWARMCTL, "router", "--connect", "tcp/127.0.0.1"],
        cwd=REPO, env=ENV, capture_output=True, text=True, timeout=30,
    )  # fmt: skip
    assert proc.returncode == 2 and proc.stdout == ""
    expected = "Error: --connect 'tcp/127.0.0.1': expected tcp/<host>:<port>"
    assert proc.stderr.splitlines() == [expected]
