"""The ``sitl-mock`` command: validate arguments, print the endpoints, serve until a signal.

Bad arguments give one line on stderr and exit code 2; SIGINT/SIGTERM close every socket
and exit 0.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import signal
import sys
from collections.abc import Sequence
from typing import NoReturn

from sitl_mock.faults import ScenarioError, load_scenario
from sitl_mock.fleet import MAX_VEHICLES, FleetConfig, Layout
from sitl_mock.modes import Personality
from sitl_mock.rules import RULES
from sitl_mock.server import MockServer

EXIT_USAGE = 2
_PROG = "sitl-mock"


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{_PROG}: error: {message}\n")


def _origin(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    try:
        lat, lon, alt = (float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"must be LAT,LON,ALT in degrees and metres, got {text!r}") from None
    if not all(math.isfinite(v) for v in (lat, lon, alt)):
        raise argparse.ArgumentTypeError(f"values must be finite, got {text!r}")
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise argparse.ArgumentTypeError(f"latitude must be in [-90, 90] and longitude in "
                                         f"[-180, 180], got {text!r}")
    return lat, lon, alt


def _number(kind: type, low: float, high: float, what: str):
    def parse(text: str) -> float:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}") from None
        if not (math.isfinite(value) and low <= value <= high):
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
        return value
    return parse


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog=_PROG, description="Kinematic MAVLink vehicle fleet (ArduCopter/PX4-like).")
    count = _number(int, 1, MAX_VEHICLES, f"an integer in 1..{MAX_VEHICLES}")
    p.add_argument("--count", type=count, required=True,
                   help="number of vehicles (system ids 1..count)")
    p.add_argument("--personality", choices=[x.value for x in Personality], required=True)
    p.add_argument("--origin", type=_origin, required=True, help="LAT,LON,ALT of vehicle 0's home")
    p.add_argument("--base-port", type=_number(int, 0, 65535, "a port in 0..65535"),
                   default=14540, help="vehicle i binds 127.0.0.1:BASE+i (0: ephemeral ports)")
    p.add_argument("--remote-base-port", type=_number(int, 1, 65535, "a port in 1..65535"),
                   default=None, help="also send to 127.0.0.1:REMOTE+i before any client speaks")
    p.add_argument("--layout", choices=[x.value for x in Layout], default=Layout.GRID.value)
    p.add_argument("--spacing", type=_number(float, 0.1, 1e5, "metres in [0.1, 1e5]"),
                   default=5.0, help="grid spacing / random cell size in metres")
    p.add_argument("--seed", type=_number(int, 0, 2**63 - 1, "a non-negative integer"), default=0)
    p.add_argument("--scenario", default=None, help="YAML file of timed faults")
    p.add_argument("--tick-hz", type=_number(float, 1.0, 200.0, "Hz in [1, 200]"), default=25.0)
    p.add_argument("--gps-noise", type=_number(float, 0.0, 100.0, "metres in [0, 100]"),
                   default=0.0, help="standard deviation of horizontal GPS noise")
    p.add_argument("--ekf-settle", type=_number(float, 0.0, 600.0, "seconds in [0, 600]"),
                   default=None, help="seconds from start until the position estimate is "
                   "usable (arming in GUIDED/OFFBOARD allowed); default: the personality's")
    p.add_argument("--stats", action="store_true", help="print a JSON summary line on exit")
    return p


def _check_ports(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    for name in ("base_port", "remote_base_port"):
        base = getattr(args, name)
        if base and base + args.count - 1 > 65535:
            flag = "--" + name.replace("_", "-")
            parser.error(f"{flag} {base} + --count {args.count} overflows the port range "
                         f"(last port {base + args.count - 1} > 65535)")


async def _serve(server: MockServer, stats: bool) -> None:
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    await server.start()
    try:
        for v, (host, port) in zip(server.fleet.vehicles, server.endpoints, strict=True):
            lat, lon, alt = v.ap.origin
            print(f"sysid={v.ap.sysid} endpoint=udp://{host}:{port} "
                  f"home={lat:.7f},{lon:.7f},{alt:.2f}", flush=True)
        print(f"{_PROG}: {len(server.fleet)} {server.config.personality.value} vehicles ready",
              flush=True)
        await stop.wait()
    finally:
        await server.stop()
        if stats:
            print(json.dumps(server.summary()), flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``sitl-mock`` and ``python -m sitl_mock``."""
    parser = build_parser()
    args = parser.parse_args(argv)
    _check_ports(parser, args)
    personality = Personality(args.personality)
    scenario = None
    if args.scenario is not None:
        names = {d.name for d in RULES[personality].param_defs(1)}
        try:
            scenario = load_scenario(args.scenario, args.count, names)
        except ScenarioError as exc:
            parser.error(str(exc))
    config = FleetConfig(args.count, personality, args.origin, Layout(args.layout),
                         args.spacing, args.seed, args.tick_hz, args.gps_noise,
                         ekf_settle_s=args.ekf_settle)
    server = MockServer(config, args.base_port, args.remote_base_port, scenario)
    try:
        asyncio.run(_serve(server, args.stats))
    except OSError as exc:
        print(f"{_PROG}: error: cannot bind UDP ports: {exc.strerror or exc}", file=sys.stderr)
        return 1
    return 0
