"""The live map in a real browser (Playwright driving Chromium), served by a real
``swarmctl gcs web`` process on 127.0.0.1: a live mock fleet (four agents over a Zenoh
router on loopback) and recordings played back."""

from __future__ import annotations

import http.server
import io
import json
import math
import os
import re
import subprocess
import sys
import threading

import pytest
from PIL import Image

from swarmctl.agent.phases import Phase
from swarmctl.config import load_config
from swarmctl.gossip.messages import Detection, NodeState, Role
from swarmctl.recording.format import Recorder
from tests.browser import REPO, chromium, click_world, drone_table, map_server, open_map, until
from tests.keys import key_args
from tests.live import Flight, flying

pytestmark = pytest.mark.timeout(300)
N = 4
CONFIG = load_config(REPO / "configs" / "live.yaml").with_overrides(
    {"agent.auto_takeoff": True, "agent.altitude_m": 8, "agent.layer_step_m": 2}
)


@pytest.fixture(scope="module")
def browser():
    with chromium() as b:
        yield b


# --- replay --------------------------------------------------------------------------------


def write_recording(path, drones: int = 6, seconds: int = 60) -> None:
    """Drone i flies east at 1 m/s from (100 + 40 i, 200): at t seconds it is at x + t.
    One detection is delivered at 30 s."""
    with Recorder.open(
        path, fleet="t", field=(0, 0, 600, 600), sensing_range_m=30, comm_range_m=60,
        dt_s=1.0, started=5000.0,
    ) as rec:  # fmt: skip
        for k in range(seconds + 1):
            t = 5000.0 + k
            for i in range(drones):
                pos = (100.0 + 40.0 * i + k, 200.0)
                role = Role.ROOT if i == 0 else Role.MONITOR
                state = NodeState(i, 0, role, t, k, pos, pos, (1.0, 0.0), 8.0, 0.9, 0.75,
                                  "offboard", phase="monitoring")  # fmt: skip
                rec.write(state, t)
            if k == 30:
                rec.write(Detection(2, t, (210.0, 200.0), (215.0, 190.0)), t)


def test_a_replay_seeks_to_a_time_and_shows_the_recorded_positions(browser, tmp_path):
    path = tmp_path / "flight.jsonl"
    write_recording(path)
    with map_server("web", "--replay", str(path)) as url:
        page = open_map(browser, url)
        assert page.inner_text("#readonly") == "read-only: a replay"
        page.click("#play")  # pause
        until(page, "!window.swarmMap.frame().replay.playing")
        page.fill("#seek-to", "30")
        page.click("#seek-go")
        until(page, "window.swarmMap.frame().replay.t === 30")
        until(page, "document.querySelector('#replay-time').textContent.startsWith('30.0')")
        table = drone_table(page)
        assert sorted(table) == list(range(6))
        for i, row in table.items():
            assert (float(row["x"]), float(row["y"])) == (130.0 + 40.0 * i, 200.0), row
        frame = page.evaluate("window.swarmMap.frame()")
        assert [(d["node"], d["x"], d["y"]) for d in frame["detections"]] == [(2, 215.0, 190.0)]
        (net,) = frame["networks"]
        assert (net["root"], net["size"], net["connected"]) == (0, 6, True)
        # what is drawn is where the drone is: a click on drone 3's spot selects drone 3
        click_world(page, 130.0 + 40.0 * 3, 200.0)
        until(page, "document.querySelector('#selected').dataset.id === '3'")
        assert "position (250.0, 200.0) m" in page.inner_text("#selected")
        # back to 10 s, then play at 10x: time runs on from there
        page.fill("#seek-to", "10")
        page.click("#seek-go")
        until(page, "window.swarmMap.frame().replay.t === 10")
        assert float(drone_table(page)[0]["x"]) == 110.0
        page.select_option("#speed", "10")
        page.click("#play")
        until(page, "window.swarmMap.frame().replay.t > 25", timeout=10_000)
        assert page.evaluate("window.swarmMap.frame().replay.speed") == 10
        assert page.errors == []


@pytest.fixture
def tile_server():
    """Map tiles on 127.0.0.1: every tile one magenta square; the paths asked for kept."""
    picture = io.BytesIO()
    Image.new("RGB", (256, 256), (200, 30, 200)).save(picture, format="PNG")
    asked: list[str] = []

    class Tiles(http.server.BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            asked.append(self.path)
            self.send_response(200)
            self.send_header("Content-Type", "image/png")
            self.end_headers()
            self.wfile.write(picture.getvalue())

        def log_message(self, *args) -> None:
            """Quiet: the test reads ``asked``, not a log."""

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Tiles)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}", asked
    finally:
        server.shutdown()
        server.server_close()
        thread.join(10)


def test_configured_map_tiles_are_drawn_under_the_swarm(browser, tmp_path, tile_server):
    base, asked = tile_server
    path = tmp_path / "flight.jsonl"
    write_recording(path)
    tiles = ["--set", f"web.tile_url={base}/{{z}}/{{x}}/{{y}}.png",
             "--set", "web.tile_attribution=test tiles"]  # fmt: skip
    with map_server(*tiles, "web", "--replay", str(path)) as url:
        page = open_map(browser, url)
        attribution = "document.getElementById('attribution').textContent"
        until(page, f"{attribution} === 'test tiles'")
        page.wait_for_timeout(1500)  # the tiles load, then are drawn on the next frame
        assert asked and all(re.fullmatch(r"/1[4-8]/\d+/\d+\.png", p) for p in asked), asked
        # an empty corner of the field (no drone there) shows the tile's colour
        x, y = page.evaluate("window.swarmMap.toScreen(550, 550)")
        corner = page.screenshot(clip={"x": x, "y": y, "width": 4, "height": 4})
        shot = Image.open(io.BytesIO(corner))
        assert shot.convert("RGB").getpixel((2, 2)) == (200, 30, 200)


def test_a_simulator_run_replays_in_the_same_page(browser, tmp_path):
    path = tmp_path / "run.jsonl"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    sim = subprocess.run(
        [sys.executable, "-m", "swarmctl.cli", "simulate", "--seeds", "1", "--set", "uav.count=12",
         "--set", "sim.duration_s=60", "--record", str(path), "--json"],
        capture_output=True, text=True, timeout=240, env=env, cwd=REPO,
    )  # fmt: skip
    assert sim.returncode == 0, sim.stderr[-3000:]
    from swarmctl.recording.format import read_recording

    expected = {m.id: m.pos for t, m in read_recording(path).lines
                if isinstance(m, NodeState) and t == 40.0}  # fmt: skip
    paper = str(REPO / "configs" / "paper.yaml")  # the run's own config: no fleet section
    with map_server("web", "--replay", str(path), "--config", paper) as url:
        page = open_map(browser, url)
        assert page.inner_text("#title").startswith("replay of run.jsonl")
        page.click("#play")
        until(page, "!window.swarmMap.frame().replay.playing")
        page.fill("#seek-to", "40")
        page.click("#seek-go")
        until(page, "window.swarmMap.frame().replay.t === 40")
        table = drone_table(page)
        assert sorted(table) == sorted(expected) == list(range(12))
        for i, (x, y) in expected.items():
            assert float(table[i]["x"]) == pytest.approx(x, abs=0.051)
            assert float(table[i]["y"]) == pytest.approx(y, abs=0.051)
        assert page.errors == []


# --- a live fleet --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def flight():
    with flying(CONFIG, N, 90) as f:
        yield f


def gcs_args(flight: Flight) -> list[str]:
    return [
        "--config", str(REPO / "configs/live.yaml"),
        *key_args(flight.fleet.config.fleet),
        "--set", f"fleet.size={N}", "--connect", flight.fleet.endpoint,
    ]  # fmt: skip


def gcs_status(flight: Flight) -> dict:
    command = [sys.executable, "-m", "swarmctl.cli", "gcs", *gcs_args(flight), "status", "--json"]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    result = subprocess.run(command, capture_output=True, text=True, timeout=60, env=env, cwd=REPO)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)


def confirm(page, expected_text: str, what: str) -> str:
    """Confirm the dialog (it must say ``expected_text``); the reply it brings, which must
    be for ``what``."""
    until(page, "!document.getElementById('confirm').hidden")
    assert expected_text in page.inner_text("#confirm-text")
    answered = "document.querySelectorAll('#replies li:not(.waiting)').length"
    before = page.evaluate(f"() => {answered}")
    page.click("#confirm-yes")
    until(page, f"{answered} > {before}", timeout=30_000)
    text = page.inner_text("#replies li:not(.waiting)")  # the newest comes first
    assert text.startswith(f"{what}: "), text
    return text


def test_the_live_map_shows_every_drone_and_network_where_gcs_status_does(browser, flight):
    with map_server(*gcs_args(flight), "web") as url:
        page = open_map(browser, url)
        until(page, f"window.swarmMap.frame().drones.length === {N}")
        # hold everyone from the page, so that the positions hold still to compare
        page.select_option("#fly-scope", "all")
        page.click("button.fly[data-action=hold]")
        text = confirm(page, "HOLD: every drone?", "hold all")
        assert text.startswith("hold all: ok"), text
        assert all(f"drone {i}: ok" in text for i in range(N)), text
        flight.wait(lambda: all(a.phase is Phase.HOLDING for a in flight.fleet.agents), 30)
        until(page,
            "window.swarmMap.frame().drones.every(d => d.phase === 'holding' && "
            "Math.hypot(d.vx, d.vy) < 0.3)", timeout=30_000,
        )  # fmt: skip
        status = gcs_status(flight)
        frame = page.evaluate("window.swarmMap.frame()")
        table = drone_table(page)
        assert [d["id"] for d in frame["drones"]] == [d["id"] for d in status["drones"]]
        for shown, seen in zip(frame["drones"], status["drones"], strict=True):
            assert (shown["ch"], shown["role"], shown["phase"]) == (
                seen["channel"], seen["role"], seen["phase"],
            )  # fmt: skip
            assert math.dist((shown["x"], shown["y"]), (seen["x"], seen["y"])) < 1.5
            row = table[shown["id"]]
            assert math.dist((float(row["x"]), float(row["y"])), (seen["x"], seen["y"])) < 1.5
        (net,) = status["networks"]
        (shown_net,) = frame["networks"]
        assert (shown_net["channel"], shown_net["root"], shown_net["connected"]) == (
            net["channel"], net["root"], net["connected"],
        )  # fmt: skip
        assert shown_net["size"] == len(net["members"]) == N
        assert page.inner_text("#networks tbody").split() == [
            str(net["channel"]), str(net["root"]), str(N), "yes"
        ]
        page.click("button.fly[data-action=resume]")
        assert confirm(page, "RESUME: every drone?", "resume all").startswith("resume all: ok")
        flight.wait(lambda: all(a.phase is Phase.MONITORING for a in flight.fleet.agents), 30)
        assert page.errors == []


def test_a_relocate_clicked_on_the_map_moves_the_network_and_a_refusal_shows_why(
    browser, flight
):
    with map_server(*gcs_args(flight), "web") as url:
        page = open_map(browser, url)
        until(page, f"window.swarmMap.frame().drones.length === {N}")
        root = next(d for d in page.evaluate("window.swarmMap.frame()")["drones"] if d["id"] == 0)
        target = (root["cx"] + 10.0, root["cy"] - 6.0)
        page.click("#relocate")
        click_world(page, *target)
        text = confirm(page, "Relocate network 0 to (", "relocate 0")
        assert text.startswith("relocate 0: ok"), text
        shown = page.inner_text("#confirm-text")
        x, y = (float(v) for v in shown.split("(")[1].split(")")[0].split(","))
        assert math.dist((x, y), target) <= 1.5  # the click is where the target was drawn
        agent = flight.fleet.agents[0]
        flight.wait(lambda: math.dist(agent.centre, target) < 2.0, 60)
        until(page,
            "(() => { const d = window.swarmMap.frame().drones.find(d => d.id === 0);"
            f" return Math.hypot(d.cx - {target[0]}, d.cy - {target[1]}) < 2.5; }})()",
            timeout=20_000,
        )
        # the geofence: a relocation beyond it is refused by the drone, with its reason
        box = CONFIG.field_box()
        page.click("#relocate")
        click_world(page, box.x_max + 40.0, (box.y_min + box.y_max) / 2)
        text = confirm(page, "Relocate network 0", "relocate 0")
        assert text.startswith("relocate 0: REFUSED"), text
        assert "drone 0: REFUSED" in text and "outside the geofence" in text
        # a split the network cannot give: refused before anything is sent
        page.fill("#split-count", str(N + 5))
        page.click("#split")
        click_world(page, target[0], target[1] + 100.0)
        text = confirm(page, f"Split {N + 5} drones off network 0", "split 0")
        assert text.startswith("split 0: REFUSED split refused:"), text
        assert [n["channel"] for n in page.evaluate("window.swarmMap.frame()")["networks"]] == [0]
        assert page.errors == []


def test_a_read_only_live_map_shows_the_fleet_and_offers_no_command(browser, flight):
    with map_server(*gcs_args(flight), "web", "--read-only") as url:
        page = open_map(browser, url)
        until(page, f"window.swarmMap.frame().drones.length === {N}")
        assert page.inner_text("#readonly") == "read-only: --read-only"
        assert not page.is_visible("#command-controls") and not page.is_visible("#relocate")
        result = page.evaluate(
            "new Promise(r => { const ws = new WebSocket(`ws://${location.host}/ws`);"
            " ws.onmessage = (e) => { const m = JSON.parse(e.data);"
            " if (m.type === 'info') ws.send(JSON.stringify({op: 'fly', action: 'land', id: 9}));"
            " if (m.type === 'reply') { ws.close(); r(m); } }; })"
        )
        assert result["ok"] is False and result["error"] == "refused: read-only (--read-only)"
        assert all(a.phase is Phase.MONITORING for a in flight.fleet.agents)


def test_with_a_token_configured_the_page_commands_only_with_it(browser, flight, tmp_path):
    token = tmp_path / "map.token"
    token.write_text("a-token-of-this-flight-only\n")
    with map_server(*gcs_args(flight), "--set", f"web.token_file={token}", "web") as url:
        page = open_map(browser, url)
        until(page, f"window.swarmMap.frame().drones.length === {N}")
        assert page.is_visible("#token")  # the page asks for it
        page.select_option("#fly-scope", "net")
        page.click("button.fly[data-action=resume]")
        text = confirm(page, "RESUME: every drone of network 0?", "resume 0")
        assert text == "resume 0: REFUSED refused: wrong or missing token", text
        page.fill("#token", "a-token-of-this-flight-only")
        page.click("button.fly[data-action=resume]")
        text = confirm(page, "RESUME: every drone of network 0?", "resume 0")
        assert text.startswith("resume 0: ok"), text
        assert page.errors == []


def test_on_loopback_too_a_command_needs_the_token_the_printed_address_carries(browser, flight):
    with map_server(*gcs_args(flight), "web") as url:
        address, _, fragment = url.partition("#")
        assert fragment.startswith("token=") and len(fragment) > 20, url
        page = open_map(browser, address)  # the page without its token: asked for it
        until(page, f"window.swarmMap.frame().drones.length === {N}")
        assert page.is_visible("#token") and page.input_value("#token") == ""
        page.select_option("#fly-scope", "net")
        page.click("button.fly[data-action=resume]")
        text = confirm(page, "RESUME: every drone of network 0?", "resume 0")
        assert text == "resume 0: REFUSED refused: wrong or missing token", text
        page = open_map(browser, url)  # as printed: the token comes with it, off the bar
        until(page, f"window.swarmMap.frame().drones.length === {N}")
        assert page.input_value("#token") == fragment.removeprefix("token=")
        assert "#" not in page.url
        page.select_option("#fly-scope", "net")
        page.click("button.fly[data-action=resume]")
        assert confirm(page, "RESUME: every drone of network 0?", "resume 0").startswith(
            "resume 0: ok"
        )
        assert page.errors == []
