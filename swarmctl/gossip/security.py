"""Signed envelopes: HMAC-SHA256 with a fleet key, a timestamp window and a replay cache.

``Signer.seal(body)`` wraps an encoded message; ``Verifier.open(data)`` returns the body
or raises ``Rejected`` naming why: ``unsigned``, ``wrong key`` (signed with another
fleet's key), ``bad signature`` (altered in transit), ``expired`` (timestamp outside the
window, either way) or ``replayed`` (a nonce already seen within the window).
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import math
import secrets
import struct
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path

import msgspec

_TAG = "sig.1"
_DOMAIN = b"swarmctl/sig.1"  # MAC domain separation: a MAC is never valid for anything else
NONCE_BYTES = 12
MIN_KEY_BYTES = 32
_encoder = msgspec.msgpack.Encoder()
_decoder = msgspec.msgpack.Decoder(tuple[str, str, float, bytes, bytes, bytes])
_log = logging.getLogger(__name__)


class Rejected(ValueError):
    """A message that failed verification; ``reason`` is one of the module's reasons."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


class FleetKey:
    """The fleet's shared secret, and a short public id of it (to tell keys apart)."""

    def __init__(self, secret: bytes) -> None:
        if len(secret) < MIN_KEY_BYTES:
            raise ValueError(f"fleet key must be at least {MIN_KEY_BYTES} bytes, got {len(secret)}")
        self.secret = secret
        self.key_id = hashlib.sha256(b"swarmctl/key-id" + secret).hexdigest()[:8]

    @classmethod
    def from_file(cls, path: str | Path) -> FleetKey:
        """Raw bytes, or hex text (``openssl rand -hex 32 > fleet.key``)."""
        path = Path(path)
        try:
            data = path.read_bytes()
        except OSError as err:
            raise ValueError(f"{path}: cannot read fleet key ({err.strerror})") from None
        text = data.strip()
        try:
            secret = bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            secret = data
        if path.stat().st_mode & 0o077:
            _log.warning("%s: fleet key is readable by other users; chmod 600 it", path)
        try:
            return cls(secret)
        except ValueError as err:
            raise ValueError(f"{path}: {err}") from None

    @classmethod
    def generate(cls) -> FleetKey:
        return cls(secrets.token_bytes(MIN_KEY_BYTES))


def _mac(key: FleetKey, key_id: str, ts: float, nonce: bytes, body: bytes) -> bytes:
    material = _DOMAIN + key_id.encode() + struct.pack("<d", ts) + nonce + body
    return hmac.new(key.secret, material, hashlib.sha256).digest()


class Signer:
    def __init__(
        self,
        key: FleetKey,
        clock: Callable[[], float],
        nonce: Callable[[int], bytes] = secrets.token_bytes,
    ) -> None:
        self._key, self._clock, self._nonce = key, clock, nonce

    def seal(self, body: bytes) -> bytes:
        ts, nonce = self._clock(), self._nonce(NONCE_BYTES)
        mac = _mac(self._key, self._key.key_id, ts, nonce, body)
        return _encoder.encode((_TAG, self._key.key_id, ts, nonce, body, mac))


def unverified_body(data: bytes) -> bytes | None:
    """The body of an envelope without checking it: for tools that only route or drop
    messages (swarmctl.gossip.faulty), never for anything that trusts them."""
    try:
        return _decoder.decode(data)[4]
    except (msgspec.DecodeError, msgspec.ValidationError, ValueError, TypeError):
        return None


class Verifier:
    """Checks envelopes; remembers nonces for one window so a replay is caught."""

    def __init__(
        self,
        key: FleetKey,
        clock: Callable[[], float],
        window_s: float = 5.0,
        max_nonces: int = 200_000,
    ) -> None:
        self._key, self._clock, self._window = key, clock, window_s
        self._seen: OrderedDict[bytes, float] = OrderedDict()
        self._max = max_nonces

    def open(self, data: bytes) -> bytes:
        try:
            tag, key_id, ts, nonce, body, mac = _decoder.decode(data)
        except (msgspec.DecodeError, msgspec.ValidationError, ValueError, TypeError):
            raise Rejected("unsigned") from None
        if tag != _TAG or len(nonce) != NONCE_BYTES or len(mac) != 32:
            raise Rejected("unsigned")
        if key_id != self._key.key_id:
            raise Rejected("wrong key")
        if not hmac.compare_digest(mac, _mac(self._key, key_id, ts, nonce, body)):
            raise Rejected("bad signature")
        now = self._clock()
        if not (math.isfinite(ts) and abs(now - ts) <= self._window):
            raise Rejected("expired")
        self._forget_before(now - self._window)
        if nonce in self._seen:
            raise Rejected("replayed")
        if len(self._seen) >= self._max:  # a flood: refuse rather than forget live nonces
            raise Rejected("replay cache full")
        self._seen[nonce] = ts
        return body

    def _forget_before(self, horizon: float) -> None:
        """Nonces older than the window can go: their messages are refused as expired."""
        while self._seen:
            _, ts = next(iter(self._seen.items()))
            if ts >= horizon:
                break
            self._seen.popitem(last=False)
