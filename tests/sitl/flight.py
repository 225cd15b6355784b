"""A fleet of real autopilots flown by ``swarmctl agent`` processes, for the SITL tests.

One ``swarmctl router`` process on a free loopback port, one ``swarmctl agent`` process per
vehicle (as on companion computers), ``swarmctl gcs`` commands run as an operator would,
and the autopilots' own reports (``autopilots.Observer``) as the judge. Every process is
ended by its handle, also when a test fails.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from swarmctl.geo import GeoOrigin, enu_to_geodetic, geodetic_to_enu
from tests.keys import write_keys
from tests.sitl.autopilots import Observer, Sample, _stop

REPO = Path(__file__).resolve().parents[2]
LIVE = REPO / "configs" / "live.yaml"
ORIGIN = GeoOrigin(47.3950, 8.5420, 488.0)  # configs/live.yaml: the field's south-west corner
CENTRE = (300.0, 300.0)  # the field's centre, swarm frame


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def homes(count: int, spacing_m: float = 20.0) -> list[tuple[float, float, float]]:
    """Homes in a row going east from the field's centre (lat, lon, alt AMSL)."""
    return [
        enu_to_geodetic(CENTRE[0] + i * spacing_m, CENTRE[1], 0.0, ORIGIN) for i in range(count)
    ]


def write_config(folder: Path, count: int, overrides: dict[str, object]) -> Path:
    """configs/live.yaml for ``count`` drones, fresh fleet keys, and ``overrides``
    (dotted keys)."""
    data = yaml.safe_load(LIVE.read_text())
    data["fleet"]["size"] = count
    for dotted, value in {**write_keys(folder), **overrides}.items():
        *path, last = dotted.split(".")
        node = data
        for part in path:
            node = node.setdefault(part, {})
        node[last] = value
    config = folder / "sitl.yaml"
    config.write_text(yaml.safe_dump(data))
    return config


@dataclass
class SitlFlight:
    """Router, agents and the ground station for one fleet of real autopilots."""

    vehicles: Sequence[str]  # agent i flies vehicles[i]
    observer: Observer
    sysids: Sequence[int]  # vehicle i's MAVLink system id, as the observer hears it
    overrides: dict[str, object] = field(default_factory=dict)
    agent_overrides: dict[int, dict[str, object]] = field(default_factory=dict)
    endpoint: str = ""
    config: Path = Path()
    agents: dict[int, subprocess.Popen] = field(default_factory=dict)
    _router: subprocess.Popen | None = None
    _watch: subprocess.Popen | None = None
    _view: tuple[float, dict | None] = (-math.inf, None)
    _view_lock: threading.Lock = field(default_factory=threading.Lock)
    _dir: tempfile.TemporaryDirectory[str] | None = None
    _logs: list = field(default_factory=list)

    @property
    def folder(self) -> Path:
        assert self._dir is not None
        return Path(self._dir.name)

    def __enter__(self) -> SitlFlight:
        self._dir = tempfile.TemporaryDirectory(prefix="swarmctl-sitl-")
        try:
            self.config = write_config(self.folder, len(self.vehicles), self.overrides)
            self.endpoint = f"tcp/127.0.0.1:{free_port()}"
            self._router = self._spawn("router", ["router", "--listen", self.endpoint])
            wait(self._router_up, 30, "the router listening", step_s=0.1)
            for i in range(len(self.vehicles)):
                self.start_agent(i)
            self._watch = self._spawn(
                "watch",
                ["gcs", "--config", str(self.config), "--connect", self.endpoint,
                 "status", "--watch", "--json", "--interval", "0.5"],
                stdout=subprocess.PIPE,
            )  # fmt: skip
            threading.Thread(target=self._read_views, args=(self._watch,), daemon=True).start()
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        for proc in self.agents.values():  # SIGTERM first: each holds its drone, then ends
            _stop(proc)
        self.agents.clear()
        if self._watch is not None:
            _stop(self._watch)
            self._watch = None
        if self._router is not None:
            _stop(self._router)
            self._router = None
        for log in self._logs:
            log.close()
        if self._dir is not None:
            self._dir.cleanup()
            self._dir = None

    def _router_up(self) -> bool:
        assert self._router is not None
        if self._router.poll() is not None:
            raise AssertionError(f"swarmctl router ended: {self.log('router')}")
        host, port = self.endpoint.removeprefix("tcp/").rsplit(":", 1)
        with socket.socket() as s:
            return s.connect_ex((host, int(port))) == 0

    def _spawn(self, name: str, args: list[str], stdout: int | None = None) -> subprocess.Popen:
        """``swarmctl ARGS`` with its output (stderr only, with ``stdout`` a pipe) logged."""
        log = open(self.folder / f"{name}.log", "ab")  # noqa: SIM115 - closed in __exit__
        self._logs.append(log)
        env = {**os.environ, "PYTHONPATH": str(REPO)}
        return subprocess.Popen(
            [sys.executable, "-m", "swarmctl.cli", *args],
            stdout=log if stdout is None else stdout,
            stderr=subprocess.STDOUT if stdout is None else log,
            env=env, cwd=REPO, text=stdout is not None,
        )  # fmt: skip

    def log(self, name: str) -> str:
        path = self.folder / f"{name}.log"
        return path.read_text(errors="replace") if path.exists() else ""

    def print_logs(self, title: str, tail_chars: int = 2000) -> None:
        """The agents' log tails (pytest shows them for a failed module)."""
        for i in range(len(self.vehicles)):
            print(f"--- {title} agent {i} log tail ---\n{self.log(f'agent{i}')[-tail_chars:]}")

    # --- agents ------------------------------------------------------------------------
    def start_agent(self, i: int) -> None:
        """Agent i (one still running is stopped first: never two on one vehicle)."""
        if (running := self.agents.pop(i, None)) is not None:
            _stop(running)
        sets = [f"{k}={json.dumps(v)}" for k, v in self.agent_overrides.get(i, {}).items()]
        args = [
            "agent", "--id", str(i), "--vehicle", self.vehicles[i], "--config", str(self.config),
            "--mode", "client", "--connect", self.endpoint,
            *[a for s in sets for a in ("--set", s)],
        ]  # fmt: skip
        self.agents[i] = self._spawn(f"agent{i}", args)

    def kill_agent(self, i: int) -> float:
        """SIGKILL agent i (a crash: no goodbye); the time.monotonic() it died."""
        proc = self.agents.pop(i)
        proc.kill()
        proc.wait(10)
        return time.monotonic()

    # --- the ground station ------------------------------------------------------------
    def record(self) -> tuple[Path, subprocess.Popen]:
        """``swarmctl gcs record`` running (stop it with SIGINT, as an operator would)."""
        out = self.folder / "flight.jsonl"
        args = ["gcs", "--config", str(self.config), "--connect", self.endpoint,
                "record", "--out", str(out)]  # fmt: skip
        proc = self._spawn("recorder", args)
        self.agents[-1] = proc  # ended with the agents, also on failure
        return out, proc

    def gcs(self, *args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess:
        command = [
            sys.executable, "-m", "swarmctl.cli", "gcs", "--config", str(self.config),
            "--connect", self.endpoint, *args,
        ]  # fmt: skip
        env = {**os.environ, "PYTHONPATH": str(REPO)}
        return subprocess.run(
            command, capture_output=True, text=True, timeout=timeout_s, env=env, cwd=REPO
        )

    def status(self, fresh_s: float = 3.0) -> dict:
        """The newest view of ``gcs status --watch --json`` (one long-running process, as
        an operator watches; at most ``fresh_s`` old; the first one may take a while on a
        loaded machine: the watcher imports and warms up like any ground station)."""
        deadline = time.monotonic() + 45.0
        while True:
            with self._view_lock:
                at, view = self._view
            if view is not None and time.monotonic() - at <= fresh_s:
                return view
            if self._watch is not None and self._watch.poll() is not None:
                raise AssertionError(f"gcs status --watch ended: {self.log('watch')}")
            if time.monotonic() > deadline:
                raise AssertionError("no fresh view from gcs status --watch")
            time.sleep(0.1)

    def _read_views(self, proc: subprocess.Popen) -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            with contextlib.suppress(ValueError):
                view = json.loads(line)
                with self._view_lock:
                    self._view = (time.monotonic(), view)

    def phases(self) -> dict[int, str]:
        return {d["id"]: d["phase"] for d in self.status()["drones"]}

    # --- what the autopilots report ----------------------------------------------------
    def track(self, i: int, since: float = -math.inf) -> list[Sample]:
        return self.observer.vehicle(self.sysids[i]).since(since)

    def position(self, s: Sample) -> tuple[float, float]:
        p = geodetic_to_enu(s.lat, s.lon, s.alt_m, ORIGIN)
        return p.east_m, p.north_m

    def positions(self, i: int, since: float) -> np.ndarray:
        return np.array([self.position(s) for s in self.track(i, since)]).reshape(-1, 2)


def wait(what: Callable[[], object], timeout_s: float, why: str, step_s: float = 0.5) -> object:
    """Poll until ``what()`` is truthy; its value (AssertionError naming ``why`` if not)."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = what()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"not within {timeout_s:g} s: {why}")
        time.sleep(step_s)


@dataclass(frozen=True)
class Orbit:
    centre: tuple[float, float]
    radius_m: float
    speed_m_s: float


def fit_orbit(points: np.ndarray, speeds: Sequence[float]) -> Orbit:
    """Least-squares circle through ``points`` (n, 2) and the mean ground speed."""
    a = np.c_[2 * points[:, 0], 2 * points[:, 1], np.ones(len(points))]
    b = points[:, 0] ** 2 + points[:, 1] ** 2
    cx, cy, k = np.linalg.lstsq(a, b, rcond=None)[0]
    return Orbit((float(cx), float(cy)), math.sqrt(k + cx * cx + cy * cy), float(np.mean(speeds)))


@dataclass(frozen=True)
class Stop:
    """How a drone whose agent died came to a stop (its own reports)."""

    speed_at_kill: float
    braking_after_s: float  # first report 0.15 m/s slower than at the kill (noise +-0.05)
    stopped_after_s: float  # first report below 0.5 m/s
    distance_m: float  # flown from the kill to the stop
    profile: tuple[tuple[float, float, float], ...] = ()  # (s after, speed, rel alt) / 0.5 s


def stopping(flight: SitlFlight, i: int, killed: float) -> Stop:
    track = flight.track(i, killed - 0.5)
    before = [s for s in track if s.t <= killed]
    after = [s for s in track if s.t > killed]
    v0 = before[-1].speed_h if before else math.nan
    braking = next((s.t - killed for s in after if s.speed_h < v0 - 0.15), math.inf)
    stop = next((s for s in after if s.speed_h < 0.5), None)
    profile, due = [], 0.0
    for s in after:
        if s.t - killed >= due:
            profile.append((round(s.t - killed, 2), round(s.speed_h, 2), round(s.rel_alt_m, 2)))
            due += 0.5
    if stop is None:
        return Stop(v0, braking, math.inf, math.nan, tuple(profile))
    p0 = flight.position(before[-1]) if before else flight.position(after[0])
    distance = math.dist(p0, flight.position(stop))
    return Stop(v0, braking, stop.t - killed, distance, tuple(profile))
