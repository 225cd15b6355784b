"""The agent's phases (what it is doing with its drone) and its loop statistics."""

from __future__ import annotations

import enum
from collections import deque
from dataclasses import dataclass, field


class Phase(enum.StrEnum):
    CONNECTING = "connecting"  # no heartbeat or not ready yet
    ON_GROUND = "on_ground"  # ready, waiting for takeoff
    TAKING_OFF = "taking_off"
    JOINING = "joining"  # airborne in velocity control, waiting for its root's beacon
    MONITORING = "monitoring"  # flying the VF scheme
    HOLDING = "holding"  # autopilot hold (command, isolation): see hold_reason
    PILOT = "pilot"  # someone took the vehicle out of the agent's mode: hands off
    RETURNING = "returning"  # RTL
    LANDING = "landing"
    LINK_LOST = "link_lost"  # the autopilot is silent: not advertised as alive


VF_PHASES = frozenset({Phase.JOINING, Phase.MONITORING})
AIRBORNE = frozenset({*VF_PHASES, Phase.HOLDING, Phase.PILOT, Phase.RETURNING, Phase.LANDING})


@dataclass
class LoopStats:
    """How well the force loop keeps its schedule (for benchmarks and the debug trace)."""

    updates: int = 0
    overruns: int = 0  # periods skipped because an update came more than dT_m late
    lateness_s: deque[float] = field(default_factory=lambda: deque(maxlen=600))
    late_s: float = 0.0  # how late the update under way woke (its trace says)

    def late(self, seconds: float) -> None:
        """The force update under way woke ``seconds`` past its grid point."""
        self.lateness_s.append(seconds)
        self.late_s = seconds
