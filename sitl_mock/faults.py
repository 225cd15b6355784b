"""Fault injection: a Python API for tests and timed scenarios loaded from YAML.

Link faults (kill, packet loss, latency) are applied by the socket layer from
:class:`LinkFault`; vehicle faults (battery, GPS, wind, parameters) act on the autopilot.
Scenario files are validated with msgspec, so an error names the offending key, e.g.
``events[1].percent: Expected `float` <= 100``.
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

import msgspec
import yaml

from sitl_mock import battery as bat
from sitl_mock.fleet import FleetSim

Percent = Annotated[float, msgspec.Meta(ge=0.0, le=100.0)]
NonNegative = Annotated[float, msgspec.Meta(ge=0.0)]
Vehicles = list[Annotated[int, msgspec.Meta(ge=0)]] | Literal["all"]


class _Event(msgspec.Struct, kw_only=True, forbid_unknown_fields=True, tag_field="fault"):
    at: NonNegative  # seconds after the mock started
    vehicles: Vehicles = "all"


class Kill(_Event, tag="kill"):
    """The vehicle goes silent (no telemetry, input dropped); it keeps flying on its own."""


class Revive(_Event, tag="revive"):
    """A killed vehicle talks again."""


class PacketLoss(_Event, tag="packet_loss"):
    """Drop this share of datagrams, in both directions."""

    percent: Percent


class Latency(_Event, tag="latency"):
    """Delay every datagram, in both directions."""

    seconds: NonNegative


class BatteryFailure(_Event, tag="battery_failure"):
    """The pack drops to ``remaining_percent`` (0: failed pack)."""

    remaining_percent: Percent = 0.0


class GpsLoss(_Event, tag="gps_loss"):
    """No GPS fix: no global position, arming refused, land if flying in a position mode."""


class GpsRestore(_Event, tag="gps_restore"):
    """GPS fix is back."""


class Wind(_Event, tag="wind"):
    """Uncompensated drift of the airborne vehicle, NED metres per second."""

    north_m_s: float = 0.0
    east_m_s: float = 0.0
    down_m_s: float = 0.0


class SetParam(_Event, tag="set_param"):
    """Set an autopilot parameter (e.g. enable a battery failsafe action)."""

    name: str
    value: float


Event = (Kill | Revive | PacketLoss | Latency | BatteryFailure | GpsLoss | GpsRestore | Wind
         | SetParam)


class Scenario(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """A timed list of fault events."""

    events: list[Event]
    name: str = ""


class ScenarioError(ValueError):
    """A scenario file that cannot be read or is invalid; the message is one line."""


def _path_of(message: str) -> str:
    # msgspec says "... - at `$.events[0].at`"; users read "events[0].at: ...".
    if " - at `$" in message:
        text, where = message.rsplit(" - at `$", 1)
        return f"{where.rstrip('`').lstrip('.')}: {text}"
    return message


def parse_scenario(data: object, count: int, source: str = "scenario",
                   param_names: Collection[str] | None = None) -> Scenario:
    """Validate decoded YAML against the schema, the fleet size and the parameter names."""
    try:
        scenario = msgspec.convert(data, Scenario)
    except msgspec.ValidationError as exc:
        raise ScenarioError(f"{source}: {_path_of(str(exc))}") from None
    for i, event in enumerate(scenario.events):
        if event.vehicles != "all":
            bad = [v for v in event.vehicles if v >= count]
            if bad:
                raise ScenarioError(f"{source}: events[{i}].vehicles: index {bad[0]} out of range"
                                    f" for {count} vehicles")
        if isinstance(event, SetParam) and param_names is not None and (
                event.name not in param_names):
            raise ScenarioError(f"{source}: events[{i}].name: unknown parameter {event.name!r}")
    return scenario


def load_scenario(path: str | Path, count: int,
                  param_names: Collection[str] | None = None) -> Scenario:
    """Read and validate a scenario YAML file."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(f"cannot read scenario {path}: {exc.strerror or exc}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ScenarioError(f"scenario {path}: invalid YAML: {str(exc).splitlines()[0]}") from None
    return parse_scenario(data, count, f"scenario {path}", param_names)


@dataclass(slots=True)
class LinkFault:
    """Link state of one vehicle as seen by the socket layer."""

    killed: bool = False
    loss: float = 0.0  # fraction of datagrams dropped
    latency_s: float = 0.0


class FaultInjector:
    """Applies faults to a fleet; the server calls it on its loop thread."""

    def __init__(self, fleet: FleetSim, links: list[LinkFault]) -> None:
        self._fleet = fleet
        self.links = links

    def kill(self, i: int) -> None:
        self.links[i].killed = True
        self._fleet.vehicles[i].silent = True

    def revive(self, i: int) -> None:
        self.links[i].killed = False
        self._fleet.vehicles[i].silent = False

    def set_packet_loss(self, i: int, percent: float) -> None:
        self.links[i].loss = min(max(percent, 0.0), 100.0) / 100.0

    def set_latency(self, i: int, seconds: float) -> None:
        self.links[i].latency_s = max(seconds, 0.0)

    def battery_failure(self, i: int, remaining_percent: float = 0.0) -> None:
        ap = self._fleet.vehicles[i].ap
        ap.battery = bat.fail(ap.battery, ap.battery_spec, remaining_percent / 100.0)

    def gps_loss(self, i: int) -> None:
        self._fleet.vehicles[i].ap.faults.gps_lost = True

    def gps_restore(self, i: int) -> None:
        self._fleet.vehicles[i].ap.faults.gps_lost = False

    def set_wind(self, i: int, north_m_s: float, east_m_s: float, down_m_s: float = 0.0) -> None:
        self._fleet.vehicles[i].ap.faults.wind = (north_m_s, east_m_s, down_m_s)

    def set_param(self, i: int, name: str, value: float) -> None:
        self._fleet.vehicles[i].ap.params.set(name, value)

    def apply(self, event: Event) -> None:
        """Apply a scenario event to each vehicle it names."""
        targets = range(len(self._fleet)) if event.vehicles == "all" else event.vehicles
        for i in targets:
            self._apply_one(event, i)

    def _apply_one(self, event: Event, i: int) -> None:
        match event:
            case Kill():
                self.kill(i)
            case Revive():
                self.revive(i)
            case PacketLoss(percent=p):
                self.set_packet_loss(i, p)
            case Latency(seconds=s):
                self.set_latency(i, s)
            case BatteryFailure(remaining_percent=p):
                self.battery_failure(i, p)
            case GpsLoss():
                self.gps_loss(i)
            case GpsRestore():
                self.gps_restore(i)
            case Wind(north_m_s=n, east_m_s=e, down_m_s=d):
                self.set_wind(i, n, e, d)
            case SetParam(name=name, value=value):
                self.set_param(i, name, value)
