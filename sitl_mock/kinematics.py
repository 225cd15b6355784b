"""Point-mass multicopter kinematics: a pure ``step(state, command, dt)``.

Why pure: the autopilot logic, the fleet and the tests all drive the same function, and a
test can replay it without sockets, clocks or random state. Positions are local NED metres
relative to the vehicle's own EKF origin (its home); the fleet turns them into geodetic
coordinates with pymap3d.

Model (per step): desired velocity (velocity setpoint, or a position error through a
braking-distance-limited P law) -> speed limits -> first-order lag (time constant ``tau``)
-> acceleration limit -> integration. The ground is the plane ``down = 0``. Wind is an
uncompensated drift added to the ground velocity while airborne.

An airframe with ``vel_p > 0`` tracks horizontal velocity setpoints through a PI loop
against linear drag instead of the lag, as PX4's multicopter velocity controller flies
its SIH airframe (measured on ../shared/px4: a 5 m/s step reaches 3.4 m/s in 1.5 s, then
creeps to ~4.5 m/s; a velocity turning at 0.33 rad/s is flown ~25% slow on a circle ~25%
small). An acceleration feed-forward adds to either loop's output.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np

Vec3 = tuple[float, float, float]
ZERO3: Vec3 = (0.0, 0.0, 0.0)
GRAVITY_M_S2 = 9.80665
_MAX_FALL_SPEED_M_S = 30.0


class Motion(Enum):
    """What the flight controller is asked to do this step."""

    OFF = "off"  # motors stopped: stays on the ground, or falls
    VELOCITY = "velocity"  # track a NED velocity
    POSITION = "position"  # fly to a NED position


@dataclass(frozen=True, slots=True)
class KinState:
    """Truth state of one vehicle. ``vel`` is air-relative; ground velocity adds ``drift``."""

    pos: Vec3 = ZERO3
    vel: Vec3 = ZERO3
    acc: Vec3 = ZERO3
    yaw: float = 0.0
    yaw_rate: float = 0.0
    on_ground: bool = True
    drift: Vec3 = ZERO3
    vel_int: Vec3 = ZERO3  # integrator of the PI velocity loop (airframes with vel_p > 0)

    @property
    def ground_vel(self) -> Vec3:
        """Velocity over ground (what GPS and the EKF report)."""
        return (self.vel[0] + self.drift[0], self.vel[1] + self.drift[1],
                self.vel[2] + self.drift[2])

    @property
    def altitude_m(self) -> float:
        """Height above the origin (positive up)."""
        return -self.pos[2]


@dataclass(frozen=True, slots=True)
class KinCommand:
    """Setpoint for one step; speed fields are per-command limits (e.g. landing speed)."""

    motion: Motion = Motion.OFF
    vel: Vec3 = ZERO3
    pos: Vec3 = ZERO3
    yaw: float | None = None
    yaw_rate: float | None = None
    speed_h: float = math.inf
    speed_up: float = math.inf
    speed_down: float = math.inf
    acc_ff: Vec3 = ZERO3  # acceleration feed-forward (velocity commands), m/s^2


@dataclass(frozen=True, slots=True)
class Airframe:
    """Limits and response of the airframe and its controllers."""

    max_speed_h: float = 20.0
    max_speed_up: float = 5.0
    max_speed_down: float = 3.0
    accel_h: float = 4.0
    accel_v: float = 3.0
    tau_s: float = 0.25
    pos_gain: float = 1.0
    max_yaw_rate: float = math.radians(90.0)
    liftoff_speed: float = 0.1
    vel_p: float = 0.0  # > 0: horizontal velocity setpoints through a PI loop (1/s) ...
    vel_i: float = 0.0  # ... its integral gain (1/s^2) ...
    vel_i_max: float = 0.0  # ... integrator limit (m/s^2) ...
    drag: float = 0.0  # ... against linear drag (1/s)


DEFAULT_AIRFRAME = Airframe()


def wrap_pi(angle: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def _approach_speed(distance: float, gain: float, accel: float, limit: float) -> float:
    """Speed toward a target that can still brake in time; half the acceleration limit
    is budgeted for braking so that the velocity lag does not overshoot the target."""
    return min(gain * distance, math.sqrt(accel * distance), limit)


def _desired_velocity(state: KinState, cmd: KinCommand, frame: Airframe) -> Vec3:
    if cmd.motion is Motion.VELOCITY:
        return cmd.vel
    en, ee, ed = (cmd.pos[0] - state.pos[0], cmd.pos[1] - state.pos[1],
                  cmd.pos[2] - state.pos[2])
    dh = math.hypot(en, ee)
    lim_h = min(cmd.speed_h, frame.max_speed_h)
    sh = _approach_speed(dh, frame.pos_gain, frame.accel_h, lim_h) if dh > 1e-9 else 0.0
    lim_v = min(cmd.speed_down, frame.max_speed_down) if ed > 0 else min(
        cmd.speed_up, frame.max_speed_up)
    sv = _approach_speed(abs(ed), frame.pos_gain, frame.accel_v, lim_v)
    scale = sh / dh if dh > 1e-9 else 0.0
    return (en * scale, ee * scale, math.copysign(sv, ed))


def _clamp_velocity(v: Vec3, cmd: KinCommand, frame: Airframe) -> Vec3:
    vh = math.hypot(v[0], v[1])
    lim_h = min(cmd.speed_h, frame.max_speed_h)
    k = lim_h / vh if vh > lim_h else 1.0
    vd = min(v[2], cmd.speed_down, frame.max_speed_down)
    vd = max(vd, -min(cmd.speed_up, frame.max_speed_up))
    return (v[0] * k, v[1] * k, vd)


def _track(v: Vec3, target: Vec3, dt: float, frame: Airframe, acc_ff: Vec3 = ZERO3) -> Vec3:
    """First-order lag toward ``target`` (plus the feed-forward), then the acceleration
    limit."""
    alpha = 1.0 - math.exp(-dt / frame.tau_s) if frame.tau_s > 0 else 1.0
    dn, de, dd = ((target[0] - v[0]) * alpha + acc_ff[0] * dt,
                  (target[1] - v[1]) * alpha + acc_ff[1] * dt,
                  (target[2] - v[2]) * alpha)
    dh = math.hypot(dn, de)
    max_dh = frame.accel_h * dt
    if dh > max_dh:
        dn, de = dn * max_dh / dh, de * max_dh / dh
    max_dv = frame.accel_v * dt
    dd = max(-max_dv, min(max_dv, dd))
    return (v[0] + dn, v[1] + de, v[2] + dd)


def _track_pi(state: KinState, target: Vec3, dt: float, frame: Airframe,
              acc_ff: Vec3) -> tuple[Vec3, Vec3]:
    """Horizontal PI velocity loop against drag (acceleration-limited, integrator clamped);
    vertical as ``_track``. Returns (velocity, integrator)."""
    v, integ = state.vel, state.vel_int
    en, ee = target[0] - v[0], target[1] - v[1]
    i_n, i_e = integ[0] + frame.vel_i * en * dt, integ[1] + frame.vel_i * ee * dt
    i_norm = math.hypot(i_n, i_e)
    if i_norm > frame.vel_i_max:
        k = frame.vel_i_max / i_norm if i_norm > 0 else 0.0
        i_n, i_e = i_n * k, i_e * k
    an = frame.vel_p * en + i_n + acc_ff[0] - frame.drag * v[0]
    ae = frame.vel_p * ee + i_e + acc_ff[1] - frame.drag * v[1]
    a_norm = math.hypot(an, ae)
    if a_norm > frame.accel_h:
        an, ae = an * frame.accel_h / a_norm, ae * frame.accel_h / a_norm
    vertical = _track(v, target, dt, frame)[2]
    return (v[0] + an * dt, v[1] + ae * dt, vertical), (i_n, i_e, 0.0)


def _yaw_step(state: KinState, cmd: KinCommand, dt: float, frame: Airframe) -> tuple[float, float]:
    if cmd.yaw is not None and math.isfinite(cmd.yaw):
        err = wrap_pi(cmd.yaw - state.yaw)
        lim = frame.max_yaw_rate * dt
        turn = max(-lim, min(lim, err))
    elif cmd.yaw_rate is not None and math.isfinite(cmd.yaw_rate):
        rate = max(-frame.max_yaw_rate, min(frame.max_yaw_rate, cmd.yaw_rate))
        turn = rate * dt
    else:
        return state.yaw, 0.0
    return wrap_pi(state.yaw + turn), turn / dt


def _fall(state: KinState, dt: float, wind: Vec3) -> KinState:
    vd = min(state.vel[2] + GRAVITY_M_S2 * dt, _MAX_FALL_SPEED_M_S)
    vel = (state.vel[0], state.vel[1], vd)
    return _integrate(state, vel, dt, wind, state.yaw, 0.0)


def _integrate(state: KinState, vel: Vec3, dt: float, wind: Vec3, yaw: float,
               yaw_rate: float, vel_int: Vec3 = ZERO3) -> KinState:
    pn = state.pos[0] + 0.5 * (state.vel[0] + vel[0]) * dt + wind[0] * dt
    pe = state.pos[1] + 0.5 * (state.vel[1] + vel[1]) * dt + wind[1] * dt
    pd = state.pos[2] + 0.5 * (state.vel[2] + vel[2]) * dt + wind[2] * dt
    acc = ((vel[0] - state.vel[0]) / dt, (vel[1] - state.vel[1]) / dt,
           (vel[2] - state.vel[2]) / dt)
    if pd >= 0.0:  # touchdown: the ground stops everything
        return KinState((pn, pe, 0.0), ZERO3, ZERO3, yaw, 0.0, True, ZERO3)
    return KinState((pn, pe, pd), vel, acc, yaw, yaw_rate, False, wind, vel_int)


def step(state: KinState, command: KinCommand, dt: float,
         airframe: Airframe = DEFAULT_AIRFRAME, wind: Vec3 = ZERO3) -> KinState:
    """Advance one vehicle by ``dt`` seconds under ``command``; returns a new state."""
    if dt <= 0.0:
        return state
    if command.motion is Motion.OFF:
        if state.on_ground:
            return KinState(state.pos, ZERO3, ZERO3, state.yaw, 0.0, True, ZERO3)
        return _fall(state, dt, wind)
    desired = _clamp_velocity(_desired_velocity(state, command, airframe), command, airframe)
    vel_int = ZERO3
    if airframe.vel_p > 0 and command.motion is Motion.VELOCITY:
        vel, vel_int = _track_pi(state, desired, dt, airframe, command.acc_ff)
    else:
        vel = _track(state.vel, desired, dt, airframe, command.acc_ff)
    if state.on_ground and vel[2] > -airframe.liftoff_speed:
        return KinState(state.pos, ZERO3, ZERO3, state.yaw, 0.0, True, ZERO3)
    yaw, yaw_rate = _yaw_step(state, command, dt, airframe)
    return _integrate(state, vel, dt, wind, yaw, yaw_rate, vel_int)


def gps_noise(rng: np.random.Generator, count: int, sigma_h_m: float,
              sigma_v_m: float) -> np.ndarray:
    """White position noise (``count`` x 3, NED metres) for GPS-like measurements."""
    noise = rng.standard_normal((count, 3))
    noise[:, :2] *= sigma_h_m
    noise[:, 2] *= sigma_v_m
    return noise
