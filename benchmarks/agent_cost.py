"""One agent on a companion computer: start-up time, steady CPU and memory of one
``swarmctl agent`` process flying one vehicle.

    PYTHONPATH=. python benchmarks/agent_cost.py [--repeats 3] [--window 30] [--windows 3]
                                                 [--personality px4|arducopter] [--quick]
                                                 [--append]

Everything runs as separate processes, as on a drone: a Zenoh router (``swarmctl router``
on a free 127.0.0.1 port), one sitl_mock vehicle (``python -m sitl_mock``, position
estimate usable at once: ``--ekf-settle 0``, so the time measured is the agent's own) and
``swarmctl agent`` (client of the router, configs/live.yaml next to fresh fleet keys,
``fleet.size=1``, ``--log-json``). The agent's phases are read from its JSON log lines.

  * start-up: from just before exec to the agent's ``phase ... new=on_ground`` line, with
    a cold numba kernel cache (``NUMBA_CACHE_DIR`` an empty folder: every kernel is
    compiled) and a warm one (the folder a cold start filled), ``--repeats`` each,
    interleaved. Split by the agent's own log lines: exec -> "1 agents running" (imports,
    config, kernel warm-up, Zenoh session), -> "autopilot failsafe" (link connect and the
    failsafe parameters), -> ``on_ground`` (GPS, home, pre-arm: ``wait_ready``). A probe
    process then times the same steps one by one (``--probe``: the functions
    ``swarmctl agent`` calls, in its order) and ``-X importtime`` names the slowest imports;
  * steady: one warm start with ``agent.auto_takeoff``; once it is ``monitoring`` (a lone
    root circling) ``--windows`` windows of ``--window`` s each: CPU from
    /proc/PID/stat utime + stime over wall time (100% = one core), per thread from
    /proc/PID/task, VmRSS, VmHWM and threads from /proc/PID/status; and a window on the
    ground (the last warm start, before take-off is asked of it: none is);
  * memory: what takes the RSS, two ways: the agent's dependencies loaded one after the
    other in its order in a fresh interpreter (what each adds to VmRSS; CHAIN), and the
    running agent's /proc/PID/smaps grouped by the file each mapping comes from (shared
    libraries: numba's LLVM, zenoh's Rust core, numpy's and scipy's BLAS) plus its
    anonymous memory (the Python heap and the allocators').

Prints markdown tables; ``--append`` adds a dated section at the top of BENCHMARKS.md. The
machine is shared: ``--quick`` (2 repeats, one 15 s window) for development.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import os
import re
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from _host import machine

PACKAGES = ("numpy", "numba", "scipy", "eclipse-zenoh", "pymavlink", "msgspec")  # machine line
REPO = Path(__file__).resolve().parents[1]
LIVE = REPO / "configs" / "live.yaml"
CLK_TCK = os.sysconf("SC_CLK_TCK")
PHASE_TIMEOUT_S = 120.0  # a start that takes longer has failed
SETTLE_S = 5.0  # in monitoring, before the first window
RSS_CODE = "print([l for l in open('/proc/self/status') if l.startswith('VmRSS')][0].split()[1])"
# what the agent loads, in its order (one interpreter): the RSS and time each step adds
CHAIN = (
    ("numpy", "import numpy"),
    ("numba (import)", "import numba"),
    ("numba's first kernel call: its target context (numba.np.*, scipy.linalg for BLAS)",
     "from numba.core.registry import cpu_target; cpu_target.target_context.refresh(); "
     "cpu_target.typing_context.refresh()"),
    ("msgspec, yaml, click, pymap3d", "import msgspec, yaml, click, pymap3d"),
    ("zenoh (the module; a session adds its runtime)", "import zenoh"),
    ("swarmctl.cli and the agent's modules", "import swarmctl.cli, swarmctl.agent.launch"),
    ("pymavlink (swarmctl.vehicle.pymavlink_link)", "import swarmctl.vehicle.pymavlink_link"),
    ("for comparison, not needed by the agent: scipy.spatial", "import scipy.spatial"),
    ("for comparison, not needed by the agent: matplotlib.pyplot", "import matplotlib.pyplot"),
)  # fmt: skip


# --- machine and processes -------------------------------------------------------------
def load() -> str:
    """The machine's load average: the machine is shared, and start-up is CPU-bound."""
    one, five, _ = os.getloadavg()
    return f"load average {one:.2f} (1 min), {five:.2f} (5 min)"


def commit() -> str:
    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(REPO), *args], capture_output=True,
                              text=True).stdout.strip()  # fmt: skip

    dirty = git("status", "--porcelain", "--untracked-files=no")
    return git("rev-parse", "--short", "HEAD") + (" (with uncommitted changes)" if dirty else "")


def env(**extra: str) -> dict[str, str]:
    path = os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))
    return {**os.environ, "PYTHONPATH": path, **extra}


def status(pid: int) -> dict[str, int]:
    """VmRSS, VmHWM (kB) and Threads of a process."""
    out = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, rest = line.partition(":")
        if key in ("VmRSS", "VmHWM", "Threads"):
            out[key] = int(rest.split()[0])
    return out


def cpu_s(stat_path: Path) -> tuple[str, float]:
    """(comm, user + system CPU seconds) from a /proc/.../stat file."""
    text = stat_path.read_text()
    comm = text[text.index("(") + 1 : text.rindex(")")]
    fields = text.rsplit(")", 1)[1].split()
    return comm, (int(fields[11]) + int(fields[12])) / CLK_TCK


def thread_cpu(pid: int) -> dict[int, tuple[str, float]]:
    out = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        with contextlib.suppress(OSError, ValueError):
            out[int(task.name)] = cpu_s(task / "stat")
    return out


def smaps_by_origin(pid: int) -> dict[str, float]:
    """Rss (MiB) of a process grouped by where each mapping comes from: the package of a
    file (site-packages/<name>, or the interpreter), or [anon] / [heap] / [stack]; and
    under "(anonymous)" the part of it no file backs (private: heap, stacks, arenas)."""
    groups: dict[str, float] = {}
    anonymous = 0.0
    origin = "[anon]"
    for line in Path(f"/proc/{pid}/smaps").read_text().splitlines():
        head = line.split()
        if re.match(r"^[0-9a-f]+-[0-9a-f]+ ", line):
            path = head[5] if len(head) > 5 else ""
            origin = package_of(path)
        elif head and head[0] == "Rss:":
            groups[origin] = groups.get(origin, 0.0) + int(head[1]) / 1024
        elif head and head[0] == "Anonymous:":
            anonymous += int(head[1]) / 1024
    return {**dict(sorted(groups.items(), key=lambda kv: -kv[1])), "(anonymous)": anonymous}


def thread_names(pid: int) -> dict[str, int]:
    """How many threads of each name (digits dropped): zenoh's runtime, its callbacks."""
    names: dict[str, int] = {}
    for comm, _ in thread_cpu(pid).values():
        name = comm.rstrip("0123456789-_") or comm
        names[name] = names.get(name, 0) + 1
    return dict(sorted(names.items(), key=lambda kv: -kv[1]))


def package_of(path: str) -> str:
    if not path:
        return "[anon]"
    if path.startswith("["):
        return "[heap]" if path == "[heap]" else "[stack]" if "stack" in path else "[anon]"
    if "site-packages/" in path:
        name = path.split("site-packages/", 1)[1].split("/", 1)[0]
        name = re.sub(r"(\.libs|\.cpython.*|-[0-9].*)$", "", name).lstrip("_")
        return name.split(".")[0]
    if "/python3" in path or "libpython" in path:
        return "python (interpreter, stdlib)"
    return Path(path).name.split(".so")[0] or path


@dataclass
class Proc:
    """A child process whose output lines are kept with the wall time they arrived."""

    name: str
    popen: subprocess.Popen[str]
    started: float  # time.time() just before exec
    lines: list[tuple[float, str]] = field(default_factory=list)
    _cond: threading.Condition = field(default_factory=threading.Condition)

    @classmethod
    def start(cls, name: str, cmd: list[str], **env_extra: str) -> Proc:
        started = time.time()
        popen = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                 text=True, env=env(**env_extra), cwd=REPO)  # fmt: skip
        proc = cls(name, popen, started)
        threading.Thread(target=proc._read, daemon=True, name=f"read {name}").start()
        return proc

    def _read(self) -> None:
        assert self.popen.stdout is not None
        for line in self.popen.stdout:
            with self._cond:
                self.lines.append((time.time(), line.rstrip("\n")))
                self._cond.notify_all()
        with self._cond:
            self._cond.notify_all()

    def wait_for(self, pattern: str, timeout_s: float) -> tuple[float, str]:
        """The first line matching ``pattern`` (arrival time, text), waiting for it."""
        regex = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        seen = 0
        with self._cond:
            while True:
                for t, line in self.lines[seen:]:
                    if regex.search(line):
                        return t, line
                seen = len(self.lines)
                if self.popen.poll() is not None and self.popen.stdout.closed:
                    break
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._cond.wait(min(left, 0.5))
        tail = "\n".join(line for _, line in self.lines[-15:])
        raise RuntimeError(f"{self.name}: no line matching {pattern!r}:\n{tail}")

    def events(self) -> Iterator[dict[str, object]]:
        for _, line in list(self.lines):
            if line.startswith("{"):
                with contextlib.suppress(ValueError):
                    yield json.loads(line)

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 15.0) -> int:
        if self.popen.poll() is None:
            self.popen.send_signal(sig)
            try:
                self.popen.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(5)
        return self.popen.returncode


# --- the rig: router, vehicle, agents ------------------------------------------------
class Rig:
    def __init__(self, personality: str, folder: Path) -> None:
        from swarmctl.config import load_config
        from swarmctl.demo.local_fleet import free_port, mock_origin
        from swarmctl.gossip.keyfiles import init_keys

        init_keys(folder)  # fleet.key, gcs.key, gcs.pub next to the config
        self.config = folder / "live.yaml"
        self.config.write_text(LIVE.read_text())
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.router = Proc.start("router", [sys.executable, "-m", "swarmctl.cli", "router",
                                            "--listen", self.endpoint])  # fmt: skip
        self.router.wait_for("listening on", 30)
        origin = ",".join(f"{v:.7f}" for v in mock_origin(load_config(self.config)))
        self.mock = Proc.start("sitl_mock", [
            sys.executable, "-m", "sitl_mock", "--count", "1", "--personality", personality,
            "--origin", origin, "--base-port", "0", "--ekf-settle", "0",
        ])  # fmt: skip
        _, line = self.mock.wait_for(r"endpoint=udp://", 30)
        self.port = int(re.search(r"udp://[\d.]+:(\d+)", line)[1])  # type: ignore[index]
        self.mock.wait_for("vehicles ready", 30)

    def agent_command(self, auto_takeoff: bool, python_flags: tuple[str, ...] = ()) -> list[str]:
        return [
            sys.executable, *python_flags, "-m", "swarmctl.cli", "agent", "--id", "0",
            "--vehicle", f"udpout:127.0.0.1:{self.port}", "--config", str(self.config),
            "--set", f"agent.auto_takeoff={str(auto_takeoff).lower()}",
            "--set", "agent.altitude_m=5", "--set", "fleet.size=1",
            "--mode", "client", "--connect", self.endpoint, "--log-json",
        ]  # fmt: skip

    def agent(self, cache: Path, auto_takeoff: bool = False, flags: tuple[str, ...] = ()) -> Proc:
        return Proc.start("agent", self.agent_command(auto_takeoff, flags),
                          NUMBA_CACHE_DIR=str(cache))  # fmt: skip

    def close(self) -> None:
        self.mock.stop()
        self.router.stop()


PHASE = r'"event": "phase".*"new": "{}"'


@dataclass
class Start:
    kind: str  # cold / warm
    total_s: float  # exec -> on_ground line received
    running_s: float  # exec -> "1 agents running"
    connected_s: float  # -> "autopilot failsafe" (link connect + failsafe params)
    ready_s: float  # -> on_ground


def one_start(rig: Rig, cache: Path, kind: str, keep: bool = False) -> tuple[Start, Proc]:
    """Start an agent and wait for on_ground; then stop it, or with ``keep`` leave it
    running (on the ground: it has no take-off to do)."""
    proc = rig.agent(cache)
    try:
        t_ground, _ = proc.wait_for(PHASE.format("on_ground"), PHASE_TIMEOUT_S)
        t_running, _ = proc.wait_for(r"agents running", 1)
        t_failsafe, _ = proc.wait_for(r'"event": "autopilot failsafe', 1)
    except BaseException:
        proc.stop(signal.SIGKILL)
        raise
    s = proc.started
    start = Start(kind, t_ground - s, t_running - s, t_failsafe - t_running, t_ground - t_failsafe)
    if not keep:
        proc.stop()
    return start, proc


def window(pid: int, seconds: float) -> dict[str, object]:
    """CPU share (total and per thread name) and memory of ``pid`` over ``seconds``."""
    threads0, (_, cpu0), t0 = thread_cpu(pid), cpu_s(Path(f"/proc/{pid}/stat")), time.monotonic()
    time.sleep(seconds)
    threads1, (_, cpu1), t1 = thread_cpu(pid), cpu_s(Path(f"/proc/{pid}/stat")), time.monotonic()
    wall = t1 - t0
    by_name: dict[str, float] = {}
    for tid, (comm, s1) in threads1.items():
        used = s1 - threads0.get(tid, (comm, 0.0))[1]
        name = "main" if tid == pid else comm.rstrip("0123456789-_") or comm
        by_name[name] = by_name.get(name, 0.0) + used / wall
    st = status(pid)
    return {
        "wall_s": wall,
        "cpu": (cpu1 - cpu0) / wall,
        "by_thread": dict(sorted(by_name.items(), key=lambda kv: -kv[1])),
        "rss_mib": st["VmRSS"] / 1024,
        "hwm_mib": st["VmHWM"] / 1024,
        "threads": st["Threads"],
    }


# --- the probe: the agent's start-up steps one by one (a child process) ----------------
def probe(port: int, endpoint: str, config_path: str) -> dict[str, tuple[float, float]]:
    """The steps ``swarmctl agent`` takes before on_ground, timed one by one with the
    functions it calls (cli._fly, launch.start_agents, operations.connect): step ->
    (seconds, VmRSS in MiB after it)."""
    import asyncio

    class Marks(dict):
        def __setitem__(self, step: str, now: float) -> None:
            super().__setitem__(step, (now, status(os.getpid())["VmRSS"] / 1024))

    t = Marks()
    t["interpreter"] = time.perf_counter()  # interpreter start-up is measured outside
    import swarmctl.cli  # noqa: F401 - what `swarmctl agent` imports first

    t["import swarmctl.cli"] = time.perf_counter()
    from swarmctl.agent import launch
    from swarmctl.agent.control import warm_up
    from swarmctl.cli.common import load
    from swarmctl.gossip import session
    from swarmctl.vehicle import pymavlink_link  # noqa: F401 - open_link imports it on use

    t["import the agent (launch, runtime, gossip, vehicle, pymavlink)"] = time.perf_counter()
    overrides = ("agent.auto_takeoff=false", "fleet.size=1")
    config = load(Path(config_path), overrides, live=True)
    session.fleet_key(config)  # read and checked, as start_agents does
    session.command_key(config, private=False)
    launch.link_settings(config)
    t["config and keys"] = time.perf_counter()
    warm_up(config.flown_params(), config.field_box())
    t["warm_up (numba kernels)"] = time.perf_counter()

    async def steps() -> None:
        zopts = session.ZenohOptions(None, "client", (endpoint,))
        vehicle = f"udpout:127.0.0.1:{port}"
        (agent,) = await launch.start_agents(config, [0], [vehicle], zopts)
        t["start_agents: Zenoh session, gossip, link (kernels loaded)"] = time.perf_counter()
        await agent.gossip.start()
        t["gossip start"] = time.perf_counter()
        link, s = agent.link, config.agent
        await link.connect(s.connect_timeout_s)
        t["link connect (first heartbeat)"] = time.perf_counter()
        await link.ensure_failsafe(True)
        t["failsafe parameters"] = time.perf_counter()
        await link.wait_ready(s.ready_timeout_s)
        t["wait_ready (GPS, home, pre-arm)"] = time.perf_counter()
        await link.close()
        await agent.gossip.close()

    asyncio.run(steps())
    names = list(t)
    return {b: (t[b][0] - t[a][0], t[b][1]) for a, b in itertools.pairwise(names)}


def run_probe(rig: Rig, cache: Path) -> dict[str, tuple[float, float]]:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--probe",
           str(rig.port), rig.endpoint, str(rig.config)]  # fmt: skip
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", RSS_CODE], env=env(), cwd=REPO,
                         capture_output=True, text=True, check=True)  # fmt: skip
    bare = (time.perf_counter() - t0, int(out.stdout) / 1024)
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env(NUMBA_CACHE_DIR=str(cache)),
                          cwd=REPO, timeout=PHASE_TIMEOUT_S)  # fmt: skip
    lines = [line for line in proc.stdout.splitlines() if line.startswith("{")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"probe failed (rc {proc.returncode}):\n{proc.stderr[-2000:]}")
    return {"python start-up (python -c pass)": bare, **json.loads(lines[-1])}


def import_times(rig: Rig, cache: Path, top: int = 12) -> list[tuple[str, float, float]]:
    """The real agent's imports under -X importtime, to on_ground: (module, self s,
    cumulative s) of the slowest top-level-ish ones (by cumulative time, first import
    level below the root of each chain)."""
    proc = rig.agent(cache, flags=("-X", "importtime"))
    try:
        proc.wait_for(PHASE.format("on_ground"), PHASE_TIMEOUT_S)
    finally:
        proc.stop()
    rows = []
    for _, line in proc.lines:
        m = re.match(r"import time:\s+(\d+) \|\s+(\d+) \|( *)(\S+)", line)
        if m:
            rows.append((m[4], int(m[1]) / 1e6, int(m[2]) / 1e6, len(m[3])))
    if not rows:
        return []
    # the chains' roots (least indented) and their first children, by cumulative time
    shallow = min(r[3] for r in rows)
    picked = [(name, own, cum) for name, own, cum, depth in rows if depth <= shallow + 2]
    return sorted(picked, key=lambda r: -r[2])[:top]


def dependency_rss() -> list[tuple[str, float, float]]:
    """(step, MiB it adds to VmRSS, seconds) for each step of CHAIN, in one interpreter;
    the first row is the bare interpreter. Run twice: the second has warm files."""
    code = (
        "import json, sys, time\n"
        "def rss(): return int(open('/proc/self/status').read().split('VmRSS:')[1].split()[0])\n"
        "out = [('python alone', rss(), 0.0)]\n"
        "for name, stmt in json.loads(sys.argv[1]):\n"
        "    t = time.perf_counter(); exec(stmt)\n"
        "    out.append((name, rss(), time.perf_counter() - t))\n"
        "print(json.dumps(out))\n"
    )
    rows: list[list[object]] = []
    for _ in range(2):
        proc = subprocess.run([sys.executable, "-c", code, json.dumps(CHAIN)], capture_output=True,
                              text=True, env=env(), cwd=REPO, check=True)  # fmt: skip
        rows = json.loads(proc.stdout)
    kb = [int(r[1]) for r in rows]
    added = [kb[0], *(b - a for a, b in itertools.pairwise(kb))]
    return [(str(r[0]), k / 1024, float(r[2])) for r, k in zip(rows, added, strict=True)]


# --- the report ------------------------------------------------------------------------
def spread(values: list[float], unit: str = "s", scale: float = 1.0, digits: int = 2) -> str:
    if not values:
        return "-"
    v = [x * scale for x in values]
    med = statistics.median(v)
    return f"{med:.{digits}f} {unit} ({min(v):.{digits}f}-{max(v):.{digits}f}, n={len(v)})"


def start_table(starts: list[Start]) -> str:
    out = ["| cache | exec -> on_ground | exec -> agents running | link connect + failsafe "
           "params | -> ready (on_ground) |", "|---|---|---|---|---|"]  # fmt: skip
    for kind in ("cold", "warm"):
        rows = [s for s in starts if s.kind == kind]
        out.append(
            f"| {kind} | {spread([s.total_s for s in rows])} "
            f"| {spread([s.running_s for s in rows])} | {spread([s.connected_s for s in rows])} "
            f"| {spread([s.ready_s for s in rows])} |"
        )
    return "\n".join(out)


def window_table(windows: list[tuple[str, dict[str, object]]]) -> str:
    out = ["| phase | window | CPU (one core = 100%) | by thread | VmRSS | VmHWM | threads |",
           "|---|---|---|---|---|---|---|"]  # fmt: skip
    for phase, w in windows:
        threads = ", ".join(f"{k} {100 * v:.1f}%" for k, v in list(w["by_thread"].items())[:5])
        out.append(
            f"| {phase} | {w['wall_s']:.0f} s | {100 * w['cpu']:.2f}% | {threads} "
            f"| {w['rss_mib']:.0f} MiB | {w['hwm_mib']:.0f} MiB | {w['threads']} |"
        )
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="cold and warm starts, each")
    ap.add_argument("--window", type=float, default=30.0, help="steady window, s")
    ap.add_argument("--windows", type=int, default=3, help="steady windows in monitoring")
    ap.add_argument("--ground-window", type=float, default=20.0, help="window on the ground, s")
    ap.add_argument("--personality", choices=("px4", "arducopter"), default="px4")
    ap.add_argument("--quick", action="store_true", help="2 repeats, one 15 s window")
    ap.add_argument("--append", action="store_true", help="add the report to BENCHMARKS.md")
    ap.add_argument("--probe", nargs=3, metavar=("PORT", "ENDPOINT", "CONFIG"),
                    help=argparse.SUPPRESS)  # fmt: skip
    args = ap.parse_args()
    if args.probe:
        # not this folder: numba's coverage support imports `coverage`, which here would
        # be benchmarks/coverage.py (and the simulator and scipy.stats with it)
        here = Path(__file__).resolve().parent
        sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != here]
        print(json.dumps(probe(int(args.probe[0]), args.probe[1], args.probe[2])))
        return
    if args.quick:
        args.repeats, args.window, args.windows, args.ground_window = 2, 15.0, 1, 10.0
    report: list[str] = []

    def say(text: str = "") -> None:
        print(text, flush=True)
        report.append(text)

    wall0, load0 = time.monotonic(), load()
    header = (f"date: {time.strftime('%Y-%m-%d %H:%M')}; machine: {machine(PACKAGES)}; "
              f"code: commit {commit()}; {load()}")  # fmt: skip
    print(header, flush=True)
    with tempfile.TemporaryDirectory(prefix="agent-cost-") as tmp:
        folder = Path(tmp)
        rig = Rig(args.personality, folder)
        try:
            warm_cache = folder / "numba-warm"
            starts: list[Start] = []
            for k in range(args.repeats):
                cold = folder / f"numba-cold-{k}"
                s, _ = one_start(rig, cold, "cold")
                starts.append(s)
                if k == 0:
                    shutil.copytree(cold, warm_cache)
                print(f"  cold start {k + 1}: {s.total_s:.2f} s", flush=True)
                last = k == args.repeats - 1
                s, agent = one_start(rig, warm_cache, "warm", keep=last)
                starts.append(s)
                print(f"  warm start {k + 1}: {s.total_s:.2f} s", flush=True)
            ground = window(agent.popen.pid, args.ground_window)
            ground_smaps = smaps_by_origin(agent.popen.pid)
            agent.stop()
            print("  probe and import times ...", flush=True)
            probe_cold = run_probe(rig, folder / "numba-probe-cold")
            probe_warm = run_probe(rig, warm_cache)
            imports = import_times(rig, warm_cache)
            print("  flying ...", flush=True)
            flyer = rig.agent(warm_cache, auto_takeoff=True)
            try:
                flyer.wait_for(PHASE.format("monitoring"), PHASE_TIMEOUT_S)
                time.sleep(SETTLE_S)
                windows = [("on_ground", ground)]
                for k in range(args.windows):
                    windows.append(("monitoring", window(flyer.popen.pid, args.window)))
                    print(f"  window {k + 1}: CPU {100 * windows[-1][1]['cpu']:.2f}%", flush=True)
                smaps = smaps_by_origin(flyer.popen.pid)
                names = thread_names(flyer.popen.pid)
                errors = [e for e in flyer.events() if e.get("level") in ("warning", "error")]
            finally:
                flyer.stop()
        finally:
            rig.close()
    deps = dependency_rss()

    say(f"Machine: {machine(PACKAGES)}; {load0} at the start, {load()} at the end (the machine is "
        "shared).")  # fmt: skip
    say(f"Code: commit {commit()}. Vehicle: sitl_mock {args.personality}, one vehicle, "
        f"`--ekf-settle 0`; router and vehicle in their own processes.")  # fmt: skip
    say()
    say("Start-up of `swarmctl agent` to phase `on_ground` (median (min-max, n)); cold = "
        "empty `NUMBA_CACHE_DIR`, warm = the cache a cold start filled:")  # fmt: skip
    say()
    say(start_table(starts))
    say()
    say("The same steps timed one by one in a probe process (the functions `swarmctl agent` "
        "calls, in its order):")  # fmt: skip
    say()
    say("| step | cold cache | warm cache | VmRSS after it (warm) |")
    say("|---|---|---|---|")
    for name, (warm_s, rss) in probe_warm.items():
        cold_s = probe_cold.get(name, (float("nan"), 0.0))[0]
        say(f"| {name} | {cold_s:.3f} s | {warm_s:.3f} s | {rss:.0f} MiB |")
    say()
    say("Slowest imports of the agent (`-X importtime`, warm; cumulative, own):")
    say()
    say(", ".join(f"`{n}` {cum:.3f} s ({own:.3f})" for n, own, cum in imports))
    say()
    say("Steady state (CPU: utime + stime over wall time of the agent process, 100% = one "
        "core; `monitoring`: a lone root circling at S_max / 2):")  # fmt: skip
    say()
    say(window_table(windows))
    say()
    say(
        "What takes the RSS: the agent's dependencies loaded one after the other in its "
        "order, in one fresh interpreter (what each adds to VmRSS; time with warm files):"
    )
    say()
    say("| step | RSS added | time |")
    say("|---|---|---|")
    for name, mib, s in deps:
        say(f"| {name} | {mib:.1f} MiB | {s:.3f} s |")
    say()
    anon = smaps.pop("(anonymous)")
    ground_smaps.pop("(anonymous)")
    total = sum(smaps.values())
    say(f"The flying agent's resident memory by origin (/proc/PID/smaps): {total:.0f} MiB = "
        f"{total - anon:.0f} MiB file-backed (shared libraries and code: clean pages, shared "
        f"with any other process mapping them) + {anon:.0f} MiB anonymous (Python heap, "
        "allocators, stacks); MiB: "
        + ", ".join(f"{k} {v:.1f}" for k, v in list(smaps.items())[:10]) + "; on the ground: "
        + ", ".join(f"{k} {v:.1f}" for k, v in list(ground_smaps.items())[:6]) + ".")  # fmt: skip
    say()
    say(f"Threads of the flying agent: {sum(names.values())} ("
        + ", ".join(f"{k} {v}" for k, v in names.items()) + ").")  # fmt: skip
    if errors:
        say()
        say(f"Warnings and errors the flying agent logged: {len(errors)}; first: "
            f"{errors[0].get('msg')}")  # fmt: skip
    warm = [s.total_s for s in starts if s.kind == "warm"]
    cpu = [w["cpu"] for p, w in windows if p == "monitoring"]
    say()
    say(f"RESULT warm_start_s={statistics.median(warm):.2f} cold_start_s="
        f"{statistics.median([s.total_s for s in starts if s.kind == 'cold']):.2f} "
        f"steady_cpu={100 * statistics.median(cpu):.2f}% rss_mib={windows[-1][1]['rss_mib']:.0f} "
        f"(targets: warm <= 2 s, CPU <= 3%); {time.monotonic() - wall0:.0f} s")  # fmt: skip
    if args.append:
        title = (f"\n## One agent on a companion computer (`python benchmarks/agent_cost.py"
                 f"{''.join(' ' + a for a in sys.argv[1:] if a != '--append')}`, "
                 f"{time.strftime('%Y-%m-%d')})\n\n")  # fmt: skip
        bench = REPO / "BENCHMARKS.md"  # newest first: before the first section
        text = bench.read_text()
        at = text.find("\n## ") + 1 or len(text)
        bench.write_text(text[:at] + title.lstrip("\n") + "\n".join(report) + "\n\n" + text[at:])


if __name__ == "__main__":
    main()
