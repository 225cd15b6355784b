"""A real pymavlink client against the mock over loopback UDP (in-process server thread).

Timing tolerances are generous on purpose (a loaded 2-core CI machine can delay either
side by a few hundred milliseconds); motion is checked with the mock's own timestamps
(GLOBAL_POSITION_INT.time_boot_ms), so client-side jitter does not enter the tolerance.
"""

from __future__ import annotations

import math
import socket
import time

import pymap3d
import pytest
from mockharness import VELOCITY_ONLY_MASK, pymavlink_client, running_fleet
from pymavlink.dialects.v20 import ardupilotmega as M

from sitl_mock.modes import CopterMode, Personality, Px4MainMode, Px4SubMode, px4_custom_mode

NAN = math.nan
CUSTOM = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
HOLD = px4_custom_mode(Px4MainMode.AUTO, Px4SubMode.LOITER)
OFFBOARD = px4_custom_mode(Px4MainMode.OFFBOARD)
pytestmark = pytest.mark.timeout(90)


def hello(conn, sysid: int = 1) -> M.MAVLink_message:
    """Speak first (the mock answers whoever last sent to it), then wait for a heartbeat."""
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=1)
        if hb is not None and hb.get_srcSystem() == sysid:
            return hb
    raise AssertionError("no heartbeat from the mock")


def command(conn, cmd: int, *params: float, sysid: int = 1, tries: int = 3) -> int:
    """COMMAND_LONG with retransmission (as ground stations do); returns MAV_RESULT."""
    p = [*params] + [0.0] * (7 - len(params))
    for confirmation in range(tries):
        conn.mav.command_long_send(sysid, 1, cmd, confirmation, *p)
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
            if ack is not None and ack.command == cmd:
                return ack.result
    raise AssertionError(f"no COMMAND_ACK for {cmd}")


def velocity(conn, vn: float, ve: float, vd: float, sysid: int = 1) -> None:
    conn.mav.set_position_target_local_ned_send(
        0, sysid, 1, M.MAV_FRAME_LOCAL_NED, VELOCITY_ONLY_MASK, 0, 0, 0, vn, ve, vd, 0, 0, 0, 0, 0
    )


def wait_for(conn, predicate, msg_type: str, timeout: float, every=None):
    """First ``msg_type`` message satisfying ``predicate`` (calls ``every`` between reads)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if every is not None:
            every()
        m = conn.recv_match(type=msg_type, blocking=True, timeout=0.1)
        if m is not None and predicate(m):
            return m
    raise AssertionError(f"no matching {msg_type} within {timeout} s")


def stream_for(conn, seconds: float, vn: float, ve: float, vd: float = 0.0) -> dict:
    """Stream a velocity at ~20 Hz for ``seconds``; returns the positions and heartbeats seen."""
    seen: dict[str, list] = {"GLOBAL_POSITION_INT": [], "HEARTBEAT": []}
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        velocity(conn, vn, ve, vd)
        m = conn.recv_match(type=list(seen), blocking=True, timeout=0.05)
        if m is not None:
            seen[m.get_type()].append(m)
    return seen


def take_off(conn, personality: Personality, alt: float) -> None:
    if personality is Personality.ARDUCOPTER:
        assert command(conn, M.MAV_CMD_DO_SET_MODE, CUSTOM, CopterMode.GUIDED) == 0
        assert command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        assert command(conn, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt) == 0
    else:
        assert command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        assert command(conn, M.MAV_CMD_NAV_TAKEOFF, *[NAN] * 6, 488.0 + alt) == 0
    wait_for(conn, lambda m: m.relative_alt > (alt - 0.3) * 1000, "GLOBAL_POSITION_INT", 20)
    if personality is Personality.PX4:
        wait_for(conn, lambda m: m.custom_mode == HOLD, "HEARTBEAT", 5)
        velocity(conn, 0, 0, 0)
        assert command(conn, M.MAV_CMD_DO_SET_MODE, CUSTOM, Px4MainMode.OFFBOARD) == 0


def displacement_ned(a, b) -> tuple[float, float]:
    n, e, _ = pymap3d.geodetic2ned(
        b.lat * 1e-7, b.lon * 1e-7, b.alt * 1e-3, a.lat * 1e-7, a.lon * 1e-7, a.alt * 1e-3
    )
    return float(n), float(e)


def test_pymavlink_flight_moves_as_commanded(personality: Personality) -> None:
    with running_fleet(personality) as fleet, pymavlink_client(fleet.ports[0]) as conn:
        hb = hello(conn)
        assert hb.type == M.MAV_TYPE_QUADROTOR
        take_off(conn, personality, 5.0)
        vn, ve = 2.0, -1.5
        streamed = stream_for(conn, 5.0, vn, ve)
        seen = streamed["GLOBAL_POSITION_INT"]
        # steady state after the first 1.5 s (lag + acceleration ramp are over by then)
        start = next(m for m in seen if m.time_boot_ms >= seen[0].time_boot_ms + 1500)
        end = seen[-1]
        dt = (end.time_boot_ms - start.time_boot_ms) / 1000.0
        assert dt > 2.5
        dn, de = displacement_ned(start, end)
        # direction exact; ArduCopter tracks the speed exactly at steady state (3 % covers a
        # late tick or two), PX4's velocity loop against drag is slow (70-95 % here, as on
        # real PX4 SIH: test_mock_kinematics pins it)
        assert math.atan2(de, dn) == pytest.approx(math.atan2(ve, vn), abs=0.03)
        ratio = math.hypot(dn, de) / (math.hypot(vn, ve) * dt)
        if personality is Personality.ARDUCOPTER:
            assert ratio == pytest.approx(1.0, rel=0.03)
            assert (end.vx, end.vy) == pytest.approx((vn * 100, ve * 100), abs=5)
        else:
            assert 0.7 < ratio < 0.95
        assert end.relative_alt == pytest.approx(5000, abs=300)
        hb = streamed["HEARTBEAT"][-1]
        assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        assert hb.custom_mode == (
            CopterMode.GUIDED if personality is Personality.ARDUCOPTER else OFFBOARD
        )
        assert command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 0) != 0  # refused in the air


def test_copter_guided_velocity_timeout_over_udp() -> None:
    with running_fleet(Personality.ARDUCOPTER) as fleet, pymavlink_client(fleet.ports[0]) as conn:
        hello(conn)
        take_off(conn, Personality.ARDUCOPTER, 4.0)
        stream_for(conn, 2.0, 3.0, 0.0)
        stopped_streaming = time.monotonic()
        # still flying the last setpoint well before the 3 s timeout ...
        m = wait_for(conn, lambda m: True, "GLOBAL_POSITION_INT", 2)
        assert time.monotonic() - stopped_streaming < 2.0 and m.vx > 250
        # ... and stopped (still GUIDED) once it has passed
        wait_for(conn, lambda m: abs(m.vx) < 10, "GLOBAL_POSITION_INT", 8)
        assert time.monotonic() - stopped_streaming > 2.9
        hb = wait_for(conn, lambda m: True, "HEARTBEAT", 3)
        assert hb.custom_mode == CopterMode.GUIDED


def test_px4_offboard_loss_switches_to_hold_over_udp() -> None:
    with running_fleet(Personality.PX4) as fleet, pymavlink_client(fleet.ports[0]) as conn:
        hello(conn)
        fleet.call(fleet.server.faults.set_param, 0, "COM_OBL_RC_ACT", 5)  # Hold, not Position
        take_off(conn, Personality.PX4, 4.0)
        stream_for(conn, 1.5, 1.0, 0.0)
        stopped = time.monotonic()
        hb = wait_for(conn, lambda m: m.custom_mode == HOLD, "HEARTBEAT", 6)
        assert time.monotonic() - stopped > 0.9  # not before COM_OF_LOSS_T
        assert hb.system_status == M.MAV_STATE_CRITICAL  # failsafe is flagged


def test_each_vehicle_has_its_own_port_and_system_id() -> None:
    with running_fleet(Personality.PX4, count=3) as fleet:
        for i, port in enumerate(fleet.ports):
            with pymavlink_client(port) as conn:
                assert hello(conn, sysid=i + 1).get_srcSystem() == i + 1
                assert command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, sysid=i + 1) == 0
        armed = fleet.call(lambda: [v.ap.armed for v in fleet.server.fleet.vehicles])
        assert armed == [True, True, True]


def test_remote_base_port_makes_the_mock_speak_first() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as listener:
        listener.bind(("127.0.0.1", 0))
        listener.settimeout(5)
        port = listener.getsockname()[1]
        with running_fleet(Personality.ARDUCOPTER, remote_base_port=port):
            data, _ = listener.recvfrom(2048)
    assert data[0] == M.PROTOCOL_MARKER_V2 and data[5] == 1  # MAVLink 2 from system 1


def count_messages(conn, msg_type: str, seconds: float) -> int:
    n, end = 0, time.monotonic() + seconds
    while time.monotonic() < end:
        if conn.recv_match(type=msg_type, blocking=True, timeout=0.1) is not None:
            n += 1
    return n


def test_link_faults_kill_revive_loss_and_latency() -> None:
    with running_fleet(Personality.PX4) as fleet, pymavlink_client(fleet.ports[0]) as conn:
        hello(conn)
        faults = fleet.server.faults
        fleet.call(faults.kill, 0)
        time.sleep(0.3)
        while conn.recv_match(blocking=False) is not None:
            pass  # drop what was sent before the kill
        assert count_messages(conn, "HEARTBEAT", 2.5) == 0
        fleet.call(faults.revive, 0)
        assert count_messages(conn, "HEARTBEAT", 2.5) >= 1
        fleet.call(faults.set_packet_loss, 0, 50.0)
        got = count_messages(conn, "ATTITUDE", 3.0)  # 10 Hz: ~30 sent, ~15 expected
        assert 3 <= got <= 26
        fleet.call(faults.set_packet_loss, 0, 0.0)
        fleet.call(faults.set_latency, 0, 0.3)
        t0 = time.monotonic()
        conn.mav.command_long_send(
            1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0
        )
        wait_for(conn, lambda m: m.command == M.MAV_CMD_REQUEST_MESSAGE, "COMMAND_ACK", 5)
        assert time.monotonic() - t0 >= 0.55  # 0.3 s each way


def test_gps_loss_fault_refuses_arming_over_udp() -> None:
    with running_fleet(Personality.ARDUCOPTER) as fleet, pymavlink_client(fleet.ports[0]) as conn:
        hello(conn)
        assert command(conn, M.MAV_CMD_DO_SET_MODE, CUSTOM, CopterMode.GUIDED) == 0
        fleet.call(fleet.server.faults.gps_loss, 0)
        assert command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
        text = wait_for(
            conn,
            lambda m: m.text.startswith("Arm"),
            "STATUSTEXT",
            3,
            every=lambda: conn.mav.command_long_send(
                1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
            ),
        )
        assert text.text == "Arm: Need Position Estimate"  # ArduCopter's own words


def test_garbage_datagrams_do_not_stop_the_mock() -> None:
    with running_fleet(Personality.PX4) as fleet, pymavlink_client(fleet.ports[0]) as conn:
        hello(conn)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
            for payload in (
                b"",
                b"\x00" * 300,
                b"\xfd" * 64,
                bytes(range(256)),
                b"\xfd\x09\x00\x00\x00\xff\xbe\x00\x00\x00garbage",
                b"\xfe\x09\x00\xff\xbe\x00" + b"\x01" * 11,
            ):
                raw.sendto(payload, ("127.0.0.1", fleet.ports[0]))
        hello(conn)  # the client is the latest peer again
        assert command(conn, 31999) == M.MAV_RESULT_UNSUPPORTED
        counters = fleet.call(lambda: fleet.server.fleet.vehicles[0].ap.counters)
        assert counters.rx_bad >= 4
        assert fleet.server.internal_errors == 0
