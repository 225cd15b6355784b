"""The demo's mission, judged from what the ground station sees: take off, form, relocate,
split toward a second site, merge back, return and land (or, in coverage mode: take off,
form the square lattice, monitor, land). Every phase is judged from the drones' own
states as the station observes them.
"""

from __future__ import annotations

import asyncio
import math
import textwrap
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from swarmctl.config import Config
from swarmctl.gcs.observe import SwarmView, format_view
from swarmctl.gcs.station import CommandFailed, GroundStation
from swarmctl.gossip.messages import Action
from swarmctl.recording.format import Recorder

POLL_S = 0.5


@dataclass
class PhaseResult:
    name: str
    ok: bool
    detail: str
    seconds: float = 0.0


@dataclass
class DemoResult:
    phases: list[PhaseResult] = field(default_factory=list)
    edr: float = math.nan
    delivered_edr: float = math.nan
    sim_edr: float = math.nan  # coverage mode: the simulator's on the same config and seed
    sim_duration_s: float = math.nan  # ... over the recording's window, as analyze draws events
    drones: int = 0
    out: str = ""
    files: dict[str, str] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return bool(self.phases) and all(p.ok for p in self.phases)

    def failed(self) -> list[str]:
        return [p.name for p in self.phases if not p.ok]

    def to_dict(self) -> dict[str, object]:
        return {
            "phases": [{"name": p.name, "ok": p.ok, "detail": p.detail} for p in self.phases],
            "edr": _finite_or_none(self.edr),
            "delivered_edr": _finite_or_none(self.delivered_edr),
            "sim_edr": _finite_or_none(self.sim_edr),
            "sim_duration_s": _finite_or_none(self.sim_duration_s),
            "drones": self.drones,
            "out": self.out,
            "files": self.files,
            "seconds": {p.name: round(p.seconds, 1) for p in self.phases},
        }


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None  # JSON has no NaN


class Mission:
    def __init__(
        self,
        station: GroundStation,
        config: Config,
        say: Callable[[str], None],
        recorder: Callable[[], Recorder] | None = None,
    ):
        """``recorder`` opens the flight's recording (``record``); None: nothing recorded."""
        self.station, self.config, self.say = station, config, say
        self.result = DemoResult()
        self._open_recorder, self._recorder = recorder, None
        self.recording_since = math.nan  # monotonic
        self.after_phase: Callable[[str], None] = lambda name: None  # e.g. the map's picture

    def record(self) -> None:
        if self._open_recorder is not None and self._recorder is None:
            self._recorder, self.recording_since = self._open_recorder(), time.monotonic()

    def stop_recording(self) -> None:
        if self._recorder is not None:
            self._recorder.close()

    async def until(self, what: Callable[[SwarmView], bool], timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if what(self.station.view()):
                return True
            await asyncio.sleep(POLL_S)
        return what(self.station.view())

    async def phase(self, name: str, run: Callable[[], object]) -> bool:
        start = time.monotonic()
        try:
            ok, detail = await run()
        except CommandFailed as err:
            ok, detail = False, str(err)
        result = PhaseResult(name, ok, detail, time.monotonic() - start)
        self.result.phases.append(result)
        self.say(f"{name:<10} {'ok  ' if ok else 'FAIL'} {detail} ({result.seconds:.0f} s)")
        if ok:
            self.after_phase(name)
        if not ok:  # what the station saw when it gave up: the operator's first question
            self.say(textwrap.indent(format_view(self.station.view()), "    "))
        return ok


def spacing(view: SwarmView, channel: int) -> float:
    """Median nearest-neighbour distance between a network's members (NaN below two)."""
    net = view.network(channel)
    members = set(net.members) if net is not None else set()
    pos = np.array([(d.x, d.y) for d in view.drones if d.id in members])
    if len(pos) < 2:
        return math.nan
    d = np.linalg.norm(pos[:, None] - pos[None], axis=2)
    np.fill_diagonal(d, np.inf)
    return float(np.median(d.min(axis=1)))


def formed(view: SwarmView, channel: int, rho: float, count: int | None = None) -> bool:
    net = view.network(channel)
    if net is None or not net.connected or (count is not None and len(net.members) != count):
        return False
    gap = spacing(view, channel)
    return math.isnan(gap) or abs(gap - rho) <= 0.2 * rho


FLYING = {"monitoring", "joining"}


async def takeoff(mission: Mission, drones: int) -> tuple[bool, str]:
    """Every drone heard, then a takeoff for all, until every one flies in its network."""
    st = mission.station
    heard = await mission.until(lambda v: len(v.drones) == drones, 60)
    if not heard:
        return False, f"only {len(st.view().drones)} of {drones} drones heard"
    out = await st.broadcast(Action.TAKEOFF, None)
    ok = out.ok and await mission.until(
        lambda v: sum(d.phase in FLYING for d in v.drones) == drones, 90
    )
    return ok, f"{sum(d.phase in FLYING for d in st.view().drones)}/{drones} flying"


async def land(mission: Mission, drones: int) -> tuple[bool, str]:
    st = mission.station
    out = await st.broadcast(Action.RTL, None)
    ok = out.ok and await mission.until(
        lambda v: all(d.phase == "on_ground" for d in v.drones) and len(v.drones) == drones,
        150,
    )
    return ok, f"{sum(d.phase == 'on_ground' for d in st.view().drones)}/{drones} landed"


async def fly(mission: Mission, drones: int, dwell_s: float) -> None:
    """The scripted mission; stops at the first phase that fails (then everyone lands)."""
    st, cfg = mission.station, mission.config
    rho, box = cfg.vf.rho_m, cfg.field_box()

    async def form():
        ok = await mission.until(lambda v: formed(v, 0, rho, drones), 90)
        await asyncio.sleep(dwell_s)
        ok = ok and formed(st.view(), 0, rho)
        net = st.view().network(0)
        return ok, f"channel 0: {len(net.members) if net else 0} drones, lattice at rho {rho:g} m"

    async def relocate():
        view = st.view()
        net = view.network(0)
        root = next(d for d in view.drones if d.id == net.root)
        target = (root.cx - 40.0, root.cy)
        out = await st.relocate(0, target)

        def arrived(v: SwarmView) -> bool:
            n = v.network(0)
            r = next((d for d in v.drones if n is not None and d.id == n.root), None)
            return r is not None and math.dist((r.cx, r.cy), target) < 1.0 and n.connected

        ok = out.ok and await mission.until(arrived, 120)
        await asyncio.sleep(dwell_s)
        moved = st.view().network(0)
        shift = moved.centroid[0] - net.centroid[0] if moved else math.nan
        # the members must have followed: the centroid moves west too (by how much also
        # depends on how settled the lattice was; the root moves exactly 40 m)
        ok = ok and moved is not None and moved.connected and shift <= -13.0
        way = "west" if shift < 0 else "east"
        return ok, f"root {net.root} centre 40 m west; network centroid {abs(shift):.0f} m {way}"

    site: dict[str, object] = {}

    async def split():
        net = st.view().network(0)
        area = (min(net.centroid[0] + 170.0, box.x_max - 60.0), net.centroid[1])
        count = max(1, drones // 3)
        out = await st.split(0, area, count)
        new = int(out.channel)
        site.update(channel=new, area=area, count=count)
        ok = await mission.until(
            lambda v: (
                (n := v.network(new)) is not None
                and len(n.members) == count
                and math.dist(n.centroid, area) < rho
                and n.connected
                and (m := v.network(0)) is not None
                and m.connected
            ),
            150,
        )
        await asyncio.sleep(dwell_s)
        return ok, f"channel {new}: {count} drones at ({area[0]:.0f}, {area[1]:.0f})"

    async def merge():
        new = int(site["channel"])
        out = await st.merge(new, 0)
        ok = out.ok and await mission.until(
            lambda v: v.network(new) is None and formed(v, 0, rho, drones), 150
        )
        await asyncio.sleep(dwell_s)
        view = st.view()
        net, left = view.network(0), view.network(new)
        return ok, (
            f"channel {new} merged into 0: {len(net.members) if net else 0} of {drones}"
            f" in one network, spacing {spacing(view, 0):.0f} m (rho {rho:g})"
            + (f", {len(left.members)} still on channel {new}" if left else "")
        )

    for name, step in [
        ("takeoff", lambda: takeoff(mission, drones)),
        ("form", form),
        ("relocate", relocate),
        ("split", split),
        ("merge", merge),
    ]:
        if not await mission.phase(name, step):
            break
    await mission.phase("rtl+land", lambda: land(mission, drones))


async def fly_coverage(mission: Mission, drones: int, window_s: float) -> None:
    """Coverage mode (SPEC 11): take off, then record ``window_s`` seconds of monitoring
    from the moment every drone flies (the net forming included, as in the simulator),
    judge the lattice formed and still formed at the end, and land."""
    st, cfg = mission.station, mission.config
    rho = cfg.coverage_spacing()

    async def form():
        mission.record()
        ok = await mission.until(lambda v: formed(v, 0, rho, drones), window_s)
        took = time.monotonic() - mission.recording_since
        if not ok:
            return False, f"channel 0: no square lattice at rho {rho:g} m within {took:.0f} s"
        return True, f"channel 0: square lattice at rho {rho:g} m after {took:.0f} s"

    async def monitor():
        left = mission.recording_since + window_s - time.monotonic()
        await asyncio.sleep(max(0.0, left))
        mission.stop_recording()
        view = st.view()
        net = view.network(0)
        ok = formed(view, 0, rho, drones)
        size = len(net.members) if net else 0
        return ok, f"{window_s:g} s recorded; {size} drones, spacing {spacing(view, 0):.0f} m"

    for name, step in [
        ("takeoff", lambda: takeoff(mission, drones)),
        ("form", form),
        ("monitor", monitor),
    ]:
        if not await mission.phase(name, step):
            break
    mission.stop_recording()
    await mission.phase("rtl+land", lambda: land(mission, drones))
