"""The two mode tables (sitl_mock's and swarmctl.vehicle's) are written independently, on
purpose: the mock must not trust the code it tests. Both are checked here against the
autopilots' own numbers, as published: ArduCopter ``mode.h`` (``Mode::Number``) and PX4
``px4_custom_mode.h`` (``PX4_CUSTOM_MAIN_MODE_*``, ``PX4_CUSTOM_SUB_MODE_AUTO_*``).
The PX4 packing is also what real PX4 SITL sent in tests/sitl (Hold: 50593792)."""

from __future__ import annotations

import pytest

from sitl_mock import modes as mock
from swarmctl.vehicle.autopilots import ardupilot, px4

# ArduCopter mode.h, Mode::Number
ARDUCOPTER = {
    "STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5,
    "RTL": 6, "CIRCLE": 7, "LAND": 9, "DRIFT": 11, "SPORT": 13, "FLIP": 14,
    "AUTOTUNE": 15, "POSHOLD": 16, "BRAKE": 17, "THROW": 18, "AVOID_ADSB": 19,
    "GUIDED_NOGPS": 20, "SMART_RTL": 21, "FLOWHOLD": 22, "FOLLOW": 23, "ZIGZAG": 24,
    "SYSTEMID": 25, "AUTOROTATE": 26, "AUTO_RTL": 27, "TURTLE": 28,
}  # fmt: skip
# px4_custom_mode.h
PX4_MAIN = {
    "MANUAL": 1, "ALTCTL": 2, "POSCTL": 3, "AUTO": 4, "ACRO": 5, "OFFBOARD": 6,
    "STABILIZED": 7, "RATTITUDE": 8, "SIMPLE": 9, "TERMINATION": 10,
}  # fmt: skip
PX4_AUTO = {
    "READY": 1, "TAKEOFF": 2, "LOITER": 3, "MISSION": 4, "RTL": 5, "LAND": 6,
    "FOLLOW_TARGET": 8, "PRECLAND": 9, "VTOL_TAKEOFF": 10,
}  # fmt: skip


@pytest.mark.parametrize(
    ("table", "documented"),
    [
        (ardupilot.CopterMode, ARDUCOPTER),
        (mock.CopterMode, ARDUCOPTER),
        (px4.Px4Main, PX4_MAIN),
        (mock.Px4MainMode, PX4_MAIN),
        (px4.Px4Auto, PX4_AUTO),
        (mock.Px4SubMode, PX4_AUTO),
    ],
    ids=lambda v: f"{v.__module__}.{v.__name__}" if isinstance(v, type) else "documented",
)
def test_every_mode_number_is_the_autopilots(table, documented):
    named = {m.name: int(m) for m in table if m.name != "NONE"}
    assert named, table
    wrong = {k: (n, documented.get(k)) for k, n in named.items() if documented.get(k) != n}
    assert not wrong, f"{table.__module__}.{table.__name__}: (ours, documented) {wrong}"


@pytest.mark.parametrize(
    ("main", "sub"), [("AUTO", "LOITER"), ("AUTO", "LAND"), ("OFFBOARD", None)]
)
def test_px4_packing_agrees_and_is_px4s(main, sub):
    want = (PX4_AUTO.get(sub, 0) << 24) | (PX4_MAIN[main] << 16)
    assert px4.px4_custom_mode(px4.Px4Main[main], px4.Px4Auto[sub] if sub else 0) == want
    mock_sub = mock.Px4SubMode[sub] if sub else mock.Px4SubMode.NONE
    assert mock.px4_custom_mode(mock.Px4MainMode[main], mock_sub) == want
    if (main, sub) == ("AUTO", "LOITER"):
        assert want == 50593792  # what real PX4 SITL's Hold heartbeat carried


def test_the_requests_name_the_modes_the_mock_flies_as_asked():
    """What the link asks for (each profile's ``requests``) decodes, in the mock's own
    table, to the behaviour wanted: the two tables agree where they meet."""
    copter = {mock.CopterMode(n).name for n in ardupilot.PROFILE.requests.values()}
    assert copter == {"GUIDED", "BRAKE", "LAND", "RTL"}
    asked = set()
    for n in px4.PROFILE.requests.values():
        main, sub = mock.Px4MainMode((n >> 16) & 0xFF), (n >> 24) & 0xFF
        asked.add(main.name + (f".{mock.Px4SubMode(sub).name}" if sub else ""))
    assert asked == {"OFFBOARD", "AUTO.LOITER", "AUTO.LAND", "AUTO.RTL"}
