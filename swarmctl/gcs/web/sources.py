"""Where the map's frames come from: the live fleet (a ground station's node) or a
recording played back (a flight, or a simulator run written by ``simulate --record``)."""

from __future__ import annotations

import bisect
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from swarmctl.gcs.station import GroundStation
from swarmctl.gcs.web.frames import (
    DETECTIONS_SHOWN,
    LOG_SHOWN,
    FrameSettings,
    build_frame,
    log_line,
)
from swarmctl.gossip.messages import Ack, Command, Detection, NodeState, RootBeacon
from swarmctl.recording.format import Recording

MIN_SPEED, MAX_SPEED = 0.1, 100.0
LOST_KEPT_S = 3600.0  # a lost drone stays on the live map (where last heard) this long


class LiveSource:
    """The fleet as the ground station's node hears it. Unlike the station's view (which
    forgets a drone after the gossip timeout) it keeps every drone's last state, so a
    lost drone stays on the map where it was last heard."""

    mode = "live"

    def __init__(
        self,
        station: GroundStation,
        settings: FrameSettings,
        clock: Callable[[], float] = time.time,
    ):
        self.station, self.settings, self._clock = station, settings, clock
        self._last: dict[int, NodeState] = {s.id: s for s in station.states()}  # heard so far
        self._detections: deque[tuple[float, Detection]] = deque(maxlen=DETECTIONS_SHOWN)
        self._log: deque[dict[str, object]] = deque(maxlen=LOG_SHOWN)
        fleet = station.config.fleet
        self._keep = 2 * (fleet.size if fleet is not None else 1000) + 100
        node = station.node
        node.on_state(self._on_state)
        node.on_detection(lambda d: self._detections.append((self._clock(), d)))
        node.on_log(lambda m: self._log.append(log_line(self._clock(), m)))

    def _on_state(self, state: NodeState) -> None:
        old = self._last.get(state.id)
        if old is None or state.t >= old.t:
            self._last[state.id] = state

    def _forget(self, now: float) -> None:
        """Drones silent for LOST_KEPT_S leave the map; and never more than the fleet's size
        (plus some) are kept, the longest silent going first."""
        for node in [n for n, s in self._last.items() if now - s.t > LOST_KEPT_S]:
            del self._last[node]
        excess = len(self._last) - self._keep
        if excess > 0:
            for node in sorted(self._last, key=lambda n: self._last[n].t)[:excess]:
                del self._last[node]

    def frame(self) -> dict[str, object]:
        node = self.station.node
        self._forget(self._clock())
        channels = {s.channel for s in self._last.values()}
        beacons = [b for c in channels if (b := node.beacon(c)) is not None]
        return build_frame(
            self._last.values(), self._clock(), self.settings, alive=node.alive,
            detections=list(self._detections), beacons=beacons, log=list(self._log),
        )  # fmt: skip


class _Timeline:
    """Items in order of their receive time, with the newest one at or before a time."""

    def __init__(self) -> None:
        self.times: list[float] = []
        self.items: list = []

    def add(self, t: float, item: object) -> None:
        self.times.append(t)
        self.items.append(item)

    def sort(self) -> None:
        order = sorted(range(len(self.times)), key=self.times.__getitem__)
        self.times = [self.times[i] for i in order]
        self.items = [self.items[i] for i in order]

    def upto(self, t: float) -> int:
        """How many items were received at or before ``t``."""
        return bisect.bisect_right(self.times, t)


class ReplaySource:
    """A recording, seen at any time of it: each drone's newest state received by then."""

    mode = "replay"

    def __init__(self, recording: Recording, settings: FrameSettings):
        self.recording, self.settings = recording, settings
        self._states: dict[int, _Timeline] = {}
        self._beacons: dict[int, _Timeline] = {}
        self._detections, self._log = _Timeline(), _Timeline()
        for t, msg in recording.lines:
            if isinstance(msg, NodeState):
                self._states.setdefault(msg.id, _Timeline()).add(t, msg)
            elif isinstance(msg, RootBeacon):
                self._beacons.setdefault(msg.channel, _Timeline()).add(t, msg)
            elif isinstance(msg, Detection):
                self._detections.add(t, (t, msg))
            elif isinstance(msg, Command | Ack):
                self._log.add(t, log_line(t, msg))
        timelines = [*self._states.values(), *self._beacons.values(), self._detections, self._log]
        for line in timelines:
            line.sort()
        times = [t for line in timelines for t in line.times[:1] + line.times[-1:]]
        if not self._states:
            raise ValueError(f"{recording.path}: the recording holds no drone state to show")
        self.start, self.end = min(times), max(times)

    @property
    def duration(self) -> float:
        return self.end - self.start

    def frame_at(self, t: float) -> dict[str, object]:
        """The map at recording time ``t`` (receive clock)."""
        states = []
        for line in self._states.values():
            k = line.upto(t)
            if k:
                states.append(line.items[k - 1])
        horizon = t - self.settings.lost_after_s
        beacons = []
        for line in self._beacons.values():
            k = line.upto(t)
            if k and line.times[k - 1] >= horizon:
                beacons.append(line.items[k - 1])
        nd, nl = self._detections.upto(t), self._log.upto(t)
        return build_frame(
            states, t, self.settings, beacons=beacons,
            detections=self._detections.items[max(0, nd - DETECTIONS_SHOWN):nd],
            log=self._log.items[max(0, nl - LOG_SHOWN):nl], t_shown=t - self.start,
        )  # fmt: skip


@dataclass
class Playback:
    """One viewer's position in a replay: play, pause, speed and seek, on a monotonic clock
    (each browser tab plays on its own)."""

    duration: float
    clock: Callable[[], float] = time.monotonic
    speed: float = 1.0
    playing: bool = True
    _at: float = 0.0  # position (s from the start) when _since was read
    _since: float = field(default=math.nan)

    def __post_init__(self) -> None:
        self._since = self.clock()

    @property
    def position(self) -> float:
        """Seconds from the start of the recording; playing stops at its end."""
        at = self._at + (self.clock() - self._since) * self.speed if self.playing else self._at
        if at >= self.duration and self.playing:
            self._at, self._since, self.playing = self.duration, self.clock(), False
            return self.duration
        return min(max(at, 0.0), self.duration)

    def _rebase(self) -> None:
        self._at, self._since = self.position, self.clock()

    def play(self) -> None:
        self._rebase()
        if self._at >= self.duration:
            self._at = 0.0  # play at the end: from the start again
        self.playing = True

    def pause(self) -> None:
        self._rebase()
        self.playing = False

    def seek(self, t: float) -> None:
        self._rebase()
        self._at = min(max(t, 0.0), self.duration)

    def set_speed(self, speed: float) -> None:
        if not (math.isfinite(speed) and MIN_SPEED <= speed <= MAX_SPEED):
            raise ValueError(f"speed {speed}: must be between {MIN_SPEED:g} and {MAX_SPEED:g}")
        self._rebase()
        self.speed = speed

    def state(self) -> dict[str, object]:
        return {
            "t": round(self.position, 3), "duration": self.duration,
            "playing": self.playing, "speed": self.speed,
        }  # fmt: skip
