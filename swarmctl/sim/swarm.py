"""Batched swarm state: S independent worlds of N nodes, flattened world-major.

Row ``w * N + i`` is node id ``i`` of world ``w``. Worlds never interact: the neighbour
key folds the world into the channel. Ground-station operations (relocate, split, merge)
act on one world through the same core functions the GCS uses on observed state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from swarmctl.core.network import Refused, SplitPlan, apply_split, merge_channels, plan_split
from swarmctl.core.params import FieldBox


@njit(cache=True)
def _root_view(key, live_root, centre, target, gather_left, gather_bound):
    n = key.size
    root_of = np.full(n, -1, dtype=np.int64)  # keys are world * N + channel < n
    for r in range(n):
        if live_root[r]:
            root_of[key[r]] = r
    rc = np.full((n, 2), np.nan)
    rt = np.full((n, 2), np.nan)
    bound = np.full(n, np.nan)
    for i in range(n):
        r = root_of[key[i]]
        if r >= 0:
            rc[i, 0] = centre[r, 0]
            rc[i, 1] = centre[r, 1]
            rt[i, 0] = target[r, 0]
            rt[i, 1] = target[r, 1]
            away = (target[r, 0] - centre[r, 0]) ** 2 + (target[r, 1] - centre[r, 1]) ** 2
            if gather_left[r] > 0.0 or away > 0.0:  # False for a NaN target
                bound[i] = gather_bound
    return rc, rt, bound


@dataclass(frozen=True)
class Gathering:
    """When a root pulls its network in with the strong cohesion bound: all the way to a
    relocation target (a merge's approach included), and ``after_split_s`` after a split
    (both roots). Otherwise members monitor at eta_s (docs/tuning.md)."""

    bound: float = math.nan  # eta_s_gather (NaN: always eta_s)
    after_split_s: float = 0.0


@dataclass
class Swarm:
    n_worlds: int
    n_nodes: int
    ids: np.ndarray  # (S*N,) int64, local node id
    pos: np.ndarray  # (S*N, 2)
    centre: np.ndarray  # (S*N, 2)
    channel: np.ndarray  # (S*N,) int64, id of the root of the node's network
    is_root: np.ndarray  # (S*N,) bool
    alive: np.ndarray  # (S*N,) bool
    target: np.ndarray  # (S*N, 2) relocation target of roots, NaN: none
    fence: FieldBox  # geofence; relocation targets must keep circles inside it
    fence_margin: float  # R_circle
    gathering: Gathering = field(default_factory=Gathering)
    gather_left: np.ndarray = field(default_factory=lambda: np.zeros(0))  # s, per root row
    merging: dict[tuple[int, int], int] = field(default_factory=dict)  # (world, src): dst
    merge_by_approach: bool = False  # see ``merge``: the VF stepper turns it on

    def __post_init__(self) -> None:
        if self.gather_left.shape != self.ids.shape:
            self.gather_left = np.zeros(self.ids.shape[0])

    @classmethod
    def deploy(
        cls,
        initial_pos: np.ndarray,
        root_id: int,
        fence: FieldBox,
        fence_margin: float,
        gathering: Gathering | None = None,
    ) -> Swarm:
        """(S, N, 2) initial positions; every node on channel ``root_id``, centre = position."""
        n_worlds, n_nodes, _ = initial_pos.shape
        rows = n_worlds * n_nodes
        ids = np.tile(np.arange(n_nodes, dtype=np.int64), n_worlds)
        pos = initial_pos.reshape(rows, 2).astype(np.float64)
        return cls(
            n_worlds=n_worlds,
            n_nodes=n_nodes,
            ids=ids,
            pos=pos.copy(),
            centre=pos.copy(),
            channel=np.full(rows, root_id, dtype=np.int64),
            is_root=ids == root_id,
            alive=np.ones(rows, dtype=bool),
            target=np.full((rows, 2), np.nan),
            fence=fence,
            fence_margin=fence_margin,
            gathering=gathering or Gathering(),
        )

    @property
    def world(self) -> np.ndarray:
        return np.repeat(np.arange(self.n_worlds), self.n_nodes)

    def key(self) -> np.ndarray:
        """Neighbour key: same world and same channel."""
        return self.world * self.n_nodes + self.channel

    def root_view(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Each row's root centre, root relocation target and cohesion bound, as its
        beacon announces them (NaN where the channel has no live root or the root no
        target; the bound NaN while the root does not gather: eta_s)."""
        return _root_view(
            self.key(), self.is_root & self.alive, self.centre, self.target,
            self.gather_left, self.gathering.bound,
        )  # fmt: skip

    def tick(self, dt: float) -> None:
        """One period passed: the roots' gathering after a split counts down."""
        np.maximum(self.gather_left - dt, 0.0, out=self.gather_left)

    def rows_of(self, world: int) -> slice:
        """The rows of one world; a slice, so indexing with it gives writable views."""
        return slice(world * self.n_nodes, (world + 1) * self.n_nodes)

    # ground-station operations ------------------------------------------------------
    def relocate(self, world: int, channel: int, point: tuple[float, float]) -> None:
        """Give the root of ``channel`` a relocation target; members follow.

        A target whose circle would not fit inside the geofence is refused: clipping it
        silently would park the network somewhere the operator did not ask for.
        """
        self._check_inside(point)
        rows = self.rows_of(world)
        hit = self.is_root[rows] & (self.channel[rows] == channel) & self.alive[rows]
        if not hit.any():
            raise Refused(f"channel {channel} has no live root")
        targets = self.target[rows]  # a view: rows is a slice
        targets[hit] = point
        self.merging.pop((world, channel), None)  # the operator sent it elsewhere

    def split(
        self, world: int, channel: int, area: tuple[float, float], count: int, r_comm: float
    ) -> SplitPlan:
        """Algorithm 1 on one world; all-or-nothing (a refusal raises, nothing changes)."""
        self._check_inside(area)
        rows = self.rows_of(world)
        plan = plan_split(
            self.ids[rows],
            self.pos[rows],
            self.centre[rows],
            self.channel[rows],
            self.is_root[rows],
            self.alive[rows],
            channel,
            area,
            count,
            r_comm,
        )
        self.channel[rows], self.is_root[rows] = apply_split(
            self.ids[rows], self.channel[rows], self.is_root[rows], plan
        )
        targets = self.target[rows]
        targets[self.ids[rows] == plan.new_root] = area
        left = self.gather_left[rows]  # both roots gather their networks for a while
        left[np.isin(self.ids[rows], (channel, plan.new_root))] = self.gathering.after_split_s
        self._call_off(world, channel)  # a split network is not merging any more
        return plan

    def merge(self, world: int, src: int, dst: int) -> None:
        """Merge ``src`` into ``dst`` (SPEC section 7) as two moves: ``src``'s root first
        relocates toward ``dst``'s root, carrying its network as one (a relocation keeps
        it connected), and the channels join once the two networks are within rho of
        each other (``settle_merges``), so the members never trail a far root's gradient.
        A refusal raises and changes nothing. A network without a live root joins at
        once, and so does every one when ``merge_by_approach`` is off (coverage mode:
        its members take free sites wherever they arrive, they follow no gradient)."""
        rows = self.rows_of(world)
        merge_channels(self.channel[rows], self.is_root[rows], self.alive[rows], src, dst)
        rooted = (self.is_root[rows] & (self.channel[rows] == src) & self.alive[rows]).any()
        if not (self.merge_by_approach and rooted):
            self._join(world, src, dst)
            return
        self.merging[(world, src)] = dst
        self._approach(world, src, dst)

    def settle_merges(self, join_m: float) -> None:
        """Before a step: each merging network heads for its destination's root, and
        joins it once one of its drones is within ``join_m`` of one of the other's. A
        network whose root is gone joins at once (nothing carries it any more); a merge
        whose destination has no live root left is called off (its root stops)."""
        # imported here, not at the top: `swarmctl agent` imports this module (through
        # swarmctl.cli) and never merges, and scipy costs it 0.3 s and 22 MiB at start
        from scipy.spatial import cKDTree

        for (world, src), dst in list(self.merging.items()):
            rows = self.rows_of(world)
            live, channel, pos = self.alive[rows], self.channel[rows], self.pos[rows]
            here, there = pos[live & (channel == src)], pos[live & (channel == dst)]
            if here.size == 0 or not self._has_root(world, dst):
                self._call_off(world, src)
            elif not self._has_root(world, src) or (
                cKDTree(there).query(here)[0].min() <= join_m
            ):
                self._call_off(world, src)
                self._join(world, src, dst)
            else:
                self._approach(world, src, dst)

    def _has_root(self, world: int, channel: int) -> bool:
        rows = self.rows_of(world)
        return bool((self.is_root[rows] & self.alive[rows] & (self.channel[rows] == channel)).any())

    def _call_off(self, world: int, src: int) -> None:
        """Forget a pending merge; its root, if any, stops where it is."""
        if self.merging.pop((world, src), None) is None:
            return
        rows = self.rows_of(world)
        targets = self.target[rows]
        targets[self.is_root[rows] & (self.channel[rows] == src)] = np.nan

    def _approach(self, world: int, src: int, dst: int) -> None:
        rows = self.rows_of(world)
        live_root = self.is_root[rows] & self.alive[rows]
        goal = live_root & (self.channel[rows] == dst)
        if goal.any():  # toward where the destination's root is now
            targets = self.target[rows]
            targets[live_root & (self.channel[rows] == src)] = self.centre[rows][goal][0]

    def _join(self, world: int, src: int, dst: int) -> None:
        rows = self.rows_of(world)
        self.channel[rows], self.is_root[rows] = merge_channels(
            self.channel[rows], self.is_root[rows], self.alive[rows], src, dst
        )
        targets = self.target[rows]
        targets[~self.is_root[rows]] = np.nan
        for key, into in self.merging.items():  # a merge into src now goes into dst
            if key[0] == world and into == src:
                self.merging[key] = dst

    def _check_inside(self, point: tuple[float, float]) -> None:
        x, y = point
        f, m = self.fence, self.fence_margin
        if not (f.x_min + m <= x <= f.x_max - m and f.y_min + m <= y <= f.y_max - m):
            raise Refused(
                f"target ({x:g}, {y:g}) is outside the geofence (circles need {m:g} m inside)"
            )
