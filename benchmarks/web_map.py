"""The live map with 1,000 drones: frame rate of the page in headless Chromium while a
1,000-drone simulator run replays, and what a frame costs the server.

    python benchmarks/web_map.py [--drones 1000] [--seconds 20]

Records ``simulate --set uav.count=N --record`` (300 s of the paper's scenario), serves it
with ``swarmctl gcs web --replay`` on 127.0.0.1, opens the page (1400 x 850) in Chromium
(software rendering: --disable-gpu) and plays it at 1x. Prints a markdown table
(BENCHMARKS.md holds the latest copy). Target: >= 20 fps drawn, >= 5 frames/s received.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import msgspec

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from swarmctl.config import load_config  # noqa: E402
from swarmctl.gcs.web.run import frame_settings  # noqa: E402
from swarmctl.gcs.web.sources import ReplaySource  # noqa: E402
from swarmctl.recording.format import read_recording  # noqa: E402
from tests.browser import chromium, map_server, open_map  # noqa: E402


def record(path: Path, drones: int) -> float:
    t = time.perf_counter()
    subprocess.run(
        [sys.executable, "-m", "swarmctl.cli", "simulate", "--seeds", "1",
         "--set", f"uav.count={drones}", "--set", "sim.duration_s=300", "--record", str(path)],
        check=True, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )  # fmt: skip
    return time.perf_counter() - t


def server_cost(path: Path) -> dict[str, float]:
    t = time.perf_counter()
    rec = read_recording(path)
    source = ReplaySource(rec, frame_settings(load_config(REPO / "configs/live.yaml"),
                                              rec.header.comm_range_m))  # fmt: skip
    load_s = time.perf_counter() - t
    times, sizes = [], []
    for k in range(50):
        t = time.perf_counter()
        frame = source.frame_at(source.start + 2.0 + 5.9 * k)
        body = msgspec.json.encode(frame)
        times.append(time.perf_counter() - t)
        sizes.append(len(body))
    return {"load_s": load_s, "frame_ms": 1000 * statistics.median(times),
            "frame_kb": statistics.median(sizes) / 1024, "links": frame["link_count"],
            "drawn": len(frame["links"]) / 2}  # fmt: skip


def page_rate(path: Path, seconds: float) -> dict[str, float]:
    with chromium() as browser, map_server("web", "--replay", str(path), timeout_s=180) as url:
        page = open_map(browser, url)
        page.wait_for_timeout(3000)  # first frames, tables filled
        a = page.evaluate("window.swarmMap.stats()")
        t = time.perf_counter()
        page.wait_for_timeout(seconds * 1000)
        b = page.evaluate("window.swarmMap.stats()")
        wall = time.perf_counter() - t
        drones = page.evaluate("window.swarmMap.frame().drones.length")
    return {"fps": (b["rendered"] - a["rendered"]) / wall,
            "received_hz": (b["received"] - a["received"]) / wall, "drones": drones}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--drones", type=int, default=1000)
    parser.add_argument("--seconds", type=float, default=20.0)
    args = parser.parse_args()
    os.environ.setdefault("SWARMCTL_REQUIRE_BROWSER", "1")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "run.jsonl"
        rec_s = record(path, args.drones)
        size_mb = path.stat().st_size / 1e6
        cost = server_cost(path)
        rate = page_rate(path, args.seconds)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; "
          f"Chromium headless, software rendering, 1400 x 850")  # fmt: skip
    print()
    print("| drones | recording (300 s) | replay load | frame built + encoded | frame size "
          "| links (last frame) | page: frames drawn/s | page: frames received/s |")
    print("|---|---|---|---|---|---|---|---|")
    print(f"| {rate['drones']} | {rec_s:.1f} s, {size_mb:.0f} MB | {cost['load_s']:.1f} s "
          f"| {cost['frame_ms']:.1f} ms | {cost['frame_kb']:.0f} kB "
          f"| {cost['links']:.0f} ({cost['drawn']:.0f} drawn) "
          f"| **{rate['fps']:.1f}** | {rate['received_hz']:.1f} |")  # fmt: skip


if __name__ == "__main__":
    main()
