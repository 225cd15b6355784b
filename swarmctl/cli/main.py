"""The ``swarmctl`` command: one group, its sub-commands from the modules beside this one.

User errors (bad config, bad values) end with one ``Error: ...`` line and exit code 2;
results go to stdout, progress and diagnostics to stderr. Handlers only parse their
options and print; what they run lives in the package below them.
"""

from __future__ import annotations

import click

from swarmctl.cli import demo, detections, flying, ground, keys, simulation


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="swarmctl")
def cli() -> None:
    """Virtual-force controller for large MAVLink drone swarms."""


for _module in (simulation, flying, demo):
    for _command in _module.COMMANDS:
        cli.add_command(_command)
ground.gcs.add_command(detections.detections)
cli.add_command(ground.gcs)
cli.add_command(keys.keys)


def main() -> None:
    cli(prog_name="swarmctl")
