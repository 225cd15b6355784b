"""``swarmctl demo``: the whole system on this machine, from one command."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from swarmctl.cli.common import UserError, live_config_option, load, prepare_output, set_option


@click.command()
@click.option(
    "--drones",
    type=click.IntRange(3, 100),
    default=None,
    help="Drones to fly [default: 20; with --coverage 25, a full 5 x 5 block].",
)
@click.option(
    "--duration",
    type=click.FloatRange(min=0),
    default=None,
    help="Seconds each formation is held before the next phase [default: 20]; with "
    "--coverage, seconds of monitoring recorded [default: 180].",
)
@click.option(
    "--coverage",
    is_flag=True,
    help="Fly coverage mode (agent.formation: coverage) on a field sized for the fleet "
    "(it sets uav.count, the field and uav.deploy_square_m): take off, record the "
    "monitoring, land; then its EDR beside the simulator's.",
)
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=Path("demo-out"))
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@click.option(
    "--web", is_flag=True, help="Serve the live map while it flies; save its picture (map.png)."
)
@click.option(
    "--listen", default="127.0.0.1:8080", show_default=True, metavar="HOST:PORT",
    help="Where --web serves the map (port 0: a free one).",
)  # fmt: skip
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object at the end.")
@live_config_option
@set_option
def demo(
    drones, duration, coverage, out, seed, web, listen, as_json, config_path, overrides
) -> None:
    """Fly the whole system on this machine: router, mock fleet, agents, ground station
    and recorder; take off, form, relocate, split, merge, return; then the flight's EDR."""
    import asyncio
    import logging

    from swarmctl.demo.plan import plan
    from swarmctl.demo.run import run_demo
    from swarmctl.gcs.web.run import check_free, parse_listen
    from swarmctl.gcs.web.server import ListenError
    from swarmctl.logs import setup_logging

    config = load(config_path, overrides, live=True)
    try:
        where = parse_listen(listen) if web else None
        if where is not None:
            check_free(where)
    except ListenError as err:
        raise UserError(f"--listen: {err}") from None
    except ValueError as err:
        raise UserError(str(err)) from None
    try:
        flight = plan(config, drones, duration, coverage)
    except ValueError as err:
        raise UserError(str(err)) from None
    prepare_output(out / "flight.jsonl", "--out")
    setup_logging(level=logging.WARNING)

    def say(line: str) -> None:
        click.echo(line, err=as_json)

    try:
        result = asyncio.run(
            run_demo(flight.config, flight.drones, flight.duration_s, out, seed, say, where)
        )
    except ListenError as err:
        raise UserError(f"--listen: {err}") from None
    except KeyboardInterrupt:
        click.echo("interrupted: everything stopped", err=True)
        sys.exit(130)
    if as_json:
        click.echo(json.dumps(result.to_dict()))
    else:
        for name, path in result.files.items():
            click.echo(f"{name}: {path}")
    if not result.ok:
        raise click.ClickException(f"demo phases failed: {', '.join(result.failed())}")


COMMANDS = (demo,)
