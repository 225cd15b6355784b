"""Flight recordings: append-only JSON lines a ground station writes as it hears the fleet.

A recording must survive the recorder being killed mid-flight, so it is one JSON object
per line, each line written whole and flushed at once (fsync at most once per second, so
a fast fleet does not wait on the disk). Reading skips lines it cannot parse, such as the
torn last line of a crash, and counts them instead of failing.

Format (``version`` 1)::

    {"kind": "header", "version": 1, "fleet": "live", "started": 1717000000.0,
     "config": "configs/live.yaml", "field": [0, 0, 600, 600],
     "sensing_range_m": 30.0, "comm_range_m": 60.0, "dt_s": 1.0, "circle_radius_m": 15.0}
    {"t": 1717000000.21, "msg": ["state.2", 3, 0, "monitor", ...]}

``t`` is the recorder's wall clock when the message arrived (one clock for every drone);
``msg`` is exactly ``messages.to_json(msg)``. JSON has no NaN, so msgspec writes a NaN
float (an unknown battery) as ``null``; the reader turns such nulls back into NaN.
``circle_radius_m`` (R_circle, for a map to draw the drones' circles) came later: it is
optional, so recordings without it still read as version 1.

A restarted recorder continues the flight's one recording (``Recorder.open_with(...,
append=True)``, ``swarmctl gcs record --append``) when the file's header is of the same
fleet and field (the ``started`` and ``config`` of the first recorder stay). A torn last
line the crash left is closed with a newline, so it costs only itself (read as skipped),
and the restart is one line the reader keeps in ``Recording.resumed``::

    {"kind": "resume", "t": 1717000100.5}

``t``: the restarted recorder's wall clock when it opened the file; what the fleet said
between the last line before it and the first after it was not heard.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TYPE_CHECKING, Annotated, Literal, get_args

import msgspec

from swarmctl.config import Config
from swarmctl.gossip import messages
from swarmctl.gossip.messages import Message

if TYPE_CHECKING:
    from swarmctl.gossip.node import GossipNode

VERSION = 1
FSYNC_EVERY_S = 1.0
MAX_HEADER_BYTES = 4096  # a header line is ~300 bytes and a config path
HEADER_START = b'{"kind":"header"'
Positive = Annotated[float, msgspec.Meta(gt=0)]
_monotonic = time.monotonic  # the fsync pacing clock (tests replace it)


class Header(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The first line: what the analyser needs to score the flight without its config."""

    kind: Literal["header"] = "header"
    version: int = VERSION
    fleet: str
    started: float  # recorder wall time (s) when the recording was opened
    config: str | None = None  # path of the config file the ground station ran with
    field: tuple[float, float, float, float]  # x_min, y_min, x_max, y_max (m, swarm ENU)
    sensing_range_m: Positive
    comm_range_m: Positive
    dt_s: Positive  # dT_m: the analyser's grid step
    circle_radius_m: Positive | None = None  # R_circle; None in recordings made before it


class _Line(msgspec.Struct):
    t: float
    msg: msgspec.Raw


_line_decoder = msgspec.json.Decoder(_Line)
# per tag: array positions of plain float fields (position 0 is the tag itself)
_FLOAT_AT = {
    cls.__struct_config__.tag: [
        i for i, f in enumerate(msgspec.structs.fields(cls), start=1) if f.type is float
    ]
    for cls in get_args(Message)
}


def kind_of(msg: Message) -> str:
    """Short kind of a message ("state", "beacon", "cmd", "ack", "detect", "trace")."""
    return str(type(msg).__struct_config__.tag).split(".")[0]


def header_for(config: Config, config_path: str | Path | None, started: float) -> Header:
    """The header of a recording made by a ground station running ``config``."""
    box = config.field_box()
    return Header(
        fleet=config.gossip.fleet,
        started=started,
        config=str(config_path) if config_path is not None else None,
        field=(box.x_min, box.y_min, box.x_max, box.y_max),
        sensing_range_m=config.uav.sensing_range_m,
        comm_range_m=config.uav.comm_range_m,
        dt_s=config.sim.dt_s,
        circle_radius_m=orbit_radius(config),
    )


def orbit_radius(config: Config, coverage: bool | None = None) -> float:
    """The radius drones circle at: coverage mode's orbit around its lattice sites, else
    R_circle. ``coverage`` None: as the agents fly (``agent.formation``)."""
    if coverage is None:
        coverage = config.agent.formation == "coverage"
    if coverage and config.coverage is not None:
        return config.coverage.orbit_radius_m
    return config.vf.circle_radius_m


class Recorder:
    """Writes a recording; ``counts`` says how many messages of each kind it wrote."""

    def __init__(
        self,
        path: Path,
        file: IO[str],
        header: Header,
        clock: Callable[[], float],
        resumed: bool = False,
    ):
        self.path, self.header = path, header
        self._file, self._clock = file, clock
        self._lock = threading.Lock()  # listeners may be called from any thread
        self._last_sync = -math.inf
        self.counts: Counter[str] = Counter()
        if resumed:  # the file has its header: say where this recorder took over
            self._write_line(msgspec.json.encode(Resume(t=float(clock()))).decode())
        else:
            self._write_line(msgspec.json.encode(header).decode())
        self._sync(force=True)

    @classmethod
    def open(
        cls,
        path: str | Path,
        *,
        fleet: str,
        field: tuple[float, float, float, float],
        sensing_range_m: float,
        comm_range_m: float,
        dt_s: float,
        config: str | Path | None = None,
        started: float | None = None,
        clock: Callable[[], float] = time.time,
    ) -> Recorder:
        """Start a new recording at ``path``; an existing non-empty file is never touched."""
        header = Header(
            fleet=fleet,
            started=clock() if started is None else started,
            config=str(config) if config is not None else None,
            field=tuple(float(v) for v in field),  # type: ignore[arg-type]
            sensing_range_m=float(sensing_range_m),
            comm_range_m=float(comm_range_m),
            dt_s=float(dt_s),
        )
        return cls.open_with(path, header, clock)

    @classmethod
    def open_with(
        cls,
        path: str | Path,
        header: Header,
        clock: Callable[[], float] = time.time,
        append: bool = False,
    ) -> Recorder:
        """Start a recording with a ready header (see ``header_for``). ``append``: an
        existing recording of the same fleet and field is continued (its header kept, a
        torn last line closed, a resume line written); without it a non-empty file is
        refused."""
        path = Path(path)
        try:  # the reader would refuse it: refuse it before the flight, not after
            header = msgspec.convert(msgspec.to_builtins(header), Header)
        except msgspec.ValidationError as err:
            raise ValueError(f"{path}: bad recording header: {err}") from None
        try:
            file = path.open("a", encoding="utf-8")  # "a": never truncates what is there
        except OSError as err:
            raise ValueError(f"{path}: cannot write recording ({err.strerror})") from None
        if file.tell() > 0 and append and _torn_header_alone(path):
            file.truncate(0)  # the first recorder died writing its header: nothing recorded
            file.seek(0)
        if file.tell() == 0:
            return cls(path, file, header, clock)
        if not append:
            file.close()
            raise ValueError(f"{path}: recording already exists and is not empty; not overwriting")
        try:
            kept = _continuable(path, header)
        except BaseException:
            file.close()
            raise
        return cls(path, file, kept, clock, resumed=True)

    def write(self, msg: Message, t: float | None = None) -> None:
        """Append one message heard at ``t`` (default: now on the recorder's clock)."""
        t = self._clock() if t is None else t
        line = f'{{"t":{msgspec.json.encode(float(t)).decode()},"msg":{messages.to_json(msg)}}}'
        with self._lock:
            if self._file.closed:
                return  # a listener firing after close(): nothing to write to
            self._write_line(line)
            self.counts[kind_of(msg)] += 1
            self._sync()

    def attach(self, node: GossipNode) -> None:
        """Record everything a ground-station node hears: states, beacons, traces,
        detections and the ground stations' command logs."""
        node.on_state(self.write)
        node.on_beacon(self.write)
        node.on_trace(self.write)
        node.on_detection(self.write)
        node.on_log(self.write)

    def close(self) -> None:
        with self._lock:
            if self._file.closed:
                return
            self._sync(force=True)
            self._file.close()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _write_line(self, line: str) -> None:
        self._file.write(line + "\n")  # one write call per line, flushed at once
        self._file.flush()

    def _sync(self, force: bool = False) -> None:
        now = _monotonic()
        if force or now - self._last_sync >= FSYNC_EVERY_S:
            os.fsync(self._file.fileno())
            self._last_sync = now


def check_new(path: Path) -> None:
    """ValueError (one line) unless ``path`` can become a new recording (a .jsonl name, its
    folder writable, no recording in it yet): checked before a long run, not after."""
    if path.suffix.lower() != ".jsonl":
        raise ValueError(f"{path}: expected a .jsonl file name")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ValueError(f"{path}: cannot create its folder ({err.strerror})") from None
    try:
        used = path.stat().st_size > 0
    except FileNotFoundError:
        return
    except OSError as err:
        raise ValueError(f"{path}: cannot check it ({err.strerror})") from None
    if used:
        raise ValueError(f"{path}: already exists and is not empty; not overwriting")


@dataclass
class Recording:
    """A recording read back: its header, (receive time, message) lines, lines skipped."""

    path: Path
    header: Header
    lines: list[tuple[float, Message]] = field(default_factory=list)
    skipped: int = 0  # lines that were not a valid message (torn, garbage, unknown kind)
    resumed: list[float] = field(default_factory=list)  # when a restarted recorder took over

    def counts(self) -> Counter[str]:
        return Counter(kind_of(m) for _, m in self.lines)


def read_recording(path: str | Path) -> Recording:
    """Read a recording; a bad header raises one-line ValueError, bad lines are counted."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            rec = Recording(path, _header(path, f.readline()))
            for row in f:  # streamed: a long flight is hundreds of MB
                if not row.strip():
                    continue
                parsed = _message_line(row)
                if parsed is not None:
                    rec.lines.append(parsed)
                elif (resumed := _resume_line(row)) is not None:
                    rec.resumed.append(resumed)
                else:
                    rec.skipped += 1
    except OSError as err:
        raise ValueError(f"{path}: cannot read recording ({err.strerror})") from None
    return rec


class _Kind(msgspec.Struct):
    kind: str = ""
    version: int = 0


class Resume(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The line a restarted recorder writes before its first message (``append``)."""

    kind: Literal["resume"] = "resume"
    t: float  # its wall clock when it took over


_resume_decoder = msgspec.json.Decoder(Resume)
# what a restarted recorder must agree on with the recording it continues
_SAME = ("fleet", "field", "sensing_range_m", "comm_range_m", "dt_s", "circle_radius_m")


def _resume_line(row: bytes) -> float | None:
    try:
        t = _resume_decoder.decode(row).t
    except (msgspec.DecodeError, msgspec.ValidationError):
        return None
    return t if math.isfinite(t) else None


def _torn_header_alone(path: Path) -> bool:
    """The file is the start of a header line and nothing else: a recorder died writing
    it (anything else is not ours to overwrite)."""
    with path.open("rb") as f:
        head = f.read(MAX_HEADER_BYTES + 1)
    short = 0 < len(head) <= MAX_HEADER_BYTES and b"\n" not in head
    return short and (head.startswith(HEADER_START) or HEADER_START.startswith(head))


def _continuable(path: Path, header: Header) -> Header:
    """The header of the recording at ``path`` if a recorder with ``header`` may continue
    it (one-line ValueError if not); a torn last line is closed with a newline first."""
    with path.open("rb+") as f:
        there = _header(path, f.readline())
        differ = [k for k in _SAME if getattr(there, k) != getattr(header, k)]
        if differ:
            what = ", ".join(f"{k} {getattr(there, k)!r} (here {getattr(header, k)!r})"
                             for k in differ)  # fmt: skip
            raise ValueError(f"{path}: cannot append: the recording is of another fleet or "
                             f"field: {what}")  # fmt: skip
        f.seek(-1, os.SEEK_END)
        if f.read(1) != b"\n":  # the crash tore the last line: it stays, skipped alone
            f.write(b"\n")
            f.flush()
            os.fsync(f.fileno())
    return there


def _header(path: Path, row: bytes) -> Header:
    if not row.strip():
        raise ValueError(f"{path}: not a flight recording (empty, no header line)")
    try:
        head = msgspec.json.decode(row, type=_Kind)  # version first: a newer header may
        if head.kind == "header" and head.version != VERSION:  # have fields we do not know
            raise ValueError(
                f"{path}: recording version {head.version} is not supported (only {VERSION})"
            )
        return msgspec.json.decode(row, type=Header)
    except (msgspec.DecodeError, msgspec.ValidationError) as err:
        why = " ".join(str(err).split())
        raise ValueError(f"{path}: not a flight recording (bad header line: {why})") from None


def _message_line(row: bytes) -> tuple[float, Message] | None:
    try:
        line = _line_decoder.decode(row)
    except (msgspec.DecodeError, msgspec.ValidationError):
        return None
    if not math.isfinite(line.t):
        return None
    try:
        text = bytes(line.msg).decode()
    except UnicodeDecodeError:  # a damaged line: skipped like any other
        return None
    msg = messages.from_json(text)
    if msg is None:
        msg = _with_nan(line.msg)
    return None if msg is None else (line.t, msg)


def _with_nan(raw: msgspec.Raw) -> Message | None:
    """Decode a message whose NaN floats were written as null (JSON has no NaN): put the
    NaN back and go through the wire decoder, so the usual validation still applies."""
    try:
        items = msgspec.json.decode(raw)
    except msgspec.DecodeError:
        return None
    if not (isinstance(items, list) and items and isinstance(items[0], str)):
        return None
    floats = _FLOAT_AT.get(items[0], ())
    for i in floats:
        if i < len(items) and items[i] is None:
            items[i] = math.nan
    return messages.decode(msgspec.msgpack.encode(items))
