"""Fixtures of the sitl_mock tests (helpers live in mockharness.py)."""

from __future__ import annotations

import pytest
from mockharness import Harness

from sitl_mock.modes import Personality


@pytest.fixture(params=list(Personality), ids=[p.value for p in Personality])
def personality(request: pytest.FixtureRequest) -> Personality:
    return request.param


@pytest.fixture
def harness(personality: Personality) -> Harness:
    return Harness(personality)
