"""Real autopilots for the SITL tests: ArduCopter SITL and PX4 SITL (SIH), started in
parallel and always stopped, plus a MAVLink observer that watches them on their second
link (ArduCopter SERIAL1, PX4's GCS link) as the tests' judge.

The binaries are named by environment variables (``.ci/run`` points them at
../shared/sitl and ../shared/px4): ``SWARMCTL_ARDUCOPTER_SITL`` (the ``arducopter``
executable) and ``SWARMCTL_PX4_SITL`` (the folder holding ``bin/px4`` and ``etc/``).
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import signal
import subprocess
import tempfile
import threading
import time
from collections import deque
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil

M = mavutil.mavlink
STOP_TIMEOUT_S = 10.0
OBSERVER_SYSID = 250  # the observer's (a second ground station's) MAVLink system id
ARDUCOPTER_ENV = "SWARMCTL_ARDUCOPTER_SITL"
PX4_ENV = "SWARMCTL_PX4_SITL"


def arducopter_binary() -> Path | None:
    path = os.environ.get(ARDUCOPTER_ENV)
    return Path(path) if path and Path(path).is_file() else None


def px4_root() -> Path | None:
    path = os.environ.get(PX4_ENV)
    return Path(path) if path and (Path(path) / "bin" / "px4").is_file() else None


def _stop(proc: subprocess.Popen, group: bool = False) -> None:
    """End a process (its whole group with ``group``): TERM, then KILL, each with a deadline."""
    if proc.poll() is not None:
        return
    for sig in (signal.SIGTERM, signal.SIGKILL):
        with contextlib.suppress(ProcessLookupError):
            if group:
                os.killpg(proc.pid, sig)
            else:
                proc.send_signal(sig)
        try:
            proc.wait(STOP_TIMEOUT_S)
            return
        except subprocess.TimeoutExpired:
            continue


# --- observing ---------------------------------------------------------------------------
@dataclass
class Sample:
    t: float  # time.monotonic() on receipt
    lat: float
    lon: float
    alt_m: float  # AMSL
    rel_alt_m: float
    vn: float
    ve: float
    vd: float
    boot_ms: int = 0  # the vehicle's own clock
    source: str = ""  # the address it came from

    @property
    def speed_h(self) -> float:
        return math.hypot(self.vn, self.ve)


@dataclass
class VehicleView:
    """What one vehicle has told the observer (its own reports, not the agent's)."""

    sysid: int
    samples: deque[Sample] = field(default_factory=lambda: deque(maxlen=20000))
    custom_mode: int | None = None
    armed: bool = False
    system_status: int = 0
    modes: list[tuple[float, int]] = field(default_factory=list)  # (t, custom_mode) changes
    armed_at: float = math.nan  # first time seen armed
    texts: list[tuple[float, str]] = field(default_factory=list)

    def last(self) -> Sample | None:
        return self.samples[-1] if self.samples else None

    def since(self, t0: float) -> list[Sample]:
        return [s for s in list(self.samples) if s.t >= t0]


class Observer:
    """Reads MAVLink connections on a thread and keeps what each vehicle reports; also a
    second ground station on the autopilots' other link (``set_mode``, ``rc_throttle``,
    ``set_param``), as an operator or a safety pilot's GCS would be."""

    RC_EVERY_S = 0.5  # an RC override is repeated (ArduCopter drops one after RC_OVERRIDE_TIME)

    def __init__(self, urls: Sequence[str], position_hz: float = 10.0) -> None:
        self._urls, self._hz = list(urls), position_hz
        self.vehicles: dict[int, VehicleView] = {}
        self._conns: dict[int, Any] = {}  # sysid -> the connection it is heard on
        self._rc: dict[int, int] = {}  # sysid -> throttle (ch3) PWM held by override
        self._lock = threading.Lock()
        self._send_lock = threading.Lock()  # one sender at a time on the connections
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    def __enter__(self) -> Observer:
        for url in self._urls:
            t = threading.Thread(target=self._run, args=(url,), daemon=True)
            t.start()
            self._threads.append(t)
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(5)

    def vehicle(self, sysid: int) -> VehicleView:
        with self._lock:
            return self.vehicles.setdefault(sysid, VehicleView(sysid))

    def _conn(self, sysid: int) -> Any:
        deadline = time.monotonic() + 10.0
        while (conn := self._conns.get(sysid)) is None:
            assert time.monotonic() < deadline, f"vehicle {sysid} not heard by the observer"
            time.sleep(0.1)
        return conn

    def set_mode(self, sysid: int, *custom: float) -> None:
        """MAV_CMD_DO_SET_MODE with the autopilot's custom mode numbers (a GCS's switch)."""
        with self._send_lock:
            self._conn(sysid).mav.command_long_send(
                sysid, 1, M.MAV_CMD_DO_SET_MODE, 0, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                *custom, *[0.0] * (6 - len(custom)),
            )  # fmt: skip

    def set_param(self, sysid: int, name: str, value: float, ptype: int) -> None:
        with self._send_lock:
            self._conn(sysid).mav.param_set_send(sysid, 1, name.encode(), value, ptype)

    def rc_throttle(self, sysid: int, pwm: int | None) -> None:
        """Hold the throttle stick at ``pwm`` (RC override, repeated), None: let go."""
        with self._send_lock:
            if pwm is None:
                self._rc.pop(sysid, None)
                self._send_rc(sysid, 0)  # 0: back to the radio
            else:
                self._rc[sysid] = pwm

    def _send_rc(self, sysid: int, pwm: int) -> None:
        ignore = 65535  # UINT16_MAX: this channel is not overridden
        self._conn(sysid).mav.rc_channels_override_send(
            sysid, 1, ignore, ignore, pwm, *[ignore] * 5)

    def _connect(self, url: str):
        while not self._stop.is_set():
            try:
                return mavutil.mavlink_connection(
                    url, source_system=OBSERVER_SYSID, source_component=190)
            except OSError:  # the SITL is not listening yet
                time.sleep(0.5)
        return None

    def _run(self, url: str) -> None:
        conn = self._connect(url)
        if conn is None:
            return
        asked: set[int] = set()
        rc_at = 0.0
        try:
            while not self._stop.is_set():
                if time.monotonic() - rc_at > self.RC_EVERY_S:
                    rc_at = time.monotonic()
                    with self._send_lock:
                        for sysid, pwm in self._rc.items():
                            if self._conns.get(sysid) is conn:
                                self._send_rc(sysid, pwm)
                msg = conn.recv_match(blocking=True, timeout=0.2)
                if msg is None or msg.get_srcComponent() != 1:
                    continue
                sysid = msg.get_srcSystem()
                self._conns.setdefault(sysid, conn)
                if sysid not in asked:  # positions at the rate the judge needs
                    asked.add(sysid)
                    conn.mav.command_long_send(
                        sysid, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                        M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 1e6 / self._hz, 0, 0, 0, 0, 0,
                    )  # fmt: skip
                self._take(sysid, msg, str(getattr(conn, "last_address", "")))
        finally:
            conn.close()

    def _take(self, sysid: int, msg, source: str) -> None:
        kind, now, v = msg.get_type(), time.monotonic(), self.vehicle(sysid)
        if kind == "GLOBAL_POSITION_INT" and (msg.lat or msg.lon):
            v.samples.append(Sample(
                now, msg.lat / 1e7, msg.lon / 1e7, msg.alt / 1000, msg.relative_alt / 1000,
                msg.vx / 100, msg.vy / 100, msg.vz / 100, msg.time_boot_ms, source,
            ))  # fmt: skip
        elif kind == "HEARTBEAT" and msg.autopilot != M.MAV_AUTOPILOT_INVALID:
            if msg.custom_mode != v.custom_mode:
                v.modes.append((now, msg.custom_mode))
            v.custom_mode, v.system_status = msg.custom_mode, msg.system_status
            v.armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            if v.armed and math.isnan(v.armed_at):
                v.armed_at = now
        elif kind == "STATUSTEXT":
            v.texts.append((now, msg.text))


@dataclass
class _Instances:
    """Autopilot processes started together in one temporary folder; all ended on exit."""

    procs: list[subprocess.Popen] = field(default_factory=list, kw_only=True)
    started_at: float = field(default=math.nan, kw_only=True)
    _dir: tempfile.TemporaryDirectory[str] | None = field(default=None, kw_only=True)
    _own_group = False  # each process leads its own group (PX4 forks helpers)

    def __exit__(self, *exc: object) -> None:
        for p in self.procs:
            _stop(p, group=self._own_group)
        self.procs = []
        if self._dir is not None:
            self._dir.cleanup()
            self._dir = None


# --- ArduCopter SITL ---------------------------------------------------------------------
@dataclass
class ArduCopterFleet(_Instances):
    """``count`` ArduCopter SITL instances (-I i, --sysid i + 1), started together.
    Instance i serves the agent on TCP 5760 + 10 i (SERIAL0) and an observer on
    5762 + 10 i (SERIAL1)."""

    binary: Path
    homes: Sequence[tuple[float, float, float]]  # lat, lon, alt AMSL
    extra_params: dict[str, float] = field(default_factory=dict)
    first_instance: int = 0

    def agent_url(self, i: int) -> str:
        return f"tcp:127.0.0.1:{5760 + 10 * (self.first_instance + i)}"

    def observer_url(self, i: int) -> str:
        return f"tcp:127.0.0.1:{5762 + 10 * (self.first_instance + i)}"

    def __enter__(self) -> ArduCopterFleet:
        self._dir = tempfile.TemporaryDirectory(prefix="swarmctl-arducopter-")
        root = Path(self._dir.name)
        defaults = [str(self.binary.parent / "copter.parm")]
        if self.extra_params:
            extra = root / "extra.parm"
            extra.write_text("".join(f"{k} {v}\n" for k, v in self.extra_params.items()))
            defaults.append(str(extra))
        self.started_at = time.monotonic()
        try:
            for i, (lat, lon, alt) in enumerate(self.homes):
                work = root / f"i{i}"
                work.mkdir()  # it writes eeprom.bin and logs/ into its cwd
                instance = self.first_instance + i
                self.procs.append(subprocess.Popen(
                    [str(self.binary), "--model", "+", "--speedup", "1",
                     "--defaults", ",".join(defaults), "-I", str(instance),
                     "--sysid", str(i + 1), "--home", f"{lat},{lon},{alt},0"],
                    cwd=work, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                ))  # fmt: skip
        except BaseException:
            self.__exit__()
            raise
        return self


# --- PX4 SITL (SIH) ----------------------------------------------------------------------
def px4_private_root(shared: Path, into: Path) -> Path:
    """PX4 runs its startup script with ``bin/px4-<module>`` links beside ``bin/px4``; a copy
    of the prebuilt tree may have lost them (plain files), so build a private tree with
    real links (as ``run-sih.sh`` does when they are missing)."""
    root = into / "px4-root"
    (root / "bin").mkdir(parents=True)
    shutil.copy2(shared / "bin" / "px4", root / "bin" / "px4")
    alias = shared / "bin" / "px4-alias.sh"
    if alias.exists():
        shutil.copy2(alias, root / "bin" / "px4-alias.sh")
    for name in (shared / "commands.txt").read_text().split():
        (root / "bin" / name).symlink_to("px4")
    shutil.copytree(shared / "etc", root / "etc")
    for path in root.rglob("*"):  # a read-only source stays read-only in a plain copy
        if not path.is_symlink():
            path.chmod(path.stat().st_mode | 0o200)
    return root


@dataclass
class Px4Fleet(_Instances):
    """``count`` PX4 SITL instances with SIH (instance i: MAV_SYS_ID i + 1; it sends its
    offboard link from UDP 14580 + i to 127.0.0.1:14540 + i and its GCS link from
    18570 + i to 127.0.0.1:14550, one port for all)."""

    shared: Path
    homes: Sequence[tuple[float, float, float]]
    params: dict[str, float] = field(default_factory=dict)  # PX4_PARAM_<NAME> at boot
    first_instance: int = 0
    _own_group = True

    def port(self, i: int) -> int:
        return 14540 + self.first_instance + i

    def agent_url(self, i: int, adapter: str = "pymavlink") -> str:
        if adapter == "mavsdk":
            return f"mavsdk:udpin://127.0.0.1:{self.port(i)}"
        return f"udpin:127.0.0.1:{self.port(i)}"

    observer_url = "udpin:127.0.0.1:14550"

    def __enter__(self) -> Px4Fleet:
        self._dir = tempfile.TemporaryDirectory(prefix="swarmctl-px4-")
        root = px4_private_root(self.shared, Path(self._dir.name))
        self.started_at = time.monotonic()
        try:
            for i, (lat, lon, alt) in enumerate(self.homes):
                instance = self.first_instance + i
                work = Path(self._dir.name) / f"i{instance}"
                work.mkdir()
                env = {
                    **os.environ, "PX4_SIM_MODEL": "sihsim_quadx", "PX4_SIMULATOR": "sihsim",
                    "PX4_HOME_LAT": str(lat), "PX4_HOME_LON": str(lon), "PX4_HOME_ALT": str(alt),
                    "PX4_PARAM_SDLOG_MODE": "-1",
                    **{f"PX4_PARAM_{k}": str(v) for k, v in self.params.items()},
                }  # fmt: skip
                self.procs.append(subprocess.Popen(
                    [str(root / "bin" / "px4"), "-d", "-i", str(instance), "-w", str(work),
                     str(root / "etc")],
                    cwd=work, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                    start_new_session=True,
                ))  # fmt: skip
        except BaseException:
            self.__exit__()
            raise
        return self


@contextlib.contextmanager
def observing(urls: Sequence[str], position_hz: float = 10.0) -> Iterator[Observer]:
    with Observer(urls, position_hz) as obs:
        yield obs
