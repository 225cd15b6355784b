"""Faults in flight: a live mock fleet of N drones hit by one fault after another.

    python benchmarks/faults.py [--count 30] [--seed 0] [--quick] [--json PATH]

A ``LocalFleet`` (configs/live.yaml, ``agent.auto_takeoff``, a 10 m layer, homes centred
on the field) with every agent on its own Zenoh session seen through a ``FaultyTransport``
takes off and forms; then, in turn (victims from ``--seed``):

  1. gossip loses 30% of what each drone receives (``GossipFaults.loss``) for a while;
  2. 20% of the agents crash (``LocalFleet.kill``, no hold);
  3. the root crashes;
  4. the Zenoh router is killed and, some seconds later, started on the same endpoint;
  5. the ground station's recorder (a real ``swarmctl gcs record --append``) is
     SIGKILLed and restarted;
  6. a vehicle link is cut (sitl_mock ``kill``) and restored (``revive``);
  7. a drone's battery drops to 10% (sitl_mock ``battery_failure``);
  8. a wall through the formation that no gossip crosses (``faulty.wall``) cuts the fleet
     in two for a while; lifted, the halves must become one network again.

During each, the ground station (``GroundStation`` on the fleet's un-faulted observer)
relocates the main network, holds and resumes one drone and sends ``resume`` to every
drone. Each fault's row: time until the lattice formed again among the live, in-network
drones (the integration test's criterion, held for a few seconds), roots per channel (the
agents' own view and the ground station's), vehicles outside the geofence (mock truth),
setpoints above S_max (mock counters), the commands' outcomes and how often each agent
ran each command id. Prints a markdown table and writes every figure to ``--json``.
``--quick``: every fault short (about 2 minutes in all), to check the script.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import random
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from _host import machine

PACKAGES = ("eclipse-zenoh", "pymavlink", "msgspec")
REPO = Path(__file__).resolve().parents[1]
HERE = REPO / "benchmarks"
CONFIG = REPO / "configs" / "live.yaml"
# numba probes "import coverage" when it loads: with this folder on sys.path it would find
# benchmarks/coverage.py. Load it with the folder off the path, then put the folder back
# (last) for the _faults_* helpers.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != HERE]
import numba.misc.coverage_support  # noqa: E402, F401

sys.path.append(str(HERE))

from _faults_cmds import Ledger, Operator, tally  # noqa: E402
from _faults_record import RecorderProcess, compare  # noqa: E402
from _faults_watch import Watch, Window, roots_series, window_figures  # noqa: E402

from swarmctl.agent.phases import Phase  # noqa: E402
from swarmctl.config import Config, load_config  # noqa: E402
from swarmctl.demo.local_fleet import LocalFleet  # noqa: E402
from swarmctl.gcs.station import GroundStation  # noqa: E402
from swarmctl.gossip.faulty import GossipFaults, middle_gap, wall  # noqa: E402
from swarmctl.recording.format import Recorder, header_for  # noqa: E402


@dataclass(frozen=True)
class Timing:
    form_s: float  # deadline to take off and form
    loss_s: float  # the 30% loss phase
    router_down_s: float
    recorder_down_s: float
    link_cut_s: float
    recover_s: float  # deadline to re-form after each fault
    hold_s: float  # formed this long counts as re-formed
    held_s: float  # the commanded hold of one drone
    observe_s: float  # each fault's aftermath is watched at least this long
    partition_s: float = 15.0  # the wall cutting the fleet in two


FULL = Timing(180, 60, 6, 4, 10, 90, 5, 4, 30)
QUICK = Timing(180, 15, 3, 2, 5, 30, 3, 2, 5, partition_s=8)
LOSS = 0.30
KILL_SHARE = 0.20
SHIFT_M = 15.0  # each fault's relocation, alternately east and west


def plan(seed: int, count: int) -> dict[str, list[int]]:
    """The victims of a seed: the crashed 20% (never drone 0, the first root) and an order
    in which later faults pick one drone (the first that is then live, monitoring, not a
    root, not taken): the same seed, the same schedule and victims."""
    rng = random.Random(seed)
    others = list(range(1, count))
    killed = sorted(rng.sample(others, max(1, round(KILL_SHARE * count))))
    order = [i for i in others if i not in killed]
    rng.shuffle(order)
    return {"kill": killed, "order": order}


class Campaign:
    def __init__(self, fleet: LocalFleet, config: Config, timing: Timing,
                 victims: dict[str, list[int]], workdir: Path) -> None:  # fmt: skip
        self.fleet, self.config, self.timing, self.victims = fleet, config, timing, victims
        self.started = time.monotonic()
        self.watch = Watch(fleet, config, self.started)
        self.ledger = LEDGER
        assert fleet.observer is not None and fleet.faults is not None
        self.ledger.wrap_node(fleet.observer)
        self.station = GroundStation(fleet.observer, config)
        self.faults: GossipFaults = fleet.faults
        self.windows: list[Window] = []
        self.commands: dict[str, list[dict[str, object]]] = {}
        self.setpoints: dict[str, dict[str, object]] = {}
        self.workdir = workdir
        assert config.fleet is not None
        self.recorder = RecorderProcess(REPO, CONFIG, config.fleet.key_file, fleet.count,
                                        fleet.endpoint, workdir / "gcs.jsonl",
                                        workdir / "gcs.log")  # fmt: skip
        self.reference: Recorder | None = None
        self.killed_wall = math.nan
        self.outages: list[tuple[float, float]] = []  # wall time the router was down

    # --- helpers -------------------------------------------------------------------------
    def agent(self, i: int):
        return self.fleet.agents[i]

    def pick(self, taken: set[int]) -> int | None:
        live = {a.node_id for a in self.watch.live()}
        for i in self.victims["order"]:
            a = self.agent(i)
            if i in live and i not in taken and a.phase is Phase.MONITORING and not (
                a.leaving or a.membership.is_root
            ):
                return i
        return None

    async def counters(self, reset: bool) -> list[tuple[int, float]]:
        """(setpoints received, fastest horizontal setpoint) per vehicle; ``reset``: the
        fastest is zeroed after reading, so each window has its own."""
        mock = self.fleet.mock
        assert mock is not None

        def read() -> list[tuple[int, float]]:
            out = []
            for v in mock.server.fleet.vehicles:
                out.append((v.ap.counters.setpoints, v.ap.counters.max_setpoint_speed_h))
                if reset:
                    v.ap.counters.max_setpoint_speed_h = 0.0
            return out

        return await asyncio.to_thread(mock.call, read)

    # --- the campaign --------------------------------------------------------------------
    async def run(self) -> None:
        self.watch.start()
        ref_path = self.workdir / "reference.jsonl"
        self.reference = Recorder.open_with(ref_path, header_for(self.config, CONFIG, time.time()))
        self.reference.attach(self.fleet.observer)
        await self.recorder.start()
        await self.window("formation", "take-off and formation", None, self.form)
        faults = [
            ("loss", f"gossip loses {LOSS:.0%} for {self.timing.loss_s:g} s", self.loss),
            ("kill", "crash of " + ", ".join(map(str, self.victims["kill"])), self.kill_some),
            ("root", "crash of the root", self.kill_root),
            ("router", f"router down {self.timing.router_down_s:g} s", self.router),
            ("recorder", f"gcs record SIGKILLed, {self.timing.recorder_down_s:g} s down",
             self.restart_recorder),
            ("link", f"vehicle link cut {self.timing.link_cut_s:g} s", self.cut_link),
            ("battery", "battery drops to 10%", self.battery),
            ("partition", f"fleet cut in two for {self.timing.partition_s:g} s",
             self.partition),
        ]
        for n, (name, what, inject) in enumerate(faults):
            await self.window(name, what, SHIFT_M if n % 2 == 0 else -SHIFT_M, inject)

    async def window(self, name: str, what: str, shift_m: float | None, inject) -> None:
        """One fault: inject it while the operator commands, then wait to re-form."""
        T = self.timing
        w = Window(name, what, self.watch.now(), reform_deadline_s=T.recover_s)
        self.windows.append(w)
        print(f"[{w.start:6.1f} s] {name}: {what}", flush=True)
        sp0 = await self.counters(reset=True)
        lost0 = self.faults.counters["lost"]
        ops = Operator(self.station, self.ledger, self.started)
        task, taken = None, set(self.victims["kill"])
        if name in ("link", "battery"):  # one drone, chosen before the operator's
            w.extra["victim"] = self.pick(taken)
            taken.add(w.extra["victim"])
        if shift_m is not None:
            hold = self.pick(taken)
            w.extra["held"] = hold
            task = asyncio.create_task(self._commands(ops, hold, shift_m))
        try:
            await inject(w)
        finally:
            if math.isnan(w.lifted):
                w.lifted = self.watch.now()
            if task is not None:
                await asyncio.gather(task, return_exceptions=True)
        left = w.lifted + T.recover_s + T.hold_s - self.watch.now()
        await self.watch.until(lambda: self.watch.formed_since(w.lifted, T.hold_s) is not None,
                               max(left, 0.0))  # fmt: skip
        formed = self.watch.formed_since(w.lifted, T.hold_s)
        w.reformed_after_s = None if formed is None else formed - w.lifted
        await asyncio.sleep(max(0.0, w.lifted + T.observe_s - self.watch.now()))
        w.end = self.watch.now()
        sp1 = await self.counters(reset=False)
        net_all = self._in_network_throughout(w)
        rates = [(sp1[i][0] - sp0[i][0]) / (w.end - w.start) for i in net_all]
        s_max = self.config.uav.speed_m_s
        self.setpoints[name] = {
            "max_setpoint_m_s": max(s for _, s in sp1),
            "over_s_max": [i for i, (_, s) in enumerate(sp1) if s > s_max + 1e-6],
            "setpoints_hz_min": min(rates, default=math.nan),
            "vehicles_rated": len(rates),
        }
        w.extra["lost"] = self.faults.counters["lost"] - lost0
        self.commands[name] = ops.log
        took = "not re-formed" if w.reformed_after_s is None else f"{w.reformed_after_s:.1f} s"
        print(f"         lifted at {w.lifted:.1f} s, re-formed: {took}; commands "
              f"{tally(ops.log)}; {w.extra}", flush=True)  # fmt: skip

    def _in_network_throughout(self, w: Window) -> list[int]:
        mine = [s for s in self.watch.samples if w.start <= s.t < w.end]
        if not mine:
            return []
        common = set(mine[0].in_network)
        for s in mine[1:]:
            common &= set(s.in_network)
        return sorted(common)

    async def _commands(self, ops: Operator, hold: int | None, shift_m: float) -> None:
        await asyncio.sleep(1.0)  # the fault is on
        try:
            await ops.during(hold, shift_m, self.timing.held_s)
        except TimeoutError:
            ops.log.append({"op": "sequence", "outcome": "timed out", "reason": "90 s"})
        if hold is not None:
            await ops.make_fly(self.agent(hold), 30.0)

    # --- the faults ----------------------------------------------------------------------
    async def form(self, w: Window) -> None:
        T, n = self.timing, self.fleet.count
        took = await self.watch.until(
            lambda: len([a for a in self.watch.live() if a.phase is Phase.MONITORING]) == n,
            T.form_s,
        )
        w.extra["all_monitoring_s"] = took

    async def loss(self, w: Window) -> None:
        self.faults.loss = LOSS
        try:
            await asyncio.sleep(self.timing.loss_s)
        finally:
            self.faults.loss = 0.0

    async def kill_some(self, w: Window) -> None:
        await asyncio.gather(*(self.fleet.kill(i) for i in self.victims["kill"]))
        w.extra["victims"] = self.victims["kill"]

    async def kill_root(self, w: Window) -> None:
        roots = sorted(a.node_id for a in self.watch.live() if a.membership.is_root)
        if not roots:
            w.extra["victim"] = None
            return
        await self.fleet.kill(roots[0])
        w.lifted = self.watch.now()
        w.extra["victim"] = roots[0]
        w.extra["one_agreed_root_after_s"] = await self.watch.until(
            self.agreed, self.config.agent.root_timeout_s + 15
        )

    def agreed(self) -> bool:
        """One root, followed by every monitoring drone."""
        live = self.watch.live()
        net = [a for a in live if a.phase is Phase.MONITORING]
        roots = {a.node_id for a in live if a.membership.is_root}
        return len(roots) == 1 and {a.membership.root_id for a in net} == roots

    async def router(self, w: Window) -> None:
        stopped = time.time()
        await self.fleet.stop_router()
        try:
            await asyncio.sleep(self.timing.router_down_s)
        finally:
            await self.fleet.start_router()
        w.lifted = self.watch.now()
        observer = self.fleet.observer
        assert observer is not None
        w.extra["gcs_hears_all_again_s"] = await self.watch.until(
            lambda: {a.node_id for a in self.watch.live()} <= observer.alive, 30
        )
        self.outages.append((stopped, time.time()))

    async def restart_recorder(self, w: Window) -> None:
        self.killed_wall = self.recorder.kill()
        await asyncio.sleep(self.timing.recorder_down_s)
        await self.recorder.start()
        w.lifted = self.watch.now()

    def victim_on_the_mock(self, w: Window):
        """The window's victim, its agent and the mock fleet; None if no victim was left."""
        mock, victim = self.fleet.mock, w.extra["victim"]
        assert mock is not None
        return (mock, victim, self.agent(victim)) if isinstance(victim, int) else None

    async def cut_link(self, w: Window) -> None:
        if (found := self.victim_on_the_mock(w)) is None:
            return
        mock, victim, agent = found
        await asyncio.to_thread(mock.call, mock.server.faults.kill, victim)
        try:
            w.extra["link_lost_after_s"] = await self.watch.until(
                lambda: agent.phase is Phase.LINK_LOST, 10
            )
            await asyncio.sleep(self.timing.link_cut_s)
        finally:
            await asyncio.to_thread(mock.call, mock.server.faults.revive, victim)
        w.lifted = self.watch.now()
        w.extra["monitoring_again_s"] = await self.watch.until(
            lambda: agent.phase is Phase.MONITORING, 30
        )

    async def battery(self, w: Window) -> None:
        if (found := self.victim_on_the_mock(w)) is None:
            return
        mock, victim, agent = found
        await asyncio.to_thread(mock.call, mock.server.faults.battery_failure, victim, 10.0)
        w.extra["returning_after_s"] = await self.watch.until(
            lambda: agent.phase is Phase.RETURNING, self.config.agent.leave_announce_s + 15
        )
        w.lifted = self.watch.now()

    async def partition(self, w: Window) -> None:
        """A wall through the formation that no message crosses (``faulty.wall``): the
        half without the root elects its own, both fly on; lifted, they must heal."""
        centres = {a.node_id: a.centre for a in self.watch.live() if a.centre is not None}
        x0 = middle_gap([c[0] for c in centres.values()])
        w.roots_from_lift = True  # two roots while cut are the fault, not a failure
        self.faults.cut = wall(x0, centres)
        try:
            def halves() -> bool:
                return sum(a.membership.is_root for a in self.watch.live()) >= 2

            w.extra["second_root_after_s"] = await self.watch.until(
                halves, self.timing.partition_s
            )
            await asyncio.sleep(max(0.0, w.start + self.timing.partition_s - self.watch.now()))
        finally:
            self.faults.cut = None
        w.lifted = self.watch.now()
        w.extra["one_agreed_root_after_s"] = await self.watch.until(self.agreed, 30)

    # --- results -------------------------------------------------------------------------
    async def finish(self) -> dict[str, object]:
        """Close the recorders and gather every figure."""
        await self.watch.stop()
        reference_end = time.time()
        if self.reference is not None:
            self.reference.close()
        rc = self.recorder.stop()
        recording: dict[str, object] = {"recorder_exit": rc}
        if not math.isnan(self.killed_wall):
            recording |= compare(self.recorder.out, self.workdir / "reference.jsonl",
                                 self.killed_wall, reference_end, self.outages)  # fmt: skip
        bound = self.config.agent.root_timeout_s + 2.0
        rows = []
        for w in self.windows:
            ids = {str(e["id"]) for e in self.commands.get(w.name, []) if e.get("id")}
            rows.append({
                **asdict(w),
                **window_figures(w, self.watch.samples, bound),
                **self.setpoints.get(w.name, {}),
                "commands": tally(self.commands.get(w.name, [])),
                "command_log": self.commands.get(w.name, []),
                "runs": self.ledger.figures(ids),
            })  # fmt: skip
        return {
            "rows": rows,
            "recording": recording,
            "gossip_faults": dict(self.faults.counters),
            "runs_all": self.ledger.figures(),
            "roots_series": roots_series(self.watch.samples),
            "duration_s": self.watch.now(),
        }


LEDGER = Ledger()  # LocalFleet's prepare wraps the agents before the campaign exists


async def campaign(args: argparse.Namespace, timing: Timing) -> dict[str, object]:
    config = load_config(CONFIG).with_overrides(
        {"agent.auto_takeoff": True, "agent.altitude_m": 10, "agent.layer_step_m": 2,
         "fleet.size": args.count}
    )  # fmt: skip
    victims = plan(args.seed, args.count)
    with tempfile.TemporaryDirectory(prefix="swarmctl-faults-") as tmp:
        workdir = Path(tmp) if args.keep is None else args.keep
        workdir.mkdir(parents=True, exist_ok=True)
        if any(workdir.iterdir()):
            raise SystemExit(f"--keep {workdir}: not empty")
        fleet = LocalFleet(config, args.count, centred=True, faults=GossipFaults(),
                           seed=args.seed, prepare=LEDGER.wrap_agent)  # fmt: skip
        async with fleet:
            run = Campaign(fleet, fleet.config, timing, victims, workdir)
            try:
                await run.run()
            finally:
                with contextlib.suppress(Exception):
                    run.recorder.stop()
            out = await run.finish()
    return {"victims": victims, "timing": asdict(timing), "count": args.count,
            "seed": args.seed, **out}  # fmt: skip


def commit() -> str:
    with contextlib.suppress(OSError, subprocess.SubprocessError):
        git = ["git", "-C", str(REPO)]
        head = subprocess.run([*git, "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, timeout=10).stdout.strip()  # fmt: skip
        dirty = subprocess.run([*git, "status", "--porcelain", "--",
                                "swarmctl", "sitl_mock", "benchmarks"], capture_output=True,
                               text=True, timeout=10).stdout.strip()  # fmt: skip
        return head + (" (with uncommitted changes)" if dirty else "")
    return "unknown"


def main() -> None:
    from _faults_report import table, whole_run

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=30, help="drones (default 30)")
    ap.add_argument("--seed", type=int, default=0, help="the victims and the losses")
    ap.add_argument("--quick", action="store_true", help="every fault short (~2 min)")
    ap.add_argument("--json", type=Path, default=Path(tempfile.gettempdir()) / "faults.json",
                    help="where every figure goes (default: %(default)s)")  # fmt: skip
    ap.add_argument("--keep", type=Path, default=None, metavar="DIR",
                    help="keep the recordings and the recorder's log in DIR (new or empty)")
    args = ap.parse_args()
    if args.count < 6:
        sys.exit("--count: at least 6 drones (a fifth of them crash, others are victims)")
    timing = QUICK if args.quick else FULL
    print(f"machine: {machine(PACKAGES)}")
    print(f"date: {time.strftime('%Y-%m-%d %H:%M')}, code: {commit()}, command: python "
          f"benchmarks/faults.py {' '.join(sys.argv[1:])}", flush=True)  # fmt: skip
    result = asyncio.run(campaign(args, timing))
    result["machine"], result["commit"] = machine(PACKAGES), commit()
    args.json.write_text(json.dumps(result, indent=1, default=str))
    print()
    print(table(result))
    print()
    print(whole_run(result))
    print(f"\nall figures: {args.json}")


if __name__ == "__main__":
    main()
