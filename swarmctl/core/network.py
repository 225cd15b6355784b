"""Neighbour graph, connectivity, BFS leaf set, split / merge selection, root election.

Neighbours (SPEC section 3) are alive nodes of the same key (virtual-force channel; the
simulator folds its independent worlds into the key as well) within R_comm of each other,
on actual drone positions. The search is a cell list: rows sorted by (key, cell) code
once (numpy's sort), then swept with three monotone cursors, one per cell column, so
the cost is one sort plus O(n + candidate pairs) whatever the fleet size (plus sorting
each neighbour list by id).
"""

from __future__ import annotations

import math
from collections import deque
from typing import NamedTuple

import numpy as np
from numba import njit

_SPAN = 1 << 21  # cells per axis and keys representable in one int64 code


@njit(cache=True)
def _lower_bound(a: np.ndarray, x: int) -> int:
    """First index of sorted ``a`` whose value is >= x (numba's searchsorted is slower)."""
    lo = 0
    hi = a.size
    while lo < hi:
        mid = (lo + hi) >> 1
        if a[mid] < x:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(cache=True)
def _sort_by_id(idx: np.ndarray, lo: int, hi: int, ids: np.ndarray) -> None:
    """Sort idx[lo:hi] by ids: insertion sort for the usual handful of neighbours, a full
    sort for the dense lists of a crowded deployment."""
    if hi - lo > 24:
        seg = idx[lo:hi].copy()
        idx[lo:hi] = seg[np.argsort(ids[seg])]
        return
    for a in range(lo + 1, hi):
        v = idx[a]
        b = a - 1
        while b >= lo and ids[idx[b]] > ids[v]:
            idx[b + 1] = idx[b]
            b -= 1
        idx[b + 1] = v


@njit(cache=True)
def _cell_codes(pos: np.ndarray, key: np.ndarray, alive: np.ndarray, radius: float):
    """One int64 per row, ordered by (key, cell column, cell row); -1 for absent rows.

    Cells are ``radius`` wide, so every neighbour of a row lies in the 3 x 3 cells around
    it; the three cells of one column are consecutive codes. Dead rows, and rows whose
    position is not finite or absurdly far away (beyond 2^20 cells), are absent: they
    neither have nor are neighbours, so one stale record cannot break the search.
    """
    n = pos.shape[0]
    code = np.full(n, -1, dtype=np.int64)
    cx = np.zeros(n, dtype=np.int64)
    cy = np.zeros(n, dtype=np.int64)
    live = np.zeros(n, dtype=np.bool_)
    limit = float(1 << 20)
    for i in range(n):
        fx = pos[i, 0] / radius
        fy = pos[i, 1] / radius
        if alive[i] and abs(fx) < limit and abs(fy) < limit:  # False for NaN too
            live[i] = True
            cx[i] = math.floor(fx)
            cy[i] = math.floor(fy)
    if not live.any():
        return code
    rank = key
    if key.min() < 0 or key.max() >= _SPAN:  # fold arbitrary keys into dense ranks
        uniq = np.unique(key)
        if uniq.size >= _SPAN:
            raise ValueError("too many distinct neighbour keys")
        rank = np.empty(n, dtype=np.int64)
        for i in range(n):
            rank[i] = _lower_bound(uniq, key[i])
    cx_min = cx[live].min() - 1  # |cx| < 2^20, so shifted columns and rows fit in _SPAN
    cy_min = cy[live].min() - 1
    for i in range(n):
        if live[i]:
            code[i] = (rank[i] * _SPAN + cx[i] - cx_min) * _SPAN + cy[i] - cy_min
    return code


@njit(cache=True)
def _candidate_count(scode, order, n_rows):
    """How many candidate pairs the sweep will look at: an exact bound on the pairs, found
    with six monotone cursors (two per cell column) and no distance checks."""
    n = scode.size
    lo_c = np.zeros(3, dtype=np.int64)
    hi_c = np.zeros(3, dtype=np.int64)
    total = 0
    for s in range(n):
        if scode[s] < 0 or order[s] >= n_rows:
            continue
        for c in range(3):
            lo = scode[s] + (c - 1) * _SPAN - 1
            while lo_c[c] < n and scode[lo_c[c]] < lo:
                lo_c[c] += 1
            hi_c[c] = max(hi_c[c], lo_c[c])
            while hi_c[c] < n and scode[hi_c[c]] <= lo + 2:
                hi_c[c] += 1
            total += hi_c[c] - lo_c[c]
    return total


@njit(cache=True)
def _sweep(spos, scode, order, radius, n_rows, pair_i, pair_j):
    """Neighbour pairs (i, j) in code order, with three monotone cursors (one per cell
    column) over positions already permuted into code order, so candidates are read from
    contiguous memory; appends are branch-free. Returns the number of pairs, or -1 as
    soon as the buffers turn out too small (they must hold every candidate)."""
    n = scode.size
    r2 = radius * radius
    cursor = np.zeros(3, dtype=np.int64)
    limit = pair_i.size
    m = 0
    for s in range(n):
        i = order[s]
        if scode[s] < 0 or i >= n_rows:
            continue
        x = spos[s, 0]
        y = spos[s, 1]
        for c in range(3):
            lo = scode[s] + (c - 1) * _SPAN - 1
            q = cursor[c]
            while q < n and scode[q] < lo:
                q += 1
            cursor[c] = q
            hi = lo + 2
            while q < n and scode[q] <= hi:
                if m == limit:
                    return -1
                dx = x - spos[q, 0]
                dy = y - spos[q, 1]
                pair_i[m] = i
                pair_j[m] = order[q]
                m += (q != s) & (dx * dx + dy * dy <= r2)
                q += 1
    return m


@njit(cache=True)
def _csr_from_sorted(pos, scode, order, ids, radius, n_rows, by_id):
    """Neighbour pairs of the rows in code order, then CSR by row, each list by id."""
    n = scode.size
    spos = np.empty((n, 2))
    for s in range(n):
        spos[s, 0] = pos[order[s], 0]
        spos[s, 1] = pos[order[s], 1]
    # a guess that fits spread-out swarms; crowded ones get the exact bound and a rerun
    pair_i = np.empty(16 * max(n_rows, 4), dtype=np.int64)
    pair_j = np.empty(pair_i.size, dtype=np.int64)
    m = _sweep(spos, scode, order, radius, n_rows, pair_i, pair_j)
    if m < 0:
        capacity = _candidate_count(scode, order, n_rows)
        pair_i = np.empty(capacity, dtype=np.int64)
        pair_j = np.empty(capacity, dtype=np.int64)
        m = _sweep(spos, scode, order, radius, n_rows, pair_i, pair_j)
    ptr = np.zeros(n_rows + 1, dtype=np.int64)
    for k in range(m):
        ptr[pair_i[k] + 1] += 1
    for i in range(n_rows):
        ptr[i + 1] += ptr[i]
    fill = ptr[:-1].copy()
    idx = np.empty(m, dtype=np.int64)
    for k in range(m):
        i = pair_i[k]
        idx[fill[i]] = pair_j[k]
        fill[i] += 1
    if by_id:
        for i in range(n_rows):
            _sort_by_id(idx, ptr[i], ptr[i + 1], ids)
    return ptr, idx


def neighbour_csr(
    pos: np.ndarray,
    key: np.ndarray,
    alive: np.ndarray,
    ids: np.ndarray,
    radius: float,
    n_rows: int,
    by_id: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Neighbour lists of the first ``n_rows`` rows among all rows, as CSR (ptr, idx).

    j is a neighbour of i when i != j, both alive (and at a finite position),
    key[i] == key[j] and |p_i - p_j|^2 <= radius^2. Each list is sorted by ``ids`` so
    that force sums are taken in one fixed order by the simulator and by a single drone
    alike (ids must be unique among the rows that can be neighbours). ``by_id=False``
    skips that sort, for graphs used only for their connectivity.
    """
    if not 0.0 < radius < math.inf:
        raise ValueError(f"neighbour radius must be positive, got {radius}")
    if not 0 <= n_rows <= pos.shape[0]:
        raise ValueError(f"n_rows {n_rows} outside 0..{pos.shape[0]}")
    code = _cell_codes(pos, np.asarray(key, dtype=np.int64), alive, float(radius))
    order = np.argsort(code)  # numpy's sort is several times faster than numba's here
    return _csr_from_sorted(pos, code[order], order, ids, float(radius), n_rows, by_id)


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
