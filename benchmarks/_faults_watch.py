"""What the fault campaign watches every 0.5 s, and the figures of one fault's window.

Samples come from the agents themselves (phase, membership, centre, telemetry), from the
ground station's node (the states it hears) and from the mock's truth (where each vehicle
really is, what setpoints it received): each fault's row is computed from the samples of
its window only, so a fault is not blamed for what the one before it did.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from swarmctl.agent.phases import Phase
from swarmctl.config import Config
from swarmctl.demo.local_fleet import LocalFleet
from swarmctl.gcs.observe import connected
from swarmctl.geo import geodetic_to_enu
from swarmctl.gossip.messages import Role, in_network

SAMPLE_S = 0.5
SPACING_TOLERANCE = 0.15  # the integration test's: median centre spacing within 15% of rho


@dataclass
class Sample:
    t: float  # seconds since the campaign's start
    live: list[int]  # agents whose task runs
    in_network: list[int]  # live, monitoring, not leaving: what the lattice is made of
    formed: bool
    spacing_m: float  # median nearest-neighbour distance of the in-network centres
    agent_roots: dict[int, int]  # channel -> live agents that say they are its root
    gcs_roots: dict[int, int]  # channel -> in-network root states the ground station hears
    outside: list[int]  # vehicles (truth) outside the field box
    worst_out_m: float  # how far the farthest of them is outside (0: none)


def lattice(agents: list, rho: float, r_comm: float) -> tuple[bool, float]:
    """The formation criterion of tests/integration/test_agents.py on ``agents``: median
    nearest-neighbour distance of the circle centres within 15% of rho and the drones'
    positions connected within R_comm (fewer than two drones: not a lattice)."""
    agents = [a for a in agents if a.link.latest is not None]
    if len(agents) < 2:
        return False, math.nan
    centres = np.array([a.centre for a in agents], dtype=float)
    pos = np.array(
        [(a.link.latest.position.east_m, a.link.latest.position.north_m) for a in agents]
    )
    d, _ = cKDTree(centres).query(centres, k=2)
    spacing = float(np.median(d[:, 1]))
    return abs(spacing - rho) <= SPACING_TOLERANCE * rho and connected(pos, r_comm), spacing


class Watch:
    """Samples the fleet every ``SAMPLE_S`` until stopped."""

    def __init__(self, fleet: LocalFleet, config: Config, started: float) -> None:
        self.fleet, self.config, self.started = fleet, config, started
        self.samples: list[Sample] = []
        self.rho, self.r_comm = config.vf.rho_m, config.uav.comm_range_m
        assert config.fleet is not None
        self._origin = config.fleet.geo_origin
        self._task: asyncio.Task[None] | None = None

    def now(self) -> float:
        return time.monotonic() - self.started

    def live(self) -> list:
        f = self.fleet
        return [a for a, t in zip(f.agents, f.tasks, strict=True) if not t.done()]

    def in_network(self) -> list:
        return [a for a in self.live() if a.phase is Phase.MONITORING and not a.leaving]

    def start(self) -> None:
        self._task = asyncio.create_task(self._run(), name="fault watch")

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)

    async def _run(self) -> None:
        while True:
            self.samples.append(await self.sample())
            await asyncio.sleep(SAMPLE_S)

    async def sample(self) -> Sample:
        mock = self.fleet.mock
        assert mock is not None and self.fleet.observer is not None
        geo = await asyncio.to_thread(
            mock.call, lambda: [v.ap.geo for v in mock.server.fleet.vehicles]
        )
        box = self.config.field_box()
        outside, worst = [], 0.0
        for i, (lat, lon, alt) in enumerate(geo):
            p = geodetic_to_enu(lat, lon, alt, self._origin)
            out = max(box.x_min - p.east_m, p.east_m - box.x_max,
                      box.y_min - p.north_m, p.north_m - box.y_max)  # fmt: skip
            if out > 0:
                outside.append(i)
                worst = max(worst, out)
        live = self.live()
        net = [a for a in live if a.phase is Phase.MONITORING and not a.leaving]
        formed, spacing = lattice(net, self.rho, self.r_comm)
        agent_roots = Counter(a.membership.channel for a in live if a.membership.is_root)
        heard = self.fleet.observer.neighbours()
        gcs_roots = Counter(s.channel for s in heard if s.role is Role.ROOT and in_network(s))
        return Sample(
            self.now(), [a.node_id for a in live], [a.node_id for a in net], formed, spacing,
            dict(agent_roots), dict(gcs_roots), outside, worst,
        )  # fmt: skip

    async def until(self, what, timeout_s: float, step_s: float = 0.25) -> float | None:
        """Seconds until ``what()`` held; None when ``timeout_s`` passed first."""
        start = self.now()
        while not what():
            if self.now() - start > timeout_s:
                return None
            await asyncio.sleep(step_s)
        return self.now() - start

    def formed_since(self, after: float, hold_s: float) -> float | None:
        """Start of the first stretch after ``after`` in which every sample was formed,
        once it has lasted ``hold_s`` (None: not yet)."""
        run_from = None
        for s in self.samples:
            if s.t < after:
                continue
            if not s.formed:
                run_from = None
                continue
            run_from = s.t if run_from is None else run_from
            if s.t - run_from >= hold_s:
                return run_from
        return None


@dataclass
class Window:
    """One fault's stretch of the campaign, in seconds since its start."""

    name: str
    what: str
    start: float
    lifted: float = math.nan  # when the fault ended (or, for a crash, happened)
    end: float = math.nan
    reformed_after_s: float | None = None  # from ``lifted`` to the re-formed stretch
    reform_deadline_s: float = 0.0
    roots_from_lift: bool = False  # a partition: two roots until it is lifted are the fault
    extra: dict[str, object] = field(default_factory=dict)


def longest_multi_root(samples: list[Sample], end: float, view: str) -> tuple[float, int]:
    """The longest stretch (s) with two or more roots in one channel and the most roots
    seen in one channel, in ``view`` ("agent_roots" or "gcs_roots"). A stretch lasts from
    its first sample to the first sample without (or the window's end)."""
    longest, since, most = 0.0, None, 0
    for s in samples:
        roots = getattr(s, view)
        top = max(roots.values(), default=0)
        most = max(most, top)
        if top >= 2 and since is None:
            since = s.t
        elif top < 2 and since is not None:
            longest, since = max(longest, s.t - since), None
    if since is not None:
        longest = max(longest, end - since)
    return longest, most


def window_figures(w: Window, samples: list[Sample], bound_s: float) -> dict[str, object]:
    """The sampled figures of one window (see BENCHMARKS.md for what each means)."""
    mine = [s for s in samples if w.start <= s.t < w.end]
    during = [s for s in mine if s.t < w.lifted] or mine[:1]
    judged = [s for s in mine if s.t >= w.lifted] if w.roots_from_lift else mine
    agent_s, agent_most = longest_multi_root(judged, w.end, "agent_roots")
    gcs_s, gcs_most = longest_multi_root(judged, w.end, "gcs_roots")
    outside = sorted({i for s in mine for i in s.outside})
    return {
        "samples": len(mine),
        "formed_during_pct": 100.0 * sum(s.formed for s in during) / max(len(during), 1),
        "in_network_end": len(mine[-1].in_network) if mine else 0,
        "live_end": len(mine[-1].live) if mine else 0,
        "channels_max": max((len(s.agent_roots) for s in mine), default=0),
        "multi_root_agents_s": agent_s,
        "multi_root_agents_most": agent_most,
        "multi_root_gcs_s": gcs_s,
        "multi_root_gcs_most": gcs_most,
        "multi_root_bound_s": bound_s,
        "multi_root_within_bound": agent_s < bound_s and gcs_s < bound_s,
        "no_root_agents_s": _longest(mine, w.end, lambda s: not s.agent_roots),
        "outside_fence": outside,
        "outside_worst_m": max((s.worst_out_m for s in mine), default=0.0),
    }


def _longest(samples: list[Sample], end: float, bad) -> float:
    longest, since = 0.0, None
    for s in samples:
        if bad(s) and since is None:
            since = s.t
        elif not bad(s) and since is not None:
            longest, since = max(longest, s.t - since), None
    return max(longest, end - since) if since is not None else longest


def roots_series(samples: list[Sample]) -> list[list[object]]:
    """The roots per channel over time, compact for the JSON: [t, agents', gcs']."""
    return [[round(s.t, 2), s.agent_roots, s.gcs_roots] for s in samples]
