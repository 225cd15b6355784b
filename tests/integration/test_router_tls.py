"""``swarmctl router`` and configs/zenoh/ on loopback: two clients exchange a put through a
router process, signals stop it with exit code 0, bad options give one ``Error:`` line and
exit code 2, every example config loads, and TLS (mutual) works with certificates made
here. Multicast scouting is off in every session; every process and session is closed.
"""

from __future__ import annotations

import asyncio
import contextlib
import datetime as dt
import ipaddress
import json
import re
import selectors
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from swarmctl.gossip.keys import Keys
from swarmctl.gossip.router import DEFAULT_LISTEN, router_config
from swarmctl.gossip.zenoh_transport import ZenohTransport, zenoh_config

REPO = Path(__file__).resolve().parents[2]
CONFIGS = REPO / "configs" / "zenoh"
ROUTER = [sys.executable, "-m", "swarmctl.cli", "router"]
LINE = re.compile(r"^zenoh router zid=([0-9a-f]+) listening on (.+)$")
KEY = Keys("routertest", 200.0).state((0, 0), 7)
EXAMPLE_TLS_DIR = "/etc/swarmctl/tls/"  # the certificate folder the tls-*.json5 files name


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _first_line(proc: subprocess.Popen[str], timeout_s: float) -> str:
    assert proc.stdout is not None
    with selectors.DefaultSelector() as sel:
        sel.register(proc.stdout, selectors.EVENT_READ)
        if not sel.select(timeout_s):
            raise AssertionError(f"router printed nothing in {timeout_s} s")
    line = proc.stdout.readline()
    if not line:
        proc.wait(timeout=10)
        stderr = proc.stderr.read() if proc.stderr else ""
        raise AssertionError(f"router exited ({proc.returncode}) early: {stderr}")
    return line.rstrip("\n")


@contextlib.contextmanager
def router_process(*args: str) -> Iterator[tuple[subprocess.Popen[str], str, list[str]]]:
    """A ``swarmctl router`` subprocess, its zid and endpoints; killed if still running."""
    proc = subprocess.Popen(
        [*ROUTER, *args], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        line = _first_line(proc, 30.0)
        m = LINE.match(line)
        assert m, line
        yield proc, m[1], m[2].split(", ")
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)
        for stream in (proc.stdout, proc.stderr):
            if stream is not None:
                stream.close()


def client(endpoint: str, file: Path | None = None) -> zenoh.Config:
    """A client session's config: from ``file`` if given, explicit endpoint, no multicast."""
    mode = None if file else "client"
    return zenoh_config(file, mode=mode, connect=[endpoint], multicast_scouting=False)


async def put_until_heard(pub: ZenohTransport, sub: ZenohTransport, deadline_s: float = 15.0):
    """Put on KEY from ``pub`` (repeatedly: the subscription takes a moment to reach the
    router) until ``sub`` hears it; return (key, payload) as ``sub`` received them."""
    heard: asyncio.Queue[tuple[str, bytes]] = asyncio.Queue()
    handle = sub.subscribe(KEY, lambda key, payload: heard.put_nowait((key, payload)))
    try:
        end = time.monotonic() + deadline_s
        while True:
            pub.put(KEY, b"hello via router")
            try:
                return await asyncio.wait_for(heard.get(), 0.2)
            except TimeoutError:
                if time.monotonic() > end:
                    raise AssertionError(f"no put heard in {deadline_s} s") from None
    finally:
        handle.undeclare()


async def exchange(endpoint: str, file: Path | None = None) -> tuple[str, bytes]:
    async with contextlib.AsyncExitStack() as stack:
        a = await ZenohTransport.open(client(endpoint, file))
        stack.push_async_callback(a.close)
        b = await ZenohTransport.open(client(endpoint, file))
        stack.push_async_callback(b.close)
        return await put_until_heard(a, b)


async def routers_of(config: zenoh.Config) -> list[str]:
    session = await asyncio.to_thread(zenoh.open, config)
    try:
        return [str(z) for z in session.info.routers_zid()]
    finally:
        await asyncio.to_thread(session.close)


# --- (a) a router process between two clients; signals --------------------------------
@pytest.mark.timeout(90)
@pytest.mark.parametrize(
    ("sig", "config"),
    [(signal.SIGTERM, None), (signal.SIGINT, CONFIGS / "router.json5")],
    ids=["SIGTERM-no-config", "SIGINT-router.json5"],
)
def test_router_process_carries_a_put_between_two_clients_and_stops_on_signal(
    sig: signal.Signals, config: Path | None
) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    args = ["--listen", endpoint, *(["--config", str(config)] if config else [])]
    with router_process(*args) as (proc, zid, endpoints):
        assert endpoints == [endpoint]
        assert asyncio.run(routers_of(client(endpoint))) == [zid]
        key, payload = asyncio.run(exchange(endpoint))
        assert (key, payload) == (KEY, b"hello via router")
        proc.send_signal(sig)
        assert proc.wait(timeout=5) == 0
        assert proc.stderr is not None and "Traceback" not in proc.stderr.read()


def test_default_listen_is_loopback_only_and_multicast_stays_off() -> None:
    config, endpoints = router_config()
    assert endpoints == list(DEFAULT_LISTEN) == ["tcp/127.0.0.1:7447"]
    assert json.loads(config.get_json("mode")) == "router"
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    _, from_file = router_config(file=CONFIGS / "router.json5")
    assert from_file == ["tcp/0.0.0.0:7447"]  # the file's endpoints when no --listen


# --- (b) bad options: one line, exit code 2 -------------------------------------------
BAD_FILES = {
    "syntax.json5": "{ mode: 'router', listen: { endpoints: [ }",
    "unknown.json5": "{ mode: 'router', colour: 'blue' }",
    "peer.json5": "{ mode: 'peer' }",
    "endpoint.json5": "{ listen: { endpoints: ['nonsense'] } }",
}
BAD = {  # case: (arguments, a fragment of the error line); {tmp}, {busy} filled in
    "missing file": (["--config", "{tmp}/nope.json5"], "cannot read it"),
    "directory": (["--config", "{tmp}"], "cannot read it"),
    "json5 syntax": (["--config", "{tmp}/syntax.json5"], "line 1, column"),
    "unknown field": (["--config", "{tmp}/unknown.json5"], "unknown field `colour`"),
    "peer mode": (["--config", "{tmp}/peer.json5"], "mode is 'peer'"),
    "bad endpoint in file": (["--config", "{tmp}/endpoint.json5"], "<protocol>/<address>"),
    "bad endpoint": (["--listen", "nonsense"], "--listen 'nonsense': Endpoints must be"),
    "no port": (["--listen", "tcp/127.0.0.1"], "invalid socket address"),
    "port out of range": (["--listen", "tcp/127.0.0.1:99999"], "invalid port"),
    "unknown protocol": (["--listen", "carrier-pigeon/127.0.0.1:1"], "not supported"),
    "port in use": (["--listen", "tcp/127.0.0.1:{busy}"], "Address already in use"),
    "tls files missing": (
        ["--config", "{tmp}/tls-nokeys.json5", "--listen", "tls/127.0.0.1:0"],
        "Invalid TLS private key file",
    ),
}


@pytest.mark.timeout(60)
@pytest.mark.parametrize("case", list(BAD))
def test_bad_options_are_one_error_line_and_exit_2(tmp_path: Path, case: str) -> None:
    for name, text in BAD_FILES.items():
        (tmp_path / name).write_text(text)
    tls_example = (CONFIGS / "tls-router.json5").read_text()  # its certificates: absent
    (tmp_path / "tls-nokeys.json5").write_text(
        tls_example.replace(EXAMPLE_TLS_DIR, f"{tmp_path}/missing/")
    )
    template, expected = BAD[case]
    with socket.socket() as busy:  # a port something else already listens on
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        args = [a.format(tmp=tmp_path, busy=busy.getsockname()[1]) for a in template]
        proc = subprocess.run(
            [*ROUTER, *args], cwd=REPO, capture_output=True, text=True, timeout=30
        )
    assert proc.returncode == 2, proc.stderr
    assert proc.stdout == ""
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: "), proc.stderr
    assert expected in lines[0]
    assert ".rs:" not in lines[0]  # no Rust source locations in a user's error


# --- (c) every example config loads ---------------------------------------------------
EXAMPLES = sorted(CONFIGS.glob("*.json5"))
MODES = {
    "peer": "peer",
    "client": "client",
    "router": "router",
    "tls-client": "client",
    "tls-router": "router",
}


def test_the_five_examples_are_there() -> None:
    assert {p.stem for p in EXAMPLES} >= set(MODES)


@pytest.mark.timeout(30)
@pytest.mark.parametrize("path", EXAMPLES, ids=[p.name for p in EXAMPLES])
def test_example_config_loads(path: Path) -> None:
    config = zenoh.Config.from_file(path)
    get = lambda key: json.loads(config.get_json(key))  # noqa: E731
    if path.stem in MODES:
        assert get("mode") == MODES[path.stem]
    assert get("scouting/multicast/enabled") is False  # opt-in, never by accident
    if path.stem.startswith("tls-"):
        assert get("transport/link/protocols") == ["tls"]
        assert get("transport/link/tls/enable_mtls") is True
        assert get("transport/link/tls/root_ca_certificate").startswith(EXAMPLE_TLS_DIR)
    if get("mode") == "router":
        assert router_config(file=path)[1]  # and `swarmctl router --config` accepts it


# --- (d) TLS on loopback, certificates made here --------------------------------------
def _name(cn: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _write(path: Path, cert: x509.Certificate, key: ec.EllipticCurvePrivateKey) -> None:
    path.with_suffix(".pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    key_pem = key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )
    path.with_name(f"{path.name}-key.pem").write_bytes(key_pem)


def make_pki(folder: Path, ca_name: str = "swarmctl test fleet CA") -> Path:
    """A CA (ca.pem), a router certificate for 127.0.0.1 / localhost (router.pem,
    router-key.pem) and a client certificate (drone.pem, drone-key.pem): the file names
    configs/zenoh/tls-*.json5 use."""
    folder.mkdir(parents=True, exist_ok=True)
    now = dt.datetime.now(dt.UTC)
    valid = {"not_valid_before": now - dt.timedelta(minutes=5)}
    valid["not_valid_after"] = now + dt.timedelta(days=1)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca = (
        x509.CertificateBuilder(subject_name=_name(ca_name), issuer_name=_name(ca_name), **valid)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                key_cert_sign=True,
                crl_sign=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), False)
        .sign(ca_key, hashes.SHA256())
    )
    (folder / "ca.pem").write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    leaves = {
        "router": (
            [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))],
            ExtendedKeyUsageOID.SERVER_AUTH,
        ),
        "drone": ([x509.DNSName("drone-7")], ExtendedKeyUsageOID.CLIENT_AUTH),
    }
    for leaf, (names, usage) in leaves.items():
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (
            x509.CertificateBuilder(subject_name=_name(leaf), issuer_name=_name(ca_name), **valid)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .add_extension(x509.SubjectAlternativeName(names), critical=False)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.ExtendedKeyUsage([usage]), critical=False)
            .add_extension(
                x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), False
            )
            .sign(ca_key, hashes.SHA256())
        )
        _write(folder / leaf, cert, key)
    return folder


def localise(example: str, certs: Path, out: Path) -> Path:
    """configs/zenoh/``example`` with its certificate folder pointed at ``certs``."""
    text = (CONFIGS / example).read_text()
    assert EXAMPLE_TLS_DIR in text
    out.write_text(text.replace(EXAMPLE_TLS_DIR, f"{certs}/"))
    return out


@pytest.mark.timeout(90)
def test_tls_router_with_mutual_auth_on_loopback(tmp_path: Path) -> None:
    """The shipped tls-router.json5 / tls-client.json5 with certificates made here: fleet
    clients exchange a put through a TLS router; a client without a certificate, one from
    another CA and a plain TCP client are all refused."""
    certs = make_pki(tmp_path / "fleet")
    stranger = make_pki(tmp_path / "stranger", "someone else's CA")
    router_file = localise("tls-router.json5", certs, tmp_path / "tls-router.json5")
    client_file = localise("tls-client.json5", certs, tmp_path / "tls-client.json5")
    stranger_file = localise("tls-client.json5", stranger, tmp_path / "stranger.json5")
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"

    with router_process("--config", str(router_file), "--listen", endpoint) as (proc, zid, eps):
        assert eps == [endpoint]
        assert asyncio.run(routers_of(client(endpoint, client_file))) == [zid]
        assert asyncio.run(exchange(endpoint, client_file)) == (KEY, b"hello via router")

        no_cert = client(endpoint)  # trusts the fleet CA but has no certificate of its own
        no_cert.insert_json5(
            "transport/link/tls/root_ca_certificate", json.dumps(str(certs / "ca.pem"))
        )
        refused = {
            "no client certificate": no_cert,
            "another CA": client(endpoint, stranger_file),
            "plain TCP": client(f"tcp/127.0.0.1:{port}"),
        }
        for why, config in refused.items():
            with pytest.raises(zenoh.ZError, match="Unable to connect"):
                asyncio.run(routers_of(config))
            assert proc.poll() is None, f"router died after refusing {why}"

        assert asyncio.run(exchange(endpoint, client_file)) == (KEY, b"hello via router")
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=5) == 0
