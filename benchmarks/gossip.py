"""Gossip layer: message cost, receive rate against fleet size (sharded or not), latency.

    python benchmarks/gossip.py [--seconds 10] [--observers 5] [--sharded-observers 20]
                                [--sizes 50,200,1000] [--samples 2000] [--hz 100]

Prints markdown tables for BENCHMARKS.md (about 2.5 minutes with the defaults on 2
cores). Loopback only: a Zenoh router in a child process (this script with ``--router``)
listens on 127.0.0.1 with multicast scouting off, and every other session is a client of
it. Every session and child process is closed on exit, Ctrl-C included.

Receive rate: a 2-core machine cannot run 1000 drone processes, so the fleet is
simulated. One publisher process (this script with ``--publisher``: its own Zenoh session
and interpreter, so it shares no GIL with the receivers) publishes a signed ``NodeState``
at 5 Hz for each of the N drones, through N ``GossipNode`` objects sharing that session,
each under its real cell key ``Keys.state(cell, id)``. Drones stand still at positions
drawn uniformly in a square of side 1500 * sqrt(N / 50) m (the paper's 50 UAVs per
1500 m x 1500 m). Observer drones, each a real ``GossipNode`` on its own Zenoh session at
a random drone's position (it is that drone), count the state messages their
subscriptions deliver: ``state/**`` unsharded, the 3 x 3 cells around them sharded
(cell_m = 200 m = R_comm). An observer expects 5 Hz x the drones in its 3 x 3 block
(itself included), or 5 Hz x N unsharded; the same observers over the in-memory transport
(in simulated time) and the geometry over all N drones check those counts.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import os
import signal
import socket
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zenoh
from _host import machine

from swarmctl.gossip.keys import Keys
from swarmctl.gossip.messages import NodeState, Role, decode, encode
from swarmctl.gossip.node import GossipNode
from swarmctl.gossip.security import FleetKey, Signer, Verifier
from swarmctl.gossip.settings import GossipSettings
from swarmctl.gossip.transport import (
    Deliver,
    Handle,
    MemoryBus,
    MemoryTransport,
    Transport,
    Wrapper,
)
from swarmctl.gossip.zenoh_transport import ZenohTransport, zenoh_config

PACKAGES = ("eclipse-zenoh", "msgspec")  # versions in the machine line
RATE_HZ = 5.0
CELL_M = 200.0  # R_comm of the paper
FLEET = "bench"
SEED = 2026
WARMUP_S = 1.5  # publishing before the measuring window opens
TAIL_S = 0.3  # publishing after it closes
CLK_TCK = os.sysconf("SC_CLK_TCK")


def sample_state(
    node: int = 123, seq: int = 42, pos: tuple[float, float] = (1234.5, -987.25)
) -> NodeState:
    return NodeState(
        id=node,
        channel=7,
        role=Role.MONITOR,
        t=time.time(),
        seq=seq,
        pos=pos,
        centre=(pos[0] - 34.5, pos[1] + 37.25),
        vel=(3.25, -1.5),
        alt_m=30.0,
        cohesion=0.8125,
        battery=0.77,
        mode="guided",
    )


# --- 1. cost per message -------------------------------------------------------------------
def per_call_us(fn: Callable[[], object], batches: int = 60, per_batch: int = 2000) -> float:
    """Median over ``batches`` of the mean cost of one call in a batch (after a warm-up)."""
    for _ in range(per_batch):
        fn()
    times = []
    for _ in range(batches):
        t = time.perf_counter()
        for _ in range(per_batch):
            fn()
        times.append((time.perf_counter() - t) / per_batch)
    return statistics.median(times) * 1e6


def costs() -> None:
    state = sample_state()
    body = encode(state)
    key = FleetKey.generate()
    signer, verifier = Signer(key, time.time), Verifier(key, time.time)
    envelope = signer.seal(body)
    batches, per_batch = 60, 2000
    # open() refuses a nonce it has seen: give it a fresh envelope every call
    envelopes = iter([signer.seal(body) for _ in range((batches + 1) * per_batch)])
    rows = [
        ("encode(NodeState)", per_call_us(lambda: encode(state)), len(body)),
        ("decode(NodeState)", per_call_us(lambda: decode(body)), len(body)),
        ("Signer.seal (HMAC-SHA256 envelope)", per_call_us(lambda: signer.seal(body)), None),
        (
            "Verifier.open (check + replay cache)",
            per_call_us(lambda: verifier.open(next(envelopes)), batches, per_batch),
            len(envelope),
        ),
    ]
    print("### 1. Cost per message (one core, median of 60 batches of 2000 calls)")
    print()
    print("| operation | µs per message | bytes |")
    print("|---|---|---|")
    for name, us, size in rows:
        print(f"| {name} | {us:.2f} | {size if size is not None else ''} |")
    total_pub = rows[0][1] + rows[2][1]
    total_sub = rows[1][1] + rows[3][1]
    print()
    print(
        f"Signed state: {len(body)} B body, {len(envelope)} B on the wire; "
        f"encode + seal {total_pub:.2f} µs, open + decode {total_sub:.2f} µs."
    )
    print()


# --- the fleet --------------------------------------------------------------------------
def field_side(n: int) -> float:
    return 1500.0 * math.sqrt(n / 50)


def positions(n: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed + n).uniform(0.0, field_side(n), size=(n, 2))


def observer_ids(n: int, k: int, seed: int) -> list[int]:
    return sorted(int(i) for i in np.random.default_rng(seed + 7 * n).choice(n, k, replace=False))


def hears(pos: np.ndarray, keys: Keys, sharded: bool) -> np.ndarray:
    """hears[i, j]: drone i's subscriptions cover drone j's state key (j == i included)."""
    if not sharded:
        return np.ones((len(pos), len(pos)), dtype=bool)
    cells = np.array([keys.cell_of(float(x), float(y)) for x, y in pos])
    return np.all(np.abs(cells[:, None, :] - cells[None, :, :]) <= 1, axis=2)


def settings(sharded: bool, signed: bool = True) -> GossipSettings:
    return GossipSettings(
        fleet=FLEET, sharding="on" if sharded else "off", cell_m=CELL_M, sign_states=signed
    )


def publishers(transport: Transport, n: int, key: FleetKey, signed: bool) -> list[GossipNode]:
    """N GossipNodes on one transport, never started: they publish and subscribe nothing.
    (The publishing key does not depend on sharding, so they run unsharded.)"""
    s = settings(False, signed)
    return [GossipNode(transport, s, key, node_id=i, fleet_size=n) for i in range(n)]


def state_of(node: GossipNode, xy: np.ndarray) -> NodeState:
    assert node.node_id is not None
    return sample_state(node.node_id, node.next_seq(), (float(xy[0]), float(xy[1])))


class Counting(Wrapper):
    """A transport that counts (and can time) the state messages it delivers to its node."""

    def __init__(self, inner: Transport, after: Callable[[], None] | None = None) -> None:
        super().__init__(inner)
        self.states, self._after = 0, after

    def subscribe(self, keyexpr: str, deliver: Deliver) -> Handle:
        if "/state/" not in keyexpr:
            return self.inner.subscribe(keyexpr, deliver)

        def counted(key: str, payload: bytes) -> None:
            self.states += 1
            deliver(key, payload)
            if self._after is not None:
                self._after()

        return self.inner.subscribe(keyexpr, counted)


# --- Zenoh plumbing ---------------------------------------------------------------------
def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def client_config(endpoint: str) -> zenoh.Config:
    return zenoh_config(mode="client", connect=[endpoint], multicast_scouting=False)


def cpu_s(pid: int) -> float:
    """User + system CPU time of a process, all threads, from /proc (10 ms ticks)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def router_main(endpoint: str) -> None:
    """Child process: a Zenoh router until stdin closes, SIGTERM or SIGINT."""

    def stop(signum: int, frame: object) -> None:
        raise SystemExit(0)

    signal.signal(signal.SIGTERM, stop)
    config = zenoh_config(mode="router", listen=[endpoint], multicast_scouting=False)
    session = zenoh.open(config)
    try:
        print("ready", flush=True)
        sys.stdin.read()
    finally:
        session.close()


async def spawn(*args: str) -> asyncio.subprocess.Process:
    """This script again, in another role; it says 'ready' on stdout when it is."""
    return await asyncio.create_subprocess_exec(
        sys.executable,
        __file__,
        *args,
        stdin=asyncio.subprocess.PIPE,
        stdout=asyncio.subprocess.PIPE,
    )


async def wait_ready(child: asyncio.subprocess.Process, what: str) -> None:
    assert child.stdout is not None
    line = await asyncio.wait_for(child.stdout.readline(), 30)
    if line.strip() != b"ready":
        raise RuntimeError(f"{what} did not start: {line!r}")


async def stop_child(child: asyncio.subprocess.Process) -> None:
    """Close its stdin (it then closes its session and exits), SIGTERM if it lingers."""
    if child.stdin is not None and not child.stdin.is_closing():
        child.stdin.close()
    with contextlib.suppress(TimeoutError):
        await asyncio.wait_for(child.wait(), 5)
    if child.returncode is None:
        with contextlib.suppress(ProcessLookupError):
            child.terminate()  # it closes its session on SIGTERM too
        try:
            await asyncio.wait_for(child.wait(), 10)
        except TimeoutError:
            with contextlib.suppress(ProcessLookupError):
                child.kill()
            await child.wait()


@dataclass
class Router:
    endpoint: str
    process: asyncio.subprocess.Process = field(repr=False)

    @classmethod
    async def open(cls) -> Router:
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        process = await spawn("--router", endpoint)
        router = cls(endpoint, process)
        try:
            await wait_ready(process, "router")
        except BaseException:
            await router.close()
            raise
        return router

    def cpu_s(self) -> float:
        return cpu_s(self.process.pid)

    async def close(self) -> None:
        await stop_child(self.process)


# --- 2a. the publisher process ------------------------------------------------------------
async def publisher_main() -> None:
    """Child process: publish for N drones at 5 Hz each, as told on stdin; report on stdout."""
    loop = asyncio.get_running_loop()
    task = asyncio.current_task()
    assert task is not None
    loop.add_signal_handler(signal.SIGTERM, task.cancel)
    reader = asyncio.StreamReader()
    await loop.connect_read_pipe(lambda: asyncio.StreamReaderProtocol(reader), sys.stdin)
    job = json.loads(await reader.readline())
    n = job["n"]
    key = FleetKey(bytes.fromhex(job["key"]))
    transport = await ZenohTransport.open(client_config(job["endpoint"]))
    try:
        nodes = publishers(transport, n, key, signed=True)
        pos = positions(n, job["seed"])
        print("ready", flush=True)
        times = json.loads(await reader.readline())

        async def orphaned() -> None:  # stdin closed: the parent is gone or wants us gone
            await reader.read()
            task.cancel()

        watch = asyncio.create_task(orphaned())
        start, window_from, window_to, stop = (times[k] for k in ("start", "from", "to", "stop"))
        await asyncio.sleep(max(0.0, start - time.time()))
        period = 1.0 / (RATE_HZ * n)  # messages spread evenly: drone k % n at k * period
        k = in_window = 0
        worst_lag = 0.0
        while True:
            now = time.time()
            if now >= stop:
                break
            due = start + k * period
            if due > now:
                await asyncio.sleep(min(due - now, 0.01))
                continue
            worst_lag = max(worst_lag, now - due)
            while start + k * period <= now:
                node = nodes[k % n]
                node.publish_state(state_of(node, pos[k % n]))
                if window_from <= time.time() < window_to:
                    in_window += 1
                k += 1
        watch.cancel()
        result = {"published": k, "in_window": in_window, "worst_lag_s": worst_lag}
        print(json.dumps(result), flush=True)
    finally:
        await transport.close()


# --- 2b. observers over Zenoh -------------------------------------------------------------
@dataclass
class RateResult:
    n: int
    sharded: bool
    received: list[float]  # per observer, messages/s
    expected_share: list[int]  # per observer, drones it should hear
    delivered: list[float]  # per observer, of all the messages sent to it over the run
    published_rate: float  # achieved, messages/s (target 5 N)
    worst_lag_s: float
    refused: int
    cpu: dict[str, float]  # share of one core over the window: publisher, router, observers

    @property
    def normalised(self) -> float:
        """Mean receive rate, had the publisher kept 5 Hz for every drone."""
        return statistics.mean(self.received) * RATE_HZ * self.n / self.published_rate


async def zenoh_rate(
    router: Router, key: FleetKey, n: int, sharded: bool, k: int, seconds: float
) -> RateResult:
    pos = positions(n, SEED)
    ids = observer_ids(n, k, SEED)
    heard = hears(pos, Keys(FLEET, CELL_M), sharded)[ids]  # observer x drone
    async with contextlib.AsyncExitStack() as stack:
        nodes: list[GossipNode] = []
        taps: list[Counting] = []
        for i in ids:
            tap = Counting(await ZenohTransport.open(client_config(router.endpoint)))
            node = GossipNode(tap, settings(sharded), key, node_id=i, fleet_size=n)
            stack.push_async_callback(node.close)
            await node.start((float(pos[i, 0]), float(pos[i, 1])))
            nodes.append(node)
            taps.append(tap)
        child = await spawn("--publisher")
        stack.push_async_callback(stop_child, child)
        assert child.stdin is not None and child.stdout is not None
        job = {"n": n, "key": key.secret.hex(), "endpoint": router.endpoint, "seed": SEED}
        child.stdin.write((json.dumps(job) + "\n").encode())
        await wait_ready(child, "publisher")
        start = time.time() + 0.3  # the observers' subscriptions have reached the router
        window_from, window_to = start + WARMUP_S, start + WARMUP_S + seconds
        times = {"start": start, "from": window_from, "to": window_to, "stop": window_to + TAIL_S}
        child.stdin.write((json.dumps(times) + "\n").encode())

        def snapshot() -> tuple[float, list[int], dict[str, float]]:
            cpu = {
                "publisher": cpu_s(child.pid),
                "router": router.cpu_s(),
                "observers": time.process_time(),
            }
            return time.time(), [t.states for t in taps], cpu

        await asyncio.sleep(window_from - time.time())
        t0, before, cpu0 = snapshot()
        await asyncio.sleep(window_to - time.time())
        t1, after, cpu1 = snapshot()
        line = await asyncio.wait_for(child.stdout.readline(), 30)
        result = json.loads(line)
        await child.wait()
        total = [t.states for t in taps]
        for _ in range(30):  # the last messages in flight
            await asyncio.sleep(0.1)
            if total == (total := [t.states for t in taps]):
                break
        q, r = divmod(result["published"], n)  # drone j published q times, once more if j < r
        sent = np.full(n, q) + (np.arange(n) < r)
        return RateResult(
            n=n,
            sharded=sharded,
            received=[(a - b) / (t1 - t0) for a, b in zip(after, before, strict=True)],
            expected_share=[int(row.sum()) for row in heard],
            delivered=[got / int(sent[row].sum()) for got, row in zip(total, heard, strict=True)],
            published_rate=result["in_window"] / seconds,
            worst_lag_s=result["worst_lag_s"],
            refused=sum(v for node in nodes for r, v in node.counters.items() if "refused" in r),
            cpu={p: (cpu1[p] - cpu0[p]) / (t1 - t0) for p in cpu0},
        )


# --- 2c. the same over the in-memory transport, in simulated time -----------------------
async def memory_rate(key: FleetKey, n: int, sharded: bool, k: int, rounds: int = 4) -> list[float]:
    """Each round every drone publishes once; a round is 1 / 5 Hz of simulated time."""
    pos = positions(n, SEED)
    bus = MemoryBus()
    observers: list[GossipNode] = []
    taps: list[Counting] = []
    pub_transport = MemoryTransport(bus)
    nodes = publishers(pub_transport, n, key, signed=True)
    try:
        for i in observer_ids(n, k, SEED):
            tap = Counting(MemoryTransport(bus))
            node = GossipNode(tap, settings(sharded), key, node_id=i, fleet_size=n)
            await node.start((float(pos[i, 0]), float(pos[i, 1])))
            observers.append(node)
            taps.append(tap)
        await asyncio.sleep(0)
        for _ in range(rounds):
            for node, xy in zip(nodes, pos, strict=True):
                node.publish_state(state_of(node, xy))
            await asyncio.sleep(0)  # deliveries hop through the loop
        return [t.states / rounds * RATE_HZ for t in taps]
    finally:
        for node in observers:
            await node.close()
        await pub_transport.close()


def fmt_rates(values: list[float]) -> str:
    return f"{statistics.mean(values):,.1f} ({min(values):,.0f}-{max(values):,.0f})"


def on_off(sharded: bool) -> str:
    return "on" if sharded else "off"


async def receive_rates(
    router: Router, sizes: list[int], observers: dict[bool, int], seconds: float
) -> None:
    key = FleetKey.generate()
    print(
        f"### 2. State messages received per drone per second ({RATE_HZ:g} Hz per drone, "
        f"paper density, cell {CELL_M:g} m)"
    )
    print()
    print(
        f"How: one publisher process (its own Zenoh session and interpreter) publishes a "
        f"signed NodeState for each of the N drones at {RATE_HZ:g} Hz, spread evenly in "
        f"time, through N GossipNodes sharing that session, each under its real cell key "
        f"`Keys.state(cell, id)`. Drones stand still at positions uniform in the field "
        f"(seed {SEED}). Observers are drones chosen at random ({observers[False]} unsharded, "
        f"{observers[True]} sharded), each a real GossipNode on its own Zenoh client session "
        f"in this process, subscribed as a drone is: `state/**` unsharded, its 3 x 3 cell "
        f"block sharded. All sessions go through one Zenoh router process on 127.0.0.1, "
        f"multicast scouting off. Counted: state messages delivered to each observer's "
        f"GossipNode (its own state included) over {seconds:g} s, after {WARMUP_S:g} s of "
        f"warm-up. 'normalised' multiplies by target / achieved publish rate, i.e. the rate "
        f"had the publisher kept {RATE_HZ:g} Hz for every drone. 'expected' = {RATE_HZ:g} Hz x "
        f"drones in the observer's 3 x 3 block (x N unsharded). 'delivered': messages that "
        f"reached the observer's GossipNode / messages published under keys it subscribes "
        f"to, over the whole run (warm-up, window, last messages drained), so it shows loss "
        f"exactly. 'refused': states the observers' GossipNodes refused (expired, replayed, "
        f"...). CPU: share of one core during the window: publisher process, router "
        f"process, and the observers' process divided by the number of observers."
    )
    print()
    print(
        "| N | field (m) | sharding | observers | published msg/s (target) | received per "
        "observer per s: mean (min-max) | normalised | expected for these observers | "
        "delivered: mean (min) | refused | CPU publisher / router / per observer |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|", flush=True)
    results: list[RateResult] = []
    for n in sizes:
        for sharded in (False, True):
            r = await zenoh_rate(router, key, n, sharded, observers[sharded], seconds)
            results.append(r)
            target = RATE_HZ * n
            expected = [RATE_HZ * c for c in r.expected_share]
            k = len(r.received)
            print(
                f"| {n:,} | {field_side(n):,.0f} | {on_off(sharded)} | {k} | "
                f"{r.published_rate:,.0f} ({target:,.0f}) | {fmt_rates(r.received)} | "
                f"{r.normalised:,.1f} | {fmt_rates(expected)} | "
                f"{statistics.mean(r.delivered):.2%} ({min(r.delivered):.2%}) | {r.refused} | "
                f"{r.cpu['publisher']:.0%} / {r.cpu['router']:.0%} / "
                f"{r.cpu['observers'] / k:.1%} |",
                flush=True,
            )
    print()
    print(
        "Cross-check of the counts: the same observers over the in-memory transport (every "
        "drone publishes once per simulated 1/5 s round, 4 rounds, no wall clock), and the "
        "geometric expectation averaged over all N drones of the fleet rather than the "
        "sampled observers (5 Hz x drones in each drone's 3 x 3 block; 5 Hz x N unsharded)."
    )
    print()
    print(
        "| N | sharding | in-memory, per observer: mean (min-max) | expected for these "
        "observers | fleet mean over all N drones |"
    )
    print("|---|---|---|---|---|")
    fleet_mean: dict[tuple[int, bool], float] = {}
    for r in results:
        heard = hears(positions(r.n, SEED), Keys(FLEET, CELL_M), r.sharded)
        fleet_mean[r.n, r.sharded] = RATE_HZ * float(heard.sum(axis=1).mean())
        memory = await memory_rate(key, r.n, r.sharded, len(r.received))
        expected = [RATE_HZ * c for c in r.expected_share]
        print(
            f"| {r.n:,} | {on_off(r.sharded)} | {fmt_rates(memory)} | {fmt_rates(expected)} | "
            f"{fleet_mean[r.n, r.sharded]:,.1f} |"
        )
    print()
    lo, hi = min(sizes), max(sizes)
    normalised = {(r.n, r.sharded): r.normalised for r in results}
    for sharded in (True, False):
        measured = normalised[hi, sharded] / normalised[lo, sharded]
        geometric = fleet_mean[hi, sharded] / fleet_mean[lo, sharded]
        target = "; target: at most 1.5x" if sharded else ""
        print(
            f"- Sharding {on_off(sharded)}: {hi:,}-drone / {lo:,}-drone receive rate = "
            f"**{measured:.2f}x** measured (normalised, mean of the observers), "
            f"{geometric:.2f}x fleet mean{target}."
        )
    interior = {n: RATE_HZ * (1 + (n - 1) * (3 * CELL_M / field_side(n)) ** 2) for n in (lo, hi)}
    print(
        f"- Sharded, a drone away from the field's edges expects {RATE_HZ:g} Hz x (1 + (N - 1) "
        f"x (3 x {CELL_M:g} m)^2 / side^2): {interior[lo]:.1f} msg/s at N = {lo:,} and "
        f"{interior[hi]:.1f} at N = {hi:,}, flat in N; the fleet means are lower because a "
        f"drone near an edge has part of its 3 x 3 block outside the field, and the small "
        f"field has proportionally more such drones."
    )
    for r in results:
        if min(r.delivered) < 1.0:
            spread = max(r.delivered) - min(r.delivered)
            where = (
                "the same number at every observer, so lost before the router's fan-out, in "
                "the one publisher session that carries all N drones (its puts use Zenoh's "
                "default congestion control, DROP, and it bursts after a scheduling stall)"
                if spread < 1e-3
                else "different numbers at different observers (after the router's fan-out)"
            )
            print(
                f"- Loss at N = {r.n:,}, sharding {on_off(r.sharded)}: "
                f"{1 - statistics.mean(r.delivered):.2%} of the messages, {where}."
            )
    lags = ", ".join(f"{r.n:,} {on_off(r.sharded)} {r.worst_lag_s * 1e3:.0f}" for r in results)
    print(f"- Publisher's worst lag behind its schedule (ms): {lags}.")
    print()


# --- 3. latency -------------------------------------------------------------------------
async def latency_gossip(
    router: Router, signed: bool, samples: int, hz: float
) -> tuple[list[float], int]:
    """publish_state on one GossipNode -> the other's state handler has returned."""
    key = FleetKey.generate()
    arrived = asyncio.Event()
    stamp = [0.0]

    def after() -> None:
        stamp[0] = time.perf_counter()
        arrived.set()

    async with contextlib.AsyncExitStack() as stack:
        sub_tap = Counting(await ZenohTransport.open(client_config(router.endpoint)), after)
        sub = GossipNode(sub_tap, settings(False, signed), key, node_id=2)
        stack.push_async_callback(sub.close)
        await sub.start()
        pub = GossipNode(
            await ZenohTransport.open(client_config(router.endpoint)),
            settings(False, signed),
            key,
            node_id=1,
        )
        stack.push_async_callback(pub.close)
        return await sample_latency(
            lambda: pub.publish_state(state_of(pub, np.array([50.0, 50.0]))),
            arrived,
            stamp,
            samples,
            hz,
            check=lambda: sub.counters["states"],
        )


async def latency_raw(router: Router, samples: int, hz: float) -> tuple[list[float], int]:
    """zenoh put of the same bytes -> raw subscriber callback (on Zenoh's thread)."""
    loop = asyncio.get_running_loop()
    arrived = asyncio.Event()
    stamp = [0.0]
    got = [0]

    def on_sample(sample: zenoh.Sample) -> None:
        stamp[0] = time.perf_counter()
        got[0] += 1
        loop.call_soon_threadsafe(arrived.set)

    payload = Signer(FleetKey.generate(), time.time).seal(encode(sample_state()))
    key = Keys(FLEET, CELL_M).state((0, 0), 1)
    sub = await asyncio.to_thread(zenoh.open, client_config(router.endpoint))
    try:
        handle = sub.declare_subscriber(Keys(FLEET, CELL_M).all_states, on_sample)
        pub = await asyncio.to_thread(zenoh.open, client_config(router.endpoint))
        try:
            return await sample_latency(
                lambda: pub.put(key, payload), arrived, stamp, samples, hz, check=lambda: got[0]
            )
        finally:
            handle.undeclare()
            await asyncio.to_thread(pub.close)
    finally:
        await asyncio.to_thread(sub.close)


async def sample_latency(
    send: Callable[[], None],
    arrived: asyncio.Event,
    stamp: list[float],
    samples: int,
    hz: float,
    check: Callable[[], int],
) -> tuple[list[float], int]:
    await asyncio.sleep(0.3)  # subscriptions reach the router
    for _ in range(20):  # warm-up: connections, caches
        arrived.clear()
        send()
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(arrived.wait(), 1.0)
    out: list[float] = []
    lost = 0
    start = time.perf_counter()
    for k in range(samples):
        await asyncio.sleep(max(0.0, start + k / hz - time.perf_counter()))
        arrived.clear()
        before = check()
        t0 = time.perf_counter()
        send()
        try:
            await asyncio.wait_for(arrived.wait(), 1.0)
        except TimeoutError:
            lost += 1
            continue
        if check() > before:
            out.append(stamp[0] - t0)
        else:
            lost += 1
    return out, lost


async def loop_lag(samples: int, hz: float) -> tuple[list[float], int]:
    """How late an idle asyncio loop wakes from sleep(1 / hz): this VM's scheduling noise."""
    out = []
    for _ in range(samples):
        t = time.perf_counter()
        await asyncio.sleep(1 / hz)
        out.append(time.perf_counter() - t - 1 / hz)
    return out, 0


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.array(values), q))


async def latencies(router: Router, samples: int, hz: float) -> None:
    rows = [
        ("GossipNode, signed", await latency_gossip(router, True, samples, hz)),
        ("GossipNode, unsigned", await latency_gossip(router, False, samples, hz)),
        ("raw zenoh put -> callback", await latency_raw(router, samples // 2, hz)),
        (
            f"(idle event loop: lateness of sleep({1e3 / hz:g} ms))",
            await loop_lag(samples // 4, hz),
        ),
    ]
    print(f"### 3. Loopback latency of a state message ({hz:g} Hz, via the router)")
    print()
    print(
        "GossipNode rows: time from calling `publish_state()` (encode, seal if signed, put) "
        "to the receiving GossipNode's state handler having returned (Zenoh thread -> event "
        "loop -> verify, decode, neighbour table); two GossipNodes, each on its own client "
        "session, on one event loop in one process, one message in flight at a time. Raw "
        "row: `session.put()` of the same signed bytes -> a plain Zenoh subscriber's "
        "callback on Zenoh's own thread (the transport alone). Last row: the same "
        "statistics for an idle asyncio loop's lateness, the scheduling noise of this VM "
        "that every row above includes."
    )
    print()
    print("| path | samples | lost | p50 (ms) | p99 (ms) | max (ms) |")
    print("|---|---|---|---|---|---|")
    for name, (values, lost) in rows:
        print(
            f"| {name} | {len(values)} | {lost} | {percentile(values, 50) * 1e3:.3f} | "
            f"{percentile(values, 99) * 1e3:.3f} | {max(values) * 1e3:.3f} |"
        )
    print()


async def main(args: argparse.Namespace) -> None:
    print(f"Machine: {machine(PACKAGES)}")
    print()
    costs()
    router = await Router.open()
    try:
        print(
            f"Router: a Zenoh router in its own process on {router.endpoint}, multicast "
            f"scouting off; every other session is a client connected to it."
        )
        print()
        sizes = [int(s) for s in args.sizes.split(",")]
        observers = {False: args.observers, True: args.sharded_observers}
        await receive_rates(router, sizes, observers, args.seconds)
        await latencies(router, args.samples, args.hz)
    finally:
        await router.close()


def cli() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="measuring window per run")
    ap.add_argument("--observers", type=int, default=5, help="observer drones, unsharded")
    ap.add_argument("--sharded-observers", type=int, default=20, help="observers, sharded")
    ap.add_argument("--sizes", default="50,200,1000")
    ap.add_argument("--samples", type=int, default=2000, help="latency samples per row")
    ap.add_argument("--hz", type=float, default=100.0, help="latency sampling rate")
    ap.add_argument("--publisher", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--router", metavar="ENDPOINT", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.publisher:
        with contextlib.suppress(KeyboardInterrupt, asyncio.CancelledError):
            asyncio.run(publisher_main())
        return
    if args.router:
        with contextlib.suppress(KeyboardInterrupt):
            router_main(args.router)
        return
    t = time.perf_counter()
    try:
        asyncio.run(main(args))
    except KeyboardInterrupt:
        print("interrupted: sessions closed", file=sys.stderr)
        sys.exit(130)
    print(f"(whole benchmark: {time.perf_counter() - t:.0f} s)")


if __name__ == "__main__":
    cli()
