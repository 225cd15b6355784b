"""Corrupted MAVLink on the vehicle link (issue 16): the pymavlink link keeps flying its
real vehicle while a second UDP socket on 127.0.0.1 sprays its socket with random bytes,
truncated and bit-flipped frames and valid frames holding hostile values.

A sitl_mock ArduCopter talks to the link throughout. Afterwards the link is healthy, no
message broke its dispatch, the agent's gate (``Agent.telemetry``) never saw a position
that is not finite or thousands of km away, and the mock's next positions are taken
again. Bad frames are counted by the link: ``bad_data`` (pymavlink's CRC and framing
failures), ``other_sources`` (another system or component), ``bad_position`` (a
GLOBAL_POSITION_INT whose lat/lon is outside the Earth). A forged frame that is valid in
every respect is taken: MAVLink without signing cannot tell it from the vehicle's.
"""

from __future__ import annotations

import asyncio
import math
import random
import socket
import time
from collections import Counter

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sitl_mock.modes import Personality
from swarmctl.agent.runtime import Agent
from swarmctl.config import load_config
from swarmctl.gossip.node import GossipNode
from swarmctl.gossip.transport import MemoryBus, MemoryTransport
from swarmctl.vehicle import pymavlink_link
from swarmctl.vehicle.link import open_link
from swarmctl.vehicle.settings import LinkSettings
from tests.fuzz_support import KEY, increase, record, report
from tests.integration.conftest import ORIGIN, fleet

pytestmark = pytest.mark.timeout(120)
M = pymavlink_link.M
NAN, I32 = math.nan, 2**31 - 1
CONFIG = load_config("configs/live.yaml")
LINK = LinkSettings(origin=ORIGIN, command_timeout_s=5.0, heartbeat_timeout_s=3.0)


@pytest.fixture(scope="module", autouse=True)
def _totals():
    yield
    print("\n" + report("vehicle"))


def frames(sysid: int = 1, comp: int = 1) -> list[bytes]:
    """Valid MAVLink 2 frames as the vehicle would send them, some with hostile values:
    lat/lon at INT32_MAX ("unknown") or beyond the poles, NaN floats where there are any."""
    mav = M.MAVLink(None, srcSystem=sysid, srcComponent=comp)
    lat, lon = (int(v * 1e7) for v in tuple(ORIGIN)[:2])
    msgs = [
        M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3),
        M.MAVLink_global_position_int_message(1, I32, I32, I32, I32, 32767, -32768, 0, 65535),
        M.MAVLink_global_position_int_message(2, -(2**31), lon, 0, 0, 0, 0, 0, 0),
        M.MAVLink_global_position_int_message(3, lat, 180 * 10**7 + 1, 0, 0, 0, 0, 0, 0),
        M.MAVLink_sys_status_message(*[0] * 3, 65535, 65535, -1, -1, *[65535] * 6),
        M.MAVLink_sys_status_message(*[I32] * 3, 0, 0, 0, 127, *[0] * 6),
        M.MAVLink_home_position_message(lat, lon, 0, NAN, NAN, NAN, [NAN] * 4, NAN, NAN, NAN),
        M.MAVLink_ekf_status_report_message(0xFFFF, NAN, NAN, NAN, NAN, NAN),
        M.MAVLink_extended_sys_state_message(255, 255),
        M.MAVLink_gps_raw_int_message(0, 0, lat, lon, I32, 65535, 65535, 65535, 65535, 255),
        M.MAVLink_statustext_message(M.MAV_SEVERITY_DEBUG, b"\xff\xfe fuzz \x00"),
        M.MAVLink_param_value_message(b"FS_GCS_ENABLE", NAN, 9, 0xFFFF, 0xFFFF),
        M.MAVLink_command_ack_message(0xFFFF, 255, 255, I32, 0, 0),
    ]
    return [bytes(m.pack(mav)) for m in msgs]


VALID = frames() + frames(sysid=99) + frames(comp=190)


@st.composite
def datagrams(draw: st.DrawFn) -> bytes:
    """Random bytes, or a valid frame truncated, bit-flipped or glued to another."""
    how = draw(st.sampled_from(["random", "truncate", "flip", "glue", "valid"]))
    if how == "random":
        return draw(st.binary(min_size=1, max_size=300))
    frame = bytearray(draw(st.sampled_from(VALID)))
    if how == "truncate":
        return bytes(frame[: draw(st.integers(1, len(frame) - 1))])
    if how == "flip":
        for _ in range(draw(st.integers(1, 3))):
            frame[draw(st.integers(0, len(frame) - 1))] ^= 1 << draw(st.integers(0, 7))
    elif how == "glue":
        frame += draw(st.binary(max_size=40)) + draw(st.sampled_from(VALID))
    return bytes(frame)


def plausible(agent: Agent) -> bool:
    """What the agent would fly on is finite and near the field (or nothing at all)."""
    tel = agent.telemetry()
    if tel is None:
        return True
    p = tel.position
    return math.hypot(p.east_m, p.north_m) < 10_000 and math.isfinite(tel.altitude_rel_m)


@settings(max_examples=3, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])  # fmt: skip
@given(st.lists(datagrams(), min_size=200, max_size=400))
def test_corrupted_mavlink_never_stops_the_link_nor_reaches_the_agent(payloads):
    async def main() -> None:
        with fleet(Personality.ARDUCOPTER) as f:
            link = open_link(f"udpout:127.0.0.1:{f.ports[0]}", LINK)
            gossip = GossipNode(MemoryTransport(MemoryBus()), CONFIG.gossip, KEY, node_id=0)
            agent = Agent(0, link, gossip, CONFIG)
            spray = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            spray.bind(("127.0.0.1", 0))
            try:
                await link.connect(10)
                await link.wait_ready(30)
                port = link._conn.port.getsockname()[1]
                before = Counter(link.counters)
                rng = random.Random(len(payloads))
                for data in payloads:
                    spray.sendto(data, ("127.0.0.1", port))
                    if rng.random() < 0.2:  # let the link read between bursts
                        await asyncio.sleep(0.002)
                    assert plausible(agent), agent.telemetry()
                await asyncio.sleep(0.3)
                assert plausible(agent), agent.telemetry()
                up = increase(before, link.counters)
                assert up["dispatch_errors"] == 0 and up["receive_errors"] == 0, up
                assert sum(up.values()) > 0, up  # the damage was noticed
                # then each off-Earth position alone, once a burst of zeros has flushed
                # whatever partial frame the spray left in pymavlink's buffer
                spray.sendto(bytes(300), ("127.0.0.1", port))
                await asyncio.sleep(0.05)
                alone = Counter(link.counters)
                for data in VALID[1:4]:
                    spray.sendto(data, ("127.0.0.1", port))
                    await asyncio.sleep(0.05)
                    assert plausible(agent), agent.telemetry()
                assert increase(alone, link.counters)["bad_position"] == 3, link.counters
                up = increase(before, link.counters)
                # still the vehicle's link: healthy, and its next positions are taken
                heard = time.monotonic()
                await asyncio.sleep(0.5)
                tel = agent.telemetry()
                assert link.healthy and tel is not None and tel.time_s > heard, tel
                assert math.hypot(tel.position.east_m, tel.position.north_m) < 50, tel
                record("vehicle link", {"inputs": len(payloads), **up})
            finally:
                spray.close()
                await link.close()
                await gossip.close()

    asyncio.run(main())
