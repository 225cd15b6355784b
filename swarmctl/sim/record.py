"""One simulator run written as a flight recording (``swarmctl simulate --record``).

The file is the format ``swarmctl gcs record`` writes (``recording.format``), so whatever
replays or scores a real flight (``swarmctl analyze``, a map) takes a paper run as it is.
Times are simulation seconds (the header's ``started`` is 0). Per period: every live
drone's state, each root's beacon, then the events first seen at that sample. Lines are
written as the run goes, so a long run of many drones holds no more than one period.

Detections use the arithmetic of ``core.events.detect_events`` on the same samples and
the same events as ``runner.simulate``, so the events with a Detection line are exactly
the ones the run's EDR counts as detected.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import msgspec
import numpy as np

from swarmctl.config import Config
from swarmctl.core.events import EventModel, EventSet, event_detection_ratio
from swarmctl.gossip.messages import Detection, NodeState, Role, RootBeacon
from swarmctl.recording.format import Recorder, header_for, orbit_radius
from swarmctl.sim.runner import Outcome, RunResult, Simulation, simulate
from swarmctl.sim.swarm import Swarm

MODE = "sim"  # NodeState.mode of a simulated drone: no autopilot flies it
PHASE = "monitoring"  # agent.phases.Phase.MONITORING: the simulator only monitors
COHESION = 0.0  # not reported; NaN would say so, but readers drop a state whose C(i) is
# not finite (messages._finite), so 0.0 stands in. The battery is NaN (unknown, as null).


@dataclass(frozen=True)
class Recorded:
    """A recorded run: its outcome (one seed, scored as ``simulate`` scores it), the
    file and how many lines of each kind it holds."""

    outcome: Outcome
    path: Path
    counts: dict[str, int]


class _Watch:
    """The events nobody has seen yet; at each sample, who sees which first."""

    def __init__(self, events: EventSet, sensing_range: float):
        self.events = events
        self.end = events.start + events.period  # as detect_events: start + period
        self.r2 = sensing_range * sensing_range
        self.seen = np.zeros(events.start.size, dtype=bool)

    def sample(self, t: float, pos: np.ndarray) -> list[tuple[int, int, float, float]]:
        """(event, drone row, event x, event y) for each event first seen at ``t``; the
        drone is the lowest row within R_s, as detect_events scans them."""
        ev = self.events
        open_ = ~self.seen & (ev.start <= t) & (t <= self.end)
        found = []
        for e in np.flatnonzero(open_):
            age = t - ev.start[e]
            ex = ev.origin[e, 0] + ev.velocity[e, 0] * age
            ey = ev.origin[e, 1] + ev.velocity[e, 1] * age
            dx, dy = pos[:, 0] - ex, pos[:, 1] - ey
            hits = np.flatnonzero(dx * dx + dy * dy <= self.r2)  # NaN compares False
            if hits.size:
                self.seen[e] = True
                found.append((int(e), int(hits[0]), float(ex), float(ey)))
        return found


def _write_period(rec: Recorder, swarm: Swarm, k: int, t: float, vel: np.ndarray) -> None:
    """Every live drone's state and every live root's beacon at sample ``k``."""
    ids, channel, roots = swarm.ids.tolist(), swarm.channel.tolist(), swarm.is_root.tolist()
    pos, centre, v = swarm.pos.tolist(), swarm.centre.tolist(), vel.tolist()
    for i in np.flatnonzero(swarm.alive).tolist():
        role = Role.ROOT if roots[i] else Role.MONITOR
        state = NodeState(
            id=ids[i], channel=channel[i], role=role, t=t, seq=k, pos=tuple(pos[i]),
            centre=tuple(centre[i]), vel=tuple(v[i]), alt_m=0.0, cohesion=COHESION,
            battery=math.nan, mode=MODE, flags=0, phase=PHASE,
        )  # fmt: skip
        rec.write(state, t=t)
    for i in np.flatnonzero(swarm.is_root & swarm.alive).tolist():
        target = swarm.target[i]
        goal = (float(target[0]), float(target[1])) if np.isfinite(target).all() else None
        beacon = RootBeacon(channel=channel[i], root=ids[i], t=t, seq=k,
                            centre=tuple(centre[i]), target=goal, epoch=0)  # fmt: skip
        rec.write(beacon, t=t)


def record_run(
    config: Config,
    algorithm: str,
    model: EventModel,
    seed: int,
    path: str | Path,
    config_path: str | Path | None = None,
) -> Recorded:
    """Run one seed as ``runner.simulate`` does, writing it to a new recording at
    ``path`` (an existing non-empty file raises ValueError before anything runs)."""
    started = time.perf_counter()
    sim = Simulation(config, algorithm, [seed])  # first: a bad algorithm leaves no file
    events = config.draw_events(model, sim.event_rngs[0])  # its own stream: as simulate
    watch = _Watch(events, config.uav.sensing_range_m)
    swarm, dt = sim.swarm, sim.dt
    # the circles drones fly: R_circle, coverage mode's orbit; none for the baselines
    orbit = orbit_radius(config, coverage=True) if algorithm == "vf-coverage" else (
        config.vf.circle_radius_m if algorithm == "vf" else None
    )  # fmt: skip
    header = msgspec.structs.replace(
        header_for(config, config_path, started=0.0), circle_radius_m=orbit
    )
    with Recorder.open_with(path, header) as rec:
        before = swarm.pos.copy()
        vel = np.zeros_like(before)
        while True:
            t = sim.t
            _write_period(rec, swarm, sim.k, t, vel)
            for _, row, ex, ey in watch.sample(t, swarm.pos):
                drone = (float(swarm.pos[row, 0]), float(swarm.pos[row, 1]))
                rec.write(Detection(int(swarm.ids[row]), t, drone, (ex, ey)), t=t)
            if sim.k >= sim.n_steps:
                break
            sim.step()
            vel = (swarm.pos - before) / dt
            before = swarm.pos.copy()
    result = RunResult(
        algorithm=algorithm,
        events=model.value,
        seeds=[seed],
        edr=[event_detection_ratio(watch.seen, events, config.sim.duration_s)],
        connected_fraction=sim.connected.mean(axis=0).tolist(),
        wall_s=time.perf_counter() - started,
    )
    return Recorded(Outcome(sim, [events], [watch.seen], result), rec.path, dict(rec.counts))


def simulate_recorded(
    config: Config,
    algorithm: str,
    model: EventModel,
    seeds: Sequence[int],
    path: str | Path,
    config_path: str | Path | None = None,
) -> tuple[RunResult, Recorded]:
    """``runner.simulate`` of ``seeds`` with the first one recorded: that seed runs once,
    in ``record_run``, the rest as one batch. Seeds are independent streams, so the
    numbers are those of one batch of all of them."""
    recorded = record_run(config, algorithm, model, seeds[0], path, config_path)
    first = recorded.outcome.result
    if len(seeds) == 1:
        return first, recorded
    rest = simulate(config, algorithm, model, seeds[1:]).result
    joined = RunResult(
        algorithm=algorithm,
        events=first.events,
        seeds=[*first.seeds, *rest.seeds],
        edr=[*first.edr, *rest.edr],
        connected_fraction=[*first.connected_fraction, *rest.connected_fraction],
        wall_s=first.wall_s + rest.wall_s,
    )
    return joined, recorded


def run(
    config: Config,
    algorithm: str,
    model: EventModel,
    seeds: Sequence[int],
    record: Path | None = None,
    config_path: str | Path | None = None,
) -> tuple[RunResult, Outcome]:
    """``swarmctl simulate``: the seeds' result and the first seed's outcome (what a plot
    draws), that seed written to ``record`` as a flight recording if given."""
    if record is None:
        outcome = simulate(config, algorithm, model, seeds)
        return outcome.result, outcome
    result, recorded = simulate_recorded(config, algorithm, model, seeds, record, config_path)
    return result, recorded.outcome
