"""LiPo battery model: drains with time, arming state and speed; pure functions.

Current draw is a few amps when armed on the ground, hover current in the air plus terms
for horizontal speed and climb. Voltage follows a typical LiPo discharge curve minus the
internal-resistance sag, so low-voltage failsafes trigger as on a real pack.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, replace
from enum import IntEnum

# Resting cell voltage against state of charge (fraction), a typical LiPo curve.
_CELL_CURVE: tuple[tuple[float, float], ...] = (
    (0.0, 3.30), (0.05, 3.50), (0.10, 3.60), (0.20, 3.68), (0.50, 3.80),
    (0.80, 3.95), (1.00, 4.20),
)
_FAILED_CELL_V = 3.0


class ChargeLevel(IntEnum):
    """Battery charge level; values are MAV_BATTERY_CHARGE_STATE."""

    OK = 1
    LOW = 2
    CRITICAL = 3
    EMERGENCY = 4
    FAILED = 5


@dataclass(frozen=True, slots=True)
class BatterySpec:
    """Pack and consumption figures (a 4S 5000 mAh pack on a 2 kg quad by default)."""

    capacity_mah: float = 5000.0
    cells: int = 4
    idle_current_a: float = 0.4
    armed_current_a: float = 2.0
    hover_current_a: float = 16.0
    speed_current_a_per_m_s: float = 0.4
    climb_current_a_per_m_s: float = 2.0
    internal_resistance_ohm: float = 0.02


@dataclass(frozen=True, slots=True)
class BatteryState:
    """Charge used so far and the present draw."""

    consumed_mah: float = 0.0
    current_a: float = 0.0
    failed: bool = False


def draw_current(spec: BatterySpec, armed: bool, airborne: bool, speed_h: float,
                 climb: float) -> float:
    """Present current in amperes for the flight condition."""
    if not armed:
        return spec.idle_current_a
    if not airborne:
        return spec.armed_current_a
    return (spec.hover_current_a + spec.speed_current_a_per_m_s * speed_h
            + spec.climb_current_a_per_m_s * max(0.0, climb))


def battery_step(state: BatteryState, spec: BatterySpec, dt: float, armed: bool,
                 airborne: bool, speed_h: float, climb: float) -> BatteryState:
    """Advance the battery by ``dt`` seconds."""
    current = draw_current(spec, armed, airborne, speed_h, climb)
    consumed = min(spec.capacity_mah, state.consumed_mah + current * dt / 3.6)
    return replace(state, consumed_mah=consumed, current_a=current)


def remaining(state: BatteryState, spec: BatterySpec) -> float:
    """State of charge as a fraction in [0, 1]."""
    if state.failed:
        return 0.0
    return max(0.0, 1.0 - state.consumed_mah / spec.capacity_mah)


def _cell_voltage(soc: float) -> float:
    for (s0, v0), (s1, v1) in itertools.pairwise(_CELL_CURVE):
        if soc <= s1:
            return v0 + (v1 - v0) * (soc - s0) / (s1 - s0)
    return _CELL_CURVE[-1][1]


def voltage(state: BatteryState, spec: BatterySpec) -> float:
    """Terminal voltage in volts (resting curve minus load sag)."""
    if state.failed:
        return _FAILED_CELL_V * spec.cells
    cell = _cell_voltage(max(0.0, min(1.0, remaining(state, spec))))
    return cell * spec.cells - state.current_a * spec.internal_resistance_ohm


def fail(state: BatteryState, spec: BatterySpec, remaining_fraction: float = 0.0) -> BatteryState:
    """Battery failure fault: charge drops to ``remaining_fraction`` (0 marks the pack failed)."""
    frac = max(0.0, min(1.0, remaining_fraction))
    consumed = (1.0 - frac) * spec.capacity_mah
    return replace(state, consumed_mah=consumed, failed=frac <= 0.0)
