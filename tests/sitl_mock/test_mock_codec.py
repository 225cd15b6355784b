"""Framing, malformed input, parameter encodings and mode numbers."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mockharness import Harness
from pymavlink.dialects.v20 import ardupilotmega as M

from sitl_mock.codec import Decoder, Encoder
from sitl_mock.modes import (
    CopterMode,
    Personality,
    Px4MainMode,
    Px4SubMode,
    px4_custom_mode,
    px4_split_custom_mode,
)
from sitl_mock.params import INT32, REAL32, ParamEncoding, decode_value, encode_value

HEARTBEAT = M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)


def frame(msg: M.MAVLink_message, sysid: int = 255) -> bytes:
    return msg.pack(M.MAVLink(None, srcSystem=sysid, srcComponent=190))


def test_encoder_sends_mavlink2_with_increasing_sequence() -> None:
    enc = Encoder(7)
    a, b = enc.encode(HEARTBEAT), enc.encode(HEARTBEAT)
    assert a[0] == b[0] == M.PROTOCOL_MARKER_V2
    assert (a[4], b[4]) == (0, 1)  # sequence
    assert (a[5], a[6]) == (7, 1)  # system id, component id (autopilot)


def test_decoder_counts_garbage_bad_crc_truncation_and_unknown_ids() -> None:
    dec = Decoder()
    good = frame(HEARTBEAT)
    assert [m.get_type() for m in dec.decode(good).messages] == ["HEARTBEAT"]
    assert dec.decode(b"\x00\x01garbage!").bad >= 1
    corrupted = bytearray(good)
    corrupted[-1] ^= 0xFF
    out = dec.decode(bytes(corrupted))
    assert out.bad == 1 and not out.messages
    assert dec.decode(good[:7]).bad == 1  # truncated
    unknown = bytearray(good)
    unknown[7:10] = (0x42, 0x42, 0x00)  # message id 0x4242 does not exist
    assert dec.decode(bytes(unknown)).unknown == 1
    # the decoder recovered: a good frame after all that still parses
    assert len(dec.decode(good).messages) == 1


def test_decoder_accepts_mavlink1_frames() -> None:
    mav1 = M.MAVLink(None, srcSystem=255, srcComponent=190)
    v1 = HEARTBEAT.pack(mav1, force_mavlink1=True)
    assert v1[0] == M.PROTOCOL_MARKER_V1
    assert len(Decoder().decode(v1).messages) == 1


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes_never_crash_a_vehicle(data: bytes) -> None:
    h = Harness(Personality.PX4)
    h.send_raw(data)
    h.send_raw(frame(HEARTBEAT) + data)
    h.advance(0.1)  # still ticking and talking afterwards
    assert (
        h.send(M.MAVLink_command_long_message(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0))[0].result
        == M.MAV_RESULT_UNSUPPORTED
    )


@settings(max_examples=100, deadline=None)
@given(
    st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), min_size=7, max_size=7),
    st.integers(0, 600),
    st.sampled_from(list(Personality)),
)
def test_any_command_long_parameters_get_an_ack(
    params: list[float], command: int, personality: Personality
) -> None:
    h = Harness(personality)
    ack = h.command(command, *params)
    assert ack.result in (
        M.MAV_RESULT_ACCEPTED,
        M.MAV_RESULT_DENIED,
        M.MAV_RESULT_FAILED,
        M.MAV_RESULT_TEMPORARILY_REJECTED,
        M.MAV_RESULT_UNSUPPORTED,
    )


def test_malformed_packets_are_counted_per_vehicle(harness: Harness) -> None:
    harness.send_raw(b"\xfd\x09\x00garbage")
    harness.send_raw(b"\xfe" * 20)
    assert harness.ap().counters.rx_bad >= 2


def test_px4_int32_params_are_packed_bytewise() -> None:
    wire = encode_value(4001, INT32, ParamEncoding.BYTEWISE)
    assert struct.pack("<f", wire) == struct.pack("<i", 4001)
    assert decode_value(wire, INT32, ParamEncoding.BYTEWISE) == 4001
    assert encode_value(-7, INT32, ParamEncoding.BYTEWISE) != -7.0
    assert encode_value(2.5, REAL32, ParamEncoding.BYTEWISE) == 2.5


def test_ardupilot_int_params_are_sent_as_float_values() -> None:
    assert encode_value(1500, INT32, ParamEncoding.C_CAST) == 1500.0
    assert decode_value(1500.4, INT32, ParamEncoding.C_CAST) == 1500
    assert decode_value(math.nan, INT32, ParamEncoding.C_CAST) is None


def test_param_protocol_list_read_set(harness: Harness) -> None:
    ap = harness.ap()
    values = harness.send(M.MAVLink_param_request_list_message(1, 1))
    assert len(values) == len(ap.params) > 5
    assert [v.param_index for v in values] == list(range(len(values)))
    assert {v.param_count for v in values} == {len(values)}
    name = "MIS_TAKEOFF_ALT" if ap.rules.personality is Personality.PX4 else "RTL_ALT"
    ptype = REAL32 if name == "MIS_TAKEOFF_ALT" else INT32
    read = harness.send(M.MAVLink_param_request_read_message(1, 1, name.encode(), -1))
    assert read[0].param_id == name and read[0].param_type == ptype
    wire = encode_value(3000 if ptype == INT32 else 7.5, ptype, ap.params.encoding)
    echo = harness.send(M.MAVLink_param_set_message(1, 1, name.encode(), wire, ptype))
    assert echo[0].param_value == wire and echo[0].param_index == read[0].param_index
    assert ap.params.get(name) == (3000 if ptype == INT32 else 7.5)
    by_index = harness.send(M.MAVLink_param_request_read_message(1, 1, b"", read[0].param_index))
    assert by_index[0].param_id == name
    assert harness.send(M.MAVLink_param_request_read_message(1, 1, b"NO_SUCH", -1)) == []


def test_sysid_param_matches_system_id(harness: Harness) -> None:
    name = "MAV_SYS_ID" if harness.ap().rules.personality is Personality.PX4 else "SYSID_THISMAV"
    value = harness.send(M.MAVLink_param_request_read_message(1, 1, name.encode(), -1))[0]
    assert decode_value(value.param_value, value.param_type, harness.ap().params.encoding) == 1


def test_mode_numbers_are_the_firmware_ones() -> None:
    assert (
        CopterMode.STABILIZE,
        CopterMode.GUIDED,
        CopterMode.LOITER,
        CopterMode.RTL,
        CopterMode.LAND,
        CopterMode.BRAKE,
    ) == (0, 4, 5, 6, 9, 17)
    assert px4_custom_mode(Px4MainMode.OFFBOARD) == 6 << 16
    assert px4_custom_mode(Px4MainMode.AUTO, Px4SubMode.LOITER) == (3 << 24) | (4 << 16)
    assert px4_custom_mode(Px4MainMode.AUTO, Px4SubMode.TAKEOFF) == (2 << 24) | (4 << 16)
    assert px4_custom_mode(Px4MainMode.AUTO, Px4SubMode.LAND) == (6 << 24) | (4 << 16)
    assert px4_custom_mode(Px4MainMode.AUTO, Px4SubMode.RTL) == (5 << 24) | (4 << 16)
    assert px4_custom_mode(Px4MainMode.POSCTL) == 3 << 16
    assert px4_split_custom_mode(px4_custom_mode(Px4MainMode.AUTO, Px4SubMode.LAND)) == (4, 6)


@pytest.mark.parametrize(
    "main,sub,expected",
    [
        (Px4MainMode.AUTO, 99, M.MAV_RESULT_TEMPORARILY_REJECTED),
        (Px4MainMode.AUTO, Px4SubMode.MISSION, M.MAV_RESULT_TEMPORARILY_REJECTED),  # no mission
        (Px4MainMode.POSCTL, 0, M.MAV_RESULT_ACCEPTED),
    ],
)
def test_px4_set_mode_results(main: int, sub: int, expected: int) -> None:
    h = Harness(Personality.PX4)
    assert (
        h.result(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub) == expected
    )


def test_copter_set_mode_results() -> None:
    h = Harness(Personality.ARDUCOPTER)
    custom = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert h.result(M.MAV_CMD_DO_SET_MODE, custom, 42) == M.MAV_RESULT_FAILED
    assert h.result(M.MAV_CMD_DO_SET_MODE, 0, CopterMode.LOITER) == M.MAV_RESULT_DENIED
    assert h.result(M.MAV_CMD_DO_SET_MODE, custom, CopterMode.AUTO) == M.MAV_RESULT_FAILED
    assert h.result(M.MAV_CMD_DO_SET_MODE, custom, CopterMode.BRAKE) == M.MAV_RESULT_ACCEPTED
    assert h.ap().custom_mode == CopterMode.BRAKE
