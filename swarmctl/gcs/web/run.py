"""Starting the map: where it listens, whether commands need a token, what the page is told."""

from __future__ import annotations

import secrets
import socket
from dataclasses import dataclass
from pathlib import Path

from swarmctl.config import Config
from swarmctl.gcs.station import GroundStation
from swarmctl.gcs.web.frames import FrameSettings
from swarmctl.gcs.web.server import ListenError, MapServer, is_loopback
from swarmctl.gcs.web.sources import LiveSource, ReplaySource
from swarmctl.recording.format import Recording, orbit_radius

DEFAULT_LISTEN = "127.0.0.1:8080"


@dataclass(frozen=True)
class Listen:
    host: str
    port: int

    @property
    def loopback(self) -> bool:
        return is_loopback(self.host)

    def url(self, port: int | None = None, token: str | None = None) -> str:
        """The page's address; with ``token`` in its fragment (never sent to the server:
        the page reads it and sends it with each command)."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        fragment = f"#token={token}" if token else ""
        return f"http://{host}:{self.port if port is None else port}/{fragment}"


def check_free(listen: Listen) -> None:
    """ListenError now if ``listen`` cannot be bound (in use, not this host's address):
    the demo checks before it starts a fleet, not after."""
    if listen.port == 0:
        return
    try:
        family = socket.AF_INET6 if ":" in listen.host else socket.AF_INET
        with socket.socket(family, socket.SOCK_STREAM) as probe:
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            probe.bind((listen.host, listen.port))
    except OSError as err:
        raise ListenError.of(listen.host, listen.port, err) from None


def parse_listen(text: str) -> Listen:
    """``HOST:PORT`` (``[::1]:8080`` for IPv6; port 0: any free one); ValueError if not."""
    host, sep, port = text.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"--listen {text!r}: expected HOST:PORT, e.g. {DEFAULT_LISTEN}")
    return Listen(host, int(port))


def command_token(config: Config, no_token: bool = False) -> str | None:
    """The token the page's commands need: the configured one (``web.token_file``), else a
    fresh one, on loopback too (any local process could command the fleet otherwise);
    none only when asked (``no_token``)."""
    path = config.web.token_file
    if path is not None:
        try:
            token = Path(path).read_text(encoding="utf-8").strip()
        except OSError as err:
            raise ValueError(f"web.token_file {path}: cannot read it ({err.strerror})") from None
        if len(token) < 16:
            raise ValueError(f"web.token_file {path}: the token must be at least 16 characters")
        return token
    return None if no_token else secrets.token_urlsafe(18)


def frame_settings(config: Config, comm_range_m: float | None = None) -> FrameSettings:
    period = 1.0 / config.agent.state_rate_hz
    return FrameSettings(
        comm_range_m=comm_range_m or config.uav.comm_range_m,
        stale_after_s=2.5 * period + 0.5,
        lost_after_s=config.gossip.neighbour_timeout_s,
    )


def _page_info(config: Config) -> dict[str, object]:
    origin = config.fleet.geo_origin if config.fleet is not None else None
    return {
        "origin": None if origin is None else [origin.lat_deg, origin.lon_deg],
        "tile_url": config.web.tile_url,
        "tile_attribution": config.web.tile_attribution,
        "trail_s": config.web.trail_s,
    }


def live_server(
    station: GroundStation, config: Config, token: str | None, read_only: str | None
) -> MapServer:
    box = config.field_box()
    info = {
        **_page_info(config),
        "title": f"fleet {config.gossip.fleet}",
        "field": [box.x_min, box.y_min, box.x_max, box.y_max],
        "comm_range_m": config.uav.comm_range_m,
        "sensing_range_m": config.uav.sensing_range_m,
        "circle_radius_m": orbit_radius(config),
    }
    source = LiveSource(station, frame_settings(config))
    return MapServer(
        source, info, rate_hz=config.web.rate_hz, token=token, read_only=read_only
    )


def replay_server(recording: Recording, config: Config) -> MapServer:
    """A recording on the map; its header says the field, the ranges and the circles'
    radius (none: no circles drawn); the config only the drawing's options."""
    head = recording.header
    source = ReplaySource(recording, frame_settings(config, head.comm_range_m))
    info = {
        **_page_info(config),
        "title": f"replay of {recording.path.name}",
        "field": list(head.field),
        "comm_range_m": head.comm_range_m,
        "sensing_range_m": head.sensing_range_m,
        "circle_radius_m": head.circle_radius_m,
    }
    return MapServer(source, info, rate_hz=config.web.rate_hz)
