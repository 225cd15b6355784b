"""Neighbour search, connectivity, BFS leaf set, split/merge selection, root election."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarmctl.core.network import (
    Refused,
    apply_split,
    bfs_leaf_set,
    component_labels,
    elect_root,
    keys_connected,
    merge_channels,
    neighbour_csr,
    plan_split,
)


def brute_force(pos, key, alive, ids, radius, n_rows):
    """Every pair compared: same key, both alive, within ``radius``; lists in id order."""
    pos, key, alive = np.asarray(pos), np.asarray(key), np.asarray(alive, dtype=bool)
    d2 = np.sum((pos[:n_rows, None, :] - pos[None, :, :]) ** 2, axis=2)
    near = (d2 <= radius * radius) & (key[:n_rows, None] == key[None, :])
    near &= alive[:n_rows, None] & alive[None, :]
    near[np.arange(n_rows), np.arange(n_rows)] = False
    return [sorted(np.flatnonzero(row).tolist(), key=lambda j: ids[j]) for row in near]


@settings(max_examples=80, deadline=None)
@given(st.integers(0, 60), st.integers(1, 4), st.integers(0, 2**32 - 1), st.floats(10, 400))
def test_neighbour_csr_matches_brute_force(n, n_keys, seed, radius):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-600, 900, (n, 2))
    pos[: n // 4] = np.round(pos[: n // 4] / 50) * 50  # points on cell borders and duplicates
    key = rng.integers(0, n_keys, n) * 7 - 3  # negative keys too
    alive = rng.random(n) > 0.15
    ids = rng.permutation(n) + 100
    n_rows = int(rng.integers(0, n + 1))
    ptr, idx = neighbour_csr(pos, key, alive, ids, radius, n_rows)
    got = [idx[ptr[i] : ptr[i + 1]].tolist() for i in range(n_rows)]
    assert got == brute_force(pos, key, alive, ids, radius, n_rows)


def test_neighbour_csr_rejects_bad_radius_and_ignores_absent_rows():
    args = (np.zeros(3, np.int64), np.ones(3, bool), np.arange(3))
    with pytest.raises(ValueError, match="radius"):
        neighbour_csr(np.zeros((3, 2)), *args, 0.0, 3)
    # a NaN or absurdly far position is no neighbour and does not break the others
    for bad in (np.nan, 1e22, np.inf):
        pos = np.array([[0.0, 0.0], [bad, 1.0], [50.0, 0.0]])
        ptr, idx = neighbour_csr(pos, *args, 100.0, 3)
        assert [idx[ptr[i] : ptr[i + 1]].tolist() for i in range(3)] == [[2], [], [0]]
    far = np.array([[0.0, 0.0], [1e9 * 200, 0.0], [-1e9 * 200, 0.0]])  # beyond 2^20 cells
    ptr, idx = neighbour_csr(far, *args, 200.0, 3)
    assert idx.size == 0


def test_dense_neighbour_lists_are_sorted_by_id_too():
    rng = np.random.default_rng(5)
    n = 300
    pos = rng.uniform(0, 50, (n, 2))  # everybody hears everybody
    ids = rng.permutation(n)
    ptr, idx = neighbour_csr(pos, np.zeros(n, np.int64), np.ones(n, bool), ids, 200.0, n)
    assert (np.diff(ptr) == n - 1).all()
    for i in range(n):
        assert (np.diff(ids[idx[ptr[i] : ptr[i + 1]]]) > 0).all()


def test_lists_sorted_by_id_whether_ids_follow_the_rows_or_not():
    """Two paths give id order: ids increasing with the row within each key (the
    simulator's worlds, no sort at all) and shuffled ids (the rows are sorted by id)."""
    rng = np.random.default_rng(11)
    n_worlds, n = 3, 400
    pos = rng.uniform(0, 2500, (n_worlds * n, 2))
    world = np.repeat(np.arange(n_worlds), n)
    key = world * n + rng.integers(0, 2, n_worlds * n)  # two channels per world
    alive = rng.random(n_worlds * n) > 0.05
    tiled = np.tile(np.arange(n), n_worlds)  # ids repeat across worlds, as in a batch
    shuffled = rng.permutation(n_worlds * n) + 7
    for ids in (tiled, shuffled, shuffled[::-1].copy()):
        ptr, idx = neighbour_csr(pos, key, alive, ids, 200.0, n_worlds * n)
        got = [idx[ptr[i] : ptr[i + 1]].tolist() for i in range(n_worlds * n)]
        assert got == brute_force(pos, key, alive, ids, 200.0, n_worlds * n)
    ptr_row, idx_row = neighbour_csr(pos, key, alive, shuffled, 200.0, n_worlds * n, False)
    assert (ptr_row == ptr).all()  # connectivity only: the same lists, in row order
    for i in range(n_worlds * n):
        assert idx_row[ptr[i] : ptr[i + 1]].tolist() == sorted(got[i])


def test_crowded_rows_overflow_the_first_pair_buffer():
    rng = np.random.default_rng(3)
    n = 120
    pos = rng.uniform(0, 30, (n, 2))  # every pair within range: n (n - 1) / 2 pairs
    ptr, idx = neighbour_csr(pos, np.zeros(n, np.int64), np.ones(n, bool), np.arange(n), 50.0, n)
    for i in range(n):
        assert idx[ptr[i] : ptr[i + 1]].tolist() == [j for j in range(n) if j != i]


def line_graph(n, spacing=150.0):
    pos = np.column_stack([np.arange(n) * spacing, np.zeros(n)])
    return neighbour_csr(pos, np.zeros(n, np.int64), np.ones(n, bool), np.arange(n), 200.0, n)


def test_components_and_connectivity_per_key():
    pos = np.array([[0.0, 0], [150, 0], [1000, 0], [0, 100], [5000, 0]])
    key = np.array([1, 1, 1, 2, 2])
    alive = np.array([True, True, True, True, False])  # the dead far node does not count
    ptr, idx = neighbour_csr(pos, key, alive, np.arange(5), 200.0, 5)
    keys, ok = keys_connected(component_labels(ptr, idx), key, alive)
    assert keys.tolist() == [1, 2] and ok.tolist() == [False, True]


def test_bfs_leaves_of_a_line_and_a_star():
    ptr, idx = line_graph(5)
    assert bfs_leaf_set(0, ptr, idx).tolist() == [4]
    assert bfs_leaf_set(2, ptr, idx).tolist() == [0, 4]
    star = np.array([[0.0, 0], [150, 0], [-150, 0], [0, 150], [0, -150]])
    ptr, idx = neighbour_csr(star, np.zeros(5, np.int64), np.ones(5, bool), np.arange(5), 160.0, 5)
    assert bfs_leaf_set(0, ptr, idx).tolist() == [1, 2, 3, 4]


@settings(max_examples=60, deadline=None)
@given(st.integers(2, 60), st.integers(0, 2**32 - 1))
def test_leaf_set_nodes_really_have_no_bfs_children(n, seed):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(0, 800, (n, 2))
    ptr, idx = neighbour_csr(pos, np.zeros(n, np.int64), np.ones(n, bool), np.arange(n), 200.0, n)
    root = int(rng.integers(0, n))
    leaves = set(bfs_leaf_set(root, ptr, idx).tolist())
    # rebuild the BFS tree independently and check: a leaf discovered nobody
    parent = {root: None}
    frontier = [root]
    while frontier:
        nxt = []
        for u in frontier:
            for v in idx[ptr[u] : ptr[u + 1]].tolist():
                if v not in parent:
                    parent[v] = u
                    nxt.append(v)
        frontier = nxt
    parents = {p for p in parent.values() if p is not None}
    assert leaves == {v for v in parent if v not in parents and v != root}


def split_fixture():
    """Root 0 in the middle of a plus: arms east (1, 2), west (3), north (4); 5 far away."""
    pos = np.array([[0.0, 0], [150, 0], [300, 0], [-150, 0], [0, 150], [0, 2000]])
    ids = np.array([0, 1, 2, 3, 4, 5])
    channel = np.zeros(6, np.int64)
    is_root = ids == 0
    alive = np.ones(6, bool)
    return ids, pos, pos.copy(), channel, is_root, alive


def test_split_takes_nearest_leaves_then_nearest_remaining_monitors():
    ids, pos, centre, channel, is_root, alive = split_fixture()
    # BFS from 0: children 1, 3, 4; 1 -> 2. Leaves: 2, 3, 4. Node 5 is unreachable.
    plan = plan_split(ids, pos, centre, channel, is_root, alive, 0, (400.0, 0.0), 2, 200.0)
    # distances to (400, 0): leaf 2 -> 100 m, leaf 4 -> 427 m, leaf 3 -> 550 m
    assert plan.new_root == 2 and plan.members == (2, 4)
    plan = plan_split(ids, pos, centre, channel, is_root, alive, 0, (400.0, 0.0), 4, 200.0)
    assert plan.members == (2, 4, 3, 1)  # leaves ran out: then monitor 1 (250 m) before 5


def test_split_refusals_name_the_reason_and_change_nothing():
    ids, pos, centre, channel, is_root, alive = split_fixture()
    before = (channel.copy(), is_root.copy())
    for count, reason in [(0, "at least 1"), (5, "fewer than 1"), (-2, "at least 1")]:
        with pytest.raises(Refused, match=reason):
            plan_split(ids, pos, centre, channel, is_root, alive, 0, (400.0, 0.0), count, 200.0)
    with pytest.raises(Refused, match="no live members"):
        plan_split(ids, pos, centre, channel, is_root, alive, 9, (400.0, 0.0), 1, 200.0)
    assert (channel == before[0]).all() and (is_root == before[1]).all()


def test_apply_split_and_merge_back():
    ids, pos, centre, channel, is_root, alive = split_fixture()
    plan = plan_split(ids, pos, centre, channel, is_root, alive, 0, (400.0, 0.0), 2, 200.0)
    channel2, root2 = apply_split(ids, channel, is_root, plan)
    assert channel2.tolist() == [0, 0, 2, 0, 2, 0] and root2.tolist() == [1, 0, 1, 0, 0, 0]
    channel3, root3 = merge_channels(channel2, root2, alive, src=2, dst=0)
    assert (channel3 == 0).all() and root3.tolist() == [True] + [False] * 5
    with pytest.raises(Refused, match="into itself"):
        merge_channels(channel2, root2, alive, 0, 0)
    with pytest.raises(Refused, match="no live root"):
        merge_channels(channel2, root2 & (ids != 0), alive, 2, 0)


def test_root_election_is_highest_cohesion_then_lowest_id():
    ids = np.array([7, 3, 9, 4])
    cohesion = np.array([10.0, 12.0, 12.0, 1.0])
    assert elect_root(ids, cohesion, np.ones(4, bool)) == 3
    assert elect_root(ids, cohesion, np.array([True, False, True, True])) == 9
    with pytest.raises(ValueError):
        elect_root(ids, cohesion, np.zeros(4, bool))
