"""Neighbour graph, connectivity, BFS leaf set, split / merge selection, root election.

Neighbours (SPEC section 3) are alive nodes of the same key (virtual-force channel; the
simulator folds its independent worlds into the key as well) within R_comm of each other,
on actual drone positions; the search itself (a cell list, linear in rows and pairs)
lives in ``core.neighbours`` and is re-exported here.
"""

from __future__ import annotations

from collections import deque
from typing import NamedTuple

import numpy as np
from numba import njit

from swarmctl.core.neighbours import _lower_bound, neighbour_csr  # callers import it here


@njit(cache=True)
def component_labels(ptr: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Connected-component label of every row of a symmetric CSR graph (BFS order)."""
    n = ptr.size - 1
    label = np.full(n, -1, dtype=np.int64)
    queue = np.empty(n, dtype=np.int64)
    current = 0
    for s in range(n):
        if label[s] >= 0:
            continue
        label[s] = current
        head = 0
        tail = 1
        queue[0] = s
        while head < tail:
            u = queue[head]
            head += 1
            for k in range(ptr[u], ptr[u + 1]):
                v = idx[k]
                if label[v] < 0:
                    label[v] = current
                    queue[tail] = v
                    tail += 1
        current += 1
    return label


@njit(cache=True)
def _distinct(values: np.ndarray) -> np.ndarray:
    """Sorted distinct values; a bitmap instead of a sort when they are small and dense."""
    if values.size == 0 or values.min() < 0 or values.max() > 4 * values.size + 1024:
        return np.unique(values)
    seen = np.zeros(values.max() + 1, dtype=np.bool_)
    for v in values:
        seen[v] = True
    return np.flatnonzero(seen)


@njit(cache=True)
def keys_connected(labels: np.ndarray, key: np.ndarray, alive: np.ndarray):
    """For each distinct key of the alive rows: does it form a single component?

    Returns (keys, connected) with keys sorted ascending.
    """
    live_keys = _distinct(key[alive])
    first = np.full(live_keys.size, -1, dtype=np.int64)
    ok = np.ones(live_keys.size, dtype=np.bool_)
    for i in range(key.size):
        if not alive[i]:
            continue
        r = _lower_bound(live_keys, key[i])
        if first[r] < 0:
            first[r] = labels[i]
        elif first[r] != labels[i]:
            ok[r] = False
    return live_keys, ok


def bfs_leaf_set(root_row: int, ptr: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Rows reached from ``root_row`` by BFS that discovered no child (the paper's LNS).

    BFS visits neighbours in CSR order (by id), so the tree, hence the set, is
    deterministic. The root itself is excluded: it is never a split candidate.
    """
    n = ptr.size - 1
    seen = np.zeros(n, dtype=bool)
    has_child = np.zeros(n, dtype=bool)
    seen[root_row] = True
    leaves = []
    queue = deque([root_row])
    while queue:
        u = queue.popleft()
        for v in idx[ptr[u] : ptr[u + 1]]:
            if not seen[v]:
                seen[v] = True
                has_child[u] = True
                queue.append(int(v))
        if not has_child[u] and u != root_row:
            leaves.append(u)
    return np.array(sorted(leaves), dtype=np.int64)


class Refused(ValueError):
    """A split or merge that cannot be carried out; nothing was changed."""


class SplitPlan(NamedTuple):
    """Outcome of split selection: the new root (its id is the new channel) and members."""

    new_root: int
    members: tuple[int, ...]  # ids, new root first, nearest to the area first


def plan_split(
    ids: np.ndarray,
    pos: np.ndarray,
    centre: np.ndarray,
    channel: np.ndarray,
    is_root: np.ndarray,
    alive: np.ndarray,
    split_channel: int,
    area: tuple[float, float],
    n_select: int,
    r_comm: float,
) -> SplitPlan:
    """Algorithm 1 as SPEC section 7 states it, on the observed state of one channel.

    Leaves of the BFS tree from the root, nearest centre to ``area`` first (ties to the
    lower id); the nearest becomes the new root; then the next leaves; then, if the leaves
    run out, the remaining monitors nearest to the area. The old root is never taken.
    """
    members = np.flatnonzero(alive & (channel == split_channel))
    roots = members[is_root[members]]
    if members.size == 0:
        raise Refused(f"channel {split_channel} has no live members")
    if roots.size != 1:
        raise Refused(f"channel {split_channel} has {roots.size} roots, need exactly 1")
    if n_select < 1:
        raise Refused(f"split count must be at least 1, got {n_select}")
    n_monitors = members.size - 1
    if n_select > n_monitors - 1:
        raise Refused(
            f"channel {split_channel} has {n_monitors} monitors: taking {n_select} would leave "
            f"fewer than 1 (at most {max(n_monitors - 1, 0)} can go)"
        )
    order = np.argsort(ids[members], kind="stable")
    members = members[order]
    sub_key = np.zeros(members.size, dtype=np.int64)
    sub_alive = np.ones(members.size, dtype=bool)
    ptr, idx = neighbour_csr(pos[members], sub_key, sub_alive, ids[members], r_comm, members.size)
    root_local = int(np.flatnonzero(is_root[members])[0])
    leaves = bfs_leaf_set(root_local, ptr, idx)
    dist = np.hypot(centre[members, 0] - area[0], centre[members, 1] - area[1])

    def nearest_first(local_rows: np.ndarray) -> list[int]:
        return sorted(local_rows.tolist(), key=lambda r: (dist[r], ids[members[r]]))

    chosen = nearest_first(leaves)[:n_select]
    if len(chosen) < n_select:
        rest = np.setdiff1d(np.arange(members.size), np.array([*chosen, root_local]))
        chosen += nearest_first(rest)[: n_select - len(chosen)]
    chosen_ids = tuple(int(ids[members[r]]) for r in chosen)
    return SplitPlan(new_root=chosen_ids[0], members=chosen_ids)


def apply_split(
    ids: np.ndarray, channel: np.ndarray, is_root: np.ndarray, plan: SplitPlan
) -> tuple[np.ndarray, np.ndarray]:
    """New (channel, is_root) arrays after a split: members take the new root's id."""
    chosen = np.isin(ids, plan.members)
    channel = np.where(chosen, plan.new_root, channel)
    is_root = is_root.copy()
    is_root[ids == plan.new_root] = True
    return channel, is_root


def merge_channels(
    channel: np.ndarray, is_root: np.ndarray, alive: np.ndarray, src: int, dst: int
) -> tuple[np.ndarray, np.ndarray]:
    """Merge (SPEC section 7): every member of ``src``, its root included, joins ``dst``
    as a monitor; the network re-forms around dst's root. Returns new arrays."""
    if src == dst:
        raise Refused(f"cannot merge channel {src} into itself")
    moving = channel == src
    if not (alive & moving).any():
        raise Refused(f"channel {src} has no live members")
    if not (alive & (channel == dst) & is_root).any():
        raise Refused(f"channel {dst} has no live root")
    return np.where(moving, dst, channel), is_root & ~moving


def elect_root(ids: np.ndarray, cohesion: np.ndarray, candidates: np.ndarray) -> int:
    """Deterministic root election (SPEC section 6): highest C, ties to the lowest id.

    Every member that sees the same candidates and values picks the same node.
    """
    rows = np.flatnonzero(candidates)
    if rows.size == 0:
        raise ValueError("no candidate for root election")
    best = min(rows.tolist(), key=lambda r: (-cohesion[r], ids[r]))
    return int(ids[best])
