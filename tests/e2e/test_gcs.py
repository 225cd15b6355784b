"""``swarmctl gcs`` against a live local fleet: status, commands, and wrong keys.

Three agents fly three mock PX4 vehicles over a Zenoh router on 127.0.0.1; the ground
station commands run as real ``swarmctl gcs`` processes, as an operator would run them.
"""

from __future__ import annotations

import json
import math
import os
import secrets
import signal
import subprocess
import sys
import time
from pathlib import Path

import pymap3d
import pytest

from swarmctl.agent.phases import Phase
from swarmctl.config import load_config
from swarmctl.gossip.keys import Keys
from swarmctl.gossip.messages import Ack, Action, Command, decode, encode
from swarmctl.gossip.security import CommandKey, CommandSigner, FleetKey, Signer, Verifier
from tests.keys import key_args
from tests.live import Flight, flying

pytestmark = pytest.mark.timeout(240)
REPO = Path(__file__).resolve().parents[2]
N = 3
LIVE = REPO / "configs" / "live.yaml"
CONFIG = load_config(LIVE).with_overrides(
    {"agent.auto_takeoff": True, "agent.altitude_m": 8, "agent.layer_step_m": 2,
     "agent.detections.source": "api"}  # an in-process detector: detections, no UDP port
)  # fmt: skip


@pytest.fixture(scope="module")
def flight():
    with flying(CONFIG, N, 90) as f:
        yield f


def gcs(
    flight: Flight, *args: str, sets: tuple[str, ...] = (), command: str = "gcs"
) -> subprocess.CompletedProcess:
    """``swarmctl gcs ARGS`` (or another ``command``) with the fleet's keys (``sets``:
    config overrides after them)."""
    command = [
        sys.executable, "-m", "swarmctl.cli", *command.split(), "--config", str(LIVE),
        *key_args(flight.fleet.config.fleet), *(a for kv in sets for a in ("--set", kv)),
        "--set", f"fleet.size={N}", "--connect", flight.fleet.endpoint, *args,
    ]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run(command, capture_output=True, text=True, timeout=60, env=env, cwd=REPO)


def test_status_json_shows_the_network_and_every_drone(flight):
    result = gcs(flight, "status", "--json")
    assert result.returncode == 0, result.stderr
    view = json.loads(result.stdout)
    (net,) = view["networks"]
    assert net["channel"] == 0 and net["root"] == 0 and net["members"] == [0, 1, 2]
    assert net["connected"] is True
    assert {d["id"] for d in view["drones"]} == {0, 1, 2}
    assert all(d["phase"] == "monitoring" for d in view["drones"])
    # states arrive every 0.2 s within milliseconds: the view's age shows that (a view
    # taken while the loop was blocked loading kernels showed ~1 s)
    period = 1.0 / CONFIG.agent.state_rate_hz
    assert all(d["age_s"] < 2 * period + 0.2 for d in view["drones"]), view["drones"]


def test_relocate_hold_resume_round_trip(flight):
    root = flight.fleet.agents[0]
    cx, cy = root.centre
    result = gcs(flight, "relocate", "--channel", "0", "--to", f"{cx + 10:.1f},{cy:.1f}")
    assert result.returncode == 0, result.stderr
    assert "drone 0: ok" in result.stdout
    assert (
        root.membership.target == pytest.approx((cx + 10, cy), abs=0.05)
        or root.membership.target is None
    )
    result = gcs(flight, "hold", "--all")
    assert result.returncode == 0, result.stderr
    assert all(a.phase is Phase.HOLDING for a in flight.fleet.agents)
    result = gcs(flight, "resume", "--channel", "0")
    assert result.returncode == 0, result.stderr
    flight.wait(lambda: all(a.phase is Phase.MONITORING for a in flight.fleet.agents), 15)


def test_refusals_exit_non_zero_with_one_line(flight):
    result = gcs(flight, "relocate", "--channel", "7", "--to", "300,300")
    assert result.returncode == 1 and "channel 7: no root heard" in result.stderr
    result = gcs(flight, "relocate", "--channel", "0", "--to", "5000,5000")
    assert result.returncode == 1 and "outside the geofence" in result.stdout + result.stderr
    result = gcs(flight, "split", "--channel", "0", "--area", "400,300", "--count", "2")
    assert result.returncode == 1 and "split refused" in result.stderr  # 2 monitors: 1 may go
    result = gcs(flight, "hold")
    assert result.returncode == 2 and "exactly one of --channel" in result.stderr


def test_only_the_ground_stations_key_commands_and_nothing_else_moves_a_drone(flight, tmp_path):
    """A wrong fleet key reads nothing; the fleet key alone (what a captured drone holds)
    cannot sign a command; forged commands, sealed with the fleet key or another ground
    station's key, are refused by every drone, counted, and nothing moves."""
    agents = flight.fleet.agents
    snapshot = lambda: [  # noqa: E731
        (a.membership.channel, a.membership.is_root, a.membership.target, a.phase) for a in agents
    ]
    flight.wait(lambda: agents[0].membership.target is None, 30)  # the last relocation is done
    before = snapshot()
    # the operator's tool with a wrong fleet key cannot even read the (signed) states
    wrong = tmp_path / "wrong.key"
    wrong.write_text(secrets.token_hex(32))
    wrong.chmod(0o600)
    result = gcs(flight, "relocate", "--channel", "0", "--to", "200,200",
                 sets=(f"fleet.key_file={wrong}",))  # fmt: skip
    assert result.returncode == 1 and "no root heard" in result.stderr, result.stderr
    # a drone's own files (the fleet key and the public key) command nothing
    missing = tmp_path / "gcs.key"
    result = gcs(flight, "hold", "--all", sets=(f"fleet.command_secret_file={missing}",))
    assert result.returncode == 2, result.stderr  # a user error: nothing was sent
    assert result.stderr.count("\n") == 1 and "ground-station private key" in result.stderr

    fleet_key = FleetKey.from_file(flight.fleet.config.fleet.key_file)
    forgers = {  # what each forged command is sealed with -> the refusal every drone sends
        "not signed by the ground station": Signer(fleet_key, time.time),
        "wrong key": CommandSigner(CommandKey.generate(), time.time),
    }

    async def forge() -> list[Ack]:
        transport = await flight.fleet.zenoh.open()
        keys, answers = (
            Keys(CONFIG.gossip.fleet, CONFIG.gossip.cell_m),
            Verifier(fleet_key, time.time),
        )
        forged = [
            Command("forged-0", 0, Action.RELOCATE, time.time(), point=(200.0, 200.0)),
            Command("forged-1", 1, Action.LAND, time.time()),
            Command("forged-2", 2, Action.SET_CHANNEL, time.time(), channel=2),
        ]
        try:
            acks = []
            for signer in forgers.values():
                for cmd in forged:
                    payload = signer.seal(encode(cmd))
                    replies = await transport.query(keys.cmd(cmd.target), payload, 3.0)
                    acks += [decode(answers.open(r)) for r in replies]  # signed answers
            return acks
        finally:
            await transport.close()

    acks = flight.loop.run(forge())
    assert [a.reason for a in acks] == [r for r in forgers for _ in range(3)], acks
    assert not any(a.ok for a in acks) and [a.node for a in acks] == [0, 1, 2] * 2, acks
    flight.sleep(1.0)
    assert snapshot() == before
    counters = agents[0].gossip.hub.counters  # the local fleet's agents share one hub
    for reason in forgers:
        assert counters[f"refused {reason}"] == 3, reason


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_the_recorder_stops_cleanly_on_ctrl_c_or_sigterm_even_started_in_the_background(
    flight, tmp_path, sig
):
    """Started with SIGINT ignored (what a background job of a script gets), ``gcs record``
    still ends on Ctrl-C or a supervisor's SIGTERM, with its file complete."""
    out = tmp_path / "flight.jsonl"
    command = [
        sys.executable, "-m", "swarmctl.cli", "gcs", "--config", str(LIVE),
        *key_args(flight.fleet.config.fleet), "--set", f"fleet.size={N}",
        "--connect", flight.fleet.endpoint, "record", "--out", str(out),
    ]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(
        command, stderr=subprocess.PIPE, text=True, env=env, cwd=REPO,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),
    )  # fmt: skip
    try:
        assert "recording to" in proc.stderr.readline()
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and out.read_text().count("\n") < 20:
            time.sleep(0.2)  # states are being recorded
        proc.send_signal(sig)
        assert proc.wait(15) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    lines = out.read_text().splitlines()
    assert len(lines) >= 20 and all(json.loads(line) for line in lines)  # none torn


# --- a new ground-station key (last: the fleet's key files change) ------------------------
def key_files(flight: Flight) -> dict[str, bytes]:
    folder = Path(flight.fleet.config.fleet.command_secret_file).parent
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_a_rotation_no_drone_can_keep_changes_nothing(flight):
    hub = flight.fleet.agents[0].gossip.hub  # the local fleet's agents share one hub
    before = key_files(flight)

    def read_only(_key) -> None:
        raise OSError(30, "Read-only file system")

    keep, hub.keep_command_key = hub.keep_command_key, read_only
    try:
        result = gcs(flight, command="keys rotate")
    finally:
        hub.keep_command_key = keep
    assert result.returncode == 1, result.stderr
    assert "rotate rolled back: drones [0, 1, 2] did not take it" in result.stderr
    assert "Read-only file system" in result.stderr
    assert key_files(flight) == before  # nothing staged is left behind
    assert gcs(flight, "hold", "--all").returncode == 0  # the old key commands them still


def test_keys_rotate_hands_every_drone_the_new_key_and_the_old_one_is_refused(flight):
    fleet = flight.fleet.config.fleet
    old = CommandKey.from_file(fleet.command_secret_file, private=True)
    hub, kept = flight.fleet.agents[0].gossip.hub, []
    keep = hub.keep_command_key
    assert keep is not None  # the launcher's: it writes fleet.command_key_file
    hub.keep_command_key = lambda key: (kept.append(key.key_id), keep(key))
    try:
        result = gcs(flight, command="keys rotate")
    finally:
        hub.keep_command_key = keep
    assert result.returncode == 0, result.stderr
    new = CommandKey.from_file(fleet.command_secret_file, private=True)
    assert new.key_id != old.key_id
    assert result.stdout.splitlines()[-1] == f"ground-station key {old.key_id} -> {new.key_id}"
    assert sorted(key_files(flight)) == [
        "fleet.key", "gcs.key", "gcs.key.old", "gcs.pub", "gcs.pub.old",
    ]  # fmt: skip
    # the drones kept the new key where they found the old one (a restart verifies with it)
    assert set(kept) == {new.key_id}
    assert CommandKey.from_file(fleet.command_key_file, private=False).key_id == new.key_id
    assert gcs(flight, "resume", "--all").returncode == 0  # the new key commands
    old_station = gcs(
        flight,
        "hold",
        "--all",
        sets=(f"fleet.command_secret_file={fleet.command_secret_file}.old",),
    )
    assert old_station.returncode == 1 and old_station.stdout.count("wrong key") == N, old_station
    flight.fleet.observer.sign_commands_with(new)  # for any test after this one


def test_gcs_detections_follow_takes_in_and_acknowledges_a_sighting(flight, tmp_path):
    """The desk as an operator runs it: a real ``gcs detections --follow`` process over
    the router; drone 1's detector sees a fire; the desk prints it, keeps it in its file,
    and the drone's queue empties (acknowledged)."""
    store = tmp_path / "detections.sqlite"
    command = [
        sys.executable, "-m", "swarmctl.cli", "gcs", "--config", str(LIVE),
        *key_args(flight.fleet.config.fleet), "--set", f"fleet.size={N}",
        "--connect", flight.fleet.endpoint, "detections", "--store", str(store), "--follow",
        "--json", "--duration", "6",
    ]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    desk = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env, cwd=REPO)  # fmt: skip
    try:
        assert "taking detections into" in desk.stderr.readline()
        drone = flight.fleet.agents[1]
        lat, lon, _ = pymap3d.enu2geodetic(320.0, 330.0, 0.0, *flight.fleet.config.fleet.origin)
        sighting = {"kind": "fire", "confidence": 0.9, "lat": float(lat), "lon": float(lon)}

        async def see():
            return drone.reporter.submit(sighting)

        kept = flight.loop.run(see(), 5)
        assert kept is not None and kept.node == 1
        flight.wait(lambda: len(drone.reporter.outbox) == 0, 5)
        out, err = desk.communicate(timeout=30)
    finally:
        if desk.poll() is None:
            desk.kill()
            desk.wait(10)
    assert desk.returncode == 0, err
    (printed,) = [json.loads(line) for line in out.splitlines()]
    assert (printed["node"], printed["seq"], printed["kind"]) == (1, kept.seq, "fire")
    assert math.dist((printed["east_m"], printed["north_m"]), (320.0, 330.0)) < 0.01
    listed = gcs(flight, "detections", "--store", str(store))  # the file, read again
    assert listed.returncode == 0 and listed.stdout.count("\n") == 1, listed
