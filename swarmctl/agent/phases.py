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
    # the autopilot's own failsafe (geofence, battery, data link) chose the mode: hands off
    AUTOPILOT_FAILSAFE = "autopilot_failsafe"
    RETURNING = "returning"  # RTL
    LANDING = "landing"
    LINK_LOST = "link_lost"  # the autopilot is silent: not advertised as alive


VF_PHASES = frozenset({Phase.JOINING, Phase.MONITORING})
HANDS_OFF = frozenset({Phase.PILOT, Phase.AUTOPILOT_FAILSAFE})  # until an operator's command
AIRBORNE = frozenset({*VF_PHASES, Phase.HOLDING, *HANDS_OFF, Phase.RETURNING, Phase.LANDING})


class Custody(enum.StrEnum):
    """What this agent last did with its drone, kept on disk across a restart: a new agent
    on an airborne drone decides by it whose the hold it finds is."""

    NONE = "none"  # on the ground, or nothing known
    STREAMING = "streaming"  # flying it in velocity control (or taking off)
    HELD = "held"  # in a hold of its own on the way (back) into velocity control
    HELD_FOR_OPERATOR = "held_for_operator"  # in the hold an operator commanded: stays
    AUTO = "auto"  # in the landing or RTL it commanded (or found)
    RELEASED = "released"  # hands off: a pilot or the autopilot's failsafe has it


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
