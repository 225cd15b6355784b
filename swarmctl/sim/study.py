"""Study files: which configs, algorithms, event models and seeds a parameter sweep runs.

A study names a base config and sweeps; each sweep varies one or more config keys (lists
or inclusive ranges, combined as a product or zipped), and every point of every sweep is
run for every algorithm, event model and seed. Everything is checked when the study is
loaded (each point is a validated config), so a study never fails half-way on a typo.
The work is cut into tasks of ``batch`` seeds: one simulator batch each, the unit a
process pool or a Dask worker runs (a task per seed would drown in overhead).
"""

from __future__ import annotations

import importlib.metadata
import itertools
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import msgspec

from swarmctl.config import Config, ConfigError, load_config, read_yaml_mapping
from swarmctl.core.events import EventModel
from swarmctl.sim.algorithms import unusable, usable
from swarmctl.sim.runner import TooLarge, check_size

Value = int | float | str | bool
METRICS = ("edr", "connected_fraction")


class RangeSpec(msgspec.Struct, forbid_unknown_fields=True):
    """start, start + step, ... up to stop inclusive (the points of a figure's axis)."""

    start: float
    stop: float
    step: float


class SweepSpec(msgspec.Struct, forbid_unknown_fields=True):
    name: str
    vary: dict[str, list[Value] | RangeSpec]
    combine: Literal["product", "zip"] = "product"
    label: str | None = None  # axis label of the plotted key (default: the key)
    x: str | None = None  # the key plotted on the x axis (default: the first one)


class StudySpec(msgspec.Struct, forbid_unknown_fields=True):
    base: str  # config file, relative to the study file
    sweeps: list[SweepSpec]
    title: str | None = None
    set: dict[str, Any] = msgspec.field(default_factory=dict)  # overrides for every point
    algorithms: list[str] | None = None  # default: every algorithm the base config can run
    events: list[EventModel] = msgspec.field(default_factory=lambda: [EventModel.STATIC])
    seeds: int | list[int] = 20  # a count (from the config's seed) or the seeds themselves
    batch: int = 20  # seeds per task
    metric: Literal["edr", "connected_fraction"] = "edr"  # what the plot shows


class StudyError(ValueError):
    """A study problem, as one line naming the file and what is wrong."""


@dataclass(frozen=True)
class Point:
    sweep: str
    index: int  # position within its sweep
    values: tuple[tuple[str, Value], ...]  # (config key, value) pairs
    config: Config


@dataclass(frozen=True)
class Sweep:
    name: str
    label: str
    x: str  # the key on the plot's x axis
    combine: str  # "product" or "zip"
    keys: tuple[str, ...]
    points: tuple[Point, ...]


@dataclass(frozen=True)
class Task:
    """One simulator batch: a point, an algorithm, an event model and some seeds."""

    point: Point
    algorithm: str
    events: EventModel
    seeds: tuple[int, ...]

    @property
    def cost(self) -> float:
        """Rough relative run time, to start the longest tasks first."""
        cfg = self.point.config
        return cfg.uav.count * cfg.sim.duration_s * len(self.seeds)


RunKey = tuple[str, int, str, str, int]  # (sweep, point, algorithm, events, seed)


@dataclass(frozen=True)
class Study:
    name: str
    title: str
    base: Config  # with the study's ``set`` applied
    sweeps: tuple[Sweep, ...]
    algorithms: tuple[str, ...]
    events: tuple[EventModel, ...]
    seeds: tuple[int, ...]
    batch: int
    metric: str

    @property
    def keys(self) -> tuple[str, ...]:
        """Every varied key, in order of first appearance (the CSVs' parameter columns)."""
        return tuple(dict.fromkeys(k for s in self.sweeps for k in s.keys))

    def size(self) -> str:
        """How many runs it is made of: points x algorithms x event models x seeds."""
        points = sum(len(s.points) for s in self.sweeps)
        return (
            f"{points} points x {len(self.algorithms)} algorithms x {len(self.events)} event "
            f"models x {len(self.seeds)} seeds"
        )

    def run_keys(self) -> list[RunKey]:
        """Every run of the study, in its canonical order (the order of runs.csv)."""
        return [
            (p.sweep, p.index, a, e.value, seed)
            for s in self.sweeps
            for p in s.points
            for a in self.algorithms
            for e in self.events
            for seed in self.seeds
        ]

    def tasks(self, done: set[RunKey] | frozenset[RunKey] = frozenset()) -> list[Task]:
        """The runs not ``done``, in batches of ``batch`` seeds, longest first."""
        out = []
        for s in self.sweeps:
            for p in s.points:
                for a, e in itertools.product(self.algorithms, self.events):
                    todo = [x for x in self.seeds if (p.sweep, p.index, a, e.value, x) not in done]
                    for k in range(0, len(todo), self.batch):
                        out.append(Task(p, a, e, tuple(todo[k : k + self.batch])))
        return sorted(out, key=lambda t: -t.cost)  # stable: ties keep the study's order

    def identity(self) -> dict[str, Any]:
        """What the numbers depend on, apart from the seeds: a resumed study must match
        (the code too: another swarmctl version may give other numbers)."""
        return {
            "swarmctl": _version(),
            "base": msgspec.to_builtins(self.base),
            "sweeps": [[s.name, [dict(p.values) for p in s.points]] for s in self.sweeps],
            "algorithms": list(self.algorithms),
            "events": [e.value for e in self.events],
        }


def _version() -> str:
    try:
        return importlib.metadata.version("swarmctl")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def load_study(path: str | Path, base: Config | None = None, seeds: int | None = None) -> Study:
    """Read and check a study; ``base`` replaces its base config, ``seeds`` its seeds."""
    path = Path(path)
    try:
        raw = read_yaml_mapping(path, "study")
    except ConfigError as err:
        raise StudyError(str(err)) from None
    try:
        spec = msgspec.convert(raw, StudySpec)
    except msgspec.ValidationError as err:
        raise StudyError(f"{path}: {_explain(err)}") from None
    if base is None:
        try:
            base = load_config(path.parent / spec.base)
        except ConfigError as err:
            raise StudyError(f"{path}: base: {err}") from None
    try:
        base = base.with_overrides(spec.set)
    except ConfigError as err:
        raise StudyError(f"{path}: set: {str(err).split(': ', 1)[1]}") from None
    algorithms = _algorithms(path, spec, base)
    seed_list = _seeds(path, spec.seeds if seeds is None else seeds, base.seed)
    if spec.batch < 1:
        raise StudyError(f"{path}: batch: must be at least 1, got {spec.batch}")
    if not spec.events:
        raise StudyError(f"{path}: events: name at least one event model")
    if not spec.sweeps:
        raise StudyError(f"{path}: sweeps: name at least one sweep")
    names = [s.name for s in spec.sweeps]
    if len(set(names)) != len(names):
        raise StudyError(f"{path}: sweeps: names must be unique, got {names}")
    sweeps = tuple(
        _sweep(path, s, base, algorithms, min(spec.batch, len(seed_list))) for s in spec.sweeps
    )
    return Study(
        name=path.stem,
        title=spec.title or path.stem,
        base=base,
        sweeps=sweeps,
        algorithms=algorithms,
        events=tuple(dict.fromkeys(spec.events)),
        seeds=seed_list,
        batch=spec.batch,
        metric=spec.metric,
    )


def _explain(err: msgspec.ValidationError) -> str:
    """msgspec's message as 'key: problem' with a dotted key."""
    msg, _, where = str(err).partition(" - at `$")
    where = where.rstrip("`").lstrip(".")
    for pattern, problem in (("contains unknown", "unknown key"), ("missing required", "missing")):
        if m := re.match(rf"Object {pattern} field `(.+)`", msg):
            return f"{'.'.join(filter(None, (where, m[1])))}: {problem}"
    return f"{where or '<top>'}: {msg[:1].lower()}{msg[1:]}"


def _algorithms(path: Path, spec: StudySpec, base: Config) -> tuple[str, ...]:
    if spec.algorithms is None:
        return tuple(usable(base))
    if not spec.algorithms:
        raise StudyError(f"{path}: algorithms: name at least one (or leave the key out)")
    for a in spec.algorithms:
        if why := unusable(base, a):
            raise StudyError(f"{path}: algorithms: {why}")
    return tuple(dict.fromkeys(spec.algorithms))


def _seeds(path: Path, seeds: int | list[int], first: int) -> tuple[int, ...]:
    if isinstance(seeds, int):
        if seeds < 1:
            raise StudyError(f"{path}: seeds: must be at least 1, got {seeds}")
        return tuple(first + k for k in range(seeds))
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise StudyError(f"{path}: seeds: need distinct seeds >= 0, got {seeds}")
    return tuple(seeds)


def _values(path: Path, sweep: str, key: str, spec: list[Value] | RangeSpec) -> list[Value]:
    where = f"{path}: sweep {sweep}, {key}"
    if isinstance(spec, list):
        if not spec:
            raise StudyError(f"{where}: no values")
        return spec
    ends = (spec.start, spec.stop, spec.step)
    if not all(map(math.isfinite, ends)) or not spec.step > 0 or not spec.stop >= spec.start:
        raise StudyError(f"{where}: a range needs finite values, step > 0 and stop >= start")
    span = (spec.stop - spec.start) / spec.step
    if not span < 10_000:  # also an overflow to inf
        raise StudyError(f"{where}: the range has more than 10000 values")
    count = math.floor(span + 1e-9) + 1
    whole = all(float(v).is_integer() for v in (spec.start, spec.step))
    return [
        int(spec.start + k * spec.step) if whole else round(spec.start + k * spec.step, 12)
        for k in range(count)
    ]


def _sweep(
    path: Path, spec: SweepSpec, base: Config, algorithms: tuple[str, ...], batch: int
) -> Sweep:
    if not spec.vary:
        raise StudyError(f"{path}: sweep {spec.name}: vary names no key")
    keys = tuple(spec.vary)
    columns = [_values(path, spec.name, k, spec.vary[k]) for k in keys]
    if spec.combine == "zip":
        if len({len(c) for c in columns}) != 1:
            raise StudyError(f"{path}: sweep {spec.name}: zipped keys need as many values each")
        combos = list(zip(*columns, strict=True))
    else:
        combos = list(itertools.product(*columns))
    x = spec.x or keys[0]
    if x not in keys:
        raise StudyError(f"{path}: sweep {spec.name}: x {x!r} is not one of its keys {keys}")
    points = []
    for index, combo in enumerate(combos):
        values = tuple(zip(keys, combo, strict=True))
        shown = ", ".join(f"{k} = {v}" for k, v in values)
        try:
            config = base.with_overrides(dict(values))
            check_size(config, batch)
        except ConfigError as err:
            problem = str(err).split(": ", 1)[1]
            raise StudyError(f"{path}: sweep {spec.name}, {shown}: {problem}") from None
        except TooLarge as err:
            raise StudyError(f"{path}: sweep {spec.name}, {shown}: {err}") from None
        for a in algorithms:
            if why := unusable(config, a):
                raise StudyError(f"{path}: sweep {spec.name}, {shown}: {why}")
        points.append(Point(spec.name, index, values, config))
    return Sweep(spec.name, spec.label or x, x, spec.combine, keys, tuple(points))
