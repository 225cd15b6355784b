"""The agent's decisions (swarmctl.agent.decide) on a virtual clock: no loops, no sleeps.

A ``Drive`` feeds ``decide`` what the shell would (supervisor ticks, operations ending,
commands) and keeps what it answers. Every transition of ``TRANSITIONS`` is reached by a
scenario here (the last test checks that), and so is every row of docs/agent.md's
failsafe table.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import pytest

from swarmctl.agent import decide as core
from swarmctl.agent.decide import Hold, Op, Phase
from swarmctl.agent.phases import AIRBORNE, Custody
from swarmctl.config import load_config
from swarmctl.geo import Enu
from swarmctl.gossip.messages import Action
from swarmctl.vehicle.types import FlightMode, LandedState, LossHold, Telemetry

SETTINGS = load_config("configs/live.yaml").agent
ME = 3
SEEN: set[tuple[Phase, Phase]] = set()  # every transition any Drive made


def telemetry(
    t: float,
    mode: FlightMode = FlightMode.GUIDED,
    landed: LandedState = LandedState.IN_AIR,
    armed: bool = True,
    battery: float = 0.9,
    alt: float = 20.0,
    failsafe: bool = False,
    rc_link: bool | None = None,
) -> Telemetry:
    return Telemetry(
        time_s=t, position=Enu(300.0, 300.0, alt), altitude_rel_m=alt, velocity=Enu(0, 0, 0),
        heading_deg=0.0, armed=armed, mode=mode, landed=landed, battery_remaining=battery,
        battery_voltage_v=math.nan, gps_fix=3, satellites=12, failsafe=failsafe,
        rc_link=rc_link,
    )  # fmt: skip


ON_GROUND = {"landed": LandedState.ON_GROUND, "armed": False, "alt": 0.0}
LOSS = LossHold(FlightMode.HOLD, 0.5)  # PX4: Hold 0.5 s after the last setpoint


@dataclass
class Drive:
    """One agent's decisions, driven by hand on a virtual clock."""

    fleet_size: int | None = 5
    auto_takeoff: bool = False
    now: float = 10_000.0  # the shared clock
    mono: float = 500.0  # the monotonic clock
    vehicle: dict = field(default_factory=dict)  # telemetry() keywords of the vehicle now
    root_known: bool = True  # the network: its root's beacon is heard
    actions: list[core.Do] = field(default_factory=list)

    ignore_failsafe: bool = False  # link.autopilot_failsafe: ignore
    loss: LossHold | None = None  # the autopilot's loss hold (PX4: LOSS)

    def __post_init__(self) -> None:
        settings = msgspec.structs.replace(SETTINGS, auto_takeoff=self.auto_takeoff)
        self.rules = core.Rules(ME, settings, self.fleet_size, self.ignore_failsafe)
        self.state = core.initial(self.now, self.mono)

    def feed(self, event: core.Input) -> list[core.Do]:
        self.state, out = core.decide(self.state, event, self.rules)
        assert core.ILLEGAL not in logged(out), out
        for a in out:
            if isinstance(a, core.Log) and a.what == "phase":
                SEEN.add((Phase(a.fields["old"]), Phase(a.fields["new"])))
        self.actions += out
        return out

    def wait(self, seconds: float) -> None:
        self.now += seconds
        self.mono += seconds

    def tel(self) -> Telemetry:
        return telemetry(self.mono, **self.vehicle)

    def sense(self, healthy: bool = True, fresh: bool = True, streaming: bool | None = None,
              network: bool = True, root_known: bool | None = None, root_lost: bool = False,
              others: bool = True, duplicate: bool = False, silence: float = 0.0,
              notice: str = "") -> list[core.Do]:  # fmt: skip
        tel = self.tel()
        root_known = self.root_known if root_known is None else root_known
        if streaming is None:  # the link streams while the vehicle is in GUIDED/OFFBOARD
            streaming = tel.mode is FlightMode.GUIDED and self.state.phase in core.VF_PHASES
        return self.feed(core.Sense(
            now=self.now, mono=self.mono, tel=tel if fresh and healthy else None, latest=tel,
            link_healthy=healthy, streaming=streaming, heard_network=network,
            root_known=root_known, root_lost=root_lost, others_in_channel=others,
            duplicate_id=duplicate, silence_s=silence, notice=notice,
        ))  # fmt: skip

    def tick(self, seconds: float, **kw) -> list[core.Do]:
        """Supervisor ticks (every 0.2 s) for ``seconds``; everything they returned."""
        out: list[core.Do] = []
        for _ in range(round(seconds / 0.2)):
            self.wait(0.2)
            out += self.sense(**kw)
        return out

    def end(self, op: Op, ok: bool = True, reason: str = "", cancelled: bool = False,
            seq: int | None = None, failsafe: str = "",
            custody: Custody = Custody.NONE) -> list[core.Do]:  # fmt: skip
        """``op`` ended (a connect's: with the autopilot's failsafe problem, the recorded
        custody, and the loss hold of ``self.loss``)."""
        running = self.state.running
        assert seq is not None or (running is not None and running.op is op), (op, running)
        connection = core.Connection(failsafe, self.loss, custody) if op is Op.CONNECT else None
        return self.feed(core.OpDone(
            seq=seq if seq is not None else running.seq, op=op, now=self.now, mono=self.mono,
            ok=ok, reason=reason, cancelled=cancelled, latest=self.tel(), connection=connection,
        ))  # fmt: skip

    def command(self, action: Action, is_root: bool = False, **kw) -> list[core.Do]:
        return self.feed(core.CommandIn(action=action, now=self.now, mono=self.mono,
                                        is_root=is_root, channel=0, **kw))  # fmt: skip

    # --- getting somewhere ----------------------------------------------------------------
    def connected(self, custody: Custody = Custody.NONE, **vehicle) -> Drive:
        self.vehicle = vehicle or dict(ON_GROUND)
        assert started(self.sense()) == [Op.CONNECT]
        self.end(Op.CONNECT, custody=custody)
        return self

    def flying(self, monitoring: bool = True) -> Drive:
        """Connected, taken off by command, joining, and (once its root is heard) monitoring."""
        self.connected()
        assert started(self.command(Action.TAKEOFF)) == [Op.TAKEOFF]
        self.vehicle = {}
        assert started(self.end(Op.TAKEOFF)) == [Op.RESUME]  # climbed: enter velocity control
        self.end(Op.RESUME)
        assert self.state.phase is Phase.JOINING
        if monitoring:
            self.wait(0.2)
            self.sense(root_known=True)
            assert self.state.phase is Phase.MONITORING
        return self

    def reach(self, phase: Phase) -> Drive:
        """The drone in ``phase``, by the usual way there."""
        if phase is Phase.CONNECTING:
            return self
        if phase is Phase.ON_GROUND:
            return self.connected()
        if phase is Phase.TAKING_OFF:
            self.connected().command(Action.TAKEOFF)
            return self
        self.flying(monitoring=phase is not Phase.JOINING)
        self.root_known = phase is not Phase.JOINING  # joining: no beacon heard yet
        if phase in core.VF_PHASES:
            return self
        if phase is Phase.LINK_LOST:
            self.wait(0.2)
            self.sense(healthy=False)
            return self
        action = {Phase.HOLDING: Action.HOLD, Phase.LANDING: Action.LAND,
                  Phase.RETURNING: Action.RTL}.get(phase)  # fmt: skip
        if action is not None:
            op = started(self.command(action))[0]
            self.vehicle = {"mode": {Action.HOLD: FlightMode.HOLD, Action.LAND: FlightMode.LAND,
                                     Action.RTL: FlightMode.RTL}[action]}  # fmt: skip
            self.end(op)
            return self
        if phase is Phase.AUTOPILOT_FAILSAFE:
            self.vehicle = {"mode": FlightMode.HOLD, "failsafe": True}
        else:
            assert phase is Phase.PILOT
            self.vehicle = {"mode": FlightMode.MANUAL, "rc_link": True}
        self.tick(1.4)
        assert self.state.phase is phase
        return self


def started(actions: list[core.Do]) -> list[Op]:
    return [a.running.op for a in actions if isinstance(a, core.Start)]


def answers(actions: list[core.Do]) -> list[tuple[bool, str]]:
    return [(a.ok, a.text) for a in actions if isinstance(a, core.Answer)]


def logged(actions: list[core.Do]) -> list[str]:
    return [a.what for a in actions if isinstance(a, core.Log)]


# --- connecting ------------------------------------------------------------------------------
HOLD, FAILSAFE_HOLD = {"mode": FlightMode.HOLD}, {"mode": FlightMode.HOLD, "failsafe": True}
C = Custody


@pytest.mark.parametrize(
    ("vehicle", "custody", "loss", "phase", "then"),
    [
        (ON_GROUND, C.STREAMING, LOSS, Phase.ON_GROUND, []),
        ({"mode": FlightMode.GUIDED}, C.NONE, None, Phase.CONNECTING, [Op.RESUME]),  # rejoins
        ({"mode": FlightMode.GUIDED}, C.RELEASED, None, Phase.PILOT, []),  # given up before
        # a hold: whose it is comes from the previous agent's record, not from the mode
        (HOLD, C.NONE, None, Phase.PILOT, []),  # nothing known: someone else's
        (FAILSAFE_HOLD, C.NONE, LOSS, Phase.AUTOPILOT_FAILSAFE, []),
        (HOLD, C.HELD, None, Phase.CONNECTING, [Op.RESUME]),  # its own hold (an exit hold)
        (HOLD, C.HELD_FOR_OPERATOR, None, Phase.HOLDING, []),  # the operator's: it stays
        (FAILSAFE_HOLD, C.STREAMING, LOSS, Phase.CONNECTING, [Op.RESUME]),  # PX4, agent died
        (HOLD, C.STREAMING, None, Phase.PILOT, []),  # ArduCopter: BRAKE/LOITER is someone's
        (HOLD, C.RELEASED, LOSS, Phase.PILOT, []),  # a pilot had it when the agent ended
        (FAILSAFE_HOLD, C.RELEASED, LOSS, Phase.AUTOPILOT_FAILSAFE, []),  # a geofence Hold
        (HOLD, C.AUTO, LOSS, Phase.PILOT, []),  # in its RTL, now held: not by it
        # PX4's Position fallback with no transmitter (nobody flies it, it sinks)
        ({"mode": FlightMode.MANUAL, "rc_link": False}, C.STREAMING, LOSS, Phase.CONNECTING,
         [Op.RESUME]),
        ({"mode": FlightMode.MANUAL, "rc_link": False}, C.NONE, LOSS, Phase.PILOT, []),
        ({"mode": FlightMode.MANUAL, "rc_link": True}, C.STREAMING, LOSS, Phase.PILOT, []),
        ({"mode": FlightMode.RTL}, C.RELEASED, None, Phase.RETURNING, []),
        ({"mode": FlightMode.LAND}, C.NONE, None, Phase.LANDING, []),
    ],
)
def test_a_connected_vehicle_is_taken_up_where_it_is(vehicle, custody, loss, phase, then):
    d = Drive(loss=loss)
    d.vehicle = vehicle
    assert started(d.sense()) == [Op.CONNECT]
    assert d.sense() == []  # one connect at a time
    out = d.end(Op.CONNECT, custody=custody)
    assert any(isinstance(a, core.Present) and a.alive for a in out)
    assert d.state.phase is phase and started(out) == then
    if phase is Phase.HOLDING:
        assert d.state.hold is Hold.COMMAND and d.state.custody is C.HELD_FOR_OPERATOR
        assert d.tick(2.0) == []  # no rejoin from the operator's hold
    if phase in (Phase.PILOT, Phase.AUTOPILOT_FAILSAFE):
        assert d.state.custody is C.RELEASED and d.state.why
        assert started(d.tick(2.0)) == []  # hands off
    if then:
        d.end(Op.RESUME)
        assert d.state.phase is Phase.JOINING and d.state.custody is C.STREAMING


def test_auto_takeoff_never_takes_off_again_a_drone_it_found_flying():
    """A restarted agent with auto_takeoff finds its drone airborne (a pilot's): once that
    drone lands, it stays landed, as one the agent flew itself."""
    d = Drive(auto_takeoff=True)
    d.connected(custody=C.RELEASED, mode=FlightMode.HOLD)
    assert d.state.phase is Phase.PILOT and d.state.took_off
    d.vehicle = dict(ON_GROUND)
    assert started(d.tick(3.0)) == [] and d.state.phase is Phase.ON_GROUND


def test_a_resume_that_fails_while_connecting_connects_again():
    d = Drive()
    d.vehicle = {"mode": FlightMode.GUIDED}
    d.sense()
    d.end(Op.CONNECT)
    d.end(Op.RESUME, ok=False, reason="GUIDED refused")
    assert d.state.phase is Phase.CONNECTING
    assert started(d.sense()) == [Op.CONNECT]


# --- taking off ------------------------------------------------------------------------------
def test_a_takeoff_command_arms_climbs_and_joins():
    d = Drive().connected()
    out = d.command(Action.TAKEOFF)
    assert started(out) == [Op.TAKEOFF] and d.state.phase is Phase.TAKING_OFF
    assert not answers(out)  # answered when the operation ends
    d.vehicle = {}
    out = d.end(Op.TAKEOFF)
    assert started(out) == [Op.RESUME] and d.state.took_off  # climbed
    assert d.state.phase is Phase.TAKING_OFF
    out = d.end(Op.RESUME)
    assert d.state.phase is Phase.JOINING
    assert any(isinstance(a, core.Rejoined) for a in out)
    d.wait(0.2)
    d.sense(root_known=False)
    assert d.state.phase is Phase.JOINING  # waits for its root's beacon
    d.sense(root_known=True)
    assert d.state.phase is Phase.MONITORING


UNSET = "autopilot failsafe not as needed: GUID_TIMEOUT is 3, wanted 0.4 (...)"


def test_no_take_off_while_the_autopilots_own_failsafe_is_not_as_needed():
    d = Drive()
    d.vehicle = dict(ON_GROUND)
    assert started(d.sense()) == [Op.CONNECT]
    d.end(Op.CONNECT, failsafe=UNSET)
    out = d.command(Action.TAKEOFF)
    assert answers(out) == [(False, f"take-off refused: {UNSET}")] and not started(out)
    assert d.state.phase is Phase.ON_GROUND
    auto = Drive(auto_takeoff=True)
    auto.vehicle = dict(ON_GROUND)
    auto.sense()
    auto.end(Op.CONNECT, failsafe=UNSET)
    out = auto.tick(5.0)
    assert not started(out) and auto.state.phase is Phase.ON_GROUND
    assert "operation failed" in logged(out)  # said (once per reconnect_s), not flown


def test_a_connect_that_finds_the_failsafe_as_needed_allows_the_take_off_again():
    d = Drive().connected()
    d.state = dataclasses.replace(d.state, failsafe=UNSET)  # a connect before had found it
    d.vehicle = dict(ON_GROUND)
    d.wait(0.2)
    d.sense(healthy=False)  # the link lost and connected afresh
    d.tick(11.0, healthy=False)
    d.end(Op.RELEASE)
    assert started(d.tick(0.2)) == [Op.CONNECT]
    d.end(Op.CONNECT)
    assert started(d.command(Action.TAKEOFF)) == [Op.TAKEOFF]


def test_ignore_takes_off_without_the_failsafe_and_warns_at_every_take_off():
    d = Drive(ignore_failsafe=True)
    d.vehicle = dict(ON_GROUND)
    d.sense()
    d.end(Op.CONNECT, failsafe=UNSET)
    out = d.command(Action.TAKEOFF)
    assert started(out) == [Op.TAKEOFF]
    warned = [a for a in out if isinstance(a, core.Log) and "WITHOUT" in a.what]
    assert warned and warned[0].level == logging.WARNING and warned[0].fields["problem"] == UNSET


def test_a_refused_arm_leaves_it_on_the_ground_disarmed_and_auto_takeoff_retries():
    d = Drive(auto_takeoff=True).connected()
    assert started(d.tick(0.2)) == [Op.TAKEOFF]
    out = d.end(Op.TAKEOFF, ok=False, reason="arming refused for 60 s: Need Position Estimate")
    assert d.state.phase is Phase.ON_GROUND and not d.state.took_off
    assert started(out) == [Op.DISARM] and "operation failed" in logged(out)
    assert started(d.tick(SETTINGS.reconnect_s)) == []  # busy disarming: nothing meanwhile
    d.end(Op.DISARM)
    assert d.state.phase is Phase.ON_GROUND
    assert started(d.tick(0.2)) == [Op.TAKEOFF]  # paced by reconnect_s, after the disarm
    d.vehicle = {}
    d.end(Op.TAKEOFF)
    assert d.state.took_off


def test_auto_takeoff_acts_once_a_landed_drone_stays_landed():
    d = Drive(auto_takeoff=True).connected()
    d.tick(0.2)
    d.vehicle = {}
    d.end(Op.TAKEOFF)
    d.end(Op.RESUME)
    d.vehicle = ON_GROUND
    d.tick(0.4)
    assert d.state.phase is Phase.ON_GROUND
    assert started(d.tick(5.0)) == []


def test_auto_takeoff_never_with_a_duplicate_id():
    d = Drive(auto_takeoff=True).connected()
    out = d.tick(0.2, duplicate=True)
    assert started(out) == [] and "operation failed" in logged(out)
    assert d.state.phase is Phase.ON_GROUND


def test_airborne_but_not_in_velocity_control_hovers_and_retries_the_entry():
    d = Drive().connected()
    d.command(Action.TAKEOFF)
    d.vehicle = {"mode": FlightMode.HOLD}
    d.end(Op.TAKEOFF)
    out = d.end(Op.RESUME, ok=False, reason="OFFBOARD refused")
    assert d.state.phase is Phase.HOLDING and d.state.hold is Hold.TAKEOFF_FAILED
    assert started(out) == [Op.HOLD] and d.state.took_off  # hover, as an operation
    assert started(d.tick(SETTINGS.reconnect_s + 0.2)) == []  # not while the hold runs
    d.end(Op.HOLD)
    assert d.state.hold is Hold.TAKEOFF_FAILED
    assert started(d.tick(SETTINGS.reconnect_s + 0.2)) == [Op.RESUME]
    d.vehicle = {}
    d.end(Op.RESUME)
    assert d.state.phase is Phase.JOINING and d.state.hold is None


@pytest.mark.parametrize("climbed", [True, False])
def test_a_pilot_taking_over_mid_takeoff_is_left_alone(climbed):
    """Whether the climb ends or fails, a vehicle a pilot took (a stick mode with a
    transmitter heard) is not entered into GUIDED/OFFBOARD, held or disarmed."""
    d = Drive().connected()
    d.command(Action.TAKEOFF)
    d.vehicle = {"mode": FlightMode.MANUAL, "rc_link": True, "alt": 6.0}
    assert d.tick(2.0) == []  # the operation runs: nothing decided meanwhile
    out = d.end(Op.TAKEOFF, ok=climbed, reason="" if climbed else "takeoff: mode changed")
    assert d.state.phase is Phase.PILOT and started(out) == [] and d.state.took_off
    assert started(d.tick(10.0)) == []  # never fights the pilot


def test_a_land_command_replaces_a_takeoff():
    d = Drive().connected()
    d.command(Action.TAKEOFF)
    takeoff = d.state.running
    assert started(d.command(Action.LAND)) == [Op.LAND]
    d.vehicle = {"mode": FlightMode.TAKEOFF, "alt": 3.0}
    out = d.end(Op.TAKEOFF, ok=False, cancelled=True, seq=takeoff.seq)
    assert started(out) == []  # no clean-up hold: the land command decides
    assert d.state.phase is Phase.HOLDING and d.state.op is Op.LAND
    d.vehicle = {"mode": FlightMode.LAND}
    d.end(Op.LAND)
    assert d.state.phase is Phase.LANDING


# --- velocity control and its holds ---------------------------------------------------------
def test_hold_and_resume_commands():
    d = Drive().flying()
    assert started(d.command(Action.HOLD)) == [Op.HOLD]
    assert d.state.stopping  # no VF setpoints while the mode changes
    d.vehicle = {"mode": FlightMode.HOLD}
    d.end(Op.HOLD)
    assert d.state.phase is Phase.HOLDING and d.state.hold is Hold.COMMAND
    assert not d.state.stopping
    assert answers(d.command(Action.HOLD)) == [(True, "already holding")]
    assert started(d.tick(30.0)) == []  # a commanded hold is not retried
    d.command(Action.RESUME)
    d.vehicle = {}
    d.end(Op.RESUME)
    assert d.state.phase is Phase.JOINING


def test_isolated_it_holds_then_resumes_when_heard_again():
    d = Drive().flying()
    assert started(d.tick(SETTINGS.isolation_timeout_s - 0.4, network=False)) == []
    out = d.tick(0.6, network=False)
    assert started(out) == [Op.HOLD] and "isolated: holding" in logged(out)
    d.vehicle = {"mode": FlightMode.HOLD}
    d.end(Op.HOLD)
    assert d.state.hold is Hold.ISOLATED and d.state.held_isolated_at == d.now
    assert started(d.tick(0.2, network=True)) == [Op.RESUME]


def test_still_isolated_it_returns_to_launch():
    d = Drive().flying()
    d.tick(SETTINGS.isolation_timeout_s + 0.2, network=False)
    d.vehicle = {"mode": FlightMode.HOLD}
    d.end(Op.HOLD)
    out = d.tick(SETTINGS.rtl_timeout_s + 0.2, network=False)
    assert started(out) == [Op.RTL] and "still isolated: returning to launch" in logged(out)
    d.vehicle = {"mode": FlightMode.RTL}
    d.end(Op.RTL)
    assert d.state.phase is Phase.RETURNING


def test_a_one_drone_fleet_is_never_isolated():
    d = Drive(fleet_size=1).flying()
    assert started(d.tick(SETTINGS.isolation_timeout_s + 2.0, network=False)) == []


def test_low_battery_announces_then_returns_and_lands_after_three_refused_rtls():
    d = Drive().flying()
    d.vehicle = {"battery": 0.1}
    out = d.tick(0.2)
    assert d.state.leaving and "battery low: leaving the network" in logged(out)
    assert started(d.tick(SETTINGS.leave_announce_s - 0.4)) == []
    for attempt in range(3):
        ops = started(d.tick(SETTINGS.reconnect_s + 0.2))
        assert ops == [Op.RTL], attempt
        d.end(Op.RTL, ok=False, reason="RTL refused: no home")
    assert started(d.tick(SETTINGS.reconnect_s + 0.2)) == [Op.LAND]


def test_a_leaving_drone_refuses_resume():
    d = Drive().flying()
    d.vehicle = {"battery": 0.1}
    d.tick(0.2)
    d.command(Action.HOLD)
    d.vehicle = {"mode": FlightMode.HOLD, "battery": 0.1}
    d.end(Op.HOLD)
    assert answers(d.command(Action.RESUME)) == [(False, "leaving the network (low battery)")]


@pytest.mark.parametrize(
    ("vehicle", "loss", "silence", "phase", "resumes"),
    [
        # PX4's offboard-loss Hold after this agent's own 0.4 s silence: its own stall
        (FAILSAFE_HOLD, LOSS, 0.4, Phase.HOLDING, True),
        # the same Hold while it streamed without a gap: a geofence, a battery, a data link
        (FAILSAFE_HOLD, LOSS, 0.1, Phase.AUTOPILOT_FAILSAFE, False),
        ({"mode": FlightMode.RTL, "failsafe": True}, LOSS, 0.6, Phase.AUTOPILOT_FAILSAFE, False),
        (HOLD, LOSS, 0.1, Phase.PILOT, False),  # a pilot's or a ground station's Hold
        (HOLD, None, 2.0, Phase.PILOT, False),  # ArduCopter: its GUIDED only stops, no hold
        (FAILSAFE_HOLD, None, 2.0, Phase.AUTOPILOT_FAILSAFE, False),
        ({"mode": FlightMode.MANUAL, "rc_link": False}, LOSS, 1.0, Phase.PILOT, False),
        ({"mode": FlightMode.MANUAL, "rc_link": True}, LOSS, 0.0, Phase.PILOT, False),
    ],
)
def test_a_mode_it_did_not_choose_is_taken_back_only_after_its_own_stall(
    vehicle, loss, silence, phase, resumes
):
    d = Drive(loss=loss).flying()
    d.vehicle = vehicle
    assert d.tick(0.8, silence=silence) == []  # within a second of its own change: not judged
    out = d.tick(0.6, silence=silence, notice="Geofence violated")
    assert d.state.phase is phase
    assert (started(out) == [Op.RESUME]) is resumes
    if resumes:
        assert d.state.hold is Hold.STALLED and d.state.custody is C.HELD
        d.vehicle = {}
        d.end(Op.RESUME)
        assert d.state.phase is Phase.JOINING
        return
    assert d.state.custody is C.RELEASED
    if phase is Phase.AUTOPILOT_FAILSAFE:
        assert d.state.why == "Geofence violated"  # the autopilot's own word
    else:
        want = f"{vehicle['mode'].value} chosen by someone else; autopilot: Geofence violated"
        assert d.state.why == want
    assert started(d.tick(3.0, silence=silence)) == []  # hands off until an operator's resume
    assert started(d.command(Action.RESUME)) == [Op.RESUME]
    d.vehicle = {}
    d.end(Op.RESUME)
    assert d.state.phase is Phase.JOINING and d.state.why == ""


def test_landed_and_disarmed_after_a_flight_is_on_the_ground_not_a_pilot():
    d = Drive().reach(Phase.LANDING)
    d.vehicle = {**ON_GROUND, "mode": FlightMode.GUIDED}  # PX4 goes back to OFFBOARD
    d.tick(1.4)
    assert d.state.phase is Phase.ON_GROUND


def test_root_lost_elects_unless_alone():
    d = Drive().flying()
    assert any(isinstance(a, core.Elect) for a in d.tick(0.2, root_lost=True))
    assert not any(isinstance(a, core.Elect) for a in d.tick(0.2, root_lost=True, others=False))


# --- the vehicle link ----------------------------------------------------------------------
@pytest.mark.parametrize(
    ("vehicle", "loss", "phase", "resumes"),
    [
        ({"mode": FlightMode.GUIDED}, None, Phase.HOLDING, True),
        (FAILSAFE_HOLD, LOSS, Phase.HOLDING, True),  # PX4: the Hold its lost setpoints caused
        (HOLD, None, Phase.PILOT, False),  # ArduCopter: someone else's BRAKE or LOITER
        (FAILSAFE_HOLD, None, Phase.AUTOPILOT_FAILSAFE, False),
        ({"mode": FlightMode.RTL}, None, Phase.RETURNING, False),
        ({"mode": FlightMode.LAND}, None, Phase.LANDING, False),
        ({"mode": FlightMode.MANUAL, "rc_link": True}, None, Phase.PILOT, False),
        (ON_GROUND, None, Phase.ON_GROUND, False),
    ],
)
def test_a_silent_vehicle_heard_again_is_taken_up_as_its_mode_says(vehicle, loss, phase, resumes):
    d = Drive(loss=loss).flying()
    d.command(Action.HOLD)  # an operation under way is cancelled
    d.wait(0.2)
    out = d.sense(healthy=False)
    assert d.state.phase is Phase.LINK_LOST and d.state.running is None
    assert core.Cancel() in out and core.Present(False) in out
    d.vehicle = vehicle
    assert d.tick(1.0) == []  # heard for a second first
    out = d.tick(0.4)
    assert core.Present(True) in out and d.state.phase is phase
    assert (started(out) == [Op.RESUME]) is resumes
    if resumes:
        assert d.state.hold is Hold.LINK_RESTORED


def test_silent_for_link_release_s_the_link_is_released_and_connected_afresh():
    d = Drive().flying()
    d.wait(0.2)
    d.sense(healthy=False)
    assert started(d.tick(SETTINGS.link_release_s - 0.4, healthy=False)) == []
    out = d.tick(0.6, healthy=False)
    assert started(out) == [Op.RELEASE]
    assert started(d.tick(1.0, healthy=False)) == []  # once
    d.end(Op.RELEASE)
    assert d.state.phase is Phase.CONNECTING
    assert started(d.sense(healthy=False)) == [Op.CONNECT]


def test_a_lost_link_during_takeoff_is_not_undone_by_the_cancelled_takeoff():
    d = Drive().connected()
    d.command(Action.TAKEOFF)
    takeoff = d.state.running
    d.wait(0.2)
    d.sense(healthy=False)
    d.vehicle = {"mode": FlightMode.TAKEOFF, "alt": 4.0}
    d.end(Op.TAKEOFF, ok=False, cancelled=True, seq=takeoff.seq)
    assert d.state.phase is Phase.LINK_LOST and d.state.took_off


# --- commands in every phase ---------------------------------------------------------------
EXPECTED = {  # phase -> action -> the answer, or None: an operation starts
    Phase.CONNECTING: dict.fromkeys(
        [Action.TAKEOFF, Action.HOLD, Action.RESUME, Action.LAND, Action.RTL],
        (False, "vehicle not available (connecting)"),
    ),
    Phase.LINK_LOST: dict.fromkeys(
        [Action.TAKEOFF, Action.HOLD, Action.RESUME, Action.LAND, Action.RTL],
        (False, "vehicle not available (link_lost)"),
    ),
    Phase.ON_GROUND: {
        Action.TAKEOFF: None, Action.LAND: (True, "already on the ground"),
        Action.HOLD: (False, "on the ground: send takeoff first"),
        Action.RESUME: (False, "on the ground: send takeoff first"),
        Action.RTL: (False, "on the ground: send takeoff first"),
    },
    Phase.MONITORING: {
        Action.TAKEOFF: (True, "already airborne (monitoring)"), Action.HOLD: None,
        Action.RESUME: (True, "already monitoring"), Action.LAND: None, Action.RTL: None,
    },
    Phase.JOINING: {
        Action.TAKEOFF: (True, "already airborne (joining)"), Action.HOLD: None,
        Action.RESUME: (True, "already joining"), Action.LAND: None, Action.RTL: None,
    },
    Phase.HOLDING: {
        Action.TAKEOFF: (True, "already airborne (holding)"),
        Action.HOLD: (True, "already holding"), Action.RESUME: None, Action.LAND: None,
        Action.RTL: None,
    },
    Phase.LANDING: {
        Action.TAKEOFF: (True, "already airborne (landing)"), Action.HOLD: None,
        Action.RESUME: None, Action.LAND: (True, "already landing"), Action.RTL: None,
    },
    Phase.RETURNING: {
        Action.TAKEOFF: (True, "already airborne (returning)"), Action.HOLD: None,
        Action.RESUME: None, Action.LAND: None, Action.RTL: (True, "already returning"),
    },
    Phase.PILOT: {
        Action.TAKEOFF: (True, "already airborne (pilot)"), Action.HOLD: None,
        Action.RESUME: None, Action.LAND: None, Action.RTL: None,
    },
    Phase.AUTOPILOT_FAILSAFE: {
        Action.TAKEOFF: (True, "already airborne (autopilot_failsafe)"), Action.HOLD: None,
        Action.RESUME: None, Action.LAND: None, Action.RTL: None,
    },
    Phase.TAKING_OFF: {
        Action.TAKEOFF: None, Action.HOLD: None, Action.RESUME: None, Action.LAND: None,
        Action.RTL: None,
    },
}  # fmt: skip


@pytest.mark.parametrize(
    ("phase", "action"), [(p, a) for p, by in EXPECTED.items() for a in by], ids=str
)
def test_every_flight_command_in_every_phase(phase, action):
    d = Drive().reach(phase)
    assert d.state.phase is phase
    running = d.state.running
    out = d.command(action)
    want = EXPECTED[phase][action]
    if want is not None:
        assert answers(out) == [want] and started(out) == []
        return
    op = core.FLIGHT[action]
    assert answers(out) == [] and started(out) == [op]
    joined = running is not None and running.op is op  # the same operation: waited on
    assert (d.state.running == running) is joined
    want_phase = {Op.TAKEOFF: Phase.JOINING, Op.HOLD: Phase.HOLDING, Op.RESUME: Phase.JOINING,
                  Op.LAND: Phase.LANDING, Op.RTL: Phase.RETURNING}[op]  # fmt: skip
    if running is not None and not joined:
        # a take-off still on the ground, replaced: its cancelled task reports first (as
        # the shell's does), and the vehicle stays on the ground whatever the command
        d.end(running.op, ok=False, cancelled=True, seq=running.seq)
        assert d.state.phase is Phase.ON_GROUND
        want_phase = Phase.ON_GROUND
    else:
        modes = {Op.HOLD: FlightMode.HOLD, Op.LAND: FlightMode.LAND, Op.RTL: FlightMode.RTL}
        d.vehicle = {"mode": modes[op]} if op in modes else {}
    d.end(op)
    if op is Op.TAKEOFF:
        d.end(Op.RESUME)
    assert d.state.phase is want_phase


@pytest.mark.parametrize("action", [Action.HOLD, Action.LAND, Action.RTL, Action.RESUME])
def test_a_command_that_ends_before_the_takeoff_it_replaced_reports(action):
    """The other order: the new operation ends first (its phase), and the late report of
    the cancelled take-off changes nothing."""
    d = Drive().connected()
    d.command(Action.TAKEOFF)
    takeoff = d.state.running
    op = started(d.command(action))[0]
    modes = {Op.HOLD: FlightMode.HOLD, Op.LAND: FlightMode.LAND, Op.RTL: FlightMode.RTL}
    d.vehicle = {"mode": modes.get(op, FlightMode.GUIDED), "alt": 4.0}
    d.end(op)
    want = {Op.HOLD: Phase.HOLDING, Op.LAND: Phase.LANDING, Op.RTL: Phase.RETURNING,
            Op.RESUME: Phase.JOINING}[op]  # fmt: skip
    assert d.state.phase is want
    assert d.end(Op.TAKEOFF, ok=False, cancelled=True, seq=takeoff.seq) == []
    assert d.state.phase is want


def test_takeoff_is_refused_with_a_duplicate_id():
    d = Drive().connected()
    out = d.command(Action.TAKEOFF, duplicate_id=True)
    assert answers(out) == [(False, f"another node announces id {ME}: not taking off")]


@pytest.mark.parametrize(
    ("kw", "answer"),
    [
        ({"point": None, "is_root": True}, (False, "no point given")),
        ({"point": (1.0, 2.0)}, (False, "not the root of channel 0")),
        ({"point": (1.0, 2.0), "is_root": True, "inside_fence": False},
         (False, "target (1.0, 2.0) is outside the geofence")),
        ({"point": (100.0, 200.0), "is_root": True}, (True, "relocating channel 0")),
    ],
)  # fmt: skip
def test_relocate(kw, answer):
    d = Drive().flying()
    out = d.command(Action.RELOCATE, **kw)
    assert answers(out) == [answer]
    assert any(isinstance(a, core.Relocate) for a in out) is answer[0]


@pytest.mark.parametrize(
    ("action", "channel", "role"),
    [(Action.SET_CHANNEL, ME, "root"), (Action.SET_CHANNEL, 7, "monitor"),
     (Action.MERGE_INTO, 7, "monitor"), (Action.MERGE_INTO, ME, "monitor")],
)  # fmt: skip
def test_set_channel_and_merge(action, channel, role):
    """set_channel is a split's: it founds my own channel or joins one, kept apart;
    merge_into (and a split's rollback) always makes a monitor, even of my namesake."""
    out = Drive().flying().command(action, target_channel=channel)
    assert answers(out) == [(True, f"channel {channel} as {role}")]
    split = action is Action.SET_CHANNEL
    assert core.TakeChannel(channel, role == "root", split) in out
    assert answers(Drive().command(Action.SET_CHANNEL)) == [(False, "no channel given")]


@pytest.mark.parametrize("action", [Action.MERGE_INTO, Action.SET_CHANNEL])
def test_the_root_asked_into_its_own_channel_stays_its_root(action):
    """Channel 0's root (the Drive's channel), reached by a split's rollback: no change."""
    out = Drive().flying().command(action, is_root=True, target_channel=0)
    assert answers(out) == [(True, "already root of channel 0")]
    assert not any(isinstance(a, core.TakeChannel) for a in out)


@pytest.mark.parametrize(("target_channel", "kept"), [(None, False), (4, True)])
def test_a_relocation_naming_a_channel_is_a_splits_and_keeps_it_apart(target_channel, kept):
    out = Drive().flying().command(Action.RELOCATE, point=(10.0, 10.0), is_root=True,
                                   target_channel=target_channel)  # fmt: skip
    assert core.Relocate((10.0, 10.0), kept) in out


# --- the table -----------------------------------------------------------------------------
@pytest.mark.parametrize("phase", sorted(set(Phase) - {Phase.LINK_LOST, Phase.CONNECTING}))
def test_every_phase_loses_the_link(phase):
    """(Connecting, the connect operation itself waits for the vehicle.)"""
    d = Drive().reach(phase)
    d.wait(0.2)
    d.sense(healthy=False)
    assert d.state.phase is Phase.LINK_LOST


@pytest.mark.parametrize("phase", sorted(AIRBORNE - {Phase.PILOT}))
def test_every_airborne_phase_lands(phase):
    d = Drive().reach(phase)
    d.vehicle = ON_GROUND
    d.tick(1.4)
    assert d.state.phase is Phase.ON_GROUND


def test_a_pilot_landing_ends_on_the_ground():
    d = Drive().reach(Phase.PILOT)
    d.vehicle = {**ON_GROUND, "mode": FlightMode.MANUAL}
    d.tick(0.4)
    assert d.state.phase is Phase.ON_GROUND


@pytest.mark.parametrize("phase", [Phase.JOINING, Phase.HOLDING, Phase.RETURNING, Phase.LANDING])
def test_someone_elses_mode_is_a_pilot_in_every_phase(phase):
    d = Drive().reach(phase)
    d.vehicle = {"mode": FlightMode.MANUAL, "rc_link": True}
    d.tick(1.4)
    assert d.state.phase is Phase.PILOT


@pytest.mark.parametrize(
    "phase",
    [Phase.JOINING, Phase.MONITORING, Phase.HOLDING, Phase.RETURNING, Phase.LANDING, Phase.PILOT],
)
def test_the_autopilots_failsafe_is_hands_off_in_every_phase(phase):
    d = Drive(loss=LOSS).reach(phase)
    # a mode it did not expect there: a battery failsafe's LAND, a geofence's Hold
    mode = FlightMode.HOLD if phase in (Phase.RETURNING, Phase.LANDING) else FlightMode.LAND
    d.vehicle = {"mode": mode, "failsafe": True}
    d.tick(1.4, notice="Battery failsafe")
    assert d.state.phase is Phase.AUTOPILOT_FAILSAFE and d.state.why == "Battery failsafe"
    d.vehicle = {"mode": mode}  # the failsafe over, the mode someone else's now
    d.tick(0.4)
    assert d.state.phase is Phase.PILOT


def test_a_failsafe_during_the_takeoff_is_hands_off():
    d = Drive().connected()
    d.command(Action.TAKEOFF)
    d.vehicle = {"mode": FlightMode.HOLD, "failsafe": True, "alt": 5.0}
    d.end(Op.TAKEOFF)
    assert d.state.phase is Phase.AUTOPILOT_FAILSAFE


# --- the force loop's turn --------------------------------------------------------------------
def period(d: Drive, position: bool = True, on_ground: bool = False, older: int | None = None,
           channel: int = 0) -> list[core.Do]:  # fmt: skip
    return d.feed(core.Period(now=d.now, position_known=position, on_ground=on_ground,
                              channel=channel, older=older))  # fmt: skip


@pytest.mark.parametrize("phase", list(Phase))
def test_only_a_drone_flying_the_vf_scheme_with_a_position_steps(phase):
    d = Drive().reach(phase)
    out = period(d)
    assert out == ([core.Step(d.now)] if phase in core.VF_PHASES else [core.Idle()])
    assert period(d, position=False) == [core.Idle()]
    assert d.state.phase is phase  # a period changes no phase


def test_on_the_ground_its_lattice_is_forgotten():
    d = Drive().reach(Phase.ON_GROUND)
    assert period(d, on_ground=True) == [core.ForgetLattice(), core.Idle()]


def test_an_older_network_met_while_flying_is_joined_before_the_step():
    d = Drive().reach(Phase.MONITORING)
    out = period(d, older=7, channel=2)
    assert out[1:] == [core.TakeChannel(7), core.Step(d.now)]
    assert out[0] == core.Log("met an older network: joining it", {"channel": 7, "left": 2})
    holding = Drive().reach(Phase.HOLDING)
    assert period(holding, older=7) == [core.Idle()]  # not while it is not flying the scheme


def test_joining_on_contact_can_be_left_to_the_operator():
    d = Drive().reach(Phase.MONITORING)
    d.rules = core.Rules(ME, msgspec.structs.replace(SETTINGS, join_on_contact=False), 5)
    assert period(d, older=7) == [core.Step(d.now)]


def test_the_transition_table_is_what_decide_does():
    """Run after the scenarios above (same module): every transition of the table was
    made by one of them, and none outside it (Drive.feed checks each)."""
    missing = set(core.TRANSITIONS) - SEEN
    assert not missing, sorted(f"{a.value} -> {b.value}" for a, b in missing)



def test_docs_agent_md_shows_the_transition_table():
    text = Path("docs/agent.md").read_text()
    shown = text.split("<!-- transitions: begin -->\n")[1].split("\n<!-- transitions: end -->")[0]
    assert shown == core.transition_table(), "run: python -m swarmctl.agent.decide"
