"""The ``swarmctl`` command (``swarmctl.cli.main``)."""

from swarmctl.cli.main import cli, main

__all__ = ["cli", "main"]
