"""Each thing in its room: the config loads without the runtimes it configures, the agent
never imports the mock it is tested against, the core imports no I/O."""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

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


# --- the floors (docs/architecture.md): every import runs down them ----------------------
# Rooms on one floor do not import each other; each package's own settings module is
# config's (config.py reads it), so it stands on config's floor and imports only below.
FLOORS = (
    ("swarmctl.geo", "swarmctl.logs"),
    ("swarmctl.core",),
    ("swarmctl.config",),
    ("swarmctl.vehicle", "swarmctl.gossip"),
    ("swarmctl.recording",),
    ("swarmctl.sim", "swarmctl.agent", "swarmctl.gcs"),
    ("swarmctl.demo",),
    ("swarmctl.cli",),
)
PACKAGE = Path(__file__).resolve().parents[2] / "swarmctl"


def modules() -> dict[str, Path]:
    """Every module of the package by dotted name (a package by its __init__)."""
    found = {}
    for path in PACKAGE.rglob("*.py"):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        found[".".join(parts)] = path
    return found


def imports_of(name: str, path: Path, known: dict[str, Path]) -> set[str]:
    """Every swarmctl module ``name`` imports: at the top, inside functions (lazy) and
    under TYPE_CHECKING alike."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*parent, *([node.module] if node.module else [])])
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base
                       for a in node.names]  # fmt: skip
        else:
            continue
        lost = [t for t in targets if t.startswith("swarmctl") and t not in known]
        assert not lost, f"{name} imports {lost}, which do not exist"
        out |= {t for t in targets if t in known and t != name}
    return out


def floor_of(module: str) -> tuple[int, str]:
    """(floor, room) of a module; a package's settings module is config's."""
    if module.endswith(".settings"):
        module = "swarmctl.config"
    for level, rooms in enumerate(FLOORS):
        for room in rooms:
            if module == room or module.startswith(room + "."):
                return level, room
    raise AssertionError(f"{module} is in no room of FLOORS: give it one")


def test_every_import_runs_down_the_floors():
    known = modules()
    wrong = []
    for name, path in sorted(known.items()):
        if name == "swarmctl":
            continue
        level, room = floor_of(name)
        for target in sorted(imports_of(name, path, known)):
            there, other = floor_of(target)
            if other != room and there >= level:
                wrong.append(f"{name} -> {target}")
    assert not wrong, "imports up or across the floors:\n" + "\n".join(wrong)


def test_no_import_circle_not_even_a_lazy_or_type_only_one():
    known = modules()
    graph = {name: imports_of(name, path, known) for name, path in known.items()}
    circles = []
    for start in sorted(graph):  # a path from a module back to itself
        stack, seen = [(start, (start,))], set()
        while stack:
            node, trail = stack.pop()
            for nxt in sorted(graph[node]):
                if nxt == start:
                    circles.append(" -> ".join((*trail, start)))
                elif nxt not in seen:
                    seen.add(nxt)
                    stack.append((nxt, (*trail, nxt)))
    assert not circles, "import circles:\n" + "\n".join(sorted(set(circles)))
