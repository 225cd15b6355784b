"""The map server (swarmctl.gcs.web.server) over a real aiohttp socket on 127.0.0.1, in
front of a real GroundStation commanding the stub drones of test_station on a memory bus."""

from __future__ import annotations

import asyncio
import json
import time

import aiohttp
import pytest

from swarmctl.gcs.web.run import command_token, frame_settings, live_server, parse_listen
from swarmctl.gcs.web.server import MapServer
from swarmctl.gcs.web.sources import LiveSource
from swarmctl.gossip.messages import Action, Detection
from tests.unit.gcs.test_station import CONFIG, REFUSE, SILENT, Fleet, fleet_of, lattice

pytestmark = pytest.mark.timeout(30)


class Page:
    """One WebSocket client, as the page is: reads info, frames and replies."""

    def __init__(self, ws: aiohttp.ClientWebSocketResponse):
        self.ws, self.info, self.frames, self.replies = ws, None, [], {}
        self._next = 1

    async def pump_until(self, done, timeout: float = 5.0) -> None:
        async def loop() -> None:
            while not done():
                msg = json.loads((await self.ws.receive()).data)
                if msg["type"] == "info":
                    self.info = msg
                elif msg["type"] == "frame":
                    self.frames.append(msg)
                else:
                    self.replies[msg["id"]] = msg

        await asyncio.wait_for(loop(), timeout)

    async def ask(self, body: dict | str, timeout: float = 5.0) -> dict:
        rid = self._next
        self._next += 1
        await self.ws.send_str(body if isinstance(body, str) else json.dumps({**body, "id": rid}))
        key = 0 if isinstance(body, str) else rid
        await self.pump_until(lambda: key in self.replies, timeout)
        return self.replies.pop(key)


def serve(body, drones=None, token=None, read_only=None, origin: str | None = None):
    async def main() -> None:
        async with fleet_of(drones or lattice()) as fleet:
            server = live_server(fleet.gs, CONFIG, token, read_only)
            port = await server.start("127.0.0.1", 0)
            url = f"http://127.0.0.1:{port}"
            try:
                async with aiohttp.ClientSession() as http:
                    headers = {"Origin": origin or url}
                    async with http.ws_connect(f"{url}/ws", headers=headers) as ws:
                        page = Page(ws)
                        await page.pump_until(lambda: page.frames)
                        await body(page, fleet, server)
            finally:
                await server.close()

    asyncio.run(main())


def test_the_page_gets_info_then_frames_of_every_drone_network_and_link():
    async def body(page: Page, fleet: Fleet, server: MapServer) -> None:
        assert page.info["mode"] == "live" and page.info["read_only"] is None
        assert page.info["field"] == [0.0, 0.0, 600.0, 600.0]
        assert page.info["comm_range_m"] == 60.0 and page.info["rate_hz"] >= 5
        await fleet.publish()
        await page.pump_until(lambda: len(page.frames) >= 3)
        f = page.frames[-1]
        assert [d["id"] for d in f["drones"]] == list(range(9))
        assert all(d["status"] == "ok" for d in f["drones"])
        (net,) = f["networks"]
        assert net == {**net, "channel": 0, "root": 0, "size": 9, "connected": True}
        assert len(f["links"]) == 2 * 12  # the 3 x 3 lattice at 50 m: 12 orthogonal pairs
        assert (f["drones"][3]["x"], f["drones"][3]["y"]) == (300.0, 250.0)

    serve(body)


def test_detections_as_delivered_and_the_fleets_command_log_reach_the_page():
    async def body(page: Page, fleet: Fleet, server: MapServer) -> None:
        fleet.nodes[4].publish_detection(Detection(4, time.time(), (250.0, 300.0), (260.0, 310.0)))
        r = await page.ask({"op": "fly", "action": "hold", "channel": 0})
        assert r["ok"] is True
        await page.pump_until(lambda: page.frames[-1]["detections"]
                              and len(page.frames[-1]["log"]) >= 18)  # fmt: skip
        f = page.frames[-1]
        assert [(d["node"], d["x"], d["y"]) for d in f["detections"]] == [(4, 260.0, 310.0)]
        texts = [line["text"] for line in f["log"]]
        assert {f"-> {i}: hold" for i in range(9)} <= set(texts)
        assert {f"<- {i}: ok" for i in range(9)} <= set(texts)

    serve(body)


def test_a_drone_whose_session_ends_stays_on_the_map_as_lost_and_leaves_its_network():
    async def body(page: Page, fleet: Fleet, server: MapServer) -> None:
        await fleet.nodes[8].close()  # its liveliness token goes with its session
        del fleet.drones[8]
        await fleet.publish()
        await page.pump_until(lambda: page.frames[-1]["drones"][8]["status"] == "lost")
        f = page.frames[-1]
        assert (f["drones"][8]["x"], f["drones"][8]["y"]) == (300.0, 300.0)  # last heard
        assert f["networks"][0]["size"] == 8
        assert [d["status"] for d in f["drones"][:8]] == ["ok"] * 8

    serve(body)


def test_a_relocate_from_the_page_reaches_the_root_and_its_ack_comes_back():
    async def body(page: Page, fleet: Fleet, server: MapServer) -> None:
        r = await page.ask({"op": "relocate", "channel": 0, "x": 320.0, "y": 280.0})
        assert r["ok"] is True and r["acks"] == [[0, True, ""]]
        (cmd,) = fleet.got(0)
        assert cmd.action is Action.RELOCATE and cmd.point == (320.0, 280.0)
        f = await page.ask({"op": "fly", "action": "hold", "channel": None})
        assert f["ok"] is True and [a[0] for a in f["acks"]] == list(range(9))

    serve(body)


def test_refusals_come_back_with_their_reason_and_nothing_is_done_half():
    drones = lattice(d0={"script": {Action.RELOCATE: [REFUSE]}})

    async def body(page: Page, fleet: Fleet, server: MapServer) -> None:
        r = await page.ask({"op": "relocate", "channel": 0, "x": 320.0, "y": 280.0})
        assert r["ok"] is False and r["acks"] == [[0, False, "scripted refusal"]]
        assert r["error"] == "relocate: drones [0] refused or did not answer"
        r = await page.ask({"op": "split", "channel": 0, "x": 450.0, "y": 420.0, "count": 20})
        assert r["ok"] is False and r["error"].startswith("split refused:")
        r = await page.ask({"op": "merge", "src": 0, "dst": 5})
        assert r["ok"] is False and "channel 5" in r["error"]
        assert [c.action for c in fleet.got(0)] == [Action.RELOCATE]  # its one try: refused

    serve(body, drones)


def test_bad_requests_are_answered_and_counted_and_the_page_stays_connected():
    async def body(page: Page, fleet: Fleet, server: MapServer) -> None:
        bad = [
            "not json",
            json.dumps({"op": "launch-missiles", "id": 3}),
            json.dumps({"op": "relocate", "id": 4, "channel": "zero", "x": 1, "y": 2}),
            json.dumps({"op": "relocate", "id": 5, "channel": -1, "x": 1, "y": 2}),
            json.dumps({"op": "split", "id": 6, "channel": 0, "x": 1, "y": 2, "count": 0}),
        ]
        for text in bad:
            await page.ws.send_str(text)
        await page.pump_until(lambda: {0, 3, 4, 5, 6} <= set(page.replies))
        assert all(r["ok"] is False and r["error"].startswith("bad request")
                   for r in page.replies.values())  # fmt: skip
        page.replies.clear()
        r = await page.ask('{"op": "relocate", "channel": 0, "x": 1e999, "y": 2}')
        assert r["error"] == "bad request: Number out of range - at `$.x`"
        r = await page.ask({"op": "seek", "t": 3.0})
        assert r["error"] == "playback: this is a live map"
        assert server.counters["malformed"] == 6
        assert fleet.received == []
        r = await page.ask({"op": "relocate", "channel": 0, "x": 300.0, "y": 300.0})
        assert r["ok"] is True

    serve(body)


def test_commands_need_the_token_when_one_is_set():
    async def body(page: Page, fleet: Fleet, server: MapServer) -> None:
        assert page.info["token_required"] is True
        for token in ("", "wrong-token-wrong-token"):
            r = await page.ask({"op": "fly", "action": "land", "token": token})
            assert r == {**r, "ok": False, "error": "refused: wrong or missing token"}
        assert fleet.received == [] and server.counters["bad token"] == 2
        r = await page.ask({"op": "fly", "action": "land", "token": "right-token-right-token"})
        assert r["ok"] is True

    serve(body, token="right-token-right-token")


def test_a_token_the_server_cannot_compare_is_refused_and_the_page_stays():
    async def body(page: Page, fleet: Fleet, server: MapServer) -> None:
        r = await page.ask({"op": "fly", "action": "land", "token": "ünïcödé-tökén-ünïcödé"})
        assert r["error"] == "refused: wrong or missing token"
        r = await page.ask({"op": "fly", "action": "hold", "token": "right-token-right-token"})
        assert r["ok"] is True

    serve(body, token="right-token-right-token")


def test_one_fleet_command_at_a_time():
    drones = lattice(d0={"script": {Action.RELOCATE: [SILENT, SILENT]}})

    async def body(page: Page, fleet: Fleet, server: MapServer) -> None:
        await page.ws.send_str(json.dumps({"op": "relocate", "id": 1, "channel": 0, "x": 1.0,
                                           "y": 2.0}))  # fmt: skip
        r = await page.ask({"op": "fly", "action": "land"})
        assert r["error"].startswith("refused: busy, another command from the map")
        await page.pump_until(lambda: 1 in page.replies)  # the silent root: no answer, twice
        assert page.replies[1]["ok"] is False and page.replies[1]["acks"][0][0] == 0
        r = await page.ask({"op": "fly", "action": "land"})
        assert r["ok"] is True

    serve(body, drones)


def test_a_page_that_floods_the_server_is_dropped():
    async def body(page: Page, fleet: Fleet, server: MapServer) -> None:
        for _ in range(40):
            await page.ws.send_str('{"op": "seek", "t": 1}')
        ends = (aiohttp.WSMsgType.CLOSE, aiohttp.WSMsgType.CLOSED, aiohttp.WSMsgType.CLOSING)

        async def until_closed() -> bool:
            while (await page.ws.receive()).type not in ends:
                continue  # replies and frames sent before the server dropped it
            return True

        assert await asyncio.wait_for(until_closed(), 5)
        assert server.counters["flooding page dropped"] == 1

    serve(body)


def test_a_read_only_map_refuses_every_command():
    async def body(page: Page, fleet: Fleet, server: MapServer) -> None:
        assert page.info["read_only"] == "no fleet key"
        r = await page.ask({"op": "fly", "action": "rtl"})
        assert r["error"] == "refused: read-only (no fleet key)"
        assert fleet.received == []

    serve(body, read_only="no fleet key")


def test_a_websocket_from_another_sites_page_is_refused():
    async def main() -> None:
        async with fleet_of(lattice()) as fleet:
            server = MapServer(LiveSource(fleet.gs, frame_settings(CONFIG)), {}, rate_hz=10)
            port = await server.start("127.0.0.1", 0)
            try:
                async with aiohttp.ClientSession() as http:
                    with pytest.raises(aiohttp.WSServerHandshakeError) as err:
                        await http.ws_connect(
                            f"http://127.0.0.1:{port}/ws", headers={"Origin": "http://evil.example"}
                        )
                    assert err.value.status == 403
                    # a DNS name rebound to 127.0.0.1: Origin and Host agree, both foreign
                    rebound = {"Host": f"evil.example:{port}", "Origin": f"http://evil.example:{port}"}
                    with pytest.raises(aiohttp.WSServerHandshakeError) as err:
                        await http.ws_connect(f"http://127.0.0.1:{port}/ws", headers=rebound)
                    assert err.value.status == 403
                    async with http.get(f"http://127.0.0.1:{port}/", headers=rebound) as page:
                        assert page.status == 403
                    for name in ("localhost", "127.0.0.1"):
                        here = {"Host": f"{name}:{port}", "Origin": f"http://{name}:{port}"}
                        ws_url = f"http://127.0.0.1:{port}/ws"
                        async with http.ws_connect(ws_url, headers=here) as ws:
                            assert json.loads((await ws.receive()).data)["type"] == "info"
                    async with http.get(f"http://127.0.0.1:{port}/") as page:
                        assert page.status == 200 and "swarmctl map" in await page.text()
                        assert "default-src 'self'" in page.headers["Content-Security-Policy"]
            finally:
                await server.close()
            assert server.counters["cross-origin"] == 1 and server.counters["bad host"] == 2

    asyncio.run(main())


def test_listen_addresses_and_tokens():
    assert parse_listen("127.0.0.1:8080").loopback
    assert parse_listen("[::1]:0").loopback and parse_listen("[::1]:0").url(5) == "http://[::1]:5/"
    assert not parse_listen("0.0.0.0:8080").loopback
    for bad in ("8080", "host:", ":80", "h:99999", "h:x"):
        with pytest.raises(ValueError, match="--listen"):
            parse_listen(bad)
    fresh = command_token(CONFIG)  # on loopback too: any local process could command else
    assert fresh is not None and len(fresh) >= 16 and fresh != command_token(CONFIG)
    assert command_token(CONFIG, no_token=True) is None  # asked for: --no-token
    url = parse_listen("127.0.0.1:0").url(8080, fresh)
    assert url == f"http://127.0.0.1:8080/#token={fresh}"  # a fragment: never sent
