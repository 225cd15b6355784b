"""Helpers for the sitl_mock tests: a socket-free harness on a fake clock, and real servers.

Real servers bind ephemeral ports (``base_port=0``) so parallel runs cannot collide, and
every helper stops what it started, also when the test fails. (A uniquely named module, not
conftest.py, so that test files can import it.)
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock.autopilot import Autopilot
from sitl_mock.fleet import FleetConfig, FleetSim
from sitl_mock.modes import Personality
from sitl_mock.server import FleetThread, MockServer

ORIGIN = (47.397742, 8.545594, 488.0)
GCS_SYSID, GCS_COMPID = 255, 190
M = mavlink


class Harness:
    """Drives a :class:`FleetSim` with a fake clock, as a ground station would over UDP."""

    def __init__(
        self, personality: Personality, count: int = 1, tick_hz: float = 25.0, **config: object
    ) -> None:
        self.now = 0.0
        self.tick_hz = tick_hz
        config.setdefault("ekf_settle_s", 0.0)  # protocol tests: position usable at boot
        cfg = FleetConfig(count, personality, ORIGIN, tick_hz=tick_hz, **config)  # type: ignore[arg-type]
        self.fleet = FleetSim(cfg, self.now, np.random.default_rng(1))
        self.gcs = M.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
        self.parser = M.MAVLink(None)
        self.telemetry: list[list[M.MAVLink_message]] = [[] for _ in range(count)]

    def ap(self, i: int = 0) -> Autopilot:
        return self.fleet.vehicles[i].ap

    def _parse(self, frames: list[bytes]) -> list[M.MAVLink_message]:
        out: list[M.MAVLink_message] = []
        for frame in frames:
            out.extend(self.parser.parse_buffer(frame) or [])
        return out

    def send_raw(self, data: bytes, i: int = 0) -> list[M.MAVLink_message]:
        return self._parse(self.fleet.receive(i, data, self.now))

    def send(self, msg: M.MAVLink_message, i: int = 0) -> list[M.MAVLink_message]:
        """Replies of vehicle ``i`` to ``msg``."""
        return self.send_raw(msg.pack(self.gcs), i)

    def command(
        self,
        command: int,
        *params: float,
        i: int = 0,
        target: int | None = None,
        component: int = 1,
    ) -> M.MAVLink_message:
        """COMMAND_LONG; returns the COMMAND_ACK (asserts there is one)."""
        p = [*params] + [0.0] * (7 - len(params))
        sysid = i + 1 if target is None else target
        replies = self.send(M.MAVLink_command_long_message(sysid, component, command, 0, *p), i)
        acks = [r for r in replies if r.get_type() == "COMMAND_ACK"]
        assert len(acks) == 1, replies
        assert acks[0].command == command
        return acks[0]

    def result(self, command: int, *params: float, i: int = 0) -> int:
        return self.command(command, *params, i=i).result

    def advance(self, seconds: float, every: Callable[[], None] | None = None) -> None:
        """Run ticks for ``seconds`` of fake time, calling ``every`` before each tick."""
        for _ in range(round(seconds * self.tick_hz)):
            if every is not None:
                every()
            self.now += 1.0 / self.tick_hz
            for index, frames in self.fleet.tick(self.now):
                self.telemetry[index].extend(self._parse(frames))

    def last(self, msg_type: str, i: int = 0) -> M.MAVLink_message:
        found = [m for m in self.telemetry[i] if m.get_type() == msg_type]
        assert found, f"no {msg_type} from vehicle {i}"
        return found[-1]

    def velocity(
        self, vn: float, ve: float, vd: float, i: int = 0, frame: int = M.MAV_FRAME_LOCAL_NED
    ) -> None:
        """A velocity-only SET_POSITION_TARGET_LOCAL_NED (as swarmctl streams it)."""
        mask = VELOCITY_ONLY_MASK
        self.send(
            M.MAVLink_set_position_target_local_ned_message(
                0, i + 1, 1, frame, mask, 0, 0, 0, vn, ve, vd, 0, 0, 0, 0, 0
            ),
            i,
        )


VELOCITY_ONLY_MASK = (
    M.POSITION_TARGET_TYPEMASK_X_IGNORE
    | M.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | M.POSITION_TARGET_TYPEMASK_Z_IGNORE
    | M.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | M.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | M.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)
POSITION_ONLY_MASK = (
    M.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | M.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | M.POSITION_TARGET_TYPEMASK_VZ_IGNORE
    | M.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | M.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | M.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)


@contextmanager
def running_fleet(
    personality: Personality, count: int = 1, ekf_settle_s: float = 0.0, **server: object
) -> Iterator[FleetThread]:
    """A real MockServer on ephemeral loopback ports, on its own thread; always stopped.
    Its position estimate is usable at once unless ``ekf_settle_s`` says otherwise."""
    config = FleetConfig(count, personality, ORIGIN, ekf_settle_s=ekf_settle_s)
    thread = FleetThread(MockServer(config, base_port=0, **server))  # type: ignore[arg-type]
    thread.start()
    try:
        yield thread
    finally:
        thread.stop()


@contextmanager
def pymavlink_client(port: int) -> Iterator[object]:
    """A pymavlink ``udpout`` connection that speaks MAVLink 2 from its first packet.

    mavutil picks its protocol version from the MAVLINK20 environment variable when a
    connection is made; we set it only for that call (pymavlink itself would switch to
    MAVLink 2 anyway on the first MAVLink 2 packet it receives). Naming the dialect
    switches mavutil's one dialect for the whole process: it is put back afterwards, so
    that no connection made after this one (a vehicle link's) gets ``common``.
    """
    from pymavlink import mavutil

    previous = os.environ.get("MAVLINK20")
    dialect = (mavutil.mavlink, mavutil.current_dialect)
    os.environ["MAVLINK20"] = "1"
    try:
        conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}",
            source_system=GCS_SYSID,
            source_component=GCS_COMPID,
            dialect="common",
        )
    finally:
        mavutil.mavlink, mavutil.current_dialect = dialect
        if previous is None:
            os.environ.pop("MAVLINK20", None)
        else:
            os.environ["MAVLINK20"] = previous
    try:
        yield conn
    finally:
        conn.close()
