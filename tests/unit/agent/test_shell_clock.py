"""The shell's safety refresh on injected clocks (no loops, no sleeps): without a fresh
position or a fresh VF velocity the drone is sent no horizontal velocity (SPEC 6)."""

from __future__ import annotations

import asyncio
import dataclasses
import math

from swarmctl.agent.launch import link_settings
from swarmctl.agent.phases import Phase
from swarmctl.agent.runtime import Agent
from swarmctl.config import load_config
from swarmctl.gossip.messages import Flag
from swarmctl.gossip.node import GossipNode
from swarmctl.gossip.security import FleetKey
from swarmctl.gossip.transport import MemoryBus, MemoryTransport
from swarmctl.vehicle.fake import FakeLink

CONFIG = load_config("configs/live.yaml")


def test_no_fresh_position_or_vf_velocity_means_no_horizontal_setpoint():
    t = [5000.0]

    def clock() -> float:
        return t[0]

    async def main() -> None:
        box = CONFIG.field_box()
        home = f"{(box.x_min + box.x_max) / 2},{(box.y_min + box.y_max) / 2}"
        link = FakeLink(f"fake:manual=1&home={home}", link_settings(CONFIG), clock)
        gossip = GossipNode(MemoryTransport(MemoryBus()), CONFIG.gossip, FleetKey(b"k" * 32),
                            CONFIG.uav.root_id, clock=clock)  # fmt: skip
        agent = Agent(CONFIG.uav.root_id, link, gossip, CONFIG, clock=clock, mono=clock)
        await link.connect(1.0)
        await link.arm()
        await link.set_guided()
        agent.state = dataclasses.replace(agent.state, phase=Phase.MONITORING)  # decided
        dt = CONFIG.sim.dt_s

        def horizontal() -> float:
            v = link._guard.current().velocity
            return math.hypot(v.east_m, v.north_m)

        link.step(0.0)
        agent.force_tick()  # a root alone: it circles
        assert horizontal() > 1.0
        t[0] += 1.6 * dt  # the force loop stalls past 1.5 periods; positions keep coming
        link.step(0.0)
        agent.safety_tick()
        assert horizontal() == 0.0
        agent.force_tick()
        assert horizontal() > 1.0
        t[0] += CONFIG.agent.telemetry_timeout_s + 0.1  # heartbeats, but no new position
        agent.safety_tick()
        assert horizontal() == 0.0
        state = agent.node_state(link.latest, clock(), fresh=agent.telemetry() is not None)
        assert state.flags & Flag.VEHICLE_LINK_LOST

    asyncio.run(main())
