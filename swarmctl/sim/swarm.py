"""Batched swarm state: S independent worlds of N nodes, flattened world-major.

Row ``w * N + i`` is node id ``i`` of world ``w``. Worlds never interact: the neighbour
key folds the world into the channel. Ground-station operations (relocate, split, merge)
act on one world through the same core functions the GCS uses on observed state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from swarmctl.core.network import Refused, SplitPlan, apply_split, merge_channels, plan_split
from swarmctl.core.params import FieldBox


@njit(cache=True)
def _root_view(key, live_root, centre, target):
    n = key.size
    root_of = np.full(n, -1, dtype=np.int64)  # keys are world * N + channel < n
    for r in range(n):
        if live_root[r]:
            root_of[key[r]] = r
    rc = np.full((n, 2), np.nan)
    rt = np.full((n, 2), np.nan)
    for i in range(n):
        r = root_of[key[i]]
        if r >= 0:
            rc[i, 0] = centre[r, 0]
            rc[i, 1] = centre[r, 1]
            rt[i, 0] = target[r, 0]
            rt[i, 1] = target[r, 1]
    return rc, rt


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

    @classmethod
    def deploy(
        cls, initial_pos: np.ndarray, root_id: int, fence: FieldBox, fence_margin: float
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
        )

    @property
    def world(self) -> np.ndarray:
        return np.repeat(np.arange(self.n_worlds), self.n_nodes)

    def key(self) -> np.ndarray:
        """Neighbour key: same world and same channel."""
        return self.world * self.n_nodes + self.channel

    def root_view(self) -> tuple[np.ndarray, np.ndarray]:
        """Each row's root centre and root relocation target, as its beacon announces them
        (NaN where the channel has no live root or the root no target)."""
        return _root_view(self.key(), self.is_root & self.alive, self.centre, self.target)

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
        return plan

    def merge(self, world: int, src: int, dst: int) -> None:
        rows = self.rows_of(world)
        self.channel[rows], self.is_root[rows] = merge_channels(
            self.channel[rows], self.is_root[rows], self.alive[rows], src, dst
        )
        targets = self.target[rows]
        targets[~self.is_root[rows]] = np.nan

    def _check_inside(self, point: tuple[float, float]) -> None:
        x, y = point
        f, m = self.fence, self.fence_margin
        if not (f.x_min + m <= x <= f.x_max - m and f.y_min + m <= y <= f.y_max - m):
            raise Refused(
                f"target ({x:g}, {y:g}) is outside the geofence (circles need {m:g} m inside)"
            )
