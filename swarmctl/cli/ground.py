"""``swarmctl gcs ...``: watch and command the swarm over Zenoh (signed commands).

Exit codes: 0 done; 1 the swarm refused or did not answer (one line naming the drones);
2 a bad option or config.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import TYPE_CHECKING, TypeVar

import click

from swarmctl.cli.common import UserError, load, point, until_stopped
from swarmctl.config import Config
from swarmctl.gossip.messages import Action

if TYPE_CHECKING:
    from swarmctl.recording.format import Recorder

T = TypeVar("T")
DEFAULT_ROUTER = "tcp/127.0.0.1:7447"


class Context:
    def __init__(
        self,
        path: Path,
        overrides: tuple[str, ...],
        zenoh_file: str | None,
        connect: tuple[str, ...],
        mode: str,
    ):
        self.config_path, self.overrides = path, overrides
        self.zenoh_file, self.connect, self.mode = zenoh_file, connect, mode
        self._config: Config | None = None

    @property
    def config(self) -> Config:
        """The validated config (with a fleet section), loaded on first use: a command
        may name another file first (``gcs web --config``)."""
        if self._config is None:
            self._config = load(self.config_path, self.overrides, live=True)
        return self._config

    def use_config(self, path: Path, live: bool = True) -> None:
        self.config_path, self._config = path, load(path, self.overrides, live=live)

    def run(
        self,
        job: Callable[..., Awaitable[T]],
        before_start: Callable[..., None] | None = None,
        key_optional: bool = False,
        commanding: bool = False,
    ) -> T:
        """Open a ground station, let it hear the swarm, run ``job(station)``, close
        (``gcs.session.ground_station``); ``commanding``: it must hold the ground
        station's private key."""
        from swarmctl.gcs.session import ground_station
        from swarmctl.gcs.station import CommandFailed
        from swarmctl.gossip.session import SessionError, ZenohOptions

        connect = self.connect or (() if self.zenoh_file else (DEFAULT_ROUTER,))
        zenoh = ZenohOptions(self.zenoh_file, self.mode, connect)

        async def main() -> T:
            async with ground_station(
                self.config, zenoh, before_start, key_optional, commanding
            ) as station:
                return await job(station)

        try:
            return asyncio.run(main())
        except SessionError as err:
            raise UserError(str(err)) from None
        except CommandFailed as err:
            raise click.ClickException(str(err)) from None


@click.group()
@click.option(
    "--config",
    "config_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=Path("configs/live.yaml"),
    show_default=True,
)
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE")
@click.option("--zenoh", "zenoh_file", type=click.Path(exists=True, dir_okay=False))
@click.option(
    "--connect",
    multiple=True,
    metavar="ENDPOINT",
    help=f"Zenoh endpoint (default without --zenoh: {DEFAULT_ROUTER}).",
)
@click.option("--mode", type=click.Choice(["peer", "client"]), default="client", show_default=True)
@click.pass_context
def gcs(ctx, config_path, overrides, zenoh_file, connect, mode) -> None:
    """Watch and command the swarm (signed commands over Zenoh)."""
    ctx.obj = Context(config_path, tuple(overrides), zenoh_file, tuple(connect), mode)


@gcs.command()
@click.option("--watch", is_flag=True, help="Refresh every --interval seconds until Ctrl-C.")
@click.option("--interval", type=click.FloatRange(min=0.2), default=1.0, show_default=True)
@click.option("--json", "as_json", is_flag=True)
@click.pass_obj
def status(ctx: Context, watch: bool, interval: float, as_json: bool) -> None:
    """Networks (root, members, centroid, extent, connected) and drones."""
    from swarmctl.gcs.observe import format_view

    async def job(station):
        while True:
            view = station.view()
            text = json.dumps(view.to_dict()) if as_json else format_view(view)
            click.echo(("\x1b[2J\x1b[H" if watch and not as_json else "") + text)
            if not watch:
                return
            await asyncio.sleep(interval)

    with contextlib.suppress(KeyboardInterrupt):
        ctx.run(job)


def _report(outcome) -> None:
    for line in outcome.lines():
        click.echo(line)
    if not outcome.ok:
        raise click.ClickException(outcome.failure())
    if outcome.detail:
        click.echo(outcome.detail)


@gcs.command()
@click.option("--channel", type=click.IntRange(min=0), required=True)
@click.option("--to", "to_xy", metavar="X,Y", help="Target in the swarm frame (m).")
@click.option("--to-latlon", metavar="LAT,LON", help="Target as latitude,longitude (deg).")
@click.pass_obj
def relocate(ctx: Context, channel: int, to_xy: str | None, to_latlon: str | None) -> None:
    """Move a network: its root's centre goes to the target, members follow."""
    from swarmctl.geo import geodetic_to_enu

    if (to_xy is None) == (to_latlon is None):
        raise UserError("give exactly one of --to X,Y and --to-latlon LAT,LON")
    if to_xy is not None:
        target = point(to_xy, "--to")
    else:
        lat, lon = point(to_latlon, "--to-latlon")
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            raise UserError(f"--to-latlon {to_latlon}: not a latitude,longitude")
        origin = ctx.config.fleet.geo_origin
        e, n, _ = geodetic_to_enu(lat, lon, origin.alt_m, origin)
        target = (e, n)
    _report(ctx.run(lambda s: s.relocate(channel, target), commanding=True))


@gcs.command()
@click.option("--channel", type=click.IntRange(min=0), required=True)
@click.option("--area", metavar="X,Y", required=True, help="The new site (swarm frame, m).")
@click.option("--count", type=click.IntRange(min=1), required=True)
@click.pass_obj
def split(ctx: Context, channel: int, area: str, count: int) -> None:
    """Split COUNT drones off a network toward a new site (Algorithm 1, all-or-nothing)."""
    site = point(area, "--area")
    _report(ctx.run(lambda s: s.split(channel, site, count), commanding=True))


@gcs.command()
@click.option("--from", "src", type=click.IntRange(min=0), required=True)
@click.option("--into", "dst", type=click.IntRange(min=0), required=True)
@click.pass_obj
def merge(ctx: Context, src: int, dst: int) -> None:
    """Merge a network into another: its drones re-form around the other's root."""
    _report(ctx.run(lambda s: s.merge(src, dst), commanding=True))


def _flight_command(action: Action) -> click.Command:
    @click.option("--channel", type=click.IntRange(min=0), default=None)
    @click.option("--all", "everyone", is_flag=True)
    @click.pass_obj
    def command(ctx: Context, channel: int | None, everyone: bool) -> None:
        if (channel is None) == (not everyone):
            raise UserError("give exactly one of --channel K and --all")
        _report(ctx.run(lambda s: s.broadcast(action, channel), commanding=True))

    command.__doc__ = f"{action.value.upper()} every drone of a channel (or all)."
    return gcs.command(name=action.value)(command)


for _action in (Action.TAKEOFF, Action.HOLD, Action.RESUME, Action.LAND, Action.RTL):
    _flight_command(_action)


@gcs.command()
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), required=True)
@click.option(
    "--duration",
    type=click.FloatRange(min=0.1),
    default=None,
    help="Stop after this many seconds (default: until Ctrl-C).",
)
@click.option(
    "--append",
    is_flag=True,
    help="Continue FILE if it holds a recording of the same fleet and field (a restarted "
    "recorder: one recording per flight); without it an existing FILE is refused.",
)
@click.pass_obj
def record(ctx: Context, out: Path, duration: float | None, append: bool) -> None:
    """Write every state, beacon, trace, detection, command and Ack to FILE (JSON lines)."""

    # before connecting: fail fast
    recorder = open_recorder(out, ctx.config, ctx.config_path, append=append)

    async def job(station):
        # Ctrl-C or SIGTERM ends the recording cleanly (said once they are caught)
        await until_stopped(duration, lambda: click.echo(f"recording to {out}", err=True))

    try:
        with contextlib.suppress(KeyboardInterrupt):
            ctx.run(job, before_start=recorder.attach)
    finally:
        recorder.close()


@gcs.command()
@click.option(
    "--listen",
    default="127.0.0.1:8080",
    show_default=True,
    metavar="HOST:PORT",
    help="Where the map is served (port 0: a free one). Beyond loopback, commands need "
    "the token it prints (or web.token_file's).",
)
@click.option(
    "--replay",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="Play a recording (gcs record, the demo, simulate --record) instead of the fleet.",
)
@click.option("--read-only", is_flag=True, help="Show the fleet; take no command.")
@click.option(
    "--no-token",
    is_flag=True,
    help="Take commands without a token (any process that reaches the map may then command "
    "the fleet): warned at start.",
)
@click.option(
    "--config",
    "config_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Config file (instead of gcs --config); a replay needs no fleet section.",
)
@click.pass_obj
def web(
    ctx: Context,
    listen: str,
    replay: Path | None,
    read_only: bool,
    no_token: bool,
    config_path: Path | None,
) -> None:
    """The live map in the browser: drones, networks, links, detections; commands."""
    from swarmctl.gcs.web import run as map_run
    from swarmctl.gcs.web.server import ListenError

    if config_path is not None or replay is not None:
        ctx.use_config(config_path or ctx.config_path, live=replay is None)
    try:
        where = map_run.parse_listen(listen)
        live_commands = replay is None and not read_only
        token = map_run.command_token(ctx.config, no_token) if live_commands else None
    except ValueError as err:
        raise UserError(str(err)) from None

    async def serve(server) -> None:
        try:
            port = await server.start(where.host, where.port)
        except ListenError as err:
            raise UserError(f"--listen: {err}") from None
        def ready() -> None:
            generated = token is not None and ctx.config.web.token_file is None
            click.echo(f"map: {where.url(port, token if generated else None)}")
            if generated:
                click.echo(f"token for commands: {token}")
            if live_commands and token is None:
                click.echo("WARNING: --no-token: the map takes commands without a token: any "
                           "process that reaches it may command the fleet", err=True)  # fmt: skip

        try:
            await until_stopped(None, ready)
        finally:
            await server.close()

    if replay is not None:
        from swarmctl.recording.format import read_recording

        try:
            server = map_run.replay_server(read_recording(replay), ctx.config)
        except ValueError as err:
            raise UserError(f"--replay {replay}: {err}") from None
        with contextlib.suppress(KeyboardInterrupt):
            asyncio.run(serve(server))
        return

    async def job(station):
        key = None if station.node.signs else "no ground-station key (fleet.command_secret_file)"
        why = "--read-only" if read_only else key
        await serve(map_run.live_server(station, ctx.config, token, why))

    with contextlib.suppress(KeyboardInterrupt):
        ctx.run(job, key_optional=True)


def open_recorder(
    path: Path, config: Config, config_path: Path | None = None, append: bool = False
) -> Recorder:
    import time

    from swarmctl.recording.format import Recorder, header_for

    try:
        header = header_for(config, config_path, time.time())
        return Recorder.open_with(path, header, append=append)
    except (OSError, ValueError) as err:
        raise UserError(f"--out {path}: {err}") from None
