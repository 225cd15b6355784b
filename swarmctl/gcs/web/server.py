"""``swarmctl gcs web``: the live map, an aiohttp server beside the ground station it drives.

The page (``static/``, no asset from the internet) opens one WebSocket: the server sends
an ``info`` message, then a ``frame`` every 1 / ``web.rate_hz`` s; the page sends requests
(``{"op": "relocate", "id": 7, "channel": 0, "x": .., "y": .., "token": ..}``) and gets
one ``reply`` each. Fleet commands go through the same ``GroundStation`` as the CLI
(signed, with Acks) and are refused, with the reason, when the server is read-only or the
token is wrong. A WebSocket from another site's page is refused (its Origin is not this
server), so a page elsewhere in the operator's browser cannot command the fleet.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import ipaddress
import logging
import math
import time
from collections import Counter, deque
from collections.abc import Awaitable
from pathlib import Path
from typing import Annotated, Literal
from urllib.parse import urlsplit

import msgspec
from aiohttp import WSMsgType, web

from swarmctl.gcs.station import CommandFailed, GroundStation, Outcome
from swarmctl.gcs.web.sources import LiveSource, Playback, ReplaySource
from swarmctl.gossip.messages import Action

STATIC = Path(__file__).parent / "static"
SEND_TIMEOUT_S = 5.0  # a page that takes no frame for this long is dropped
MAX_REQUEST_BYTES = 16 * 1024
MAX_MESSAGES_PER_S = 30  # a page sending more is dropped
_log = logging.getLogger(__name__)
Channel = Annotated[int, msgspec.Meta(ge=0)]


class _Request(msgspec.Struct, tag_field="op", forbid_unknown_fields=True, kw_only=True):
    id: int = 0
    token: str = ""


class Relocate(_Request, tag="relocate"):
    channel: Channel
    x: float
    y: float


class Split(_Request, tag="split"):
    channel: Channel
    x: float
    y: float
    count: Annotated[int, msgspec.Meta(ge=1)]


class Merge(_Request, tag="merge"):
    src: Channel
    dst: Channel


class Fly(_Request, tag="fly"):
    action: Literal["takeoff", "hold", "resume", "land", "rtl"]
    channel: Channel | None = None  # None: every drone


class Play(_Request, tag="play"):
    """Replays: play on from here (from the start once at the end)."""


class Pause(_Request, tag="pause"):
    """Replays: hold the picture where it is."""


class Seek(_Request, tag="seek"):
    t: float


class Speed(_Request, tag="speed"):
    value: float


Request = Relocate | Split | Merge | Fly | Play | Pause | Seek | Speed
FleetRequest = (Relocate, Split, Merge, Fly)
_decode_request = msgspec.json.Decoder(Request).decode


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name: it may resolve to anything


class ListenError(OSError):
    """The map cannot listen where it was asked (in use, not an address of this host)."""

    @classmethod
    def of(cls, host: str, port: int, err: OSError) -> ListenError:
        return cls(f"cannot listen on {host}:{port}: {err.strerror or err}")


def outcome_reply(out: Outcome) -> dict[str, object]:
    reply: dict[str, object] = {
        "ok": out.ok, "what": out.what, "detail": out.detail,
        "acks": [[n, a.ok, a.reason] for n, a in sorted(out.acks.items())],
    }  # fmt: skip
    if not out.ok:
        reply["error"] = f"{out.what}: drones {out.failed()} refused or did not answer"
    return reply


class MapServer:
    """Serves the page and pushes frames of ``source`` to every page that opens it."""

    def __init__(
        self,
        source: LiveSource | ReplaySource,
        info: dict[str, object],
        *,
        rate_hz: float,
        token: str | None = None,
        read_only: str | None = None,  # why commands are refused (None: they are taken)
    ):
        self.source, self.rate_hz, self.token = source, rate_hz, token
        self.read_only = read_only if source.mode == "live" else "a replay"
        self.info = {
            "type": "info", "mode": source.mode, "rate_hz": rate_hz,
            "read_only": self.read_only, "token_required": token is not None, **info,
        }  # fmt: skip
        self.counters: Counter[str] = Counter()
        self._commands: set[asyncio.Task] = set()
        self._frame_cache: tuple[float, str] = (-math.inf, "")
        self._runner: web.AppRunner | None = None
        self._hosts: frozenset[str] | None = None  # Host headers served (None: any)

    # --- serving -------------------------------------------------------------------------
    def app(self) -> web.Application:
        app = web.Application(middlewares=[self._host_check])
        app.on_response_prepare.append(_headers(self.info.get("tile_url")))
        app.router.add_get("/", self._index)
        app.router.add_get("/ws", self._websocket)
        app.router.add_static("/static", STATIC)
        return app

    async def start(self, host: str, port: int) -> int:
        """Listen on ``host:port`` (0: a free port); returns the port."""
        self._runner = web.AppRunner(
            self.app(), access_log=None, handle_signals=False, shutdown_timeout=2.0
        )
        await self._runner.setup()
        site = web.TCPSite(self._runner, host, port)
        try:
            await site.start()
        except OSError as err:
            await self._runner.cleanup()
            raise ListenError.of(host, port, err) from None
        sockets = site._server.sockets if site._server else ()  # type: ignore[union-attr]
        port = int(sockets[0].getsockname()[1]) if sockets else port
        if is_loopback(host):  # only this machine's names: a rebound DNS name is refused
            names = {"localhost", "127.0.0.1", "[::1]", f"[{host}]" if ":" in host else host}
            self._hosts = frozenset(f"{name}:{port}" for name in names)
        return port

    @web.middleware
    async def _host_check(self, request: web.Request, handler):
        """On loopback, a request must name this machine: a page of another site whose
        DNS name was rebound to 127.0.0.1 sends its own name (and would pass the Origin
        check, being then same-origin)."""
        if self._hosts is not None and request.host not in self._hosts:
            self.counters["bad host"] += 1
            raise web.HTTPForbidden(text=f"Host {request.host!r} is not served here")
        return await handler(request)

    async def close(self) -> None:
        """Stop serving; commands still in flight finish (a split must not stop halfway)."""
        if self._commands:
            await asyncio.wait(self._commands, timeout=30)
        if self._runner is not None:
            await asyncio.wait_for(self._runner.cleanup(), 10)

    async def _index(self, request: web.Request) -> web.FileResponse:
        return web.FileResponse(STATIC / "index.html")

    # --- one page ------------------------------------------------------------------------
    async def _websocket(self, request: web.Request) -> web.WebSocketResponse:
        origin = request.headers.get("Origin")
        if origin is not None and urlsplit(origin).netloc != request.host:
            self.counters["cross-origin"] += 1
            raise web.HTTPForbidden(text="WebSocket from another site's page refused")
        ws = web.WebSocketResponse(heartbeat=10.0, max_msg_size=MAX_REQUEST_BYTES)
        await ws.prepare(request)
        playback = Playback(self.source.duration) if isinstance(self.source, ReplaySource) else None
        page = _Page(ws, request, playback)
        page.send(self.info)  # before any frame: the page draws nothing without it
        pusher = asyncio.create_task(self._push(page))
        try:
            async for msg in ws:
                if not page.count_message():
                    self.counters["flooding page dropped"] += 1
                    await page.drop()
                    break
                if msg.type is WSMsgType.TEXT:
                    self._take(page, msg.data)
                else:
                    self.counters["malformed"] += 1
        finally:
            pusher.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await pusher
        return ws

    async def _push(self, page: _Page) -> None:
        """The page's one writer: replies as they come, a frame every period. A page that
        takes nothing for SEND_TIMEOUT_S is dropped (its socket aborted, not drained)."""
        period, loop = 1.0 / self.rate_hz, asyncio.get_running_loop()
        next_frame = loop.time()
        try:
            while not page.ws.closed:
                page.wake.clear()
                while page.outbox:
                    await asyncio.wait_for(page.ws.send_str(page.outbox.popleft()), SEND_TIMEOUT_S)
                wait = next_frame - loop.time()
                if wait <= 0:
                    frame = self._frame(page.playback)
                    await asyncio.wait_for(page.ws.send_str(frame), SEND_TIMEOUT_S)
                    next_frame = max(next_frame + period, loop.time())
                    continue
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(page.wake.wait(), wait)
        except (TimeoutError, ConnectionError):
            self.counters["slow page dropped"] += 1
            await page.drop()
        except Exception:  # a frame that cannot be built: say so, do not freeze the page
            _log.exception("map frame failed; page dropped")
            self.counters["frame failed"] += 1
            await page.drop(code=1011)

    def _frame(self, playback: Playback | None) -> str:
        if playback is None:  # live: one frame per period, whoever is watching
            now = time.monotonic()
            if now - self._frame_cache[0] >= 0.5 / self.rate_hz:
                frame = self.source.frame()  # type: ignore[union-attr]
                self._frame_cache = (now, msgspec.json.encode(frame).decode())
            return self._frame_cache[1]
        source: ReplaySource = self.source  # type: ignore[assignment]
        frame = source.frame_at(source.start + playback.position)
        frame["replay"] = playback.state()
        return msgspec.json.encode(frame).decode()

    def _take(self, page: _Page, data: str) -> None:
        try:
            req = _decode_request(data)
        except (msgspec.DecodeError, msgspec.ValidationError) as err:
            self.counters["malformed"] += 1
            page.reply(_request_id(data), {"ok": False, "error": f"bad request: {err}"})
            return
        try:
            reply = self._answer_now(page, req)
        except Exception as err:  # whatever it was, the page gets an answer and stays
            _log.exception("map request %r failed", req)
            reply = {"ok": False, "error": f"server error: {err}"}
        if reply is not None:
            page.reply(req.id, reply)

    def _answer_now(self, page: _Page, req: _Request) -> dict[str, object] | None:
        """The reply to ``req`` if it has one at once; None: a fleet command was started
        (its reply follows when the drones have answered)."""
        if isinstance(req, FleetRequest):
            refused = self._refusal(req)
            if refused is not None:
                return {"ok": False, "error": refused}
            task = asyncio.create_task(self._command(page, req))
            self._commands.add(task)
            task.add_done_callback(self._commands.discard)
            return None
        if page.playback is None:
            return {"ok": False, "error": "playback: this is a live map"}
        try:
            _playback(page.playback, req)
        except ValueError as err:
            return {"ok": False, "error": str(err)}
        return {"ok": True, "replay": page.playback.state()}

    def _refusal(self, req: _Request) -> str | None:
        if self.read_only is not None:
            return f"refused: read-only ({self.read_only})"
        if self.token is not None and not hmac.compare_digest(
            req.token.encode(), self.token.encode()
        ):
            self.counters["bad token"] += 1
            return "refused: wrong or missing token"
        if self._commands:  # one at a time: the ground station's operations do not interleave
            return "refused: busy, another command from the map is still being carried out"
        return None

    async def _command(self, page: _Page, req: _Request) -> None:
        station: GroundStation = self.source.station  # type: ignore[union-attr]
        try:
            reply = outcome_reply(await _run(station, req))
        except CommandFailed as err:
            reply = {"ok": False, "error": str(err)}
        except Exception as err:  # a page must get its answer whatever went wrong
            _log.exception("map command %r failed", req)
            reply = {"ok": False, "error": f"ground station error: {err}"}
        page.reply(req.id, reply)


class _Page:
    """One open page: its socket, its replay clock, and the replies waiting to be sent."""

    def __init__(self, ws: web.WebSocketResponse, request: web.Request, playback: Playback | None):
        self.ws, self.request, self.playback = ws, request, playback
        self.outbox: deque[str] = deque()
        self.wake = asyncio.Event()
        self._heard: deque[float] = deque()

    def send(self, message: dict[str, object]) -> None:
        if not self.ws.closed:
            self.outbox.append(msgspec.json.encode(message).decode())
            self.wake.set()

    def reply(self, req_id: int, reply: dict[str, object]) -> None:
        self.send({"type": "reply", "id": req_id, **reply})

    def count_message(self) -> bool:
        """Note one message from the page; False once it sends more than
        MAX_MESSAGES_PER_S (a page's operator sends a few)."""
        now = time.monotonic()
        self._heard.append(now)
        while self._heard and self._heard[0] < now - 1.0:
            self._heard.popleft()
        return len(self._heard) <= MAX_MESSAGES_PER_S

    async def drop(self, code: int = 1008) -> None:
        """Close without waiting on a page that reads nothing: the socket is aborted."""
        with contextlib.suppress(Exception):
            await asyncio.wait_for(self.ws.close(code=code), 1.0)
        if self.request.transport is not None:
            self.request.transport.abort()


def _run(station: GroundStation, req: _Request) -> Awaitable[Outcome]:
    match req:
        case Relocate(channel=c, x=x, y=y):
            return station.relocate(c, (x, y))
        case Split(channel=c, x=x, y=y, count=n):
            return station.split(c, (x, y), n)
        case Merge(src=a, dst=b):
            return station.merge(a, b)
        case Fly(action=action, channel=c):
            return station.broadcast(Action(action), c)
    raise TypeError(f"not a fleet request: {req!r}")


def _playback(playback: Playback, req: _Request) -> None:
    match req:
        case Play():
            playback.play()
        case Pause():
            playback.pause()
        case Seek(t=t):
            if not math.isfinite(t):
                raise ValueError("seek: t must be a finite number")
            playback.seek(t)
        case Speed(value=v):
            playback.set_speed(v)


def _request_id(data: str) -> int:
    """The id of a request that did not decode, if it has one (so the page can match the
    error to what it sent)."""
    with contextlib.suppress(Exception):
        value = msgspec.json.decode(data)
        if isinstance(value, dict) and isinstance(value.get("id"), int):
            return int(value["id"])
    return 0


def _headers(tile_url: object):
    """No caching of the page (a new version is seen at once) and a content policy that
    lets it reach only this server (and the tile server, when one is configured)."""
    img = "'self' data:"
    if isinstance(tile_url, str):
        parts = urlsplit(tile_url.replace("{", "").replace("}", ""))
        img += f" {parts.scheme}://{parts.netloc}"
    policy = f"default-src 'self'; img-src {img}; connect-src 'self'; frame-ancestors 'none'"

    async def on_prepare(request: web.Request, response: web.StreamResponse) -> None:
        response.headers.setdefault("Content-Security-Policy", policy)
        response.headers.setdefault("Cache-Control", "no-store")
        response.headers.setdefault("X-Content-Type-Options", "nosniff")

    return on_prepare
