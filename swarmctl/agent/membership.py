"""Which network a drone belongs to and who leads it: channel, role, root, beacon epoch.

Pure bookkeeping with the time passed in. Channels keep their id for life (a channel is
named after the root that founded it); when a root is lost the members elect a new one
with ``core.network.elect_root`` (highest announced C, ties to the lowest id), and the
winner's beacon carries a higher epoch than any before it. Two nodes that both think they
lead a channel settle it by the beacon order (higher epoch, then lower root id), so the
whole channel ends up following one root even if the members' views differed.

Networks of different channels that meet (a drone of one within R_comm of a drone of the
other) become one by themselves: the younger channel (later ``founded``, ties: the higher
channel id) joins the older, each of its drones on its own as it meets a drone already in
the older one, the rest following their root (SPEC 7's merge, without the operator). Not
when either network was split off on purpose (``apart``, until a later relocate or a
merge) or is on its way to a relocation target.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from swarmctl.agent.control import Vec2
from swarmctl.core.network import elect_root
from swarmctl.gossip.messages import NodeState, Role, RootBeacon, eligible, in_network

ELECTION_RESOLUTION = 0.1  # C rounded to this before comparing; among equals the lowest id wins
ARRIVED_M = 1.0  # a root's centre this close to its target is no longer on its way


def beacon_rank(beacon: RootBeacon) -> tuple[int, int]:
    """Beacons of one channel ordered: higher epoch first, then the lower root id."""
    return beacon.epoch, -beacon.root


@dataclass
class Membership:
    node_id: int
    channel: int
    is_root: bool
    epoch: int = 0  # of the beacon this node follows (or sends)
    target: Vec2 | None = None  # relocation target, when root
    root_id: int | None = None  # the root followed (itself when root)
    root_centre: Vec2 | None = None  # its centre, from its beacon
    root_target: Vec2 | None = None
    root_heard_at: float = -math.inf  # last fresh beacon of the channel
    joined_at: float = 0.0  # when this node took its channel (the root-loss grace)
    # coverage mode: when its network's lattice began to form, on this node's clock (the
    # root's beacon says how long ago); kept through a split (the new network is already
    # open) and an election, forgotten on the ground (a new flight forms a new net)
    lattice_t0: float | None = None
    anchored: bool = False  # coverage mode: an elected root takes over the block's target
    elections: int = 0
    # my network's channel: when it was founded (shared clock, from its root's beacon; None
    # until heard) and whether it was split off on purpose (see the module's docstring)
    founded: float | None = None
    apart: bool = False

    @classmethod
    def start(cls, node_id: int, root_id: int, now: float) -> Membership:
        is_root = node_id == root_id
        return cls(
            node_id,
            root_id,
            is_root,
            epoch=1 if is_root else 0,
            root_id=node_id if is_root else None,
            joined_at=now,
            founded=now if is_root else None,
        )

    # --- as root -----------------------------------------------------------------------
    def beacon(self, centre: Vec2, t: float, seq: int) -> RootBeacon:
        return RootBeacon(
            channel=self.channel, root=self.node_id, t=t, seq=seq, centre=centre,
            target=self.target, epoch=self.epoch, lattice_t0=self.lattice_t0,
            founded=self.founded, apart=self.apart,
        )  # fmt: skip

    def begin_lattice(self, now: float) -> None:
        """As root in coverage mode: the network's lattice begins to form now, unless it
        already has (a split's or an elected root keeps the network's)."""
        if self.lattice_t0 is None:
            self.lattice_t0 = now

    def forget_lattice(self) -> None:
        """On the ground: the next flight's network forms afresh."""
        self.lattice_t0 = None

    def lattice_age(self, now: float) -> float:
        """Seconds since its network's lattice began to form (0: not yet)."""
        return 0.0 if self.lattice_t0 is None else max(0.0, now - self.lattice_t0)

    def relocate(self, point: Vec2, keep_apart: bool = False) -> None:
        """A new target; the operator moving the network ends a split's apartness, unless
        this is the split's own relocation (``keep_apart``)."""
        self.apart = self.apart and keep_apart
        if point != self.target:
            self.target, self.epoch = point, self.epoch + 1

    def reached(self, centre: Vec2) -> None:
        """Clear the target once the centre is on it (the beacon then says 'holding')."""
        if self.target is not None and math.dist(centre, self.target) < 1e-6:
            self.target, self.epoch = None, self.epoch + 1

    # --- commands ----------------------------------------------------------------------
    def take_channel(self, channel: int, now: float, as_root: bool = False,
                     split: bool = False) -> None:  # fmt: skip
        """Found ``channel`` as its root (the operator's set_channel to my own id: a split),
        or join it as a monitor that waits for its beacon (set_channel, merge_into, a
        network met, my root gone there), also when it is named after me: only the
        operator founds channels. ``split``: the operator's split, kept apart. Repeating it
        changes nothing, nor does joining as a monitor the channel I lead (a split's
        rollback reaching its elected root must not leave it rootless)."""
        as_root = as_root and channel == self.node_id
        if channel == self.channel and (self.is_root or not as_root):
            return
        self.channel, self.is_root, self.target, self.joined_at = channel, as_root, None, now
        self.epoch = max(self.epoch, 0) + 1 if as_root else 0
        self.root_id = self.node_id if as_root else None
        self.root_centre = self.root_target = None
        self.root_heard_at = -math.inf
        # a monitor of a split keeps it apart even if its new root is lost before heard
        self.founded, self.apart = (now if as_root else None), split

    def joins_on_contact(
        self,
        pos: Vec2,
        centre: Vec2,
        heard: Sequence[NodeState],
        beacon_of: Callable[[int], RootBeacon | None],
        reach_m: float,
    ) -> int | None:
        """The older channel my network joins by itself, because one of its drones flies
        within ``reach_m`` of me (at ``pos``; ``centre``: mine, my network's when I am its
        root); None: stay. Needs both networks' beacons: a channel whose root is not heard
        is not joined, and my own network decides only once I know its root."""
        if self.apart or self.founded is None or self._on_its_way(centre):
            return None
        mine, best = (self.founded, self.channel), None
        for s in heard:
            if s.channel == self.channel or not in_network(s) or math.dist(s.pos, pos) > reach_m:
                continue
            b = beacon_of(s.channel)
            if b is None or b.apart or b.founded is None or b.channel != s.channel:
                continue
            if b.target is not None and math.dist(b.centre, b.target) > ARRIVED_M:
                continue
            rank = (b.founded, b.channel)
            if rank < mine and (best is None or rank < best):
                best = rank
        return None if best is None else best[1]

    def _on_its_way(self, centre: Vec2) -> bool:
        """My network's root is heading for a relocation target (an operator's move, a
        ground station's merge approach): it is not taken in on the way."""
        target, at = (self.target, centre) if self.is_root else (self.root_target, self.root_centre)
        return target is not None and (at is None or math.dist(at, target) > ARRIVED_M)

    def rejoined(self, now: float) -> None:
        """Back in velocity control: the root-loss grace runs from now (not while it
        waited on the ground or held)."""
        self.joined_at = max(self.joined_at, now)

    # --- hearing -----------------------------------------------------------------------
    def hear(
        self, entry: tuple[float, RootBeacon] | None, heard: Sequence[NodeState], now: float
    ) -> None:
        """What the network says, taken in before each decision: the channel's best fresh
        beacon (``entry``: when it arrived, and it) and the states heard."""
        if entry is not None:
            self.hear_beacon(entry[1], entry[0])
        self.hear_root_state(heard, now)

    def hear_beacon(self, beacon: RootBeacon | None, heard_at: float) -> None:
        """The channel's best fresh beacon (the gossip table keeps the best one) and when it
        arrived: the root counts as heard then, not whenever the table is read."""
        if beacon is None or beacon.channel != self.channel or beacon.root == self.node_id:
            return
        if self.is_root:
            mine = (self.epoch, -self.node_id)
            if beacon_rank(beacon) <= mine:
                return  # I lead this channel; that one will step down when it hears me
            self.is_root, self.target = False, None  # a better claim: follow it
        self.root_id, self.epoch = beacon.root, beacon.epoch
        self.root_centre, self.root_target = beacon.centre, beacon.target
        self.founded, self.apart = beacon.founded, beacon.apart
        if beacon.lattice_t0 is not None:  # its age by the root's clock, then on mine
            since = heard_at - (beacon.t - beacon.lattice_t0)
            if self.lattice_t0 is None or since < self.lattice_t0:
                self.lattice_t0 = since  # the earliest: a restarted root does not re-open it
        self.root_heard_at = max(self.root_heard_at, heard_at)

    def hear_root_state(self, heard: Sequence[NodeState], now: float) -> None:
        """My root announces another channel as a monitor (it merged): follow it there."""
        if self.is_root or self.root_id is None:
            return
        for s in heard:
            if s.id == self.root_id and s.role is Role.MONITOR and s.channel != self.channel:
                self.take_channel(s.channel, now)
                return

    def root_lost(
        self, heard: Sequence[NodeState], now: float, timeout_s: float, grace_s: float
    ) -> bool:
        """No beacon for ``timeout_s`` after one was heard (or for ``grace_s`` after joining
        when none ever was), or the root announced it is leaving."""
        if self.is_root:
            return False
        leaving = any(s.id == self.root_id and not in_network(s) for s in heard)
        if leaving:
            return True
        if self.root_heard_at == -math.inf:
            return now - self.joined_at > grace_s
        return now - self.root_heard_at > timeout_s

    def elect(self, heard: Sequence[NodeState], my_cohesion: float, now: float) -> int:
        """Pick the channel's new root among the members in the network (me included, the
        lost root excluded); become it if it is me. Returns the winner's id."""
        lost = self.root_id
        rows = [s for s in heard if s.channel == self.channel and s.id != lost and eligible(s)]
        ids = np.array([self.node_id, *(s.id for s in rows)], dtype=np.int64)
        values = np.array([my_cohesion, *(s.cohesion for s in rows)])
        values = np.round(values / ELECTION_RESOLUTION) * ELECTION_RESOLUTION
        winner = elect_root(ids, values, np.ones(ids.size, dtype=np.bool_))
        self.elections += 1
        self.epoch += 1
        if winner == self.node_id:  # coverage: the block stays where its root had it
            target = self.root_target if self.anchored else None
            self.is_root, self.root_id, self.target = True, self.node_id, target
            if self.founded is None:  # its founding never heard: the channel starts again
                self.founded = now
        else:  # give the winner a root_timeout to be heard before electing again
            self.root_id = winner
        self.root_heard_at = now
        return winner
