"""The ground station: signed commands to networks and drones, on the swarm it observes.

Every command goes to one drone as a Zenoh query and waits for its signed Ack (one retry
with the same command id, which the drone answers idempotently). A copy of each command
and Ack is published on the fleet's log topic for recorders. Split is all-or-nothing
(SPEC 7): if any chosen drone does not acknowledge its new channel, the ones that did are
put back and the error names the ones that did not answer.
"""

from __future__ import annotations

import asyncio
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from swarmctl.config import Config
from swarmctl.core.network import Refused, plan_split
from swarmctl.gcs.observe import SwarmView, observe
from swarmctl.gcs.observe import connected as connected_points
from swarmctl.gossip.messages import (
    Ack,
    Action,
    Command,
    NodeState,
    Role,
    Vec2,
    eligible,
    in_network,
)
from swarmctl.gossip.node import GossipNode, NoAnswer
from swarmctl.gossip.security import CommandKey


class CommandFailed(Exception):
    """A command the swarm refused or did not answer (one line, names the drones)."""


class RotationIncomplete(CommandFailed):
    """A key rotation failed and some drones could not be put back: they hold the new key."""


@dataclass
class Outcome:
    """What a ground-station operation did: per drone, its Ack."""

    what: str
    acks: dict[int, Ack] = field(default_factory=dict)
    detail: str = ""
    channel: int | None = None  # the channel it made (split)

    @property
    def ok(self) -> bool:
        return bool(self.acks) and all(a.ok for a in self.acks.values())

    def failed(self) -> list[int]:
        return sorted(n for n, a in self.acks.items() if not a.ok)

    def lines(self) -> list[str]:
        """Each drone's answer, one line each, in id order."""
        return [f"drone {n}: {'ok' if a.ok else 'REFUSED'} {a.reason}"
                for n, a in sorted(self.acks.items())]  # fmt: skip

    def failure(self) -> str:
        return f"{self.what}: drones {self.failed()} refused or did not answer"


def warm_up(r_comm: float) -> None:
    """Compile the kernels the ground station uses (the view's connectivity, the split
    plan) before flying: compiling on first use would stall an event loop it shares."""
    pos = np.array([[0.0, 0.0], [r_comm / 2, 0.0], [r_comm, 0.0]])
    ids, ch = np.arange(3, dtype=np.int64), np.zeros(3, dtype=np.int64)
    plan_split(ids, pos, pos, ch, ids == 0, np.ones(3, dtype=bool), 0, (r_comm, 0.0), 1, r_comm)
    connected_points(pos, r_comm)


class GroundStation:
    def __init__(self, node: GossipNode, config: Config, clock: Callable[[], float] = time.time):
        self.node, self.config, self._clock = node, config, clock
        self.timeout_s = config.gossip.command_timeout_s

    # --- seeing ------------------------------------------------------------------------
    def states(self) -> list[NodeState]:
        return self.node.neighbours()

    def view(self) -> SwarmView:
        return observe(self.states(), self._clock(), self.config.uav.comm_range_m)

    async def settle(self, seconds: float | None = None) -> SwarmView:
        """Listen long enough to have heard every drone that is up (a state period and
        some), then return what it sees."""
        period = 1.0 / self.config.agent.state_rate_hz
        await asyncio.sleep(seconds if seconds is not None else 2.5 * period + 0.5)
        return self.view()

    def members(self, channel: int) -> list[NodeState]:
        return [s for s in self.states() if s.channel == channel]

    def targets(self, channel: int | None) -> list[int]:
        """Drones of ``channel``; None: every drone heard or whose liveliness token is up
        (a drone whose last state was lost still gets the command)."""
        heard = {s.id for s in self.states() if channel is None or s.channel == channel}
        return sorted(heard | self.node.alive if channel is None else heard)

    def inside_fence(self, point: Vec2) -> bool:
        b, margin = self.config.field_box(), self.config.vf.circle_radius_m
        return (
            b.x_min + margin <= point[0] <= b.x_max - margin
            and b.y_min + margin <= point[1] <= b.y_max - margin
        )

    # --- commanding --------------------------------------------------------------------
    async def send(self, target: int, action: Action, **kw: object) -> Ack:
        cmd = Command(f"gcs-{uuid.uuid4().hex[:12]}", target, action, self._clock(), **kw)
        self.node.publish_log(cmd)
        ack = None
        for _ in range(2):  # a lost query or answer: ask again, the drone answers the same
            try:
                ack = await self.node.command(cmd, self.timeout_s)
                break
            except NoAnswer:
                continue
        if ack is None:
            why = f"ground station: no answer within {self.timeout_s:g} s (twice)"
            ack = Ack(cmd.id, target, False, why)
        self.node.publish_log(ack)
        return ack

    async def send_all(self, targets: Sequence[int], action: Action, **kw: object) -> Outcome:
        acks = await asyncio.gather(*(self.send(t, action, **kw) for t in targets))
        return Outcome(action.value, dict(zip(targets, acks, strict=True)))

    async def broadcast(self, action: Action, channel: int | None) -> Outcome:
        targets = self.targets(channel)
        if not targets:
            where = "the fleet" if channel is None else f"channel {channel}"
            raise CommandFailed(f"{action.value}: no drone of {where} is heard")
        return await self.send_all(targets, action)

    async def relocate(self, channel: int, point: Vec2) -> Outcome:
        root = self._root(channel)
        ack = await self.send(root, Action.RELOCATE, point=point)
        return Outcome("relocate", {root: ack}, f"channel {channel} root {root} -> {point}")

    async def split(self, channel: int, area: Vec2, count: int) -> Outcome:
        """Algorithm 1 on the observed channel; rolled back unless every node acknowledged
        its new channel and the new root its relocation."""
        states = [s for s in self.members(channel) if eligible(s)]
        if not states:
            raise CommandFailed(f"split: channel {channel} has no drone flying it")
        if not self.inside_fence(area):
            raise CommandFailed(f"split refused: area {area} is outside the geofence")
        ids = np.array([s.id for s in states], dtype=np.int64)
        pos = np.array([s.pos for s in states], dtype=float)
        centre = np.array([s.centre for s in states], dtype=float)
        is_root = np.array([s.role is Role.ROOT for s in states])
        alive = np.ones(len(states), dtype=bool)
        try:
            plan = plan_split(
                ids, pos, centre, np.full(len(states), channel), is_root, alive, channel,
                area, count, self.config.uav.comm_range_m,
            )  # fmt: skip
        except Refused as err:
            raise CommandFailed(f"split refused: {err}") from None
        new = plan.new_root
        if new in {s.channel for s in self.states()}:
            raise CommandFailed(f"split refused: drone {new} would found channel {new}, in use")
        sent = [new]
        acks = {new: await self.send(new, Action.SET_CHANNEL, channel=new)}
        if acks[new].ok:
            rest = [m for m in plan.members if m != new]
            sent += rest
            acks.update((await self.send_all(rest, Action.SET_CHANNEL, channel=new)).acks)
        if all(a.ok for a in acks.values()):
            # naming the channel it leaves: the new network stays apart (docs/agent.md)
            moved = await self.send(new, Action.RELOCATE, point=area, channel=channel)
            if moved.ok:
                members = ", ".join(map(str, plan.members))
                return Outcome("split", acks, f"channel {new}: {members}", channel=new)
            acks = {**acks, new: moved}
        failed = sorted(n for n, a in acks.items() if not a.ok)
        reasons = "; ".join(f"{n}: {acks[n].reason}" for n in failed)
        # back to the old channel as monitors (merge_into: never a root, not kept apart),
        # every drone that was asked to move, answered or not (one that never moved is not
        # changed by it)
        back = await asyncio.shield(self.send_all(sent, Action.MERGE_INTO, channel=channel))
        stuck = back.failed()
        if stuck:
            raise CommandFailed(
                f"split failed ({reasons}) and the rollback is incomplete: drones {stuck} "
                f"may still be on channel {new}"
            )
        raise CommandFailed(f"split rolled back: drones {failed} did not accept ({reasons})")

    async def merge(
        self, src: int, dst: int, poll_s: float = 0.5, margin_s: float = 30.0
    ) -> Outcome:
        """SPEC 7: every drone of ``src`` joins ``dst``. With the paper's VF a network
        farther than rho from the other is first brought to it as one, as the simulator
        merges (docs/tuning.md): its root relocates toward ``dst``'s root, and the drones
        join once one of each is within rho. Coverage networks join at once (their
        members take free sites wherever they arrive). The approach may take twice the
        distance at the relocation speed, plus ``margin_s``; after that the merge fails
        with the distance left (the root keeps heading there)."""
        if src == dst:
            raise CommandFailed(f"merge: cannot merge channel {src} into itself")
        dst_root = self._root(dst)
        if not self.targets(src):
            raise CommandFailed(f"merge: channel {src} is not heard")
        detail = await self._approach(src, dst, dst_root, poll_s, margin_s)
        out = await self.send_all(self.targets(src), Action.MERGE_INTO, channel=dst)
        out.detail = detail
        return out

    async def rotate_key(self, old: CommandKey, new: CommandKey) -> Outcome:
        """Hand every drone heard the ground station's new command key, signed by ``old``
        (the one this station signs with). All or nothing: a drone that does not take it
        is reported and every drone that did is put back on ``old`` (signed by ``new``),
        so that no drone is left on a key this station does not sign with."""
        targets = self.targets(None)
        if not targets:
            raise CommandFailed("rotate: no drone of the fleet is heard")
        acks = (await self.send_all(targets, Action.ROTATE_KEY, key=new.public_text())).acks
        self.node.sign_commands_with(new)
        # a drone whose process took it already (one hub for its agents) answers the old
        # key's command "wrong key": asked again, signed by the new one
        again = [n for n, a in acks.items() if not a.ok and a.reason == "wrong key"]
        if again:
            acks |= (await self.send_all(again, Action.ROTATE_KEY, key=new.public_text())).acks
        failed = sorted(n for n, a in acks.items() if not a.ok)
        if not failed:
            return Outcome("rotate", acks, f"ground-station key {old.key_id} -> {new.key_id}")
        reasons = "; ".join(f"{n}: {acks[n].reason}" for n in failed)
        took = [n for n, a in acks.items() if a.ok]
        back = await asyncio.shield(self.send_all(took, Action.ROTATE_KEY, key=old.public_text()))
        self.node.sign_commands_with(old)
        # "wrong key" to a command signed by the new key: that drone is on the old one
        # already (its process's hub was put back by another of its agents)
        if stuck := [n for n, a in back.acks.items() if not a.ok and a.reason != "wrong key"]:
            raise RotationIncomplete(
                f"rotate failed ({reasons}) and the rollback is incomplete: drones {stuck} "
                f"hold the new key {new.key_id}"
            )
        raise CommandFailed(f"rotate rolled back: drones {failed} did not take it ({reasons})")

    def _gap(self, src: int, dst: int) -> float:
        """Shortest distance between a flying drone of ``src`` and one of ``dst``."""
        here = [s.pos for s in self.members(src) if in_network(s)]
        there = [s.pos for s in self.members(dst) if in_network(s)]
        if not here or not there:
            return 0.0
        d = np.asarray(here, dtype=float)[:, None, :] - np.asarray(there, dtype=float)[None]
        return float(np.sqrt((d**2).sum(axis=2)).min())

    async def _approach(
        self, src: int, dst: int, dst_root: int, poll_s: float, margin_s: float
    ) -> str:
        rho = self.config.flown_params().rho
        gap = self._gap(src, dst)
        roots = [s for s in self.members(src) if s.role is Role.ROOT and in_network(s)]
        if self.config.agent.formation != "vf" or gap <= rho or len(roots) != 1:
            return ""  # in reach already, coverage mode, or no root to carry it: join now
        goal = next(s.centre for s in self.members(dst) if s.id == dst_root)
        ack = await self.send(roots[0].id, Action.RELOCATE, point=goal)
        if not ack.ok:
            raise CommandFailed(
                f"merge: root {roots[0].id} of channel {src} refused to approach ({ack.reason})"
            )
        budget = 2.0 * gap / self.config.vf.relocate_speed_m_s + margin_s
        loop = asyncio.get_running_loop()
        deadline = loop.time() + budget
        while (now := self._gap(src, dst)) > rho:
            if loop.time() > deadline:
                raise CommandFailed(
                    f"merge: channel {src} is still {now:.0f} m from channel {dst} after "
                    f"{budget:.0f} s (rho {rho:g} m); its root keeps heading for root "
                    f"{dst_root}: merge again when they meet, or relocate it"
                )
            await asyncio.sleep(poll_s)
        return f"channel {src} brought within {rho:g} m of channel {dst} (from {gap:.0f} m)"

    def _root(self, channel: int) -> int:
        roots = [s.id for s in self.members(channel) if s.role is Role.ROOT and in_network(s)]
        if len(roots) != 1:
            heard = "no root" if not roots else f"{len(roots)} roots ({roots})"
            raise CommandFailed(f"channel {channel}: {heard} heard")
        return roots[0]
