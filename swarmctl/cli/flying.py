"""``swarmctl router | agent | launch``: the fleet's network and its drones' agents."""

from __future__ import annotations

from pathlib import Path

import click

from swarmctl.cli.common import MAX_ID, UserError, config_option, load, set_option, with_options


@click.command()
@click.option(
    "--listen",
    multiple=True,
    metavar="ENDPOINT",
    help="Endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable) "
    "[default: from --config, else tcp/127.0.0.1:7447, loopback only].",
)
@click.option(
    "--config",
    "config_path",
    type=click.Path(path_type=Path),
    default=None,
    help="Zenoh JSON5 configuration, e.g. configs/zenoh/router.json5.",
)
@click.option(
    "--connect",
    multiple=True,
    metavar="ENDPOINT",
    help="Another router to mesh with, e.g. tcp/10.0.0.2:7447 (repeatable; replaces the "
    "file's list); retried in the background while it is down.",
)
def router(listen: tuple[str, ...], config_path: Path | None, connect: tuple[str, ...]) -> None:
    """Run a Zenoh router for drones and ground stations until SIGINT/SIGTERM."""
    from swarmctl.gossip.router import RouterError, serve

    try:
        serve(listen, config_path, click.echo, connect)
    except RouterError as err:
        raise UserError(str(err)) from None


zenoh_options = [
    click.option(
        "--zenoh",
        "zenoh_file",
        type=click.Path(exists=True, dir_okay=False),
        default=None,
        help="Zenoh JSON5 configuration (configs/zenoh/); default: a peer, scouting off.",
    ),
    click.option(
        "--connect", multiple=True, metavar="ENDPOINT", help="Zenoh endpoint to connect to."
    ),
    click.option(
        "--listen", multiple=True, metavar="ENDPOINT", help="Zenoh endpoint to listen on."
    ),
    click.option("--mode", type=click.Choice(["peer", "client"]), default=None, help="Zenoh mode."),
    click.option("--log-json", is_flag=True, help="Log one JSON object per line on stderr."),
]


def _fly(
    config_path, overrides, ids, vehicles, zenoh_file, connect, listen, mode, log_json,
    processes=1,
):  # fmt: skip
    """Run agents (in ``processes`` processes) until SIGINT/SIGTERM; user errors as one line."""
    from swarmctl.agent.launch import AgentsFailed
    from swarmctl.agent.processes import fly
    from swarmctl.gossip.session import SessionError, ZenohOptions
    from swarmctl.logs import setup_logging

    config = load(config_path, overrides, live=True)
    if max(ids) >= config.fleet.size:
        what = "--id" if len(ids) == 1 else "--first-id + --count - 1:"
        raise UserError(f"{what} {max(ids)}: must be below fleet.size ({config.fleet.size})")
    if config.uav.root_id >= config.fleet.size:
        raise UserError(f"uav.root_id {config.uav.root_id}: must be below fleet.size")
    zenoh = ZenohOptions(zenoh_file, mode, tuple(connect), tuple(listen))
    setup_logging(as_json=log_json)
    try:
        fly(config, ids, vehicles, zenoh, processes, log_json)
    except SessionError as err:
        raise UserError(str(err)) from None
    except AgentsFailed as err:
        raise click.ClickException(str(err)) from None  # exit code 1


@click.command()
@click.option("--id", "node_id", type=click.IntRange(0, MAX_ID), required=True, help="Node id.")
@click.option("--vehicle", required=True, help="Vehicle connection, e.g. udpout:127.0.0.1:14540.")
@config_option
@set_option
@with_options(zenoh_options)
def agent(node_id, vehicle, config_path, overrides, zenoh_file, connect, listen, mode, log_json):
    """Fly one drone: the VF control loop on its autopilot, gossiping over Zenoh."""
    _fly(config_path, overrides, [node_id], [vehicle], zenoh_file, connect, listen, mode, log_json)


@click.command()
@click.option("--count", type=click.IntRange(min=1, max=1000), required=True)
@click.option(
    "--vehicle-template",
    default="udpout:127.0.0.1:{port}",
    show_default=True,
    help="Vehicle connection with {port} (base-port + i) and/or {id}.",
)
@click.option("--base-port", type=click.IntRange(1, 65535), default=14540, show_default=True)
@click.option("--first-id", type=click.IntRange(0, MAX_ID), default=0, show_default=True)
@click.option(
    "--processes",
    type=click.IntRange(min=1),
    default=None,
    help="Processes to spread the agents over [default: one per core, at most COUNT].",
)
@config_option
@set_option
@with_options(zenoh_options)
def launch(
    count,
    vehicle_template,
    base_port,
    first_id,
    processes,
    config_path,
    overrides,
    zenoh_file,
    connect,
    listen,
    mode,
    log_json,
):
    """Run COUNT agents (mock and SITL fleets), each on its own vehicle link, spread over
    --processes processes; the agents of one process share one Zenoh session."""
    from swarmctl.agent.processes import default_processes

    if processes is not None and processes > count:
        raise UserError(f"--processes {processes}: more processes than agents ({count})")
    processes = processes or default_processes(count)
    if first_id + count - 1 > MAX_ID:
        raise UserError(f"--first-id {first_id} + --count {count} runs past node id {MAX_ID}")
    if base_port + count - 1 > 65535:
        raise UserError(f"--base-port {base_port} + --count {count} runs past port 65535")
    ids = list(range(first_id, first_id + count))
    try:
        vehicles = [vehicle_template.format(port=base_port + i, id=n) for i, n in enumerate(ids)]
    except (KeyError, IndexError, ValueError) as err:
        raise UserError(f"--vehicle-template {vehicle_template!r}: {err}") from None
    if count > 1 and len(set(vehicles)) < count:
        raise UserError(f"--vehicle-template {vehicle_template!r}: gives one vehicle for all")
    if processes > 1:
        from swarmctl.gossip.session import ZenohOptions

        zenoh = ZenohOptions(zenoh_file, mode, tuple(connect), tuple(listen))
        if fixed := zenoh.fixed_listen():
            where = "--listen" if listen else f"--zenoh {zenoh_file}"
            raise UserError(
                f"{where}: the sessions of {processes} processes cannot all listen on "
                f"{fixed[0]}; use --processes 1"
            )
    _fly(
        config_path, overrides, ids, vehicles, zenoh_file, connect, listen, mode, log_json,
        processes,
    )  # fmt: skip


COMMANDS = (router, agent, launch)
