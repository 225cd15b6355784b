"""Flight recordings: what is written reads back, and a crash costs at most a line."""

from __future__ import annotations

import asyncio
import itertools
import math
import time

import msgspec
import pytest

from swarmctl.config import load_config
from swarmctl.gossip.messages import (
    Ack,
    Action,
    Command,
    ControlTrace,
    Detection,
    NodeState,
    Role,
    RootBeacon,
    to_json,
)
from swarmctl.gossip.node import GossipNode
from swarmctl.gossip.security import FleetKey
from swarmctl.gossip.settings import GossipSettings
from swarmctl.gossip.transport import MemoryBus, MemoryTransport
from swarmctl.recording import format as rec_mod
from swarmctl.recording.format import Header, Recorder, header_for, read_recording

FIELD = (0.0, 0.0, 600.0, 600.0)


def state(node: int = 3, t: float = 10.0, battery: float = 0.8) -> NodeState:
    return NodeState(
        node, 0, Role.MONITOR, t, 7, (1.5, 2.5), (1.0, 2.0), (0.5, -0.5), 20.0, 12.0, battery,
        "guided", flags=2, phase="monitoring",
    )  # fmt: skip


MESSAGES = [
    state(),
    state(battery=math.nan),  # unknown battery: JSON null, read back as NaN
    RootBeacon(0, 0, 10.0, 4, (300.0, 300.0), None, 1),
    RootBeacon(0, 0, 11.0, 5, (300.0, 300.0), (400.0, 350.0), 2),
    Command("c-1", 3, Action.RELOCATE, 12.0, point=(10.0, 20.0)),
    Command("c-2", 4, Action.SET_CHANNEL, 12.5, channel=4),
    Ack("c-1", 3, True),
    Ack("c-2", 4, False, "busy"),
    Detection(3, 13.0, (1.0, 2.0), (5.0, 6.0)),
    ControlTrace(
        3,
        14.0,
        "monitoring",
        2,
        (1.0, 0.0),
        (0.0, 1.0),
        (0.5, 0.5),
        (1.0, 1.0),
        (0.0, 0.0),
        (1.0, 1.0),
    ),
]


def open_rec(path, **kw) -> Recorder:
    args = dict(fleet="live", field=FIELD, sensing_range_m=30, comm_range_m=60, dt_s=1)
    return Recorder.open(path, started=1000.0, config="configs/live.yaml", **(args | kw))


def same(a, b) -> bool:
    """Equal, NaN equal to NaN (struct equality says NaN != NaN)."""
    return to_json(a) == to_json(b)


def test_round_trip_of_every_message_kind(tmp_path):
    path = tmp_path / "flight.jsonl"
    with open_rec(path) as rec:
        for i, msg in enumerate(MESSAGES):
            rec.write(msg, 1000.0 + i)
    assert rec.counts == {"state": 2, "beacon": 2, "cmd": 2, "ack": 2, "detect": 1, "trace": 1}
    back = read_recording(path)
    assert back.skipped == 0
    assert back.header == Header(
        fleet="live", started=1000.0, config="configs/live.yaml", field=FIELD,
        sensing_range_m=30.0, comm_range_m=60.0, dt_s=1.0,
    )  # fmt: skip
    assert [t for t, _ in back.lines] == [1000.0 + i for i in range(len(MESSAGES))]
    for (_, got), want in zip(back.lines, MESSAGES, strict=True):
        assert type(got) is type(want) and same(got, want)
    assert math.isnan(back.lines[1][1].battery)
    assert back.counts() == rec.counts


def test_lines_are_the_documented_format(tmp_path):
    path = tmp_path / "flight.jsonl"
    with open_rec(path) as rec:
        rec.write(MESSAGES[0], 1001.25)
    lines = path.read_text().splitlines()
    assert lines[0].startswith('{"kind":"header","version":1,"fleet":"live","started":1000.0')
    assert lines[1] == '{"t":1001.25,"msg":' + to_json(MESSAGES[0]) + "}"


def test_torn_last_line_and_garbage_are_skipped_and_counted(tmp_path):
    path = tmp_path / "flight.jsonl"
    with open_rec(path) as rec:
        rec.write(MESSAGES[0], 1001.0)
    with path.open("a") as f:
        f.write("not json at all\n")
        f.write('{"t": 1002.0, "msg": ["nosuch.9", 1]}\n')  # a kind we do not know
        f.write('{"t":1003.0,"msg":' + to_json(MESSAGES[2]) + "}\n")
        f.write('{"t":1004.0,"msg":' + to_json(MESSAGES[0])[:25])  # crash mid-line
    back = read_recording(path)
    assert back.skipped == 3
    assert [t for t, _ in back.lines] == [1001.0, 1003.0]


def test_existing_recording_is_not_overwritten(tmp_path):
    path = tmp_path / "flight.jsonl"
    path.write_text("precious\n")
    with pytest.raises(ValueError, match=r"flight\.jsonl") as err:
        open_rec(path)
    assert "\n" not in str(err.value)
    assert path.read_text() == "precious\n"
    empty = tmp_path / "empty.jsonl"
    empty.touch()
    open_rec(empty).close()  # an empty file holds nothing to lose
    assert read_recording(empty).header.fleet == "live"


@pytest.mark.parametrize(
    "text",
    [
        "",
        "\n",
        "garbage\n",
        '{"t": 1.0, "msg": ["ack.1", "c", 1, true, ""]}\n',
        '{"kind": "header", "version": 1, "fleet": "x"}\n',
        '{"kind":"header","version":2,"fleet":"x","started":0,"config":null,"field":[0,0,1,1],'
        '"sensing_range_m":1,"comm_range_m":1,"dt_s":1}\n',
    ],
)
def test_bad_header_is_a_one_line_error_naming_the_file(tmp_path, text):
    path = tmp_path / "bad.jsonl"
    path.write_text(text)
    with pytest.raises(ValueError) as err:
        read_recording(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


def test_newer_version_is_named_even_with_fields_we_do_not_know(tmp_path):
    path = tmp_path / "v2.jsonl"
    path.write_text('{"kind": "header", "version": 2, "fleet": "x", "wind": 3}\n')
    with pytest.raises(ValueError, match="version 2 is not supported"):
        read_recording(path)


def test_an_unreadable_header_is_refused_before_the_flight(tmp_path):
    path = tmp_path / "flight.jsonl"
    with pytest.raises(ValueError, match="sensing_range_m"):
        open_rec(path, sensing_range_m=0)
    assert not path.exists()


def test_missing_file_is_a_value_error(tmp_path):
    with pytest.raises(ValueError, match="cannot read"):
        read_recording(tmp_path / "nope.jsonl")


def test_fsync_at_most_once_per_second(tmp_path, monkeypatch):
    now = [0.0]
    synced = []
    monkeypatch.setattr(rec_mod, "_monotonic", lambda: now[0])
    monkeypatch.setattr(rec_mod.os, "fsync", lambda fd: synced.append(now[0]))
    rec = open_rec(tmp_path / "flight.jsonl")
    for _ in range(50):
        now[0] += 0.1
        rec.write(MESSAGES[0], 1.0)
    rec.close()
    assert synced[0] == 0.0 and synced[-1] == pytest.approx(5.0)  # header and close
    gaps = [b - a for a, b in itertools.pairwise(synced[:-1])]  # close() syncs anyway
    assert all(g >= 1.0 - 1e-9 for g in gaps) and 4 <= len(synced) <= 7


def test_header_from_config():
    cfg = load_config("configs/live.yaml")
    h = header_for(cfg, "configs/live.yaml", 5.0)
    assert (h.fleet, h.field, h.sensing_range_m, h.comm_range_m, h.dt_s, h.circle_radius_m) == (
        "live", FIELD, 30.0, 60.0, 1.0, 15.0,
    )  # fmt: skip


OLD_HEADER = ('{"kind":"header","version":1,"fleet":"x","started":0,"config":null,'
              '"field":[0,0,1,1],"sensing_range_m":1,"comm_range_m":1,"dt_s":1')  # fmt: skip


def test_circle_radius_is_optional_and_positive(tmp_path):
    path = tmp_path / "old.jsonl"
    path.write_text(OLD_HEADER + "}\n")  # a recording made before the field existed
    assert read_recording(path).header.circle_radius_m is None
    path.write_text(OLD_HEADER + ',"circle_radius_m":0}\n')
    with pytest.raises(ValueError, match="circle_radius_m"):
        read_recording(path)
    with pytest.raises(ValueError, match="circle_radius_m"):
        h = header_for(load_config("configs/live.yaml"), None, 0.0)
        Recorder.open_with(tmp_path / "new.jsonl", msgspec.structs.replace(h, circle_radius_m=-1))
    assert not (tmp_path / "new.jsonl").exists()


def test_attach_records_what_a_ground_station_hears(tmp_path):
    key, settings = FleetKey(b"k" * 32), GossipSettings(fleet="rec")
    path = tmp_path / "flight.jsonl"

    async def main() -> Recorder:
        bus = MemoryBus()
        ground = GossipNode(MemoryTransport(bus), settings, key)
        drone = GossipNode(MemoryTransport(bus), settings, key, node_id=3)
        rec = open_rec(path, clock=lambda: 2000.0)
        rec.attach(ground)
        await ground.start()
        await drone.start()
        drone.publish_state(state(t=time.time()))
        drone.publish_beacon(RootBeacon(0, 3, 1.0, 1, (0.0, 0.0), None, 1))
        drone.publish_detection(Detection(3, 1.0, (0.0, 0.0), (1.0, 1.0)))
        drone.publish_trace(MESSAGES[-1])
        ground.publish_log(Command("c-9", 3, Action.HOLD, 1.0))
        ground.publish_log(Ack("c-9", 3, True))
        for _ in range(3):
            await asyncio.sleep(0)
        await drone.close()
        await ground.close()
        rec.close()
        return rec

    rec = asyncio.run(main())
    expected = {"state": 1, "beacon": 1, "detect": 1, "trace": 1, "cmd": 1, "ack": 1}
    assert rec.counts == expected
    back = read_recording(path)
    assert back.counts() == expected and {t for t, _ in back.lines} == {2000.0}


def test_append_continues_the_recording_after_a_torn_tail(tmp_path):
    """A restarted recorder (``append``) keeps the one header, closes the line the crash
    tore (it costs only itself) and says where it took over."""
    path = tmp_path / "flight.jsonl"
    with open_rec(path) as rec:
        rec.write(MESSAGES[0], 1001.0)
        rec.write(MESSAGES[2], 1002.0)
    with path.open("a") as f:
        f.write('{"t":1003.0,"msg":' + to_json(MESSAGES[0])[:25])  # killed mid-line
    header = read_recording(path).header
    again = Recorder.open_with(path, header_for_same(header), clock=lambda: 1010.0, append=True)
    with again:
        again.write(MESSAGES[3], 1011.0)
    assert again.header == header  # the first recorder's, started included
    back = read_recording(path)
    assert back.header == header and back.skipped == 1  # the torn line alone
    assert [t for t, _ in back.lines] == [1001.0, 1002.0, 1011.0]
    assert back.resumed == [1010.0]
    assert path.read_text().count('"kind":"header"') == 1
    assert path.read_text().splitlines()[-2] == '{"kind":"resume","t":1010.0}'


def header_for_same(header: Header) -> Header:
    """A second recorder's header: the same fleet and field, its own start and config."""
    return msgspec.structs.replace(header, started=header.started + 10, config="other.yaml")


def test_append_to_a_whole_file_or_a_new_one(tmp_path):
    path = tmp_path / "flight.jsonl"
    with open_rec(path) as rec:
        rec.write(MESSAGES[0], 1001.0)
    size = path.stat().st_size
    header = read_recording(path).header
    Recorder.open_with(path, header, clock=lambda: 1005.0, append=True).close()
    assert path.read_bytes()[size:] == b'{"kind":"resume","t":1005.0}\n'  # no extra newline
    assert read_recording(path).skipped == 0
    fresh = tmp_path / "new.jsonl"
    Recorder.open_with(fresh, header, append=True).close()  # nothing to continue: a header
    assert read_recording(fresh).header == header and read_recording(fresh).resumed == []


@pytest.mark.parametrize(
    "change, needle",
    [
        ({"fleet": "other"}, "fleet 'live' (here 'other')"),
        ({"field": (0.0, 0.0, 900.0, 900.0)}, "field"),
        ({"comm_range_m": 90.0}, "comm_range_m 60.0 (here 90.0)"),
    ],
)
def test_append_refuses_another_fleet_or_field_in_one_line(tmp_path, change, needle):
    path = tmp_path / "flight.jsonl"
    open_rec(path).close()
    before = path.read_bytes()
    other = msgspec.structs.replace(read_recording(path).header, **change)
    with pytest.raises(ValueError, match="cannot append") as err:
        Recorder.open_with(path, other, append=True)
    assert str(path) in str(err.value) and needle in str(err.value)
    assert "\n" not in str(err.value)
    assert path.read_bytes() == before


@pytest.mark.parametrize("torn", ['{"kind":"header","version":1,"fle', '{"kind":"he', "{"])
def test_append_over_a_header_torn_alone_starts_the_recording_afresh(tmp_path, torn):
    """The first recorder died writing its header (anywhere in it): nothing was recorded,
    and a restart loop must not be refused for ever."""
    path = tmp_path / "flight.jsonl"
    path.write_text(torn)
    header = header_for(load_config("configs/live.yaml"), None, 0.0)
    with Recorder.open_with(path, header, append=True) as rec:
        rec.write(MESSAGES[0], 1001.0)
    back = read_recording(path)
    assert back.header == header and back.skipped == 0 and back.resumed == []
    assert [t for t, _ in back.lines] == [1001.0]


@pytest.mark.parametrize(
    "text", ["precious\n", "precious", '{"kind":"header","version":1}x\n', '{"kind":"hex']
)
def test_append_refuses_what_is_not_a_recording(tmp_path, text):
    path = tmp_path / "notes.txt"
    path.write_text(text)
    header = header_for(load_config("configs/live.yaml"), None, 0.0)
    with pytest.raises(ValueError, match="not a flight recording") as err:
        Recorder.open_with(path, header, append=True)
    assert "\n" not in str(err.value) and path.read_text() == text


def test_gcs_record_append_is_checked_before_connecting(tmp_path):
    """``swarmctl gcs record``: an existing file is refused without ``--append`` and an
    incompatible one with it, each as one line with exit code 2 (no router needed)."""
    from click.testing import CliRunner

    from swarmctl.cli import cli

    path = tmp_path / "flight.jsonl"
    cfg = load_config("configs/live.yaml")
    Recorder.open_with(path, header_for(cfg, None, 0.0)).close()
    base = ["gcs", "--config", "configs/live.yaml", "--connect", "tcp/127.0.0.1:9"]
    result = CliRunner().invoke(cli, [*base, "record", "--out", str(path)])
    assert result.exit_code == 2 and "not overwriting" in result.output
    result = CliRunner().invoke(
        cli, [*base, "--set", "field.x_size_m=900", "record", "--out", str(path), "--append"]
    )
    assert result.exit_code == 2 and "cannot append" in result.output
    assert len([ln for ln in result.output.splitlines() if ln.strip()]) == 1, result.output
