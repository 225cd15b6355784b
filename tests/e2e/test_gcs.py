"""``swarmctl gcs`` against a live local fleet: status, commands, and a wrong key.

Three agents fly three mock PX4 vehicles over a Zenoh router on 127.0.0.1; the ground
station commands run as real ``swarmctl gcs`` processes, as an operator would run them.
"""

from __future__ import annotations

import json
import os
import secrets
import signal
import subprocess
import sys
import time
from pathlib import Path

import msgspec
import pytest

from swarmctl.agent.phases import Phase
from swarmctl.config import load_config
from swarmctl.gossip.keys import Keys
from swarmctl.gossip.messages import Ack, Action, Command, decode, encode
from swarmctl.gossip.security import FleetKey, Signer
from tests.live import Flight, flying

pytestmark = pytest.mark.timeout(240)
REPO = Path(__file__).resolve().parents[2]
N = 3
CONFIG = load_config(REPO / "configs" / "live.yaml").with_overrides(
    {"agent.auto_takeoff": True, "agent.altitude_m": 8, "agent.layer_step_m": 2}
)


@pytest.fixture(scope="module")
def flight():
    with flying(CONFIG, N, 90) as f:
        yield f


def gcs(flight: Flight, *args: str, key_file: str | None = None) -> subprocess.CompletedProcess:
    key = key_file or flight.fleet.config.fleet.key_file
    command = [
        sys.executable, "-m", "swarmctl.cli", "gcs", "--config", str(REPO / "configs/live.yaml"),
        "--set", f"fleet.key_file={key}", "--set", f"fleet.size={N}",
        "--connect", flight.fleet.endpoint, *args,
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


def test_commands_signed_with_a_wrong_key_are_refused_and_nothing_moves(flight, tmp_path):
    agents = flight.fleet.agents
    snapshot = lambda: [  # noqa: E731
        (a.membership.channel, a.membership.is_root, a.membership.target, a.phase) for a in agents
    ]
    flight.wait(lambda: agents[0].membership.target is None, 30)  # the last relocation is done
    before = snapshot()
    # the operator's tool with a wrong key cannot even read the (signed) states
    wrong = tmp_path / "wrong.key"
    wrong.write_text(secrets.token_hex(32))
    wrong.chmod(0o600)
    result = gcs(flight, "relocate", "--channel", "0", "--to", "200,200", key_file=str(wrong))
    assert result.returncode == 1 and "no root heard" in result.stderr, result.stderr

    # and a forger who knows the ids gets signed refusals from the drones
    async def forge() -> list[Ack]:
        transport = await flight.fleet.zenoh.open()
        signer, keys = (
            Signer(FleetKey.generate(), time.time),
            Keys(CONFIG.gossip.fleet, CONFIG.gossip.cell_m),
        )
        forged = [
            Command("forged-0", 0, Action.RELOCATE, time.time(), point=(200.0, 200.0)),
            Command("forged-1", 1, Action.LAND, time.time()),
            Command("forged-2", 2, Action.SET_CHANNEL, time.time(), channel=2),
        ]
        try:
            acks = []
            for cmd in forged:
                replies = await transport.query(keys.cmd(cmd.target), signer.seal(encode(cmd)), 3.0)
                # the drones sign their answers with the fleet key; read them unverified
                acks += [decode(msgspec.msgpack.decode(r)[4]) for r in replies]
            return acks
        finally:
            await transport.close()

    acks = flight.loop.run(forge())
    assert len(acks) == 3 and not any(a.ok for a in acks), acks
    assert all(a.reason == "wrong key" for a in acks), acks
    flight.sleep(1.0)
    assert snapshot() == before
    assert sum(a.gossip.counters["refused wrong key"] for a in agents) >= 3


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_the_recorder_stops_cleanly_on_ctrl_c_or_sigterm_even_started_in_the_background(
    flight, tmp_path, sig
):
    """Started with SIGINT ignored (what a background job of a script gets), ``gcs record``
    still ends on Ctrl-C or a supervisor's SIGTERM, with its file complete."""
    out = tmp_path / "flight.jsonl"
    key = flight.fleet.config.fleet.key_file
    command = [
        sys.executable, "-m", "swarmctl.cli", "gcs", "--config", str(REPO / "configs/live.yaml"),
        "--set", f"fleet.key_file={key}", "--set", f"fleet.size={N}",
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
