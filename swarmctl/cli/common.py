"""What every ``swarmctl`` sub-command shares: the user-error type, config loading, the
options several commands take, and waiting for the signal that ends a command."""

from __future__ import annotations

import asyncio
import contextlib
import math
import signal
from collections.abc import Callable
from pathlib import Path

import click

from swarmctl.config import Config, ConfigError, load_config, parse_overrides

DEFAULT_CONFIG = Path("configs/paper.yaml")
LIVE_CONFIG = Path("configs/live.yaml")
MAX_ID = 2**31 - 1  # node ids travel as NodeId (swarmctl.gossip.messages): below 2**31


class UserError(click.ClickException):
    """A problem with what the user asked for: one line, exit code 2."""

    exit_code = 2


def load(config_path: Path, overrides: tuple[str, ...], live: bool = False) -> Config:
    """The validated config, or a one-line UserError; ``live``: it must have a fleet."""
    try:
        config = load_config(config_path, parse_overrides(overrides))
    except ConfigError as err:
        raise UserError(str(err)) from None
    if live and config.fleet is None:
        raise UserError(f"{config_path}: fleet: missing section (origin, key_file, size)")
    return config


def prepare_output(path: Path, option: str) -> Path:
    """``path`` with its folder made (a UserError naming ``option`` if it cannot be)."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise UserError(f"{option} {path}: cannot create its folder ({err.strerror})") from None
    return path


def point(text: str, option: str) -> tuple[float, float]:
    """``A,B`` as two finite numbers."""
    try:
        a, b = (float(v) for v in text.split(","))
    except ValueError:
        raise UserError(f"{option} {text!r}: expected two numbers A,B") from None
    if not (math.isfinite(a) and math.isfinite(b)):
        raise UserError(f"{option} {text!r}: must be finite")
    return a, b


def with_options(options: list[Callable]) -> Callable:
    """Apply a list of click options, in order, to a command."""

    def wrap(fn: Callable) -> Callable:
        for option in reversed(options):
            fn = option(fn)
        return fn

    return wrap


config_option = click.option(
    "--config",
    "config_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=DEFAULT_CONFIG,
    show_default=True,
    help="YAML configuration file.",
)
live_config_option = click.option(
    "--config",
    "config_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=LIVE_CONFIG,
    show_default=True,
    help="Live-fleet configuration (field, fleet, agent, link, gossip, events).",
)
set_option = click.option(
    "--set",
    "overrides",
    multiple=True,
    metavar="KEY=VALUE",
    help="Override a config key, e.g. --set uav.count=80 (repeatable).",
)


async def until_stopped(duration: float | None, ready: Callable[[], None]) -> None:
    """Wait for Ctrl-C or a supervisor's SIGTERM (also when started with SIGINT ignored,
    as a script's background job is), or ``duration`` seconds. ``ready()`` says the
    command is up, once the signals are caught: a signal sent on seeing it is not lost."""
    stop, loop = asyncio.Event(), asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    ready()
    try:
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(stop.wait(), duration)
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
