"""Live fleet: N real agents flying N sitl_mock vehicles in one process, against real time.

    python benchmarks/live_fleet.py [--sizes 10,25,50,100] [--window 30] [--deadline 120]
                                    [--profile] [--sharding auto|on|off] [--quick]

Each fleet size runs in a fresh child process (this script with ``--child N``), so memory
and thread CPU start clean: ``LocalFleet`` (swarmctl/local_fleet.py) opens a Zenoh
router on 127.0.0.1, the sitl_mock fleet on a thread of its own, N agents on this
process's event loop (each with its own Zenoh client session and pymavlink link) and an
observer GossipNode; configs/live.yaml with ``agent.auto_takeoff`` and a 10 m layer.
Once every agent is in phase ``monitoring`` (or the deadline passed) a steady window is
measured:

  * CPU: process CPU time / wall (100% = one core), split per thread from
    /proc/self/task: the main thread (agents: VF step, gossip decode and verify,
    pymavlink), the sitl_mock thread, and the rest (Zenoh's Rust threads for the router
    and the N + 1 sessions, including the GIL-holding sample callbacks, and any
    ``asyncio.to_thread`` workers);
  * memory: VmRSS before the fleet opens, once it is monitoring and after the window; the
    mock's own share comes from a mock-only child of the same size (no clients), so
    "per agent" = (RSS growth - mock growth) / N (the router's share included);
  * setpoints each vehicle received (sitl_mock ``Counters.setpoints``) per second: min and
    median over the vehicles (the link streams at ``link.setpoint_rate_hz``, 20 Hz);
  * force-loop lateness (``Agent.stats.lateness_s``: wake-up time minus the dT_m grid
    point) over all agents' updates in the window: p50, p99, max; and overruns (skipped
    periods).

"Real time" for a size: every agent reached ``monitoring``, every vehicle received >= 10
setpoints/s (SPEC 5), the force loop's p99 lateness is below 0.2 dT_m and no period was
skipped. ``--profile`` reruns the largest real-time size with cProfile on the main thread
(and the mock thread) for ``--profile-seconds`` after its window and prints the top
functions. The machine is shared: ``--quick`` (sizes 5, 10, a 10 s window) for development.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import cProfile
import io
import itertools
import json
import os
import platform
import pstats
import statistics
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "configs" / "live.yaml"
CLK_TCK = os.sysconf("SC_CLK_TCK")
MIN_SETPOINT_HZ = 10.0  # SPEC 5
LATENESS_SHARE = 0.2  # p99 force-loop lateness must stay below this share of dT_m
SETTLE_S = 2.0  # after the last agent enters monitoring, before the window opens


# --- machine and process -------------------------------------------------------------
def machine() -> str:
    model = "unknown CPU"
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    from importlib import metadata

    versions = ", ".join(
        f"{p} {metadata.version(p)}" for p in ("eclipse-zenoh", "pymavlink", "msgspec")
    )
    return f"{model}, {os.cpu_count()} cores; Python {platform.python_version()}, {versions}"


def memory_mib() -> tuple[float, float]:
    """(VmRSS, VmHWM) of this process in MiB."""
    values = {}
    for line in Path("/proc/self/status").read_text().splitlines():
        key, _, rest = line.partition(":")
        if key in ("VmRSS", "VmHWM"):
            values[key] = int(rest.split()[0]) / 1024  # kB
    return values["VmRSS"], values["VmHWM"]


def thread_cpu() -> dict[int, tuple[str, float]]:
    """CPU seconds (user + system) of each thread of this process: tid -> (comm, s)."""
    out = {}
    for task in Path("/proc/self/task").iterdir():
        with contextlib.suppress(OSError):
            text = (task / "stat").read_text()
            comm = text[text.index("(") + 1 : text.rindex(")")]
            fields = text.rsplit(")", 1)[1].split()
            out[int(task.name)] = (comm, (int(fields[11]) + int(fields[12])) / CLK_TCK)
    return out


def quantile(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))] if s else float("nan")


async def loop_lag(stop: asyncio.Event, period: float, lags: list[float]) -> None:
    """Lateness of a plain ``sleep(period)`` on the loop: the agents' scheduling noise."""
    loop = asyncio.get_running_loop()
    while not stop.is_set():
        t = loop.time()
        await asyncio.sleep(period)
        lags.append(loop.time() - t - period)


# --- one fleet size (child process) --------------------------------------------------
def live_config(sharding: str | None):  # -> swarmctl.config.Config
    from swarmctl.config import load_config

    overrides: dict[str, object] = {"agent.auto_takeoff": True, "agent.altitude_m": 10}
    if sharding:
        overrides["gossip.sharding"] = sharding
    return load_config(CONFIG).with_overrides(overrides)


def mock_only(size: int) -> dict[str, float]:
    """RSS growth of a sitl_mock fleet of ``size`` alone, no clients (for the split)."""
    import swarmctl.local_fleet  # noqa: F401 - the same imports as a fleet run
    from sitl_mock.fleet import FleetConfig
    from sitl_mock.modes import Personality
    from sitl_mock.server import FleetThread, MockServer
    from swarmctl.geo import enu_to_geodetic

    cfg = live_config(None)
    assert cfg.fleet is not None
    rss0, _ = memory_mib()
    origin = enu_to_geodetic(300.0, 300.0, 0.0, cfg.fleet.geo_origin)
    with FleetThread(MockServer(FleetConfig(size, Personality.PX4, origin, spacing_m=20.0), 0)):
        time.sleep(2.0)
        rss1, _ = memory_mib()
    return {"size": size, "mock_rss_mib": rss1 - rss0}


async def child(
    size: int, window: float, deadline: float, profile_s: float, sharding: str | None
) -> dict[str, object]:
    from swarmctl.agent.runtime import Phase
    from swarmctl.local_fleet import LocalFleet

    cfg = live_config(sharding)
    dt = cfg.vf_params().dt
    rss0, _ = memory_mib()
    opened_at = time.monotonic()
    result: dict[str, object] = {"size": size, "dt": dt, "rss_before_mib": rss0}
    async with LocalFleet(cfg, size) as f:
        assert f.mock is not None and f.observer is not None
        mock = f.mock
        result["open_s"] = time.monotonic() - opened_at
        result["sharded"] = f.agents[0].gossip.sharded
        start = time.monotonic()
        while time.monotonic() - start < deadline:
            if all(a.phase is Phase.MONITORING for a in f.agents):
                break
            await asyncio.sleep(0.25)
        monitoring = sum(a.phase is Phase.MONITORING for a in f.agents)
        result["monitoring"] = monitoring
        result["to_monitoring_s"] = time.monotonic() - start if monitoring == size else None
        phases: dict[str, int] = {}
        for a in f.agents:
            phases[a.phase.value] = phases.get(a.phase.value, 0) + 1
        result["phases_at_deadline"] = phases
        await asyncio.sleep(SETTLE_S)
        result["rss_monitoring_mib"] = memory_mib()[0]

        # --- the window ---
        mock_tid = mock.call(threading.get_native_id)
        main_tid = threading.get_native_id()

        def mock_snapshot() -> tuple[list[int], int, int]:
            s = mock.server.stats
            return (
                [v.ap.counters.setpoints for v in mock.server.fleet.vehicles],
                s.ticks,
                s.late_ticks,
            )

        for a in f.agents:
            a.stats.lateness_s.clear()
        overruns0 = [a.stats.overruns for a in f.agents]
        updates0 = [a.stats.updates for a in f.agents]
        sp0, ticks0, late0 = mock.call(mock_snapshot)
        threads0, cpu0, t0 = thread_cpu(), time.process_time(), time.monotonic()
        stop, lags = asyncio.Event(), []
        probe = asyncio.create_task(loop_lag(stop, 0.05, lags))
        await asyncio.sleep(window)
        sp1, ticks1, late1 = mock.call(mock_snapshot)
        threads1, cpu1, t1 = thread_cpu(), time.process_time(), time.monotonic()
        stop.set()
        await probe
        wall = t1 - t0

        lateness = [x for a in f.agents for x in a.stats.lateness_s]
        rates = [(b - a) / wall for a, b in zip(sp0, sp1, strict=True)]
        groups = {"main": 0.0, "mock": 0.0, "other": 0.0}
        other: dict[str, float] = {}
        for tid, (comm, s1) in threads1.items():
            used = s1 - threads0.get(tid, (comm, 0.0))[1]
            group = "main" if tid == main_tid else "mock" if tid == mock_tid else "other"
            groups[group] += used
            if group == "other":
                name = comm.rstrip("0123456789-_") or comm
                other[name] = other.get(name, 0.0) + used
        rss_end, hwm = memory_mib()
        neighbours = [len(a.gossip.neighbours()) for a in f.agents]
        result.update(
            window_s=wall,
            cpu=(cpu1 - cpu0) / wall,
            cpu_main=groups["main"] / wall,
            cpu_mock=groups["mock"] / wall,
            cpu_other=groups["other"] / wall,
            cpu_other_by_name={
                k: round(v / wall, 4) for k, v in sorted(other.items(), key=lambda kv: -kv[1])[:6]
            },
            threads=len(threads1),
            rss_end_mib=rss_end,
            rss_hwm_mib=hwm,
            setpoint_hz_min=min(rates),
            setpoint_hz_median=statistics.median(rates),
            lateness_n=len(lateness),
            lateness_p50=quantile(lateness, 0.5),
            lateness_p99=quantile(lateness, 0.99),
            lateness_max=max(lateness, default=float("nan")),
            overruns=sum(a.stats.overruns for a in f.agents) - sum(overruns0),
            updates=sum(a.stats.updates for a in f.agents) - sum(updates0),
            loop_lag_p99=quantile(lags, 0.99),
            loop_lag_max=max(lags, default=float("nan")),
            mock_ticks=ticks1 - ticks0,
            mock_late_ticks=late1 - late0,
            neighbours_mean=statistics.mean(neighbours),
            observer_heard=len(f.observer.neighbours()),
        )
        if profile_s > 0:
            main_prof, mock_prof = cProfile.Profile(), cProfile.Profile()
            mock.call(mock_prof.enable)
            main_prof.enable()
            await asyncio.sleep(profile_s)
            main_prof.disable()
            mock.call(mock_prof.disable)
            result["profile"] = {
                "seconds": profile_s,
                "main_cumulative": profile_text(main_prof, "cumulative", 15),
                "main_tottime": profile_text(main_prof, "tottime", 15),
                "mock_tottime": profile_text(mock_prof, "tottime", 8),
            }
    return result


def profile_text(prof: cProfile.Profile, key: str, count: int) -> str:
    buf = io.StringIO()
    stats = pstats.Stats(prof, stream=buf)
    stats.strip_dirs().sort_stats(key).print_stats(count)
    lines = buf.getvalue().splitlines()
    start = next((i for i, line in enumerate(lines) if "ncalls" in line), 0)
    total = next((line.strip() for line in lines if "function calls" in line), "")
    return "\n".join([total, *lines[start:]]).rstrip()


# --- the sweep (parent) --------------------------------------------------------------
@dataclass
class Row:
    data: dict[str, object]

    def __getattr__(self, name: str) -> float:
        return self.data[name]  # type: ignore[return-value]

    @property
    def growth(self) -> float:
        """RSS growth from before the fleet opened to once it was monitoring, MiB."""
        return self.rss_monitoring_mib - self.rss_before_mib

    @property
    def reasons(self) -> list[str]:
        """Why this size did not hold real time (empty: it did)."""
        d, why = self.data, []
        if d["monitoring"] != d["size"]:
            why.append(f"only {d['monitoring']}/{d['size']} monitoring")
        if self.setpoint_hz_min < MIN_SETPOINT_HZ:
            why.append(f"setpoints {self.setpoint_hz_min:.1f} Hz < {MIN_SETPOINT_HZ:g}")
        if not self.lateness_p99 < LATENESS_SHARE * self.dt:
            why.append(f"lateness p99 {1000 * self.lateness_p99:.0f} ms")
        if self.overruns:
            why.append(f"{self.overruns} overruns")
        return why


def run_child(args: list[str], timeout: float) -> dict[str, object]:
    cmd = [sys.executable, str(Path(__file__).resolve()), *args]
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")])),
    }
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=REPO, env=env)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("{")]
    if proc.returncode != 0 or not lines:
        tail = "\n".join(proc.stderr.strip().splitlines()[-15:])
        raise RuntimeError(f"child {' '.join(args)} failed (rc {proc.returncode}):\n{tail}")
    return json.loads(lines[-1])


def idle_lag(seconds: float = 5.0, period: float = 0.05) -> tuple[float, float]:
    async def run() -> list[float]:
        stop, lags = asyncio.Event(), []
        task = asyncio.create_task(loop_lag(stop, period, lags))
        await asyncio.sleep(seconds)
        stop.set()
        await task
        return lags

    lags = asyncio.run(run())
    return quantile(lags, 0.99), max(lags)


def measure(size: int, args: argparse.Namespace, profile_s: float = 0.0) -> Row:
    child_args = [
        "--child",
        str(size),
        "--window",
        str(args.window),
        "--deadline",
        str(args.deadline),
        "--profile-seconds",
        str(profile_s),
    ]
    if args.sharding:
        child_args += ["--sharding", args.sharding]
    timeout = 120 + 2 * size + args.deadline + args.window + profile_s
    row = Row(run_child(child_args, timeout))
    row.data["mock_rss_mib"] = run_child(["--mock-only", str(size)], 60)["mock_rss_mib"]
    return row


def table(rows: list[Row]) -> str:
    head = (
        "| N | to monitoring | CPU total | main (agents) | mock | zenoh + other "
        "| RSS before -> monitoring -> end | growth (mock alone) | setpoints/s min / median "
        "| lateness p50 / p99 / max | overruns | real time |"
    )
    out = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        ready = (
            f"{r.to_monitoring_s:.0f} s"
            if r.to_monitoring_s is not None
            else f"{r.monitoring}/{r.size} by deadline"
        )
        held = "yes" if not r.reasons else "no: " + ", ".join(r.reasons)
        out.append(
            f"| {r.size} | {ready} | {100 * r.cpu:.0f}% | {100 * r.cpu_main:.0f}% "
            f"| {100 * r.cpu_mock:.0f}% | {100 * r.cpu_other:.0f}% "
            f"| {r.rss_before_mib:.0f} -> {r.rss_monitoring_mib:.0f} -> {r.rss_end_mib:.0f} MiB "
            f"| {r.growth:.0f} MiB ({r.mock_rss_mib:.0f}) "
            f"| {r.setpoint_hz_min:.1f} / {r.setpoint_hz_median:.1f} "
            f"| {1000 * r.lateness_p50:.0f} / {1000 * r.lateness_p99:.0f} / "
            f"{1000 * r.lateness_max:.0f} ms | {r.overruns} | {held} |"
        )
    return "\n".join(out)


def memory_summary(rows: list[Row]) -> str:
    """RSS per agent: (growth - the mock's) / N, fixed costs included; and the slope
    between consecutive sizes, the marginal cost of one more agent with its vehicle."""
    per_agent = ", ".join(f"N={r.size}: {(r.growth - r.mock_rss_mib) / r.size:.1f}" for r in rows)
    text = f"RSS per agent, (growth - mock alone) / N: {per_agent} MiB"
    if len(rows) > 1:
        slopes = [(b.growth - a.growth) / (b.size - a.size) for a, b in itertools.pairwise(rows)]
        pairs = ", ".join(
            f"{a.size}->{b.size}: {m:.2f}"
            for (a, b), m in zip(itertools.pairwise(rows), slopes, strict=True)
        )
        fixed = rows[-1].growth - slopes[-1] * rows[-1].size  # from the two largest sizes
        text += (
            f"; marginal per drone (agent + vehicle) between sizes: {pairs} MiB; fixed part "
            f"(router, Zenoh runtime, first sessions) about {fixed:.0f} MiB"
        )
    return text


def details(r: Row) -> str:
    other = ", ".join(f"{k} {100 * v:.0f}%" for k, v in r.cpu_other_by_name.items())  # type: ignore[attr-defined]
    return (
        f"  N={r.size}: open {r.open_s:.1f} s, sharded={r.sharded}, {r.threads} threads "
        f"(other CPU: {other}); mock RSS alone {r.mock_rss_mib:.1f} MiB; "
        f"force updates {r.updates} in {r.window_s:.1f} s; agent-loop sleep(50 ms) lag p99 "
        f"{1000 * r.loop_lag_p99:.0f} ms max {1000 * r.loop_lag_max:.0f} ms; mock late "
        f"ticks {r.mock_late_ticks}/{r.mock_ticks}; neighbours heard per agent "
        f"{r.neighbours_mean:.1f}, observer {r.observer_heard}"
        + ("" if r.monitoring == r.size else f"; phases at the deadline {r.phases_at_deadline}")
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="10,25,50,100", help="fleet sizes")
    ap.add_argument("--window", type=float, default=30.0, help="steady window per size, s")
    ap.add_argument("--deadline", type=float, default=120.0, help="to reach monitoring, s")
    ap.add_argument("--sharding", choices=("auto", "on", "off"), help="gossip.sharding")
    ap.add_argument(
        "--profile", action="store_true", help="profile the largest real-time size afterwards"
    )
    ap.add_argument("--profile-seconds", type=float, default=10.0)
    ap.add_argument("--quick", action="store_true", help="sizes 5,10 and a 10 s window")
    ap.add_argument("--child", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--mock-only", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.mock_only:
        print(json.dumps(mock_only(args.mock_only)))
        return
    if args.child:
        result = asyncio.run(
            child(args.child, args.window, args.deadline, args.profile_seconds, args.sharding)
        )
        print(json.dumps(result))
        return
    if args.quick:
        args.sizes, args.window = "5,10", min(args.window, 10.0)
    sizes = [int(s) for s in args.sizes.split(",")]
    print(f"machine: {machine()}")
    print(
        f"date: {time.strftime('%Y-%m-%d %H:%M')}, command: python benchmarks/live_fleet.py "
        + " ".join(sys.argv[1:])
    )
    p99, mx = idle_lag()
    print(f"idle asyncio loop, sleep(50 ms): lag p99 {1000 * p99:.1f} ms, max {1000 * mx:.1f} ms")
    rows = []
    for size in sizes:
        print(f"running N={size} ...", flush=True)
        try:
            rows.append(measure(size, args))
        except (RuntimeError, subprocess.TimeoutExpired) as err:
            print(f"  N={size} failed: {err}")
            continue
        print(details(rows[-1]), flush=True)
    if not rows:
        sys.exit("no size completed")
    dt = rows[0].dt
    print(
        f"\nwindow {args.window:g} s per size; dT_m = {dt:g} s; real time = all monitoring, "
        f"every vehicle >= {MIN_SETPOINT_HZ:g} setpoints/s, force-loop lateness p99 < "
        f"{1000 * LATENESS_SHARE * dt:.0f} ms, no overruns. CPU: 100% = one core.\n"
    )
    print(table(rows))
    print("\n" + memory_summary(rows))
    held = [r.size for r in rows if not r.reasons]
    best = max(held, default=0)
    print(f"\nRESULT largest_real_time_fleet={best} (of sizes {','.join(map(str, sizes))})")
    if args.profile and best:
        print(f"\nprofile: N={best}, {args.profile_seconds:g} s after a fresh window", flush=True)
        r = measure(best, args, args.profile_seconds)
        prof = r.profile  # type: ignore[attr-defined]
        for name in ("main_cumulative", "main_tottime", "mock_tottime"):
            print(f"\n--- {name.replace('_', ' ')} ---\n{prof[name]}")


if __name__ == "__main__":
    main()
