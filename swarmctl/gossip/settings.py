"""The gossip section of the config: plain data, importable without Zenoh."""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec
from msgspec import Meta

Positive = Annotated[float, Meta(gt=0)]


class GossipSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    fleet: str = "swarm"
    neighbour_timeout_s: Positive = 3.0  # SPEC 6: a neighbour silent this long is dropped
    timestamp_window_s: Positive = 5.0  # signed messages older or newer than this: refused
    # states and detections signed too (beacons, Acks and commands always are); false is
    # accepted only with every Zenoh endpoint on loopback (a test or a bench)
    sign_states: bool = True
    sharding: Literal["auto", "on", "off"] = "auto"
    shard_above: Annotated[int, Meta(ge=1)] = 200  # "auto": shard fleets larger than this
    cell_m: Positive = 200.0  # shard cell side; must be >= R_comm
    command_timeout_s: Positive = 2.0

    def sharded(self, fleet_size: int) -> bool:
        return self.sharding == "on" or (self.sharding == "auto" and fleet_size > self.shard_above)
