"""The drone's detections, from its detector to the ground station (docs/detections.md).

A sighting comes in (a UDP datagram from a detector process, or ``submit`` from one in
this process), is checked (``sightings.parse``), placed on the ground from where the
drone was at the frame's time (``core.georef``), kept on disk (``Outbox``) and sent until
a ground station acknowledges it. What is refused is counted by cause and logged once a
minute per cause; a detector can never crash the agent or put a wrong place on the map.
"""

from __future__ import annotations

import asyncio
import bisect
import logging
import math
import sqlite3
from collections import Counter, deque
from collections.abc import Callable
from typing import Any

import numpy as np

from swarmctl.agent.custody import state_folder
from swarmctl.agent.outbox import Outbox
from swarmctl.agent.settings import DetectionSettings, listen_address
from swarmctl.agent.sightings import PAST_S, Flood, Refused, Sighting, parse
from swarmctl.config import Config
from swarmctl.core.georef import Intrinsics, Mount, bearing_ray_ned, ground_offset, pixel_ray_ned
from swarmctl.core.params import FieldBox
from swarmctl.geo import GeoOrigin, geodetic_to_enu
from swarmctl.gossip.messages import Detection, DetectionAck
from swarmctl.gossip.node import GossipNode
from swarmctl.gossip.session import fleet_of
from swarmctl.logs import NodeLog
from swarmctl.vehicle.types import Telemetry

_log = logging.getLogger(__name__)
LOG_EVERY_S = 60.0
NEAREST_S = 1.0  # the drone's position within this of the frame time, or refused


class Reporter:
    def __init__(
        self,
        node_id: int,
        settings: DetectionSettings,
        gossip: GossipNode,
        outbox: Outbox,
        where: tuple[GeoOrigin, FieldBox, float],
        clock: Callable[[], float],
        mono: Callable[[], float],
        latest: Callable[[], Telemetry | None] = lambda: None,
        port_offset: int = 0,
    ) -> None:
        """``where``: the fleet's origin, its field and R_s (a place beyond the field by
        more than R_s is no place this drone saw). ``latest``: the vehicle's newest
        telemetry. ``port_offset``: launch's k-th agent."""
        self.node_id, self.settings, self.gossip, self.outbox = node_id, settings, gossip, outbox
        self.origin, self.box, self.r_s = where
        self._clock, self._mono, self._latest = clock, mono, latest
        self._flood = Flood(settings.max_rate_hz)
        self._times: deque[float] = deque()  # the track's link times (mono), ascending
        self._track: deque[Telemetry] = deque()
        self._log = NodeLog(_log, node_id, mono, LOG_EVERY_S)
        self.refused: Counter[str] = Counter()
        self.taken = self.sent = self.acked = 0
        host, port = listen_address(settings.listen)
        self.address = (host, port + port_offset)
        self._transport: asyncio.DatagramTransport | None = None

    # --- the drone's track, to place a sighting where the drone was then ----------------
    def observe(self, tel: Telemetry | None) -> None:
        """Keep the newest position (the supervisor calls it, 5 times a second)."""
        if tel is None or (self._times and tel.time_s <= self._times[-1]):
            return
        self._times.append(tel.time_s)
        self._track.append(tel)
        while self._times and self._times[0] < tel.time_s - PAST_S - NEAREST_S:
            self._times.popleft()
            self._track.popleft()

    def _at(self, t: float) -> Telemetry:
        """The telemetry nearest the frame time ``t`` (fleet clock)."""
        t_mono = t - (self._clock() - self._mono())
        i = bisect.bisect_left(self._times, t_mono)
        near = [j for j in (i - 1, i) if 0 <= j < len(self._times)]
        if not near:
            raise Refused("no position", "the vehicle has sent none yet")
        best = min(near, key=lambda j: abs(self._times[j] - t_mono))
        if abs(self._times[best] - t_mono) > NEAREST_S:
            raise Refused("no position", "none within 1 s of the frame time")
        return self._track[best]

    # --- sightings in ------------------------------------------------------------------
    def submit(self, data: bytes | str | dict[str, Any]) -> Detection | None:
        """Take one sighting (the in-process detector's call, and each datagram's): the
        detection queued for the ground station, or None when refused (counted)."""
        self.observe(self._latest())
        try:
            if not self._flood.admit(self._mono()):
                raise Refused("flood", f"over {self.settings.max_rate_hz:g} a second")
            sighting = parse(data, self._clock())
            detection = self._place(sighting)
        except Refused as r:
            self._refuse(r)
            return None
        try:
            kept = self.outbox.add(detection, self._clock())
        except sqlite3.Error as err:  # a full or failing disk: said loudly, never a crash
            self._refuse(Refused("queue unwritable", str(err)))
            return None
        self.taken += 1
        self.send_due()  # at once: it is due now
        return kept

    def _place(self, s: Sighting) -> Detection:
        tel = self._at(s.t)
        here = (tel.position.east_m, tel.position.north_m)
        sg = self.settings
        if s.geolocated:
            assert s.lat is not None and s.lon is not None
            enu = geodetic_to_enu(s.lat, s.lon, self.origin.alt_m, self.origin)
            target = (enu.east_m, enu.north_m)
            sigma = sg.position_sigma_m if s.sigma_m is None else s.sigma_m
        else:
            ray = self._ray(s, tel)
            offset = ground_offset(ray, tel.altitude_rel_m)
            if offset is None:
                raise Refused("no ground", "the ray does not meet the drone's take-off ground")
            target = (here[0] + offset[0], here[1] + offset[1])
            slant = math.hypot(*offset, tel.altitude_rel_m)  # an angle error, along the ground
            angular = slant * math.radians(sg.angle_sigma_deg) / max(float(ray[2]), 0.1)
            sigma = math.hypot(sg.position_sigma_m, angular) if s.sigma_m is None else s.sigma_m
        b, r = self.box, self.r_s
        inside_x = b.x_min - r <= target[0] <= b.x_max + r
        if not (inside_x and b.y_min - r <= target[1] <= b.y_max + r):
            raise Refused("outside the area", f"{target[0]:.0f}, {target[1]:.0f} m")
        return Detection(
            node=self.node_id, t=s.t, pos=here, target=target, kind=s.kind,
            confidence=s.confidence, sigma_m=float(sigma),
        )  # fmt: skip

    def _ray(self, s: Sighting, tel: Telemetry) -> np.ndarray:
        """The sighting's ray in NED: a bearing from the nose, or a pixel of the camera."""
        if s.bearing is not None and s.depression is not None:
            return bearing_ray_ned(s.bearing, s.depression, math.radians(tel.heading_deg))
        assert s.u is not None and s.v is not None
        cam = self.settings.camera
        if cam is None:
            raise Refused("no camera", "pixels need agent.detections.camera")
        if tel.attitude is None:
            raise Refused("no attitude", "the vehicle sent no ATTITUDE with this position")
        mount = Mount(math.radians(cam.tilt_deg), math.radians(cam.pan_deg),
                      math.radians(cam.roll_deg))  # fmt: skip
        return pixel_ray_ned(s.u, s.v, Intrinsics(cam.fx, cam.fy, cam.cx, cam.cy), mount,
                             tel.attitude)  # fmt: skip

    def refuse_unreadable(self, err: Exception) -> None:
        self._refuse(Refused("unreadable", repr(err)[:200]))

    def _refuse(self, r: Refused) -> None:
        self.refused[r.cause] += 1
        self._log.event("refused a sighting", once_per=r.cause, level=logging.WARNING,
                        why=str(r), so_far=self.refused[r.cause])  # fmt: skip

    # --- to the ground station, until it says it has them --------------------------------
    def _send(self, detections: list[Detection]) -> None:
        for d in detections:
            self.gossip.publish_detection(d)
        self.sent += len(detections)

    def acknowledged(self, ack: DetectionAck) -> None:
        if ack.epoch == self.outbox.epoch:  # else: of a queue this drone had before
            self.acked += self.outbox.acknowledged(ack.seqs)

    def send_due(self) -> None:
        self._send(self.outbox.due(self._clock()))

    async def run(self) -> None:
        """Listen (source "udp") and send what is due, until cancelled."""
        self.gossip.on_detection_ack(self.acknowledged)
        if self.settings.source == "udp":
            loop = asyncio.get_running_loop()
            try:
                self._transport, _ = await loop.create_datagram_endpoint(
                    lambda: _Datagrams(self), local_addr=self.address
                )
            except OSError as err:
                host, port = self.address
                _log.error("node %d: cannot listen for detections on udp://%s:%d: %s",
                           self.node_id, host, port, err.strerror or err)  # fmt: skip
        try:
            while True:
                await asyncio.sleep(self.settings.send_every_s)
                try:
                    self.send_due()
                except Exception as err:  # the queue's disk, a closed session: flying goes on
                    self._refuse(Refused("sending failed", repr(err)))
        finally:
            if self._transport is not None:
                self._transport.close()
            self.outbox.close()


def reporter_for(
    node_id: int, config: Config, gossip: GossipNode, clock: Callable[[], float],
    mono: Callable[[], float], latest: Callable[[], Telemetry | None], port_offset: int = 0,
) -> Reporter | None:
    """The agent's reporter, with its queue in ``agent.state_dir`` (None: no detector).
    Raises ``OutboxError`` when that file cannot be opened."""
    settings = config.agent.detections
    if settings.source == "off":
        return None
    path = state_folder(config.agent.state_dir) / f"detections-{node_id}.sqlite"
    outbox = Outbox(path, node_id, settings.queue_size)
    where = (fleet_of(config).geo_origin, config.field_box(), config.uav.sensing_range_m)
    return Reporter(node_id, settings, gossip, outbox, where, clock, mono, latest, port_offset)


class _Datagrams(asyncio.DatagramProtocol):
    def __init__(self, reporter: Reporter) -> None:
        self.reporter = reporter

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        try:
            self.reporter.submit(data)
        except Exception as err:  # whatever a datagram does, it is counted, never a crash
            self.reporter.refuse_unreadable(err)
