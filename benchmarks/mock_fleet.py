"""Benchmark of sitl_mock: CPU share at 100 vehicles, and the largest real-time fleet.

Runs ``python -m sitl_mock`` as a subprocess (so only the mock's CPU time is measured,
from /proc/<pid>/stat) and drives it from this process with a lightweight client: one UDP
socket per vehicle that sends a HEARTBEAT each second (optionally velocity setpoints) and
reads every datagram, counting heartbeats per vehicle from the MAVLink 2 header.

"Real time" for a fleet size means, over the run:
  * the 99th percentile of the shared tick's lag (wake-up time minus scheduled time) is
    below one tick period (40 ms at the default 25 Hz), and
  * every vehicle's heartbeats reach the client at >= 0.95 Hz (nominal 1 Hz), measured
    from its first to its last heartbeat in the window.
The same lag statistic of an idle asyncio loop is printed first: on a shared VM the
scheduler alone can delay a sleeping process by tens of milliseconds.

Usage: python benchmarks/mock_fleet.py [--duration 25] [--sizes 100,150,200,255]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import selectors
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as M

ORIGIN = "47.397742,8.545594,488"
VELOCITY_ONLY = 0b110111000111
CLK_TCK = os.sysconf("SC_CLK_TCK")
TICK_PERIOD_S = 1.0 / 25.0  # sitl-mock default --tick-hz


@dataclass
class Run:
    count: int
    setpoint_hz: float
    window_s: float
    cpu_share: float
    min_heartbeat_hz: float
    rx_per_s: float
    ticks: int
    late_ticks: int
    lag_p99_s: float
    max_lag_s: float
    busy_share: float

    @property
    def real_time(self) -> bool:
        return self.lag_p99_s < TICK_PERIOD_S and self.min_heartbeat_hz >= 0.95


def cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK  # utime + stime


def start_mock(count: int) -> tuple[subprocess.Popen[str], list[int]]:
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sitl_mock",
            "--count",
            str(count),
            "--personality",
            "px4",
            "--origin",
            ORIGIN,
            "--base-port",
            "0",
            "--stats",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    ports = []
    for line in proc.stdout:
        if "ready" in line:
            return proc, ports
        ports.append(int(line.split("endpoint=udp://127.0.0.1:")[1].split()[0]))
    raise RuntimeError("sitl-mock exited before it was ready")


def run_fleet(count: int, duration_s: float, setpoint_hz: float, warmup_s: float = 3.0) -> Run:
    proc, ports = start_mock(count)
    gcs = M.MAVLink(None, srcSystem=255, srcComponent=190)
    heartbeat = M.MAVLink_heartbeat_message(
        M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
    ).pack(gcs)
    setpoints = [
        M.MAVLink_set_position_target_local_ned_message(
            0, i + 1, 1, M.MAV_FRAME_LOCAL_NED, VELOCITY_ONLY, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0
        ).pack(gcs)
        for i in range(count)
    ]
    sel = selectors.DefaultSelector()
    socks = []
    for i, port in enumerate(ports):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.connect(("127.0.0.1", port))
        s.setblocking(False)
        sel.register(s, selectors.EVENT_READ, i)
        socks.append(s)
    heartbeats = [0] * count
    first_hb = [0.0] * count
    last_hb = [0.0] * count
    received = 0
    start = time.monotonic()
    window_start, window_end = start + warmup_s, start + warmup_s + duration_s
    next_hb = next_sp = start
    cpu0 = None
    try:
        while (now := time.monotonic()) < window_end:
            if now >= next_hb:
                for s in socks:
                    s.send(heartbeat)
                next_hb += 1.0
            if setpoint_hz > 0 and now >= next_sp:
                for s, sp in zip(socks, setpoints, strict=True):
                    s.send(sp)
                next_sp += 1.0 / setpoint_hz
            if cpu0 is None and now >= window_start:
                cpu0, t0 = cpu_seconds(proc.pid), now
            for key, _ in sel.select(timeout=0.005):
                sock, i = key.fileobj, key.data
                while True:
                    try:
                        data = sock.recv(2048)  # type: ignore[union-attr]
                    except BlockingIOError:
                        break
                    if cpu0 is None:
                        continue
                    received += 1
                    if data[0] == 0xFD and len(data) > 9 and data[7] == data[8] == data[9] == 0:
                        if not heartbeats[i]:
                            first_hb[i] = now
                        heartbeats[i] += 1
                        last_hb[i] = now
        cpu1, t1 = cpu_seconds(proc.pid), time.monotonic()
    finally:
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=30)
        for s in socks:
            s.close()
    stats = json.loads(out.strip().splitlines()[-1])
    window = t1 - t0
    elapsed = t1 - start
    rates = [
        (n - 1) / (b - a) if n > 1 and b > a else 0.0
        for n, a, b in zip(heartbeats, first_hb, last_hb, strict=True)
    ]
    return Run(
        count,
        setpoint_hz,
        window,
        (cpu1 - cpu0) / window,
        min(rates),
        received / window,
        stats["ticks"],
        stats["late_ticks"],
        stats["lag_p99_s"],
        stats["max_lag_s"],
        stats["busy_s"] / elapsed,
    )


def idle_loop_lag(seconds: float = 8.0) -> tuple[float, float]:
    """p99 and max lag of an asyncio loop that only sleeps at the tick rate (VM jitter)."""
    import asyncio

    async def run() -> list[float]:
        lags, loop = [], asyncio.get_running_loop()
        scheduled = loop.time()
        for _ in range(int(seconds / TICK_PERIOD_S)):
            scheduled += TICK_PERIOD_S
            await asyncio.sleep(max(0.0, scheduled - loop.time()))
            lags.append(loop.time() - scheduled)
        return sorted(lags)

    lags = asyncio.run(run())
    return lags[int(0.99 * len(lags))], lags[-1]


def machine() -> str:
    model = platform.processor() or "unknown CPU"
    with contextlib.suppress(OSError, subprocess.CalledProcessError, StopIteration):
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        model = next(
            line.split(":", 1)[1].strip()
            for line in out.splitlines()
            if line.startswith("Model name")
        )
    return f"{model}, {os.cpu_count()} logical CPUs, Python {platform.python_version()}"


def describe(r: Run) -> str:
    return (
        f"{r.count:4d} vehicles, setpoints {r.setpoint_hz:4.1f} Hz/vehicle: "
        f"mock CPU {100 * r.cpu_share:5.1f}% of one core, tick busy "
        f"{100 * r.busy_share:5.1f}%, late ticks {r.late_ticks}/{r.ticks}, lag p99 "
        f"{1000 * r.lag_p99_s:5.1f} ms max {1000 * r.max_lag_s:5.1f} ms, "
        f"min heartbeat {r.min_heartbeat_hz:4.2f} Hz, "
        f"client rx {r.rx_per_s:7.0f} msg/s -> {'REAL TIME' if r.real_time else 'behind'}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=25.0, help="window for 100 vehicles")
    parser.add_argument("--capacity-duration", type=float, default=12.0)
    parser.add_argument("--sizes", default="150,200,255", help="fleet sizes to try")
    args = parser.parse_args()
    print(f"machine: {machine()}")
    p99, mx = idle_loop_lag()
    print(f"idle asyncio loop at 25 Hz: lag p99 {1000 * p99:.1f} ms, max {1000 * mx:.1f} ms")
    base = run_fleet(100, args.duration, 0.0)
    print("CPU share, default telemetry, client heartbeats only:")
    print("  " + describe(base))
    busy = run_fleet(100, args.duration, 10.0)
    print("CPU share, default telemetry plus 10 Hz velocity setpoints to every vehicle:")
    print("  " + describe(busy))
    print("largest real-time fleet (sysid limit 255 per process):")
    best = base.count if base.real_time else 0
    for size in (int(s) for s in args.sizes.split(",")):
        r = run_fleet(size, args.capacity_duration, 0.0)
        print("  " + describe(r))
        if r.real_time:
            best = max(best, size)
    print(
        f"RESULT cpu_share_100={100 * base.cpu_share:.1f}% "
        f"cpu_share_100_with_setpoints={100 * busy.cpu_share:.1f}% "
        f"largest_real_time_fleet={best}"
    )


if __name__ == "__main__":
    main()
