"""Each thing in its room: the config loads without the runtimes it configures, the agent
never imports the mock it is tested against, the core imports no I/O."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

RUNTIMES = ("zenoh", "pymavlink", "mavsdk", "sitl_mock", "swarmctl.gossip.node",
            "swarmctl.agent.runtime", "swarmctl.vehicle.pymavlink_link")  # fmt: skip


def loaded_by(module: str) -> set[str]:
    """The modules a fresh interpreter has loaded after importing ``module``."""
    code = f"import json, sys, {module}; print(json.dumps(sorted(sys.modules)))"
    # as the agent command starts: not with the dialect pymavlink put into this process's
    # environment when some test imported mavutil first (it sets MAVLINK_DIALECT=all)
    env = {k: v for k, v in os.environ.items() if k != "MAVLINK_DIALECT"}
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env=env
    )
    assert done.returncode == 0, done.stderr
    return set(json.loads(done.stdout))


def pulled(loaded: set[str], prefixes: tuple[str, ...]) -> set[str]:
    return {m for m in loaded if any(m == p or m.startswith(p + ".") for p in prefixes)}


def test_the_config_loads_without_the_runtimes():
    assert not pulled(loaded_by("swarmctl.config"), RUNTIMES)


@pytest.mark.parametrize("module", ["swarmctl.agent.runtime", "swarmctl.agent.launch"])
def test_the_agent_never_imports_the_mock(module):
    assert not pulled(loaded_by(module), ("sitl_mock",))


def test_the_core_does_no_io():
    # (numpy, scipy and numba load the stdlib's socket module themselves)
    io = ("zenoh", "pymavlink", "mavsdk", "asyncio", "sitl_mock", "swarmctl.gossip",
          "swarmctl.vehicle", "swarmctl.agent", "swarmctl.config")  # fmt: skip
    assert not pulled(loaded_by("swarmctl.core.step, swarmctl.core.network"), io)


def test_the_agents_decisions_do_no_io_and_its_operations_do_not_import_its_shell():
    decide = loaded_by("swarmctl.agent.decide")
    assert not pulled(decide, ("asyncio", "zenoh", "pymavlink", "mavsdk", "swarmctl.gossip.node",
                               "swarmctl.vehicle.link", "swarmctl.agent.runtime"))  # fmt: skip
    assert not pulled(loaded_by("swarmctl.agent.operations"), ("swarmctl.agent.runtime",))


def test_the_agent_command_loads_nothing_it_does_not_fly_with():
    # each of these costs a companion computer start-up time and RSS (docs/agent.md,
    # "One agent on a companion computer: cost"); pymavlink's `all` dialect is its default
    heavy = ("scipy.spatial", "scipy.stats", "matplotlib", "pymavlink.dialects.v20.all",
             "mavsdk", "dask", "aiohttp", "tqdm")  # fmt: skip
    agent = "swarmctl.cli, swarmctl.agent.launch, swarmctl.vehicle.pymavlink_link"
    assert not pulled(loaded_by(agent), heavy)
