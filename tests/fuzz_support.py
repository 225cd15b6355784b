"""What the fuzz tests share: well-formed wire messages as raw arrays, the field values no
drone could mean, and a tally of inputs tried and what each door counted.

Messages are built as plain lists (``encode_raw``) rather than structs so that a test can
put any value of any type at any position, or drop and add elements: what arrives from a
buggy or hostile fleet member is not limited to what our own classes can express.
"""

from __future__ import annotations

import math
import time
from collections import Counter, defaultdict
from collections.abc import Iterator, Mapping

import msgspec

from swarmctl.gossip.security import CommandSigner, FleetKey, Signer
from tests.keys import GCS

KEY = FleetKey(b"f" * 32)
SEAL = Signer(KEY, time.time)
COMMAND_SEAL = CommandSigner(GCS, time.time)
NAN, INF = math.nan, math.inf

# --- inputs tried and what was counted, per door ------------------------------------------
TALLY: defaultdict[str, Counter[str]] = defaultdict(Counter)


def record(door: str, counts: Mapping[str, int]) -> None:
    """Add one example's counts (``inputs`` and counter increases) to the door's total."""
    TALLY[door].update({k: v for k, v in counts.items() if v})


def report(prefix: str) -> str:
    """The totals of the doors whose name starts with ``prefix`` (printed with -s)."""
    lines = [f"fuzz totals ({prefix}*):"]
    for door in sorted(d for d in TALLY if d.startswith(prefix)):
        counts = ", ".join(f"{k}={v}" for k, v in sorted(TALLY[door].items()))
        lines.append(f"  {door}: {counts}")
    return "\n".join(lines)


def increase(before: Mapping[str, int], after: Mapping[str, int]) -> Counter[str]:
    return Counter({k: after[k] - before.get(k, 0) for k in after if after[k] != before.get(k, 0)})


# --- well-formed messages as raw arrays ---------------------------------------------------
def state(node: int = 2, **kw: object) -> list[object]:
    """A NodeState (state.2) as its wire array; ``kw`` replaces fields by name."""
    fields = {
        "id": node, "channel": 0, "role": "monitor", "t": time.time(), "seq": 1,
        "pos": [10.0, 10.0], "centre": [10.0, 10.0], "vel": [0.0, 0.0], "alt_m": 20.0,
        "cohesion": 30.0, "battery": 0.9, "mode": "guided", "flags": 0, "phase": "monitoring",
    }  # fmt: skip
    return ["state.2", *{**fields, **kw}.values()]


def beacon(channel: int = 2, **kw: object) -> list[object]:
    fields = {
        "channel": channel, "root": channel, "t": time.time(), "seq": 1, "centre": [10.0, 10.0],
        "target": None, "epoch": 1, "lattice_t0": None, "founded": None, "apart": False,
    }  # fmt: skip
    return ["beacon.1", *{**fields, **kw}.values()]


def command(target: int = 1, **kw: object) -> list[object]:
    fields = {"id": "cmd-1", "target": target, "action": "hold", "t": time.time(),
              "point": None, "channel": None, "key": None}  # every field: one more is too long
    return ["cmd.1", *{**fields, **kw}.values()]


def detection(node: int = 2, **kw: object) -> list[object]:
    fields = {"node": node, "t": time.time(), "pos": [1.0, 2.0], "target": [3.0, 4.0],
              "kind": "event", "seq": 1, "confidence": 0.5, "sigma_m": 2.0,
              "epoch": 7}  # fmt: skip
    return ["detect.1", *{**fields, **kw}.values()]


def trace(node: int = 2, **kw: object) -> list[object]:
    zero = [0.0, 0.0]
    fields = {"node": node, "t": time.time(), "phase": "monitoring", "neighbours": 1,
              "f_circle": zero, "f_formation": zero, "f_cohesion": zero, "v_vf": zero,
              "v_separation": zero, "v_setpoint": zero, "late_s": 0.0}  # fmt: skip
    return ["trace.1", *{**fields, **kw}.values()]


def ack(node: int = 2, **kw: object) -> list[object]:
    fields = {"command_id": "cmd-1", "node": node, "ok": True, "reason": ""}
    return ["ack.1", *{**fields, **kw}.values()]


BUILD = {"state": state, "beacon": beacon, "command": command, "detection": detection,
         "trace": trace, "ack": ack}  # fmt: skip


def encode_raw(fields: list[object]) -> bytes:
    return msgspec.msgpack.encode(fields)


def sealed(body: bytes) -> bytes:
    """Signed with the fleet key, as a fleet member's hub signs (fresh nonce and time)."""
    return SEAL.seal(body)


def command_sealed(body: bytes) -> bytes:
    """Signed with the ground station's command key, as its hub signs a command."""
    return COMMAND_SEAL.seal(body)


# --- values no drone could mean, per field ------------------------------------------------
_IDS = [-1, 2**31, 2**63, 1.5, "2", None, True]
_TIMES = [NAN, INF, -INF, 1e308, -1e308, 2e11, "1", None]
_COUNTS = [-1, 2**53 + 1, 2**64 - 1, 1.5, "1", None]
_VECS = [[NAN, 0.0], [0.0, INF], [1e308, 0.0], [0.0, -1e9], [0.0], [0.0, 0.0, 0.0], [],
         "xy", None, ["a", "b"]]  # fmt: skip
_LONG = "x" * 300
_TAGS = ["state.1", "state.3", "State.2", "beacon.2", "", 2, None]

BAD: dict[str, dict[str, list[object]]] = {
    "state": {
        "id": _IDS, "channel": _IDS, "role": ["king", "", "ROOT", 3, None], "t": _TIMES,
        "seq": _COUNTS, "pos": _VECS, "centre": _VECS,
        "vel": [[NAN, 0.0], [1e4, 0.0], [0.0, -INF], [0.0], None],
        "alt_m": [NAN, INF, 1e308, -1e9, "x"], "cohesion": [NAN, -INF, 1e308, 1e9],
        "battery": [INF, -INF, 1e308, -5.0, 50.0, "full"], "mode": [3, None, _LONG],
        "flags": [-1, 2**31, 2**64 - 1, 1.5, "1"], "phase": [5, None, _LONG],
    },
    "beacon": {
        "channel": _IDS, "root": _IDS, "t": _TIMES, "seq": _COUNTS, "centre": _VECS,
        "target": [v for v in _VECS if v is not None],
        "epoch": [-1, 2**53 + 1, 2**64 - 1, 1.5, "1"], "lattice_t0": [NAN, INF, -1e308, "0"],
        "founded": [NAN, INF, -1e308, 1e308, "0"], "apart": [2, "yes", None],
    },
    "command": {
        "id": ["", _LONG, 5, None], "target": _IDS,
        "action": ["fly", "", "RELOCATE", 3, None], "t": _TIMES,
        "point": [v for v in _VECS if v is not None], "channel": [-1, 2**31, 2**40, 1.5, "1"],
    },
    "detection": {
        "node": _IDS, "t": _TIMES, "pos": _VECS, "target": _VECS, "kind": [3, None, _LONG],
        "seq": [-1, 2**60, 1.5, "1", None], "confidence": [NAN, INF, 1.5, -0.1, "high", None],
        "sigma_m": [NAN, INF, -1.0, 1e12, None], "epoch": [-1, 2**60, 1.5, "7", None],
    },
    "trace": {
        "node": _IDS, "t": [NAN, INF, "1", None], "phase": [3, None], "neighbours": [-1, 1.5],
        "f_circle": _VECS[:2] + _VECS[4:], "v_vf": [[NAN, 0.0], [0.0]], "late_s": [NAN, INF],
    },
    "ack": {"node": _IDS, "ok": ["yes", 1, None], "reason": [5, None]},
}  # fmt: skip

# unusual but meaningful: a real drone may send these, and they must be taken
ODD: dict[str, list[object]] = {
    "pos": [[-500.0, -1e7], [1e7, 0.0], [0.0, -0.0]], "centre": [[-1e7, 1e7]],
    "vel": [[-300.0, 300.0]], "alt_m": [-100.0, 1e6], "cohesion": [-3.0, 0.0, 1e6],
    "battery": [NAN, 0.0, 1.27], "mode": ["warp", ""], "phase": ["dancing", ""],
    "flags": [2**20, 31], "seq": [0, 2**53], "t": [0, 1.0],
}  # fmt: skip


def key_id(kind: str, fields: list[object]) -> int:
    """The id the door's key should carry: the message's own when it is a valid one."""
    at = 2 if kind == "command" else 1
    value = fields[at] if len(fields) > at else None
    ok = isinstance(value, int) and not isinstance(value, bool) and 0 <= value < 2**31
    return value if ok else 2


def every_bad_field() -> Iterator[tuple[str, str, object, list[object]]]:
    """(kind, field, value, message) for every bad value of every field: the enumeration
    the end-to-end test sends once each."""
    for kind, fields in BAD.items():
        for name, values in fields.items():
            for value in values:
                yield kind, name, value, BUILD[kind](**{name: value})
