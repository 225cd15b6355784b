"""``swarmctl gcs detections``: the drones' detections, stored and acknowledged.

With ``--follow`` this command is the ground station's detection desk: it takes every
report the fleet sends into the SQLite file once, acknowledges it (so the drone may
forget it) and prints each new one. Without it, it prints what the file holds.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from pathlib import Path

import click

from swarmctl.cli.common import UserError, until_stopped
from swarmctl.cli.ground import Context

RELATIVE_BELOW = 1e9  # a --since below this is seconds ago, else a Unix time


def _since(value: float | None) -> float:
    if value is None:
        return float("-inf")
    return time.time() - value if value < RELATIVE_BELOW else value


@click.command()
@click.option(
    "--store", type=click.Path(dir_okay=False, path_type=Path), required=True,
    help="The ground station's detections file (SQLite; created if missing).",
)  # fmt: skip
@click.option("--follow", is_flag=True, help="Take in, acknowledge, print new ones; until Ctrl-C.")
@click.option("--json", "as_json", is_flag=True, help="One JSON object per line.")
@click.option(
    "--since", type=click.FloatRange(min=0), default=None,
    help="Only those received since: seconds ago, or a Unix time.",
)  # fmt: skip
@click.option("--duration", type=click.FloatRange(min=0.1), default=None,
              help="With --follow: stop after this many seconds.")  # fmt: skip
@click.pass_obj
def detections(
    ctx: Context, store: Path, follow: bool, as_json: bool, since: float | None,
    duration: float | None,
) -> None:
    """Print the detections stored in FILE; --follow: be the desk that takes them in."""
    from swarmctl.gcs.detections import DetectionDesk, DetectionStore, StoreError

    fleet = ctx.config.fleet
    assert fleet is not None  # a live config (load checks it)
    try:
        db = DetectionStore(store, fleet.geo_origin)
    except StoreError as err:
        raise UserError(str(err)) from None
    last = 0

    def show() -> None:
        nonlocal last
        for rowid, report in db.reports(_since(since), last):
            click.echo(report.json() if as_json else report.line())
            last = rowid

    try:
        show()
        if not follow:
            return

        async def job(station) -> None:
            desk = DetectionDesk(station.node, db, time.time)
            desk.listeners.append(lambda _: show())
            acking = asyncio.create_task(desk.run())
            try:
                await until_stopped(duration, lambda: click.echo(f"taking detections into {store}",
                                                                 err=True))  # fmt: skip
            finally:
                acking.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await acking
                desk.acknowledge()  # the last ones heard

        with contextlib.suppress(KeyboardInterrupt):
            ctx.run(job, commanding=True)
    finally:
        db.close()
