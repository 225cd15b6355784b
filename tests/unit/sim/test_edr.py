"""EDR on the paper's defaults: what the paper claims and what this implementation shows.

Comparisons are paired by seed (all algorithms of one seed see the same deployment and the
same events), and a claim holds when the 95% interval of the mean paired difference lies
above zero. Where the honest numbers disagree with the paper (VF vs VirFID on mobile
events) docs/paper.md reports them; no test is bent toward the claim.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from swarmctl.core.events import EventModel
from swarmctl.sim.runner import simulate

SEEDS = list(range(20))


@pytest.fixture(scope="module")
def edr(paper):
    out = {}
    for model in EventModel:
        for algorithm in ("vf", "virfid", "rw"):
            out[algorithm, model] = np.array(simulate(paper, algorithm, model, SEEDS).result.edr)
    return out


def clearly_better(a: np.ndarray, b: np.ndarray) -> bool:
    diff = a - b
    half = stats.t.ppf(0.975, len(diff) - 1) * diff.std(ddof=1) / np.sqrt(len(diff))
    return diff.mean() - half > 0


def test_static_events_vf_beats_virfid_beats_rw(edr):
    s = EventModel.STATIC
    assert clearly_better(edr["vf", s], edr["virfid", s])
    assert clearly_better(edr["virfid", s], edr["rw", s])


def test_mobile_events_both_formations_beat_rw(edr):
    m = EventModel.MOBILE
    assert clearly_better(edr["vf", m], edr["rw", m])
    assert clearly_better(edr["virfid", m], edr["rw", m])


def test_regional_events_favour_the_centre_dwellers(edr):
    # paper, Section V.4: with events concentrated in the centre RW and VirFID gain
    for algorithm in ("virfid", "rw"):
        assert clearly_better(
            edr[algorithm, EventModel.REGIONAL], edr[algorithm, EventModel.STATIC]
        )


def test_same_seed_twice_gives_identical_results(paper):
    a = simulate(paper, "vf", EventModel.MOBILE, [4, 9]).result
    b = simulate(paper, "vf", EventModel.MOBILE, [4, 9]).result
    assert a.edr == b.edr and a.connected_fraction == b.connected_fraction
