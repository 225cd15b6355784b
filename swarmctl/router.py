"""``swarmctl router``: a Zenoh router in this process, for ground stations and laptops.

Drones in client mode (configs/zenoh/client.json5) connect to it; it forwards their
gossip and the GCS's commands. Safe by default: without ``--listen`` or listen endpoints
in the file it listens on loopback only, and multicast scouting is off unless the file
turns it on, so nothing is exposed to the radio network by accident (docs/zenoh.md).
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


def _check_endpoint(endpoint: str) -> None:
    try:
        zenoh.Config().insert_json5("listen/endpoints", json.dumps([endpoint]))
    except zenoh.ZError as err:
        raise RouterError(f"--listen {endpoint!r}: {clean_error(err)}") from None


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
    listen: Sequence[str] = (), file: Path | None = None
) -> tuple[zenoh.Config, list[str]]:
    """The router's zenoh configuration and the endpoints it will listen on.

    Listen endpoints come from ``listen``, else from ``file``, else ``DEFAULT_LISTEN``
    (a file whose listen endpoints equal zenoh's built-in default counts as unset).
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
    endpoints = _get(config, "listen/endpoints")
    if isinstance(endpoints, dict):  # a mode-dependent list: {router: [...], peer: [...]}
        endpoints = endpoints.get("router", [])
    if not isinstance(endpoints, list) or not endpoints:
        where = f"--config {file}" if file else "swarmctl router"
        raise RouterError(f"{where}: no listen endpoint for mode router; use --listen ENDPOINT")
    return config, [str(e) for e in endpoints]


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
            raise RouterError(f"cannot start the router on {where}: {clean_error(err)}") from None
        except TimeoutError:
            raise RouterError(f"the router did not start within {OPEN_TIMEOUT_S:g} s") from None
        try:
            announce(f"zenoh router zid={session.zid()} listening on {', '.join(endpoints)}")
            await stop.wait()
        finally:
            await asyncio.wait_for(asyncio.to_thread(session.close), CLOSE_TIMEOUT_S)
    finally:
        for sig in signals:
            with contextlib.suppress(ValueError, RuntimeError):
                loop.remove_signal_handler(sig)


def serve(listen: Sequence[str], file: Path | None, announce: Callable[[str], None]) -> None:
    """The ``swarmctl router`` command: check the options, then run until a signal."""
    config, endpoints = router_config(listen, file)
    asyncio.run(run_router(config, endpoints, announce))
