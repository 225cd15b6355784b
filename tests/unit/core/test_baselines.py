"""Random walks and VirFID."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from swarmctl.core.baselines import (
    correlated_walk_step,
    random_walk_step,
    virfid_forces,
    virfid_step,
)
from swarmctl.core.network import neighbour_csr
from swarmctl.core.params import FieldBox

BOX = FieldBox(0.0, 0.0, 1500.0, 1500.0)


def test_random_walk_moves_exactly_one_step_along_the_new_heading():
    pos = np.array([[700.0, 700.0], [100.0, 900.0]])
    heading = np.array([0.0, math.pi / 2])
    np.testing.assert_allclose(
        random_walk_step(pos, heading, 15.0, BOX), [[715.0, 700.0], [100.0, 915.0]]
    )


def test_walks_reflect_at_the_boundary():
    pos = np.array([[1495.0, 700.0], [700.0, 5.0]])
    nxt, heading = correlated_walk_step(pos, np.array([0.0, -math.pi / 2]), np.zeros(2), 15.0, BOX)
    np.testing.assert_allclose(nxt, [[1490.0, 700.0], [700.0, 10.0]])
    np.testing.assert_allclose(heading, [math.pi, math.pi / 2])  # mirrored headings


@settings(max_examples=50)
@given(
    arrays(np.float64, (30, 2), elements=st.floats(0, 1500)),
    arrays(np.float64, 30, elements=st.floats(0, 2 * math.pi)),
)
def test_walkers_stay_in_the_field_and_never_exceed_one_step(pos, heading):
    nxt = random_walk_step(pos, heading, 15.0, BOX)
    assert (nxt >= 0).all() and (nxt <= 1500).all()
    assert (np.linalg.norm(nxt - pos, axis=1) <= 15.0 + 1e-9).all()


def test_correlated_walk_keeps_its_heading_without_turns():
    pos = np.array([[100.0, 100.0]])
    heading = np.array([0.3])
    for _ in range(20):
        pos, heading = correlated_walk_step(pos, heading, np.zeros(1), 15.0, BOX)
    np.testing.assert_allclose(pos[0], [100 + 300 * math.cos(0.3), 100 + 300 * math.sin(0.3)])


@settings(max_examples=50, deadline=None)
@given(st.integers(2, 40), st.integers(0, 2**32 - 1), st.booleans())
def test_virfid_is_antisymmetric_and_bounded(n, seed, damped):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(600, 900, (n, 2))
    ids = np.arange(n)
    ptr, idx = neighbour_csr(pos, np.zeros(n, np.int64), np.ones(n, bool), ids, 200.0, n)
    force, stiffness = virfid_forces(pos, ids, ptr, idx, 173.2, 0.005, 5.0)
    assert np.allclose(force.sum(axis=0), 0.0, atol=1e-6 * (1 + np.abs(force).sum()))
    nxt = virfid_step(pos, force, stiffness, 15.0, 1.0, BOX, damped)
    assert (np.linalg.norm(nxt - pos, axis=1) <= 15.0 + 1e-9).all()
