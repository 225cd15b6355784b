"""What the vehicle's reports say about whose it is: the pure readings ``decide`` takes
its hands-off and take-back decisions on (docs/agent.md, "Who is in charge")."""

from __future__ import annotations

import math

from swarmctl.agent.phases import Custody, Phase
from swarmctl.agent.settings import AgentSettings
from swarmctl.vehicle.types import FlightMode, LandedState, LossHold, Telemetry

# a setpoint silence at least this fraction of the autopilot's loss timeout, just before it
# left velocity control for its loss hold, is this agent's own stall (a 10 Hz stream is
# never silent for a quarter of a second unless its process stalled)
OWN_STALL = 0.5
# an RTL or a landing is followed as the phase that flies it, whoever chose it
AUTOPILOT_FLIES = {FlightMode.RTL: Phase.RETURNING, FlightMode.LAND: Phase.LANDING}


def battery_low(tel: Telemetry, settings: AgentSettings) -> bool:
    b = tel.battery_remaining
    return math.isfinite(b) and b < settings.low_battery


def is_airborne(tel: Telemetry) -> bool:
    if tel.landed is LandedState.UNKNOWN:
        return tel.altitude_rel_m > 2.0
    return tel.landed is not LandedState.ON_GROUND


def own_stall(loss: LossHold | None, tel: Telemetry, silence_s: float) -> bool:
    """A live agent's drone left velocity control for the hold the autopilot takes when the
    setpoints stop, and they had stopped for long enough just before: this agent's own
    stall caused it (its process starved), not a pilot or another failsafe."""
    return loss is not None and tel.mode is loss.mode and silence_s >= OWN_STALL * loss.timeout_s


def theirs(tel: Telemetry) -> Phase:
    """Whose a mode this agent did not choose is: the autopilot's failsafe's when it says
    one acts (heartbeat CRITICAL), else a pilot's (or another ground station's)."""
    return Phase.AUTOPILOT_FAILSAFE if tel.failsafe else Phase.PILOT


def found_phase(tel: Telemetry, custody: Custody, loss: LossHold | None) -> Phase | None:
    """What a vehicle heard again (a connect, a restart, a link back) is doing, as a phase;
    None: take control back. Its RTL or landing is followed. Taken back: GUIDED/OFFBOARD,
    a hold of this agent's own, and the loss hold a dead agent leaves (custody streaming,
    the autopilot's loss mode), or a stick mode with no transmitter a dead agent's PX4
    may fall back to (nobody flies it, and it sinks). The hold an operator commanded
    stays (HOLDING); any other mode, or whatever the drone does once custody was given
    up, is someone else's (``theirs``)."""
    if not is_airborne(tel):
        return Phase.ON_GROUND
    mode = tel.mode
    if mode in AUTOPILOT_FLIES:
        return AUTOPILOT_FLIES[mode]
    if custody is Custody.RELEASED:
        return theirs(tel)
    streaming = custody is Custody.STREAMING
    if mode is FlightMode.GUIDED:
        return None
    if mode is FlightMode.HOLD:
        if custody is Custody.HELD_FOR_OPERATOR:
            return Phase.HOLDING
        if custody is Custody.HELD or (streaming and loss is not None and loss.mode is mode):
            return None
    if mode is FlightMode.MANUAL and streaming and tel.rc_link is False:
        return None
    return theirs(tel)
