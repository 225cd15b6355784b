"""Registry of the personalities: one rules object per autopilot."""

from __future__ import annotations

from sitl_mock.ardupilot import ArduCopterRules
from sitl_mock.modes import Personality
from sitl_mock.personality import AutopilotRules
from sitl_mock.px4 import Px4Rules

RULES: dict[Personality, AutopilotRules] = {
    Personality.ARDUCOPTER: ArduCopterRules(),
    Personality.PX4: Px4Rules(),
}
