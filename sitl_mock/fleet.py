"""The whole fleet without I/O: layout, one shared tick, datagrams in, datagrams out.

One :meth:`FleetSim.tick` advances every vehicle, converts all local positions to
geodetic coordinates in a single vectorised pymap3d call, and returns the telemetry
frames that are due. :meth:`FleetSim.receive` turns one datagram into reply frames. The
socket layer (server.py) only moves bytes; tests can drive this class with a fake clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
import pymap3d

from sitl_mock.autopilot import Autopilot, Geodetic
from sitl_mock.battery import BatterySpec
from sitl_mock.codec import Decoder, Encoder
from sitl_mock.kinematics import gps_noise
from sitl_mock.modes import Personality
from sitl_mock.protocol import handle_message
from sitl_mock.rules import RULES
from sitl_mock.telemetry import BUILDERS, Message, TelemetrySchedule, statustext

MAX_VEHICLES = 255  # MAVLink system ids are 8-bit and vehicle i has id i + 1
_MAX_DT_S = 0.5  # a stalled loop does not teleport vehicles


class Layout(StrEnum):
    """How homes are placed around the fleet origin."""

    GRID = "grid"
    RANDOM = "random"


@dataclass(frozen=True, slots=True)
class FleetConfig:
    """Everything that defines a fleet (validated by the CLI before it gets here)."""

    count: int
    personality: Personality
    origin: Geodetic
    layout: Layout = Layout.GRID
    spacing_m: float = 5.0
    seed: int = 0
    tick_hz: float = 25.0
    gps_noise_m: float = 0.0
    battery: BatterySpec = field(default_factory=BatterySpec)
    ekf_settle_s: float | None = None  # boot -> position estimate usable (None: personality's)

    def __post_init__(self) -> None:
        if not 1 <= self.count <= MAX_VEHICLES:
            raise ValueError(f"count must be in 1..{MAX_VEHICLES}, got {self.count}")
        if not (self.spacing_m > 0 and math.isfinite(self.spacing_m)):
            raise ValueError(f"spacing must be a positive number of metres, got {self.spacing_m}")
        if not (0 < self.tick_hz <= 200):
            raise ValueError(f"tick rate must be in (0, 200] Hz, got {self.tick_hz}")
        settle = self.ekf_settle_s
        if settle is not None and not (0 <= settle <= 600):
            raise ValueError(f"EKF settling time must be in [0, 600] s, got {settle}")


def home_offsets(config: FleetConfig, rng: np.random.Generator) -> np.ndarray:
    """North/east offsets (count x 2, metres) of every home from the origin."""
    cols = math.ceil(math.sqrt(config.count))
    idx = np.arange(config.count)
    if config.layout is Layout.GRID:
        return np.column_stack([(idx // cols) * config.spacing_m, (idx % cols) * config.spacing_m])
    side = cols * config.spacing_m
    return rng.uniform(0.0, side, size=(config.count, 2))


def home_positions(config: FleetConfig, rng: np.random.Generator) -> list[Geodetic]:
    """Geodetic homes (flat ground at the origin altitude), via pymap3d."""
    off = home_offsets(config, rng)
    lat0, lon0, alt0 = config.origin
    lat, lon, alt = pymap3d.ned2geodetic(off[:, 0], off[:, 1], np.zeros(len(off)), lat0, lon0,
                                         alt0)
    lat, lon, alt = np.atleast_1d(lat), np.atleast_1d(lon), np.atleast_1d(alt)
    return [(float(a), float(b), float(alt0)) for a, b in zip(lat, lon, strict=True)]


@dataclass(slots=True)
class SimVehicle:
    """One vehicle with its own codec state and telemetry schedule."""

    index: int
    ap: Autopilot
    schedule: TelemetrySchedule
    encoder: Encoder
    decoder: Decoder
    silent: bool = False  # killed: no telemetry is produced, input is dropped


class FleetSim:
    """All vehicles of one process, advanced by one shared tick."""

    def __init__(self, config: FleetConfig, now: float, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng
        rules = RULES[config.personality]
        homes = home_positions(config, rng)
        self.vehicles: list[SimVehicle] = []
        for i, home in enumerate(homes):
            ap = Autopilot(i + 1, rules, home, now, config.battery, config.ekf_settle_s)
            sched = TelemetrySchedule(rules.default_rates_hz, now, phase=i / config.count,
                                      max_hz=config.tick_hz)
            self.vehicles.append(SimVehicle(i, ap, sched, Encoder(i + 1), Decoder()))
        self._origins = np.array(homes, dtype=float)
        self._last_tick = now

    def __len__(self) -> int:
        return len(self.vehicles)

    def _encode(self, v: SimVehicle, msgs: list[Message]) -> list[bytes]:
        ap = v.ap
        while ap.texts:
            msgs.append(statustext(*ap.texts.popleft()))
        ap.counters.tx_packets += len(msgs)
        return [v.encoder.encode(m) for m in msgs]

    def _update_geodesy(self) -> None:
        n = len(self.vehicles)
        ned = np.empty((n, 3))
        for i, v in enumerate(self.vehicles):
            ned[i] = v.ap.kin.pos
        if self.config.gps_noise_m > 0:
            noise = gps_noise(self.rng, n, self.config.gps_noise_m, 1.5 * self.config.gps_noise_m)
            ned += noise
            for v, row in zip(self.vehicles, noise, strict=True):
                v.ap.noise_ned = (float(row[0]), float(row[1]), float(row[2]))
        o = self._origins
        lat, lon, alt = pymap3d.ned2geodetic(ned[:, 0], ned[:, 1], ned[:, 2], o[:, 0], o[:, 1],
                                             o[:, 2])
        for v, a, b, c in zip(self.vehicles, lat.tolist(), lon.tolist(), alt.tolist(),
                              strict=True):
            v.ap.geo = (a, b, c)

    def tick(self, now: float) -> list[tuple[int, list[bytes]]]:
        """Advance everything to ``now``; returns ``(vehicle index, frames)`` that are due."""
        dt = min(max(now - self._last_tick, 0.0), _MAX_DT_S)
        self._last_tick = now
        for v in self.vehicles:
            v.ap.update(now, dt)
        self._update_geodesy()
        out = []
        for v in self.vehicles:
            if v.silent:
                continue
            ap = v.ap
            msgs = [m for mid in v.schedule.due(now) if (m := BUILDERS[mid](ap, now)) is not None]
            if msgs or ap.texts:
                out.append((v.index, self._encode(v, msgs)))
        return out

    def receive(self, index: int, data: bytes, now: float) -> list[bytes]:
        """Reply frames for one datagram sent to vehicle ``index``."""
        v = self.vehicles[index]
        if v.silent:
            return []
        ap = v.ap
        decoded = v.decoder.decode(data)
        ap.counters.rx_bad += decoded.bad
        ap.counters.rx_unknown += decoded.unknown
        ap.counters.rx_packets += len(decoded.messages)
        replies: list[Message] = []
        for msg in decoded.messages:
            replies.extend(handle_message(ap, v.schedule, msg, now))
        return self._encode(v, replies) if replies or ap.texts else []
