"""``swarmctl router``: a Zenoh router in this process, for ground stations and laptops.

Drones in client mode (configs/zenoh/client.json5) connect to it; it forwards their
gossip and the GCS's commands. Safe by default: without ``--listen`` or listen endpoints
in the file it listens on loopback only, and multicast scouting is off unless the file
turns it on, so nothing is exposed to the radio network by accident (docs/zenoh.md).

With ``--connect`` it also meshes with other routers: a fleet whose drones use different
routers is then one fleet, and a router that is down is retried in the background, so
routers can start in any order and a restarted one rejoins the mesh on its own.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import re
import signal
from collections.abc import Callable, Sequence
from pathlib import Path

import zenoh

from swarmctl.gossip.zenoh_transport import zenoh_config

DEFAULT_LISTEN = ("tcp/127.0.0.1:7447",)  # loopback: expose it with --listen or a file
# How often a lost router is retried, by a router of the mesh or by a drone's client
# session (zenoh backs off to 4 s): a router that is back is used within about a second.
RECONNECT = {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}
_HOST_PORT = frozenset({"tcp", "udp", "tls", "quic", "ws"})  # protocols addressed host:port
OPEN_TIMEOUT_S = 30.0
CLOSE_TIMEOUT_S = 10.0

_RUST_AT = re.compile(r"\s+at\s+\S+\.rs:\d+\.?")  # " at /root/.cargo/.../file.rs:123."
_JSON_MSG = re.compile(r'msg: "((?:[^"\\]|\\.)*)"')
_PEST = re.compile(r"-->\s*(\d+):(\d+).*?=\s*(.+)$", re.S)  # json5 syntax error report


class RouterError(Exception):
    """A problem with what the user asked for (file, endpoint, port): one line."""


def clean_error(err: BaseException) -> str:
    """Zenoh's error text as one readable line: no Rust source locations, no debug dumps."""
    text = str(err)
    if m := _PEST.search(text):
        text = f"line {m[1]}, column {m[2]}: {m[3]}"
    elif m := _JSON_MSG.search(text):
        text = m[1].replace('\\"', '"')
    text = _RUST_AT.sub("", text)
    return " ".join(text.split()).rstrip(".") or type(err).__name__


def _get(config: zenoh.Config, key: str) -> object:
    return json.loads(config.get_json(key))


def _check_endpoint(endpoint: str, option: str = "--listen") -> None:
    key = "listen/endpoints" if option == "--listen" else "connect/endpoints"
    try:
        zenoh.Config().insert_json5(key, json.dumps([endpoint]))
    except zenoh.ZError as err:
        raise RouterError(f"{option} {endpoint!r}: {clean_error(err)}") from None


def _check_peer(endpoint: str, listen: Sequence[str], option: str = "--connect") -> None:
    """A peer endpoint zenoh would accept but never reach (it retries a peer in the
    background, silently): no port, a port out of range, this router's own address."""
    _check_endpoint(endpoint, option)
    protocol, _, rest = endpoint.partition("/")
    address = re.split(r"[?#]", rest, maxsplit=1)[0]
    if protocol in _HOST_PORT:
        host, colon, port = address.rpartition(":")
        if not colon or not host.strip("[]"):
            raise RouterError(f"{option} {endpoint!r}: expected {protocol}/<host>:<port>")
        if not port.isdigit() or not 1 <= int(port) <= 65535:
            raise RouterError(f"{option} {endpoint!r}: invalid port {port!r} (1-65535)")
    if endpoint in listen:
        raise RouterError(f"{option} {endpoint!r}: that is this router's own listen endpoint")


def _mode_list(value: object) -> list[str]:
    """An endpoint list as the config holds it: a list, or per mode {router: [...], ...}."""
    if isinstance(value, dict):
        value = value.get("router", [])
    return [str(e) for e in value] if isinstance(value, list) else []


def _load(file: Path | None) -> zenoh.Config:
    if file is None:
        return zenoh_config()
    try:
        file.open("rb").close()  # readable? (zenoh's own error would not say)
    except OSError as err:
        raise RouterError(f"--config {file}: cannot read it ({err.strerror or err})") from None
    try:
        config = zenoh_config(file)
    except zenoh.ZError as err:
        raise RouterError(f"--config {file}: {clean_error(err)}") from None
    mode = _get(config, "mode")
    if mode not in (None, "router"):
        raise RouterError(f"--config {file}: mode is {mode!r}; swarmctl router runs mode 'router'")
    return config


def router_config(
    listen: Sequence[str] = (), file: Path | None = None, connect: Sequence[str] = ()
) -> tuple[zenoh.Config, list[str]]:
    """The router's zenoh configuration and the endpoints it will listen on.

    Listen endpoints come from ``listen``, else from ``file``, else ``DEFAULT_LISTEN``
    (a file whose listen endpoints equal zenoh's built-in default counts as unset).
    ``connect`` (other routers: a mesh) replaces the file's connect endpoints; peers are
    retried in the background (``RECONNECT``) unless the file says otherwise.
    Multicast scouting stays off unless the file sets ``scouting/multicast/enabled``.
    """
    for endpoint in listen:
        _check_endpoint(endpoint)
    config = _load(file)
    if not listen and _get(config, "listen/endpoints") == _get(zenoh.Config(), "listen/endpoints"):
        listen = DEFAULT_LISTEN
    config.insert_json5("mode", json.dumps("router"))
    if listen:
        config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if _get(config, "scouting/multicast/enabled") is None:
        config.insert_json5("scouting/multicast/enabled", "false")
    endpoints = _mode_list(_get(config, "listen/endpoints"))
    if not endpoints:
        where = f"--config {file}" if file else "swarmctl router"
        raise RouterError(f"{where}: no listen endpoint for mode router; use --listen ENDPOINT")
    for endpoint in connect:
        _check_peer(endpoint, endpoints)
    if connect:
        config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    else:  # the file's peers, held to the same checks
        for endpoint in router_peers(config):
            _check_peer(endpoint, endpoints, f"--config {file}: connect")
    _retry_peers_in_background(config)
    return config, endpoints


def router_peers(config: zenoh.Config) -> list[str]:
    """The other routers this one connects to (``--connect`` or the file's)."""
    return _mode_list(_get(config, "connect/endpoints"))


def _retry_peers_in_background(config: zenoh.Config) -> None:
    """Never wait for a peer router at start and keep retrying one that is down or goes
    away (zenoh's router defaults, made explicit), at ``RECONNECT``'s pace; a file's
    own values win."""
    defaults = {"connect/timeout_ms": -1, "connect/exit_on_failure": False}
    for key, value in defaults.items():
        if _get(config, key) is None:
            config.insert_json5(key, json.dumps(value))
    if _get(config, "connect/retry") is None:
        config.insert_json5("connect/retry", json.dumps(RECONNECT))


async def run_router(
    config: zenoh.Config,
    endpoints: Sequence[str],
    announce: Callable[[str], None],
    stop: asyncio.Event | None = None,
) -> None:
    """Open the router, ``announce`` one line (zid and endpoints), serve until ``stop`` is
    set or SIGINT/SIGTERM arrives, then close the session."""
    loop = asyncio.get_running_loop()
    stop = stop or asyncio.Event()
    signals = (signal.SIGINT, signal.SIGTERM)
    for sig in signals:
        loop.add_signal_handler(sig, stop.set)
    try:
        try:
            session = await asyncio.wait_for(asyncio.to_thread(zenoh.open, config), OPEN_TIMEOUT_S)
        except zenoh.ZError as err:
            where = ", ".join(endpoints)
            if peers := router_peers(config):
                where += f" connecting to {', '.join(peers)}"
            raise RouterError(f"cannot start the router on {where}: {clean_error(err)}") from None
        except TimeoutError:
            raise RouterError(f"the router did not start within {OPEN_TIMEOUT_S:g} s") from None
        try:
            line = f"zenoh router zid={session.zid()} listening on {', '.join(endpoints)}"
            if peers := router_peers(config):
                line += f"; connecting to {', '.join(peers)}"  # maybe not yet: retried
            announce(line)
            await stop.wait()
        finally:
            await asyncio.wait_for(asyncio.to_thread(session.close), CLOSE_TIMEOUT_S)
    finally:
        for sig in signals:
            with contextlib.suppress(ValueError, RuntimeError):
                loop.remove_signal_handler(sig)


def serve(
    listen: Sequence[str],
    file: Path | None,
    announce: Callable[[str], None],
    connect: Sequence[str] = (),
) -> None:
    """The ``swarmctl router`` command: check the options, then run until a signal."""
    config, endpoints = router_config(listen, file, connect)
    asyncio.run(run_router(config, endpoints, announce))
