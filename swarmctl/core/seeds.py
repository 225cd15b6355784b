"""One seed's random streams: every run of a seed draws the same numbers, alone or batched."""

from __future__ import annotations

import numpy as np


def seed_streams(seed: int) -> tuple[np.random.Generator, np.random.Generator, np.random.Generator]:
    """(deployment, events, motion) generators of one seed, independent of each other, so
    that every algorithm of one seed faces the same deployment and events."""
    deploy, events, motion = np.random.SeedSequence(seed).spawn(3)
    return (
        np.random.default_rng(deploy),
        np.random.default_rng(events),
        np.random.default_rng(motion),
    )
