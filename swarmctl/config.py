"""Typed configuration, loaded and validated once at the edge.

A bad file never gets past ``load_config``: every problem comes out as one
``ConfigError`` line naming the file and the key (``configs/paper.yaml: uav.count:
expected int >= 1``). Paper constants have no defaults in code: the YAML file is the one
place where they live, each with the reason for its value.
"""

from __future__ import annotations

import contextlib
import math
import re
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal, get_args

import msgspec
import yaml
from msgspec import Meta

from swarmctl.agent.settings import AgentSettings, FleetSettings
from swarmctl.core.params import FieldBox, VFParams
from swarmctl.gcs.web.settings import WebSettings
from swarmctl.gossip.settings import GossipSettings
from swarmctl.vehicle.settings import LinkOptions

if TYPE_CHECKING:
    import numpy as np

    from swarmctl.core.events import EventModel, EventSet

Positive = Annotated[float, Meta(gt=0)]
NonNegative = Annotated[float, Meta(ge=0)]
Fraction = Annotated[float, Meta(ge=0, le=1)]
Count = Annotated[int, Meta(ge=1)]


class ConfigError(Exception):
    """A configuration problem, as one line that names the file and the key."""


class _Section(msgspec.Struct, forbid_unknown_fields=True, frozen=True, kw_only=True):
    def __post_init__(self) -> None:
        for f in msgspec.structs.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, float) and not math.isfinite(value):
                raise ValueError(f"{f.encode_name}: must be a finite number, got {value}")


class FieldSection(_Section):
    x_size_m: Positive
    y_size_m: Positive


class SimSection(_Section):
    duration_s: Positive
    dt_s: Positive


class UavSection(_Section):
    count: Count
    speed_m_s: Positive
    sensing_range_m: Positive
    comm_range_m: Positive
    deploy_square_m: Positive
    root_id: Annotated[int, Meta(ge=0)]


class VFSection(_Section):
    circle_radius_m: Positive
    circle_phase: Literal["locked", "free"]
    rho_m: Positive
    eta_a: NonNegative
    eta_r: NonNegative
    eta_s: NonNegative  # cohesion bound while monitoring
    eta_s_gather: NonNegative  # ... while the root gathers (split, relocation, merge)
    gather_s: NonNegative  # how long both roots gather after a split
    eta_c: NonNegative
    eta_d: NonNegative
    c_max: Positive
    d_max_m: Positive
    relocate_speed_m_s: Positive
    damped: bool
    follow_root: bool


class CoverageSection(_Section):
    """Coverage mode (SPEC 11, ``vf-coverage``): the square lattice and its orbits; the
    other constants (speeds, cohesion, relocation) are the ``vf`` section's."""

    link_margin: Annotated[float, Meta(gt=0, lt=1)]  # spacing = (1 - margin) * R_comm
    orbit_radius_m: Positive  # the phase-locked orbit around each lattice site
    eta_site: Positive  # pull toward the drone's site, per metre
    spread_from_m: Positive  # lattice spacing at deployment; it opens from there
    spread_hold_s: NonNegative  # how long it stays that compact before it opens
    spread_rate_m_s: NonNegative  # how fast the spacing opens (0: at full spacing at once)


class RegionalSection(_Section):
    alpha: Fraction
    beta: Fraction
    gamma: Fraction
    b_fraction: Annotated[float, Meta(gt=0, lt=1)]
    c_fraction: Annotated[float, Meta(gt=0, lt=1)]

    def __post_init__(self) -> None:
        super().__post_init__()
        total = self.alpha + self.beta + self.gamma
        if not math.isclose(total, 1.0, abs_tol=1e-9):
            raise ValueError(f"alpha: alpha + beta + gamma must be 1, got {total:g}")
        if self.c_fraction >= self.b_fraction:
            raise ValueError("c_fraction: region C must be smaller than region B")


class EventsSection(_Section):
    count: Count
    dt_min_s: Positive
    dt_max_s: Positive
    lam: Annotated[float, Meta(gt=0, le=1)] = msgspec.field(name="lambda")
    mobile_speed_max_m_s: NonNegative
    regional: RegionalSection

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.dt_min_s > self.dt_max_s:
            raise ValueError("dt_min_s: must not exceed dt_max_s")


class VirfidSection(_Section):
    rho_m: Positive
    eta_a: NonNegative
    eta_r: NonNegative
    damped: bool


class CorrelatedWalkSection(_Section):
    turn_sigma_deg: NonNegative


class BaselinesSection(_Section):
    virfid: VirfidSection
    rw_correlated: CorrelatedWalkSection


class Config(_Section):
    seed: Annotated[int, Meta(ge=0)]
    field: FieldSection
    sim: SimSection
    uav: UavSection
    vf: VFSection
    events: EventsSection
    baselines: BaselinesSection
    coverage: CoverageSection | None = None  # needed by vf-coverage only
    # live flight (agent, GCS); the simulator ignores them
    fleet: FleetSettings | None = None
    agent: AgentSettings = msgspec.field(default_factory=AgentSettings)
    link: LinkOptions = msgspec.field(default_factory=LinkOptions)
    gossip: GossipSettings = msgspec.field(default_factory=GossipSettings)
    web: WebSettings = msgspec.field(default_factory=WebSettings)

    def __post_init__(self) -> None:
        super().__post_init__()
        u, vf, sim = self.uav, self.vf, self.sim
        cells = max(self.field.x_size_m, self.field.y_size_m) / u.comm_range_m
        checks = [
            (sim.dt_s > sim.duration_s, "sim.dt_s", "must not exceed sim.duration_s"),
            (
                sim.dt_s > self.events.dt_min_s,
                "sim.dt_s",
                f"must not exceed events.dt_min_s ({self.events.dt_min_s:g}): every event "
                "must be sampled at least once",
            ),
            (
                cells >= 2**19,
                "field.x_size_m",
                "the field spans too many neighbour-search cells of uav.comm_range_m "
                f"({cells:.3g}, at most {2**19})",
            ),
            (
                vf.circle_radius_m > u.sensing_range_m,
                "vf.circle_radius_m",
                f"must not exceed uav.sensing_range_m ({u.sensing_range_m:g}): the circle "
                "would leave holes inside its own sensing footprint",
            ),
            (
                vf.rho_m >= u.comm_range_m,
                "vf.rho_m",
                f"must be below uav.comm_range_m ({u.comm_range_m:g}): neighbours at rho "
                "must still hear each other",
            ),
            (
                self.baselines.virfid.rho_m >= u.comm_range_m,
                "baselines.virfid.rho_m",
                f"must be below uav.comm_range_m ({u.comm_range_m:g})",
            ),
            (
                vf.relocate_speed_m_s > u.speed_m_s / 2,
                "vf.relocate_speed_m_s",
                f"must not exceed half of uav.speed_m_s ({u.speed_m_s / 2:g}): the root "
                "shares the S_max budget with its circle",
            ),
            (
                self.coverage is not None and self.coverage.orbit_radius_m > u.sensing_range_m,
                "coverage.orbit_radius_m",
                f"must not exceed uav.sensing_range_m ({u.sensing_range_m:g})",
            ),
            (
                self.agent.formation == "coverage" and self.coverage is None,
                "agent.formation",
                "coverage needs a coverage section",
            ),
            (u.root_id >= u.count, "uav.root_id", f"must be a node id below uav.count ({u.count})"),
            (
                self.gossip.cell_m < u.comm_range_m,
                "gossip.cell_m",
                f"must be at least uav.comm_range_m ({u.comm_range_m:g}): a sharded drone "
                "would miss neighbours in range",
            ),
            (
                self.agent.state_rate_hz * sim.dt_s < 1,
                "agent.state_rate_hz",
                f"must give at least one state per sim.dt_s ({sim.dt_s:g} s)",
            ),
            (
                u.deploy_square_m > min(self.field.x_size_m, self.field.y_size_m),
                "uav.deploy_square_m",
                "must fit inside the field",
            ),
            (
                2 * vf.circle_radius_m > min(self.field.x_size_m, self.field.y_size_m),
                "vf.circle_radius_m",
                "circles must fit inside the field",
            ),
        ]
        for failed, key, why in checks:
            if failed:
                raise ValueError(f"{key}: {why}")
        if self.agent.formation == "coverage" and self.gossip.cell_m < (
            sight := 2 * self.coverage_spacing()
        ):
            raise ValueError(
                f"gossip.cell_m: must be at least {sight:g} m in coverage mode (two lattice "
                "steps): a sharded drone must hear the sites next to its own"
            )

    def vf_params(self, coverage: bool = False) -> VFParams:
        """The core's view of the VF constants (S_uav = S_max, Table 1); ``coverage``: of
        coverage mode, the square lattice at (1 - margin) R_comm (SPEC 11)."""
        vf = self.vf
        if coverage:
            if self.coverage is None:
                raise ValueError("coverage: this config has no coverage section (vf-coverage)")
            cov = self.coverage
            return self.vf_params()._replace(
                square=True,
                rho=self.coverage_spacing(),
                r_circle=cov.orbit_radius_m,
                eta_a=cov.eta_site,
                spread_from=cov.spread_from_m,
                spread_rate=cov.spread_rate_m_s,
                spread_hold=cov.spread_hold_s,
            )
        return VFParams(
            r_circle=vf.circle_radius_m,
            rho=vf.rho_m,
            r_comm=self.uav.comm_range_m,
            eta_a=vf.eta_a,
            eta_r=vf.eta_r,
            eta_s=vf.eta_s,
            eta_s_gather=vf.eta_s_gather,
            eta_c=vf.eta_c,
            eta_d=vf.eta_d,
            c_max=vf.c_max,
            d_max=vf.d_max_m,
            s_max=self.uav.speed_m_s,
            s_uav=self.uav.speed_m_s,
            dt=self.sim.dt_s,
            relocate_speed=vf.relocate_speed_m_s,
            phase_locked=vf.circle_phase == "locked",
            damped=vf.damped,
            follow_root=vf.follow_root,
        )

    def flown_params(self) -> VFParams:
        """The constants agents fly by: ``agent.formation``'s (the paper's VF or coverage)."""
        return self.vf_params(coverage=self.agent.formation == "coverage")

    def coverage_link_spacing(self) -> float:
        """(1 - ``coverage.link_margin``) R_comm: the spacing every axis link holds at."""
        assert self.coverage is not None
        return (1.0 - self.coverage.link_margin) * self.uav.comm_range_m

    def coverage_spacing(self) -> float:
        """Coverage mode's lattice spacing: (1 - margin) R_comm, unless the fleet fills a
        larger block of the field (odd sites per side, as the block is centred on its
        root in the middle): then the spacing at which it does, so no drone is spare."""
        rho = self.coverage_link_spacing()
        half = min(self.field.x_size_m, self.field.y_size_m) / 2 - self.coverage.orbit_radius_m
        side = math.isqrt(self.uav.count)
        side -= 1 - side % 2  # the largest odd number of sites per side the fleet fills
        if side > 2 * math.floor(half / rho) + 1:
            rho = min(rho, half / ((side - 1) // 2))
        return rho

    def field_box(self) -> FieldBox:
        return FieldBox(0.0, 0.0, self.field.x_size_m, self.field.y_size_m)

    def draw_events(self, model: EventModel, rng: np.random.Generator) -> EventSet:
        """The events of a run over ``sim.duration_s`` in the field (SPEC 8), drawn from
        ``rng`` (a seed's event stream, ``core.seeds``): the simulator's, and those a
        recorded flight is scored against."""
        from swarmctl.core.events import generate_events  # compiled kernels: not at load

        ev, reg = self.events, self.events.regional
        return generate_events(
            rng, model, ev.count, self.sim.duration_s, self.field_box(), ev.dt_min_s,
            ev.dt_max_s, ev.lam, ev.mobile_speed_max_m_s, (reg.alpha, reg.beta, reg.gamma),
            (reg.b_fraction, reg.c_fraction),
        )  # fmt: skip

    def with_overrides(self, overrides: dict[str, Any]) -> Config:
        """A validated copy with dotted keys replaced (``{"uav.count": 80}``)."""
        raw = msgspec.to_builtins(self)
        for key, value in overrides.items():
            _set_dotted(raw, key, value)
        return _convert(raw, "<overrides>")


_AT = re.compile(r"^(?P<msg>.*?)(?: - at `\$(?P<path>[^`]*)`)?$", re.S)


def _explain(err: msgspec.ValidationError) -> str:
    """Turn msgspec's message into 'key: problem' with a dotted key."""
    m = _AT.match(str(err))
    assert m is not None
    msg, path = m["msg"], (m["path"] or "").lstrip(".")
    if unknown := re.match(r"Object contains unknown field `(.+)`", msg):
        return f"{_join(path, unknown[1])}: unknown key"
    if missing := re.match(r"Object missing required field `(.+)`", msg):
        return f"{_join(path, missing[1])}: missing required key"
    if msg.startswith("Invalid enum value"):
        choices = _literal_choices(path)
        return f"{path}: expected one of {', '.join(choices)}, {msg[:1].lower()}{msg[1:]}"
    if own := re.match(r"^([A-Za-z_][\w.]*): (.*)$", msg, re.S):
        return f"{_join(path, own[1])}: {own[2]}"
    return f"{path or '<top>'}: {msg[:1].lower()}{msg[1:]}"


def _literal_choices(path: str) -> list[str]:
    """The allowed values of the Literal field at a dotted path of Config."""
    tp: Any = Config
    for part in path.split("."):
        fields = {f.encode_name: f.type for f in msgspec.structs.fields(tp)}
        tp = fields[part]
    return [str(v) for v in get_args(tp)]


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _convert(raw: Any, source: str) -> Config:
    try:
        return msgspec.convert(raw, Config)
    except msgspec.ValidationError as err:
        raise ConfigError(f"{source}: {_explain(err)}") from None


def _set_dotted(raw: dict[str, Any], key: str, value: Any) -> None:
    parts = key.split(".")
    if not all(parts):
        raise ConfigError(f"--set {key}: empty key part")
    node: Any = raw
    for depth, part in enumerate(parts[:-1]):
        child = node.get(part) if isinstance(node, dict) else None
        if child is None:
            child = node[part] = {}
        if not isinstance(child, dict):
            raise ConfigError(f"--set {key}: {'.'.join(parts[: depth + 1])} is not a section")
        node = child
    node[parts[-1]] = value


def parse_overrides(items: tuple[str, ...] | list[str]) -> dict[str, Any]:
    """``key=value`` strings to a dict; values are read as YAML scalars (80, 0.5, free)."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--set {item!r}: expected key=value")
        try:
            value = yaml.safe_load(text) if text.strip() else ""
        except yaml.YAMLError:
            raise ConfigError(f"--set {key}: value {text!r} is not valid YAML") from None
        if isinstance(value, str):  # YAML 1.1 reads 1e3 as a string; a number is meant
            with contextlib.suppress(ValueError):
                value = float(value)
        out[key.strip()] = value
    return out


class _UniqueKeyLoader(yaml.SafeLoader):
    """A safe loader that refuses a key given twice (plain YAML keeps the last silently)."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        seen: set[Any] = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key {key!r}", key_node.start_mark
                )
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


def read_yaml_mapping(path: Path, what: str) -> dict[str, Any]:
    """A YAML file's top-level mapping (keys given twice refused); one ConfigError else."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise ConfigError(f"{path}: cannot read {what} ({err.strerror})") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not UTF-8 text") from None
    try:
        raw = yaml.load(text, Loader=_UniqueKeyLoader)  # a SafeLoader: no arbitrary objects
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark else ""
        problem = getattr(err, "problem", None)
        raise ConfigError(
            f"{path}: invalid YAML{where}{f': {problem}' if problem else ''}"
        ) from None
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: top level must be a mapping of sections")
    return raw


def load_config(path: str | Path, overrides: dict[str, Any] | None = None) -> Config:
    """Read, override and validate a config file; any problem raises one ConfigError."""
    path = Path(path)
    raw = read_yaml_mapping(path, "config")
    for key, value in (overrides or {}).items():
        _set_dotted(raw, key, value)
    source = f"{path} (with --set)" if overrides else str(path)
    config = _convert(raw, source)
    if config.fleet is not None:
        fleet = config.fleet.resolved(path.parent)
        config = msgspec.structs.replace(config, fleet=fleet)
    return msgspec.structs.replace(config, web=config.web.resolved(path.parent))
