"""Messages: round trips, versions, and decoding that never raises on garbage."""

from __future__ import annotations

import math

import msgspec
import pytest
from hypothesis import given
from hypothesis import strategies as st

from swarmctl.gossip.messages import (
    Ack,
    Action,
    Command,
    Detection,
    Flag,
    NodeState,
    Role,
    RootBeacon,
    decode,
    encode,
    from_json,
    to_json,
)

STATE = NodeState(
    7,
    0,
    Role.MONITOR,
    1234.5,
    9,
    (10.0, -20.0),
    (12.0, -18.0),
    (1.5, 0.0),
    51.0,
    31.5,
    0.87,
    "guided",
    Flag.LOW_BATTERY | Flag.HOLDING,
)
SAMPLES = [
    STATE,
    RootBeacon(0, 0, 1234.0, 3, (700.0, 700.0), (1200.0, 700.0), 2),
    RootBeacon(5, 5, 1234.0, 3, (700.0, 700.0), None, 1),
    Command("a1b2", 7, Action.RELOCATE, 1234.0, point=(5.0, 6.0)),
    Command("a1b3", 7, Action.SET_CHANNEL, 1234.0, channel=7),
    Ack("a1b2", 7, False, "not the root"),
    Detection(7, 1234.2, (10.0, -20.0), (40.0, -60.0)),
]


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: type(m).__name__)
def test_binary_and_json_round_trips(msg):
    assert decode(encode(msg)) == msg
    assert from_json(to_json(msg)) == msg


def test_state_is_compact_and_tagged_with_its_version():
    data = encode(STATE)
    assert len(data) < 130
    assert to_json(STATE).startswith('["state.2",7,0,"monitor"')


def test_unknown_versions_kinds_and_bad_values_are_dropped():
    raw = msgspec.msgpack.decode(encode(STATE))
    assert decode(msgspec.msgpack.encode(["state.3", *raw[1:]])) is None  # newer version
    assert decode(msgspec.msgpack.encode(["state.1", *raw[1:-1]])) is None  # older version
    assert decode(msgspec.msgpack.encode(["telemetry.1", *raw[1:]])) is None
    assert decode(msgspec.msgpack.encode([*raw[:2], "zero", *raw[3:]])) is None  # bad type
    assert decode(msgspec.msgpack.encode([*raw[:1], -4, *raw[2:]])) is None  # negative id
    nan_pos = [*raw[:6], [math.nan, 0.0], *raw[7:]]
    assert decode(msgspec.msgpack.encode(nan_pos)) is None  # no information: dropped
    assert decode(b"") is None and decode(b"\xff\x00garbage") is None
    assert from_json("{not json") is None


@given(st.binary(max_size=300))
def test_random_bytes_never_raise(data):
    assert decode(data) is None or decode(data) is not None  # just must not raise


msgpack_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**40), 2**40)
    | st.floats()
    | st.text(max_size=12)
    | st.binary(max_size=12),
    lambda inner: st.lists(inner, max_size=14) | st.dictionaries(st.text(max_size=6), inner),
    max_leaves=30,
)


@given(
    st.sampled_from(["state.1", "state.2", "beacon.1", "cmd.1", "ack.1", "detect.1", "x"]),
    st.lists(msgpack_values, max_size=14),
)
def test_well_formed_msgpack_with_wrong_contents_never_raises(tag, fields):
    decode(msgspec.msgpack.encode([tag, *fields]))


def test_a_beacon_carries_its_lattice_time_and_a_non_finite_one_is_dropped():
    b = RootBeacon(0, 0, 1234.0, 3, (700.0, 700.0), None, 1, lattice_t0=1200.0)
    assert decode(encode(b)) == b
    assert decode(encode(RootBeacon(0, 0, 1234.0, 3, (700.0, 700.0), None, 1))).lattice_t0 is None
    for bad in (math.nan, math.inf, -math.inf, 1235.0):  # the last: begun after it was sent
        assert decode(encode(msgspec.structs.replace(b, lattice_t0=bad))) is None, bad


def test_a_beacon_carries_its_channels_founding_and_apartness_and_old_ones_still_read():
    b = RootBeacon(7, 7, 1234.0, 3, (700.0, 700.0), None, 2, None, 1200.0, True)
    assert decode(encode(b)) == b
    old = msgspec.msgpack.encode(["beacon.1", 0, 0, 1234.0, 3, [700.0, 700.0], None, 1, None])
    assert (decode(old).founded, decode(old).apart) == (None, False)  # before the fields
    for bad in (math.nan, math.inf):
        assert decode(encode(msgspec.structs.replace(b, founded=bad))) is None, bad
    # an elected root whose clock lags the founder's still beacons
    assert decode(encode(msgspec.structs.replace(b, founded=1235.0))) is not None
