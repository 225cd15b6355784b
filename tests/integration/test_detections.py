"""Detections from a drone's detector to the ground station's file, end to end in one
process: real agents on fake vehicles over the in-memory gossip bus, a detector sending
real UDP datagrams on loopback, the ground station's desk with a real SQLite file.

What the field needs from it: a sighting is placed where the drone saw it, reaches the
ground station once, and waits on the drone's disk for as long as no ground station
acknowledges it (no desk, a restarted agent); a forged acknowledgement frees nothing.
"""

from __future__ import annotations

import asyncio
import json
import math
import socket
import time

import pymap3d
import pytest

from swarmctl.agent.launch import link_settings, run_agent
from swarmctl.agent.runtime import Agent
from swarmctl.demo.local_fleet import consecutive_udp_ports
from swarmctl.gcs.detections import DetectionDesk, DetectionStore
from swarmctl.gossip.messages import DetectionAck, encode
from swarmctl.gossip.node import GossipNode
from swarmctl.gossip.security import Signer
from swarmctl.gossip.transport import MemoryTransport
from swarmctl.vehicle.link import open_link
from tests.integration.test_agent_shell import KEY, config_with, flying, take_off, until
from tests.keys import DRONES

pytestmark = pytest.mark.timeout(60)
HOME = "fake:home=300,300"


CAMERA = {"fx": 800.0, "fy": 800.0, "cx": 640.0, "cy": 360.0, "tilt_deg": 90.0}  # nadir


def detector_config(tmp_path, source: str = "udp", port: int = 14600):
    return config_with(**{
        "agent.detections.source": source,
        "agent.detections.listen": f"udp://127.0.0.1:{port}",
        "agent.detections.camera": CAMERA,
        "agent.state_dir": str(tmp_path / "drone"),
    })  # fmt: skip


def desk_on(ground: GossipNode, path, config) -> tuple[DetectionDesk, asyncio.Task]:
    store = DetectionStore(path, config.fleet.geo_origin)
    desk = DetectionDesk(ground, store, time.time)
    return desk, asyncio.create_task(desk.run())


async def stop(task: asyncio.Task) -> None:
    task.cancel()
    await asyncio.gather(task, return_exceptions=True)


def test_a_detector_datagram_reaches_the_ground_station_once_placed_where_it_was_seen(tmp_path):
    port = consecutive_udp_ports(1)
    config = detector_config(tmp_path, port=port)
    origin = config.fleet.geo_origin

    async def main() -> None:
        async with flying(config, {0: HOME}) as fleet:
            agent = fleet.agents[0]
            await take_off(fleet, 0)
            desk, acking = desk_on(fleet.ground, tmp_path / "gcs.sqlite", config)
            lat, lon, _ = pymap3d.enu2geodetic(340.0, 310.0, 0.0, *origin)
            tel = agent.link.latest
            sent = [
                {"kind": "fire", "confidence": 0.9, "lat": lat, "lon": lon, "sigma_m": 3.0},
                {"kind": "person", "confidence": 0.6, "bearing_deg": 0.0, "depression_deg": 45.0},
                # the nadir camera, 80 px right of centre: on a level drone facing north,
                # east of it by a tenth of its height
                {"kind": "smoke", "confidence": 0.7, "u": 720.0, "v": 360.0},
                "not json at all", '{"kind": "fire", "confidence": NaN, "lat": 1, "lon": 2}',
                {"kind": "fire", "confidence": 0.5, "lat": 10.0, "lon": 10.0},  # far away
            ]
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as udp:
                for item in sent:
                    text = item if isinstance(item, str) else json.dumps(item)
                    udp.sendto(text.encode(), ("127.0.0.1", port))
            await until(lambda: len(desk.store) == 3, why="the three sightings stored")
            await until(lambda: len(agent.reporter.outbox) == 0, why="acknowledged")
            fire, person, smoke = sorted((r for _, r in desk.store.reports()), key=lambda r: r.kind)
            east = smoke.east_m - smoke.drone_east_m
            assert east == pytest.approx(0.1 * tel.altitude_rel_m, abs=0.05)
            assert smoke.north_m == pytest.approx(smoke.drone_north_m, abs=0.05)
            assert (fire.node, fire.kind, fire.confidence, fire.sigma_m) == (0, "fire", 0.9, 3.0)
            assert math.dist((fire.east_m, fire.north_m), (340.0, 310.0)) < 0.01
            # 45 deg down along the nose: as far ahead as the drone is high
            ahead = math.dist((person.east_m, person.north_m),
                              (person.drone_east_m, person.drone_north_m))  # fmt: skip
            assert ahead == pytest.approx(tel.altitude_rel_m, abs=0.5)
            heading = math.degrees(math.atan2(person.east_m - person.drone_east_m,
                                              person.north_m - person.drone_north_m))  # fmt: skip
            assert abs((heading - tel.heading_deg + 180) % 360 - 180) < 5
            assert person.sigma_m > 2.0  # its own position error and the ray's
            refused = agent.reporter.refused
            causes = ("not JSON", "not finite", "outside the area")
            assert [refused[c] for c in causes] == [1, 1, 1], refused
            await asyncio.sleep(1.5)  # resends after the ack are not stored again
            assert len(desk.store) == 3 and desk.new == 3
            await stop(acking)

    asyncio.run(main())


def test_nothing_is_lost_while_no_ground_station_listens_nor_over_an_agent_restart(tmp_path):
    """Five sightings while no desk runs wait on the drone's disk; its agent stops and a
    new one starts on the same disk; then a desk comes up: all five arrive, once each. An
    acknowledgement signed with the fleet key (what a captured drone holds) frees none."""
    config = detector_config(tmp_path, source="api")
    origin = config.fleet.geo_origin

    async def main() -> None:
        async with flying(config, {0: HOME}) as fleet:
            agent = fleet.agents[0]
            await until(lambda: agent.link.latest is not None, why="a position")
            for i in range(5):
                lat, lon, _ = pymap3d.enu2geodetic(300.0 + 10 * i, 300.0, 0.0, *origin)
                assert agent.reporter.submit({"kind": "fire", "confidence": 0.8, "lat": lat,
                                              "lon": lon}) is not None  # fmt: skip
            assert len(agent.reporter.outbox) == 5
            forged = DetectionAck(node=0, seqs=[1, 2, 3, 4, 5], t=time.time())
            fleet.ground.hub.transport.put(fleet.ground.keys.detect_ack(0),
                                        Signer(KEY, time.time).seal(encode(forged)))  # fmt: skip
            forged_refused = "refused not signed by the ground station"
            await until(lambda: agent.gossip.counters[forged_refused], why="forged ack refused")
            assert len(agent.reporter.outbox) == 5

            await stop(fleet.tasks[0])  # the agent stops, its queue on disk
            gossip = GossipNode(MemoryTransport(fleet.bus), config.gossip, KEY, 0,
                                fleet_size=config.fleet.size, commands=DRONES)  # fmt: skip
            again = Agent(0, open_link(HOME, link_settings(config)), gossip, config)
            assert len(again.reporter.outbox) == 5
            fleet.tasks[0] = asyncio.create_task(run_agent(again))
            fleet.agents[0] = again
            desk, acking = desk_on(fleet.ground, tmp_path / "gcs.sqlite", config)
            await until(lambda: len(desk.store) == 5, timeout_s=15, why="all five delivered")
            await until(lambda: len(again.reporter.outbox) == 0, why="all acknowledged")
            assert sorted(r.seq for _, r in desk.store.reports()) == [1, 2, 3, 4, 5]
            await stop(acking)

    asyncio.run(main())
