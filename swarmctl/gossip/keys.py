"""Zenoh key expressions of one fleet (ARCHITECTURE.md, "Wire formats").

Every state key carries the publisher's cell, ``swarm/{fleet}/state/{cx}/{cy}/{id}``, so
spatial sharding is purely a subscriber's choice: all states (``state/**``) or the 3 x 3
cells around it. Cells are ``cell_m`` wide (at least R_comm), so every neighbour within
R_comm is in the 3 x 3 block.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

_FLEET = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
Cell = tuple[int, int]


@dataclass(frozen=True)
class Keys:
    fleet: str
    cell_m: float

    def __post_init__(self) -> None:
        if not _FLEET.match(self.fleet):
            raise ValueError(f"fleet name {self.fleet!r}: use 1-64 letters, digits, - or _")
        if not (self.cell_m > 0 and math.isfinite(self.cell_m)):
            raise ValueError(f"cell size must be a positive number of metres, got {self.cell_m}")

    @property
    def base(self) -> str:
        return f"swarm/{self.fleet}"

    def cell_of(self, x: float, y: float) -> Cell:
        return math.floor(x / self.cell_m), math.floor(y / self.cell_m)

    def state(self, cell: Cell, node: int) -> str:
        return f"{self.base}/state/{cell[0]}/{cell[1]}/{node}"

    def states_in(self, cell: Cell) -> str:
        return f"{self.base}/state/{cell[0]}/{cell[1]}/*"

    @property
    def all_states(self) -> str:
        return f"{self.base}/state/**"

    def block(self, cell: Cell) -> set[Cell]:
        """The 3 x 3 cells around ``cell``."""
        cx, cy = cell
        return {(cx + dx, cy + dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1)}

    def root(self, channel: int) -> str:
        return f"{self.base}/root/{channel}"

    @property
    def all_roots(self) -> str:
        return f"{self.base}/root/*"

    def cmd(self, node: int) -> str:
        return f"{self.base}/cmd/{node}"

    def alive(self, node: int) -> str:
        return f"{self.base}/alive/{node}"

    @property
    def all_alive(self) -> str:
        return f"{self.base}/alive/*"

    def detect(self, node: int) -> str:
        return f"{self.base}/detect/{node}"

    @property
    def all_detections(self) -> str:
        return f"{self.base}/detect/*"

    def detect_ack(self, node: int) -> str:
        """The ground station's acknowledgements of ``node``'s detections."""
        return f"{self.base}/detack/{node}"

    def trace(self, node: int) -> str:
        return f"{self.base}/trace/{node}"

    @property
    def all_traces(self) -> str:
        return f"{self.base}/trace/*"

    @property
    def gcs_log(self) -> str:
        """Copies of the commands ground stations send and the Acks they get (recorders)."""
        return f"{self.base}/gcs/log"

    @staticmethod
    def last_int(key: str) -> int | None:
        """The node id or channel at the end of a key, if it is one, written as ``state``
        and ``alive`` write it: ASCII digits (``"²".isdigit()`` is true and ``int("²")``
        raises), at most 10 (an id is below 2**31; ``int`` raises on 4300 digits), no
        leading zero (``alive/007`` withdrawn must not make node 7 look gone)."""
        tail = key.rsplit("/", 1)[-1]
        digits = len(tail) <= 10 and tail.isascii() and tail.isdigit()
        return int(tail) if digits and (tail[0] != "0" or tail == "0") else None
