"""Live fleet: N real agents (``swarmctl launch --processes K``) flying N sitl_mock vehicles.

    python benchmarks/live_fleet.py [--sizes 50,100,150,200] [--processes K] [--window 30]
                                    [--deadline 180] [--quick]

Each size runs in a fresh child of this script (``--child N``), which starts:

  * a Zenoh router: ``swarmctl router`` on a free 127.0.0.1 port (its own process);
  * the sitl_mock fleet (PX4) of N vehicles on a thread of the child, on N consecutive
    127.0.0.1 ports, homes on a 20 m grid centred on the field (configs/live.yaml with
    ``agent.auto_takeoff``, a 10 m layer; the field 1200 m square above 100 drones);
  * ``swarmctl launch --count N --processes K`` (default K: one per core), the operator's
    command: K processes, the agents of each on one shared Zenoh session and GossipHub;
  * an observer (a ground station's GossipHub) in the child: phases from the states, and
    every agent's force-update lateness from its control traces (``ControlTrace.late_s``).

Once every agent is in ``monitoring`` (or the deadline passed) a steady window is measured:
setpoints each vehicle received per second (sitl_mock counters; the link streams 20 Hz),
force-update lateness over all updates (p50, p99, max) and overruns (updates more than
dT_m late), CPU (utime + stime / wall from /proc, 100% = one core) of the launch processes,
the router and the child (mock + observer), RSS and threads of each launch process.

Real time for a size: all monitoring, every vehicle >= 18 setpoints/s, lateness p99 <=
100 ms, no overruns (issue 15's targets). ``--quick``: sizes 10, 25 and a 10 s window.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _host import machine

PACKAGES = ("eclipse-zenoh", "pymavlink", "msgspec")  # versions in the machine line
REPO = Path(__file__).resolve().parents[1]
# this folder first on sys.path would let numba's "import coverage" find benchmarks/coverage.py
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != REPO / "benchmarks"]
CONFIG = REPO / "configs" / "live.yaml"
CLK_TCK = os.sysconf("SC_CLK_TCK")
MIN_SETPOINT_HZ = 18.0
MAX_P99_S = 0.100
SETTLE_S = 3.0
ROUTER_LINE = re.compile(r"listening on")


# --- machine and processes -----------------------------------------------------------
def cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process (all its threads)."""
    with contextlib.suppress(OSError):
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / CLK_TCK
    return 0.0


def status(pid: int) -> dict[str, int]:
    """VmRSS (kB) and Threads of a process."""
    out = {}
    with contextlib.suppress(OSError):
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            key, _, rest = line.partition(":")
            if key in ("VmRSS", "VmHWM", "Threads"):
                out[key] = int(rest.split()[0])
    return out


def children(pid: int) -> list[int]:
    with contextlib.suppress(OSError):
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
        return [int(p) for p in text.split()]
    return []


def cmdline(pid: int) -> str:
    with contextlib.suppress(OSError):
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    return ""


def stop(proc: subprocess.Popen, timeout_s: float) -> None:
    """SIGINT (as Ctrl-C), then a kill if it has not ended within ``timeout_s``."""
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(10)


def quantile(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))] if s else float("nan")


# --- one fleet size (child) ----------------------------------------------------------
def overrides(size: int) -> dict[str, object]:
    out: dict[str, object] = {"agent.auto_takeoff": True, "agent.altitude_m": 10,
                              "fleet.size": size}  # fmt: skip
    if size > 100:
        out |= {"field.x_size_m": 1200, "field.y_size_m": 1200}
    return out


async def child(size: int, processes: int | None, window: float, deadline: float) -> dict:
    from sitl_mock.fleet import FleetConfig
    from sitl_mock.modes import Personality
    from sitl_mock.server import FleetThread, MockServer
    from swarmctl.config import load_config
    from swarmctl.demo.local_fleet import consecutive_udp_ports, free_port, grid_extent, mock_origin
    from swarmctl.gossip.hub import GossipHub
    from swarmctl.gossip.keyfiles import init_keys
    from swarmctl.gossip.node import GossipNode
    from swarmctl.gossip.security import FleetKey
    from swarmctl.gossip.zenoh_transport import ZenohTransport, zenoh_config

    tmp = tempfile.TemporaryDirectory(prefix="live-fleet-")
    keys = init_keys(tmp.name)
    sets = {**overrides(size), "fleet.key_file": str(keys.fleet),
            "fleet.command_key_file": str(keys.public)}  # fmt: skip
    cfg = load_config(CONFIG).with_overrides(sets)
    dt = cfg.vf_params().dt
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cli = [sys.executable, "-m", "swarmctl.cli"]
    router = subprocess.Popen([*cli, "router", "--listen", endpoint], stdout=subprocess.PIPE,
                              stderr=subprocess.DEVNULL, text=True, env=env)  # fmt: skip
    assert router.stdout is not None and ROUTER_LINE.search(router.stdout.readline())
    east, north = grid_extent(size, 20.0)
    origin = mock_origin(cfg, (east / 2, north / 2))
    base = consecutive_udp_ports(size)
    mock = FleetThread(MockServer(FleetConfig(size, Personality.PX4, origin, spacing_m=20.0),
                                  base_port=base))  # fmt: skip
    mock.start()
    command = [*cli, "launch", "--count", str(size), "--base-port", str(base),
               "--config", str(CONFIG), "--mode", "client", "--connect", endpoint]  # fmt: skip
    if processes:
        command += ["--processes", str(processes)]
    for k, v in sets.items():
        command += ["--set", f"{k}={json.dumps(v) if isinstance(v, bool) else v}"]
    started = time.monotonic()
    log = (Path(tmp.name) / "launch.log").open("w+")  # a pipe nobody reads would fill and block
    launch = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=log, env=env, cwd=REPO)
    transport = await ZenohTransport.open(
        zenoh_config(mode="client", connect=[endpoint], multicast_scouting=False), batched=True
    )
    hub = GossipHub(transport, cfg.gossip, FleetKey.from_file(keys.fleet), fleet_size=size)
    observer = GossipNode.on(hub, None)
    traces: list[tuple[float, int, float]] = []  # (heard at, node, late_s)
    observer.on_trace(lambda tr: traces.append((time.monotonic(), tr.node, tr.late_s)))
    await observer.start()
    result: dict[str, object] = {"size": size, "dt": dt}
    try:
        while time.monotonic() - started < deadline:
            phases = [s.phase for s in observer.neighbours()]
            if len(phases) == size and all(p == "monitoring" for p in phases):
                break
            if launch.poll() is not None:
                log.seek(0)
                raise RuntimeError(f"launch ended: {log.read()[-2000:]}")
            await asyncio.sleep(0.5)
        states = observer.neighbours()
        monitoring = sum(s.phase == "monitoring" for s in states)
        result["monitoring"] = monitoring
        result["to_monitoring_s"] = time.monotonic() - started if monitoring == size else None
        await asyncio.sleep(SETTLE_S)
        procs = [launch.pid, *children(launch.pid)]  # with the supervisor and its helper
        agents = [p for p in procs[1:] if "resource_tracker" not in cmdline(p)] or procs[:1]
        result["processes"] = len(agents)

        def setpoints() -> list[int]:
            return [v.ap.counters.setpoints for v in mock.server.fleet.vehicles]

        sp0 = mock.call(setpoints)
        cpu0 = {p: cpu_s(p) for p in [*procs, router.pid, os.getpid()]}
        t0 = time.monotonic()
        await asyncio.sleep(window)
        t1 = time.monotonic()
        sp1 = mock.call(setpoints)
        cpu1 = {p: cpu_s(p) for p in cpu0}
        wall = t1 - t0
        late = [x for t, _, x in traces if t0 <= t <= t1]
        rates = [(b - a) / wall for a, b in zip(sp0, sp1, strict=True)]
        agents_cpu = sum(cpu1[p] - cpu0[p] for p in procs) / wall
        stats = {p: status(p) for p in procs}
        result.update(
            window_s=wall,
            cpu_agents=agents_cpu,
            cpu_router=(cpu1[router.pid] - cpu0[router.pid]) / wall,
            cpu_mock_observer=(cpu1[os.getpid()] - cpu0[os.getpid()]) / wall,
            rss_agents_mib=sum(s.get("VmRSS", 0) for s in stats.values()) / 1024,
            rss_per_process_mib=[round(s.get("VmRSS", 0) / 1024) for s in stats.values()],
            rss_router_mib=status(router.pid).get("VmRSS", 0) / 1024,
            threads=sum(s.get("Threads", 0) for s in stats.values()),
            setpoint_hz_min=min(rates),
            setpoint_hz_median=statistics.median(rates),
            updates=len(late),
            lateness_p50=quantile(late, 0.5),
            lateness_p99=quantile(late, 0.99),
            lateness_max=max(late, default=float("nan")),
            overruns=sum(x > dt for x in late),
            mock_late_ticks=mock.server.stats.late_ticks,
        )
    finally:
        stop(launch, 60)  # Ctrl-C: the agents hold their drones
        await hub.close()
        mock.stop()
        stop(router, 20)
        log.seek(0)
        result["log_tail"] = log.read()[-1500:]
        log.close()
        tmp.cleanup()
    return result


# --- the sweep (parent) --------------------------------------------------------------
def reasons(r: dict) -> list[str]:
    why = []
    if r["monitoring"] != r["size"]:
        why.append(f"only {r['monitoring']}/{r['size']} monitoring")
    if r["setpoint_hz_min"] < MIN_SETPOINT_HZ:
        why.append(f"setpoints min {r['setpoint_hz_min']:.1f} Hz")
    if not r["lateness_p99"] <= MAX_P99_S:
        why.append(f"lateness p99 {1000 * r['lateness_p99']:.0f} ms")
    if r["overruns"]:
        why.append(f"{r['overruns']} overruns")
    return why


def row(r: dict) -> str:
    n = r["size"]
    ready = f"{r['to_monitoring_s']:.0f} s" if r["to_monitoring_s"] else f"{r['monitoring']}/{n}"
    held = "yes" if not reasons(r) else "no: " + ", ".join(reasons(r))
    per = 100 * r["cpu_agents"] / n
    return (
        f"| {n} | {r['processes']} | {ready} | {100 * r['cpu_agents']:.0f}% ({per:.2f}%) "
        f"| {100 * r['cpu_mock_observer']:.0f}% | {100 * r['cpu_router']:.0f}% "
        f"| {r['rss_agents_mib']:.0f} MiB ({r['rss_agents_mib'] / n:.2f}) | {r['threads']} "
        f"| {r['setpoint_hz_min']:.1f} / {r['setpoint_hz_median']:.1f} "
        f"| {1000 * r['lateness_p50']:.0f} / {1000 * r['lateness_p99']:.0f} / "
        f"{1000 * r['lateness_max']:.0f} ms | {r['overruns']} | {held} |"
    )


HEAD = (
    "| N | processes | to monitoring | CPU agents (per drone) | mock + observer | router "
    "| RSS agents (per drone) | threads | setpoints/s min / median "
    "| lateness p50 / p99 / max | overruns | real time |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|---|"
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="50,100,150,200", help="fleet sizes")
    ap.add_argument("--processes", type=int, default=None, help="launch --processes")
    ap.add_argument("--window", type=float, default=30.0, help="steady window per size, s")
    ap.add_argument("--deadline", type=float, default=180.0, help="to reach monitoring, s")
    ap.add_argument("--quick", action="store_true", help="sizes 10,25 and a 10 s window")
    ap.add_argument("--child", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        out = asyncio.run(child(args.child, args.processes, args.window, args.deadline))
        print(json.dumps(out))
        return
    if args.quick:
        args.sizes, args.window = "10,25", min(args.window, 10.0)
    print(f"machine: {machine(PACKAGES)}")
    print(f"date: {time.strftime('%Y-%m-%d %H:%M')}, command: python benchmarks/live_fleet.py "
          + " ".join(sys.argv[1:]))  # fmt: skip
    rows = []
    for size in (int(s) for s in args.sizes.split(",")):
        print(f"running N={size} ...", flush=True)
        cmd = [sys.executable, __file__, "--child", str(size), "--window", str(args.window),
               "--deadline", str(args.deadline)]  # fmt: skip
        if args.processes:
            cmd += ["--processes", str(args.processes)]
        env = {**os.environ, "PYTHONPATH": str(REPO)}
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=REPO,
                              timeout=args.deadline + args.window + 300)  # fmt: skip
        lines = [line for line in proc.stdout.splitlines() if line.startswith("{")]
        if proc.returncode != 0 or not lines:
            print(f"  N={size} failed (rc {proc.returncode}): {proc.stderr[-1500:]}")
            continue
        rows.append(json.loads(lines[-1]))
        r = rows[-1]
        print(f"  {row(r)}\n  RSS per process {r['rss_per_process_mib']} MiB, router "
              f"{r['rss_router_mib']:.0f} MiB, updates {r['updates']}, mock late ticks "
              f"{r['mock_late_ticks']}", flush=True)  # fmt: skip
    if not rows:
        sys.exit("no size completed")
    print(f"\nwindow {args.window:g} s; real time = all monitoring, every vehicle >= "
          f"{MIN_SETPOINT_HZ:g} setpoints/s, lateness p99 <= {1000 * MAX_P99_S:.0f} ms, "
          "no overruns; CPU 100% = one core\n")  # fmt: skip
    print(HEAD)
    for r in rows:
        print(row(r))
    best = max((r["size"] for r in rows if not reasons(r)), default=0)
    print(f"\nRESULT largest_real_time_fleet={best}")


if __name__ == "__main__":
    main()
