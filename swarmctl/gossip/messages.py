"""What drones and the ground station say to each other: versioned, typed, compact.

Each message is a msgspec struct encoded as a MessagePack array whose first element is a
``kind.version`` tag; a new version is a new tag, so an old drone drops a message it does
not understand instead of misreading it. ``to_json`` gives the debug form. Decoding
never raises: malformed or unknown payloads come back as ``None`` and are counted by the
caller.
"""

from __future__ import annotations

import enum
import math
from typing import Annotated

import msgspec
from msgspec import Meta

Vec2 = tuple[float, float]
NodeId = Annotated[int, Meta(ge=0, lt=2**31)]


class Role(enum.StrEnum):
    ROOT = "root"
    MONITOR = "monitor"


class Flag(enum.IntFlag):
    """Conditions a node announces with its state."""

    NONE = 0
    LEAVING = 1  # low battery or told to land: do not count on me
    HOLDING = 2  # holding position (isolation, command)
    VEHICLE_LINK_LOST = 4  # my autopilot is silent: my position may be stale
    LOW_BATTERY = 8
    ON_GROUND = 16  # landed or not yet taken off


class Action(enum.StrEnum):
    RELOCATE = "relocate"  # root: move the centre to ``point``
    SET_CHANNEL = "set_channel"  # join ``channel`` (as its root when ``channel`` == my id)
    MERGE_INTO = "merge_into"  # my channel merges into ``channel``
    TAKEOFF = "takeoff"  # climb to my altitude layer and join my channel
    HOLD = "hold"
    RESUME = "resume"
    LAND = "land"
    RTL = "rtl"
    # the ground station's new command key (``key``, its public half), signed by the one
    # it replaces: handled by the drone's gossip node, never by its flight decisions
    ROTATE_KEY = "rotate_key"


class _Message(msgspec.Struct, array_like=True, frozen=True, forbid_unknown_fields=True):
    """Every message: a compact array on the wire, immutable, strict about its fields."""


class NodeState(_Message, tag="state.2"):
    id: NodeId
    channel: NodeId
    role: Role
    t: float  # sender's clock (s), shared time base
    seq: int  # per-sender sequence number, to drop reordered or repeated states
    pos: Vec2  # drone position, swarm ENU (m)
    centre: Vec2  # circle centre, swarm ENU (m)
    vel: Vec2  # horizontal velocity, swarm ENU (m/s)
    alt_m: float  # height above the fleet origin
    cohesion: float  # C(i), eq. (6)
    battery: float  # 0..1, NaN if unknown
    mode: str  # FlightMode value
    flags: int = 0  # Flag bits
    phase: str = ""  # the agent's phase (swarmctl.agent.phases.Phase), for the operator
    why: str = ""  # hands off (phase pilot, autopilot_failsafe): whose the drone is, and why


# a node announcing any of these is not part of the network's forces
NOT_IN_NETWORK = Flag.LEAVING | Flag.VEHICLE_LINK_LOST | Flag.ON_GROUND
_NOT_IN_NETWORK = int(NOT_IN_NETWORK)  # plain int: an IntFlag "&" costs a microsecond


def in_network(state: NodeState) -> bool:
    """Whether a drone's announced state counts in the network (forces, elections, roots)."""
    return not (state.flags & _NOT_IN_NETWORK)


def eligible(state: NodeState) -> bool:
    """Can lead a channel (a root election, a split's new root): in the network, not
    holding, battery not low."""
    return in_network(state) and not state.flags & (Flag.HOLDING | Flag.LOW_BATTERY)


class RootBeacon(_Message, tag="beacon.1"):
    channel: NodeId
    root: NodeId
    t: float
    seq: int
    centre: Vec2
    target: Vec2 | None  # relocation target, None when holding still
    epoch: int  # bumped on every change of root or target, so old beacons lose
    # coverage mode: when (sender's clock) the network's lattice began to form; its net
    # opens from there (core.lattice), None: not begun, or not coverage mode
    lattice_t0: float | None = None
    # when (sender's clock) the channel was founded, kept through elections: of two
    # networks that meet, the older takes the other in (agent.membership); None: unknown
    founded: float | None = None
    apart: bool = False  # split off on purpose: joins no other network, nor is joined, by itself


class Command(_Message, tag="cmd.1"):
    id: str  # unique per command; repeating a command id is idempotent
    target: NodeId  # the node it is for
    action: Action
    t: float  # issue time (s)
    point: Vec2 | None = None  # relocate
    channel: NodeId | None = None  # set_channel, merge_into
    key: str | None = None  # rotate_key: the new public key (hex)


class Ack(_Message, tag="ack.1"):
    command_id: str
    node: NodeId
    ok: bool
    reason: str = ""


class Detection(_Message, tag="detect.1"):
    node: NodeId
    t: float  # when it was seen (the detector's frame time, Unix seconds)
    pos: Vec2  # where the drone was
    target: Vec2  # where it saw the event
    kind: str = "event"
    # (seq, confidence, sigma_m came with delivery, as defaults under the same tag: the
    # simulator's recorded detections still decode)
    seq: int = 0  # with ``node``, its id: the ground station takes each (node, seq) once
    confidence: float = 1.0  # the detector's, 0..1
    sigma_m: float = 0.0  # the place's uncertainty (1 sigma, horizontal), metres
    epoch: int = 0  # the drone's queue file's random id: (node, epoch, seq) is one report


class DetectionAck(_Message, tag="detack.1"):
    """A ground station has stored these detections of ``node``: it may forget them.
    Signed with the ground station's key: a captured drone must not make others drop
    what they saw."""

    node: NodeId
    seqs: list[int]
    t: float
    epoch: int = 0  # of the drone's queue the seqs count in


class ControlTrace(_Message, tag="trace.1"):
    """Why a drone moved as it did: one force update's terms (the debug topic)."""

    node: NodeId
    t: float
    phase: str
    neighbours: int  # rows of its channel within R_comm that counted
    f_circle: Vec2  # eq. (3)
    f_formation: Vec2  # sum of eq. (4)
    f_cohesion: Vec2  # sum of eq. (5) plus the orphan pull
    v_vf: Vec2  # the VF step as a velocity (m/s)
    v_separation: Vec2  # the minimum-separation repulsion (m/s)
    v_setpoint: Vec2  # what was sent, fenced and clamped (m/s)
    late_s: float = 0.0  # how late this update woke past its dT_m grid point (starved loop)
    # (late_s came later, with a default under the same tag: old traces still decode;
    # an older reader drops new ones, counted as malformed: a debug topic, not flight data)


Message = NodeState | RootBeacon | Command | Ack | Detection | DetectionAck | ControlTrace
_encoder = msgspec.msgpack.Encoder()
_decoder = msgspec.msgpack.Decoder(Message)
_json_decoder = msgspec.json.Decoder(Message)


def encode(msg: Message) -> bytes:
    return _encoder.encode(msg)


def decode(data: bytes) -> Message | None:
    """The message in ``data``, or None if it is not one we understand."""
    try:
        msg = _decoder.decode(data)
    except (msgspec.DecodeError, msgspec.ValidationError, ValueError, TypeError):
        return None
    return msg if _finite(msg) else None


def to_json(msg: Message) -> str:
    return msgspec.json.encode(msg).decode()


def from_json(text: str) -> Message | None:
    try:
        msg = _json_decoder.decode(text)
    except (msgspec.DecodeError, msgspec.ValidationError, ValueError, TypeError):
        return None
    return msg if _finite(msg) else None


def _finite(msg: Message) -> bool:
    """NaN or infinite positions are no information: drop them like malformed data."""
    if isinstance(msg, NodeState):
        values = (msg.t, *msg.pos, *msg.centre, *msg.vel, msg.alt_m, msg.cohesion)
    elif isinstance(msg, RootBeacon):
        lattice = () if msg.lattice_t0 is None else (msg.lattice_t0,)
        if lattice and not msg.lattice_t0 <= msg.t:
            return False  # a lattice begun after its own beacon was sent: no information
        # (``founded`` is the founder's clock, carried on by elected roots whose clocks
        # may lag it: only finite, it orders channels and is never compared with ``t``)
        founded = () if msg.founded is None else (msg.founded,)
        values = (msg.t, *msg.centre, *(msg.target or ()), *lattice, *founded)
    elif isinstance(msg, Command):
        values = (msg.t, *(msg.point or ()))
    elif isinstance(msg, Detection):
        values = (msg.t, *msg.pos, *msg.target, msg.confidence, msg.sigma_m)
    elif isinstance(msg, DetectionAck):
        values = (msg.t,)
    elif isinstance(msg, ControlTrace):
        values = (msg.t, *msg.f_circle, *msg.f_formation, *msg.f_cohesion, *msg.v_setpoint)
    else:
        values = ()
    return all(math.isfinite(v) for v in values)


# --- hostile values ----------------------------------------------------------------------
# Bounds a correctly signed message must keep to be taken. ``decode`` drops NaN and inf;
# these catch the finite absurdities a buggy or compromised fleet member can still sign:
# a centre at 1e308 m, an epoch of 2**64 - 1 (a member that follows it and is then elected
# overflows the beacon encoder: no beacons any more), a 1 MB command id kept in the
# answered-commands cache. Wide enough never to refuse a real drone: any point of the Earth
# is within 1.3e7 m of the fleet origin, MAVLink's int8 battery percent reaches 1.27.
MAX_COORD_M = 1e8  # positions, centres, targets, points, altitudes; cohesion too
MAX_SPEED_M_S = 1e3  # announced velocities (MAVLink's int16 cm/s reaches 327 m/s)
MAX_TIME_S = 1e11  # message clocks: the year 5138 on the Unix clock
MAX_COUNT = 2**53  # seq, epoch: exact as floats, never reached by counting
MAX_FLAGS = 2**31
MAX_BATTERY = 2.0  # 0..1 with slack; NaN (unknown) passes
MAX_TEXT = 256  # mode, phase, command id, detection kind
MAX_ACKED = 1024  # detection seqs in one ack


def _in(v: Vec2, limit: float) -> bool:
    """Both components within +-limit (False for NaN: every comparison with it is)."""
    return -limit <= v[0] <= limit and -limit <= v[1] <= limit


def sane(msg: Message) -> bool:
    """Whether ``msg``'s values are ones a drone could mean (the hub drops the rest as
    "refused hostile"). Runs for every message: plain comparisons, about a microsecond."""
    m, t = MAX_COORD_M, MAX_TIME_S
    if isinstance(msg, NodeState):
        return (
            _in(msg.pos, m) and _in(msg.centre, m) and _in(msg.vel, MAX_SPEED_M_S)
            and -m <= msg.alt_m <= m and -m <= msg.cohesion <= m
            and not abs(msg.battery) > MAX_BATTERY and -t <= msg.t <= t
            and 0 <= msg.seq <= MAX_COUNT and 0 <= msg.flags < MAX_FLAGS
            and len(msg.mode) <= MAX_TEXT and len(msg.phase) <= MAX_TEXT
        )  # fmt: skip
    if isinstance(msg, RootBeacon):
        return (
            _in(msg.centre, m) and (msg.target is None or _in(msg.target, m))
            and -t <= msg.t <= t and (msg.lattice_t0 is None or -t <= msg.lattice_t0 <= t)
            and (msg.founded is None or -t <= msg.founded <= t)
            and 0 <= msg.seq <= MAX_COUNT and 0 <= msg.epoch <= MAX_COUNT
        )  # fmt: skip
    if isinstance(msg, Command):
        return (
            -t <= msg.t <= t and (msg.point is None or _in(msg.point, m))
            and 0 < len(msg.id) <= MAX_TEXT and (msg.key is None or len(msg.key) <= MAX_TEXT)
        )  # fmt: skip
    if isinstance(msg, Detection):
        return (
            -t <= msg.t <= t and _in(msg.pos, m) and _in(msg.target, m)
            and len(msg.kind) <= MAX_TEXT and 0 <= msg.seq <= MAX_COUNT
            and 0.0 <= msg.confidence <= 1.0 and 0.0 <= msg.sigma_m <= m
            and 0 <= msg.epoch <= MAX_COUNT
        )  # fmt: skip
    if isinstance(msg, DetectionAck):
        return (
            -t <= msg.t <= t and len(msg.seqs) <= MAX_ACKED and 0 <= msg.epoch <= MAX_COUNT
            and all(0 <= s <= MAX_COUNT for s in msg.seqs)
        )  # fmt: skip
    if isinstance(msg, ControlTrace):  # the debug topic: finite (a NaN breaks JSON views)
        values = (msg.t, *msg.v_vf, *msg.v_separation, msg.late_s)
        return msg.neighbours >= 0 and all(math.isfinite(v) for v in values)
    return True  # an Ack: only its command's sender reads it
