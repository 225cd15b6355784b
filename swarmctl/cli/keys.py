"""``swarmctl keys init | rotate``: the fleet's keys, and a new ground-station key."""

from __future__ import annotations

import os
from pathlib import Path

import click

from swarmctl.cli.common import LIVE_CONFIG, UserError


@click.group()
def keys() -> None:
    """The fleet's keys: the fleet key every drone holds, the ground station's pair."""


@keys.command()
@click.argument("folder", type=click.Path(file_okay=False, path_type=Path))
def init(folder: Path) -> None:
    """Write FOLDER/fleet.key, gcs.key (the ground station's private key: ground stations
    only) and gcs.pub (its public key: every drone); never over existing ones."""
    from swarmctl.gossip.keyfiles import init_keys

    try:
        files = init_keys(folder)
    except (ValueError, OSError) as err:
        raise UserError(str(err)) from None
    click.echo(f"{files.fleet}: the fleet key (every drone and ground station, mode 600)")
    click.echo(f"{files.secret}: the ground station's private key (ground stations only, 600)")
    click.echo(f"{files.public}: the ground station's public key (every drone)")


@keys.command()
@click.option("--config", "config_path", type=click.Path(dir_okay=False, path_type=Path),
              default=LIVE_CONFIG, show_default=True)  # fmt: skip
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE")
@click.option("--zenoh", "zenoh_file", type=click.Path(exists=True, dir_okay=False))
@click.option("--connect", multiple=True, metavar="ENDPOINT")
@click.option("--mode", type=click.Choice(["peer", "client"]), default="client", show_default=True)
def rotate(config_path, overrides, zenoh_file, connect, mode) -> None:
    """Hand every drone heard a new ground-station key, signed by the current one; then
    sign with it (fleet.command_secret_file and command_key_file replaced, the old pair
    kept as *.old). All or nothing: a drone that does not take it puts every drone back."""
    from swarmctl.cli.ground import Context
    from swarmctl.gcs.station import CommandFailed, RotationIncomplete
    from swarmctl.gossip.keyfiles import KeyFiles, write_command_key
    from swarmctl.gossip.security import CommandKey
    from swarmctl.gossip.session import SessionError, command_key

    ctx = Context(config_path, tuple(overrides), zenoh_file, tuple(connect), mode)
    fleet = ctx.config.fleet
    try:
        old = command_key(ctx.config, private=True)
    except SessionError as err:
        raise UserError(str(err)) from None
    here = KeyFiles(Path(fleet.key_file), Path(fleet.command_secret_file),
                    Path(fleet.command_key_file))  # fmt: skip
    new = CommandKey.generate()
    staged = KeyFiles(here.fleet, here.secret.with_suffix(".key.next"),
                      here.public.with_suffix(".pub.next"))  # fmt: skip
    write_command_key(staged, new)  # first on disk: a crash mid-rotation loses no key

    async def job(station):
        try:
            return await station.rotate_key(old, new)
        except RotationIncomplete:
            click.echo(f"the new key is kept in {staged.secret} and {staged.public}", err=True)
            raise
        except CommandFailed:  # every drone is back on the old key: the new one goes
            staged.secret.unlink(missing_ok=True)
            staged.public.unlink(missing_ok=True)
            raise

    outcome = ctx.run(job, commanding=True)
    for line in outcome.lines():
        click.echo(line)
    write_command_key(KeyFiles(here.fleet, here.secret.with_suffix(".key.old"),
                               here.public.with_suffix(".pub.old")), old)  # fmt: skip
    os.replace(staged.secret, here.secret)
    os.replace(staged.public, here.public)
    click.echo(outcome.detail)
    if len(outcome.acks) < fleet.size:  # the others never got it: they refuse the new key
        click.echo(f"warning: {len(outcome.acks)} of fleet.size {fleet.size} drones were heard; "
                   f"copy {here.public} to the others before they fly", err=True)  # fmt: skip
