"""What an agent needs beyond the algorithm's constants: the fleet, its safety margins.

Defaults are the safe ones for a multicopter swarm (SPEC 6); the config file's ``fleet``,
``agent``, ``link`` and ``gossip`` sections override them, validated at load.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import msgspec
from msgspec import Meta

from swarmctl.geo import GeoOrigin

Positive = Annotated[float, Meta(gt=0)]
NonNegative = Annotated[float, Meta(ge=0)]


class FleetSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The fleet as a whole: one frame, its keys (``swarmctl keys init DIR`` writes them),
    one size. Relative key paths are from the config file."""

    origin: tuple[float, float, float]  # lat_deg, lon_deg, alt_m AMSL of the swarm frame's (0, 0)
    key_file: str  # the fleet's HMAC key (hex): states, beacons, detections, Acks
    size: Annotated[int, Meta(ge=1, le=100_000)]  # drones in the fleet (sharding, isolation)
    # the ground station's Ed25519 command key: its public half, which every drone holds
    # to verify commands, and its private half, which only ground stations hold
    command_key_file: str = "gcs.pub"
    command_secret_file: str = "gcs.key"

    def __post_init__(self) -> None:
        GeoOrigin(*self.origin).check()

    @property
    def geo_origin(self) -> GeoOrigin:
        return GeoOrigin(*self.origin)

    def resolved(self, config_dir: Path) -> FleetSettings:
        def under(name: str) -> str:
            path = Path(name).expanduser()
            return str(path if path.is_absolute() else config_dir / path)

        return msgspec.structs.replace(
            self, key_file=under(self.key_file), command_key_file=under(self.command_key_file),
            command_secret_file=under(self.command_secret_file),
        )  # fmt: skip


class CameraSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The detector's camera, for sightings given as pixels: a pinhole (pixels) and how
    it is mounted on the body (degrees; a gimbal that moves reports bearing_deg and
    depression_deg instead)."""

    fx: Positive  # focal length, pixels
    fy: Positive
    cx: NonNegative  # principal point, pixels from the image's left and top
    cy: NonNegative
    tilt_deg: Annotated[float, Meta(ge=-90, le=180)] = 90.0  # down from the nose; 90: nadir
    pan_deg: Annotated[float, Meta(ge=-180, le=180)] = 0.0  # right of the nose
    roll_deg: Annotated[float, Meta(ge=-180, le=180)] = 0.0


class DetectionSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The drone's own detector (docs/detections.md): where its sightings come from, and
    how they wait for a ground station's acknowledgement."""

    # "udp": a detector process sends JSON datagrams to ``listen``; "off": none (an
    # in-process detector may still call Agent.reporter.submit when it is "api")
    source: Literal["off", "udp", "api"] = "off"
    # launch (several agents in one process) gives each the next port: the k-th agent
    # it starts listens on port + k
    listen: str = "udp://127.0.0.1:14600"
    max_rate_hz: Annotated[float, Meta(gt=0, le=1000)] = 50.0  # more is a flood: refused
    queue_size: Annotated[int, Meta(ge=1, le=10_000_000)] = 100_000  # unacknowledged, on disk
    send_every_s: Annotated[float, Meta(gt=0, le=10)] = 0.2  # sends what is due this often
    position_sigma_m: NonNegative = 2.0  # the drone's own position error (1 sigma)
    angle_sigma_deg: NonNegative = 1.0  # a camera ray's direction error (attitude, mount)
    camera: CameraSettings | None = None  # needed for pixel sightings (u, v)

    def __post_init__(self) -> None:
        listen_address(self.listen)


def listen_address(url: str) -> tuple[str, int]:
    """(host, port) of a ``udp://HOST:PORT`` address, or ValueError saying what is wrong."""
    host, sep, port = url.removeprefix("udp://").rpartition(":")
    if not url.startswith("udp://") or not sep or not host or not port.isdigit():
        raise ValueError(f"detections.listen {url!r}: use udp://HOST:PORT")
    if not 0 < int(port) < 65536:
        raise ValueError(f"detections.listen {url!r}: the port must be 1-65535")
    return host, int(port)


class AgentSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One drone's behaviour around the VF step (SPEC 6)."""

    altitude_m: Positive = 20.0  # lowest altitude layer, above home
    layer_step_m: NonNegative = 3.0  # drone i flies at altitude_m + (i % layers) * layer_step_m
    layers: Annotated[int, Meta(ge=1, le=64)] = 4
    auto_takeoff: bool = False  # take off at start instead of waiting for a takeoff command
    # what the network flies: the paper's VF lattice, or coverage mode (SPEC 11: the
    # square lattice of the config's coverage section, as `simulate --algorithm vf-coverage`)
    formation: Literal["vf", "coverage"] = "vf"
    state_rate_hz: Annotated[float, Meta(ge=0.5, le=50)] = 5.0  # NodeState and beacon rate
    safety_rate_hz: Annotated[float, Meta(ge=5, le=50)] = 10.0  # separation/fence refresh
    min_separation_m: Positive = 15.0  # SPEC 6: repulsion between actual positions below this
    separation_gain: Positive = 0.5  # m/s of repulsion per metre inside min_separation_m
    # separation uses each neighbour where its velocity has taken it since its state, and
    # only states heard within this; one older that may have come within reach since (at
    # S_max) slows the drone to blind_speed_m_s until it is heard again
    separation_fresh_s: Positive = 1.0
    blind_speed_m_s: Positive = 2.0
    vertical_gain: Positive = 0.5  # climb rate per metre of altitude error, 1/s
    isolation_timeout_s: Positive = 10.0  # hear no root and no neighbour this long: hold
    rtl_timeout_s: Positive = 30.0  # still isolated this long after holding: return to launch
    root_timeout_s: Positive = 3.0  # no beacon of my root this long: elect a new one
    # networks that meet become one by themselves, the younger joining the older (not one
    # split off on purpose: docs/agent.md "Partitions heal"); off: only the operator merges
    join_on_contact: bool = True
    low_battery: Annotated[float, Meta(ge=0, le=1)] = 0.25  # below this: leave and return
    leave_announce_s: NonNegative = 2.0  # announce LEAVING this long before returning
    connect_timeout_s: Positive = 30.0  # first heartbeat of the vehicle
    ready_timeout_s: Positive = 120.0  # GPS fix, home, pre-arm checks
    reconnect_s: Positive = 2.0  # pause between attempts to reach a silent vehicle
    telemetry_timeout_s: Positive = 1.0  # a position older than this is no position
    link_release_s: Positive = 10.0  # vehicle silent this long: close the link, reconnect
    # where the agent records its custody of the drone for a restarted agent ('' is
    # $XDG_STATE_HOME/swarmctl, else ~/.local/state/swarmctl): docs/agent.md "Who is in charge"
    state_dir: str = ""
    arm_timeout_s: Positive = 60.0  # a takeoff retries a refused arm (EKF settling) this long
    # orbit tracking (locked circle phase): the setpoint follows the circle point of the
    # shared clock with this gain on the position error (1/s) plus the orbit's velocity and
    # centripetal acceleration, so a lagging velocity loop (PX4) still flies R_circle at
    # the orbit speed; 0 streams the VF velocity of each period unchanged
    orbit_gain: NonNegative = 0.6
    detections: DetectionSettings = DetectionSettings()

    def layer_altitude(self, node_id: int) -> float:
        return self.altitude_m + (node_id % self.layers) * self.layer_step_m
