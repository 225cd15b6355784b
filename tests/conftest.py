"""Shared fixtures: the paper configuration, loaded once."""

from __future__ import annotations

from pathlib import Path

import pytest

from swarmctl.config import Config, load_config

REPO = Path(__file__).resolve().parents[1]
PAPER_YAML = REPO / "configs" / "paper.yaml"


@pytest.fixture(scope="session")
def paper() -> Config:
    return load_config(PAPER_YAML)
