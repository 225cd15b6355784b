"""The SITL tests fly real autopilots when they are given (tests/sitl/autopilots.py);
without them they skip and say how to enable them, unless SWARMCTL_REQUIRE_SITL is set
(CI): then a missing autopilot fails them."""

from __future__ import annotations

import os

import pytest

from tests.sitl.autopilots import ARDUCOPTER_ENV, PX4_ENV, arducopter_binary, px4_root


def _given(found: object, how: str) -> object:
    if found is None:
        if os.environ.get("SWARMCTL_REQUIRE_SITL"):
            pytest.fail(f"{how}; SWARMCTL_REQUIRE_SITL is set: the real autopilots must fly")
        pytest.skip(how)
    return found


@pytest.fixture(scope="session")
def arducopter() -> object:
    return _given(arducopter_binary(), (
        f"real ArduCopter SITL not given: set {ARDUCOPTER_ENV}=/path/to/arducopter (with"
        " copter.parm beside it; .ci/run uses ../shared/sitl/arducopter)"
    ))  # fmt: skip


@pytest.fixture(scope="session")
def px4() -> object:
    return _given(px4_root(), (
        f"real PX4 SITL not given: set {PX4_ENV}=/path/to/px4-tree (bin/px4, etc/,"
        " commands.txt; .ci/run uses ../shared/px4)"
    ))  # fmt: skip
