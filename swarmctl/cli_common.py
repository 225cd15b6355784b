"""What every ``swarmctl`` sub-command shares: the user-error type and config loading."""

from __future__ import annotations

from pathlib import Path

import click

from swarmctl.config import Config, ConfigError, load_config, parse_overrides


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
