"""Signed envelopes, a timestamp window and a replay cache, with two kinds of keys.

States, beacons, detections and Acks carry HMAC-SHA256 with the fleet key, which every
drone and ground station holds. Commands carry an Ed25519 signature of the ground
station's own key (``CommandKey``): drones hold only its public half, so a drone that is
lost or captured gives whoever holds it no command of the others.

``Signer.seal(body)`` / ``CommandSigner.seal(body)`` wrap an encoded message;
``Verifier.open(data)`` / ``CommandVerifier.open(data)`` return the body or raise
``Rejected`` naming why: ``unsigned``, ``wrong key`` (another fleet's or ground
station's), ``bad signature`` (altered in transit), ``expired`` (timestamp outside the
window, either way), ``replayed`` (a nonce already seen within the window), or for a
command ``not signed by the ground station`` (sealed with the fleet key instead).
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
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives.asymmetric.ed25519 import (
    Ed25519PrivateKey,
    Ed25519PublicKey,
)
from cryptography.hazmat.primitives.serialization import (
    Encoding,
    NoEncryption,
    PrivateFormat,
    PublicFormat,
)

_TAG = "sig.1"
_DOMAIN = b"swarmctl/sig.1"  # MAC domain separation: a MAC is never valid for anything else
_COMMAND_TAG = "cmdsig.1"
_COMMAND_DOMAIN = b"swarmctl/cmdsig.1"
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


class _Window:
    """The timestamp window and the nonces seen in it: what makes a replay visible."""

    def __init__(self, clock: Callable[[], float], window_s: float, max_nonces: int) -> None:
        self._clock, self._window, self._max = clock, window_s, max_nonces
        self._seen: OrderedDict[bytes, float] = OrderedDict()

    def admit(self, ts: float, nonce: bytes) -> None:
        now = self._clock()
        if not (math.isfinite(ts) and abs(now - ts) <= self._window):
            raise Rejected("expired")
        self._forget_before(now - self._window)
        if nonce in self._seen:
            raise Rejected("replayed")
        if len(self._seen) >= self._max:  # a flood: refuse rather than forget live nonces
            raise Rejected("replay cache full")
        self._seen[nonce] = ts

    def _forget_before(self, horizon: float) -> None:
        """Nonces older than the window can go: their messages are refused as expired."""
        while self._seen:
            _, ts = next(iter(self._seen.items()))
            if ts >= horizon:
                break
            self._seen.popitem(last=False)


class Verifier:
    """Checks fleet-key envelopes; remembers nonces for one window so a replay is caught."""

    def __init__(
        self,
        key: FleetKey,
        clock: Callable[[], float],
        window_s: float = 5.0,
        max_nonces: int = 200_000,
    ) -> None:
        self._key = key
        self._window = _Window(clock, window_s, max_nonces)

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
        self._window.admit(ts, nonce)
        return body


# --- the ground station's command key (Ed25519) --------------------------------------------
class CommandKey:
    """The ground station's key pair: ``private`` signs commands (ground stations only);
    the public half, which every drone holds, verifies them."""

    def __init__(self, public: Ed25519PublicKey, private: Ed25519PrivateKey | None = None):
        self.public, self.private = public, private
        raw = public.public_bytes(Encoding.Raw, PublicFormat.Raw)
        self.key_id = hashlib.sha256(b"swarmctl/gcs-key-id" + raw).hexdigest()[:8]

    @classmethod
    def generate(cls) -> CommandKey:
        private = Ed25519PrivateKey.generate()
        return cls(private.public_key(), private)

    def verifying(self) -> CommandKey:
        """The public half alone: what a drone is given."""
        return CommandKey(self.public)

    def public_text(self) -> str:
        """The public key as hex (the ``gcs.pub`` file, a rotation's new key)."""
        return self.public.public_bytes(Encoding.Raw, PublicFormat.Raw).hex()

    @classmethod
    def from_public_text(cls, text: str) -> CommandKey:
        try:
            raw = bytes.fromhex(text.strip())
            return cls(Ed25519PublicKey.from_public_bytes(raw))
        except ValueError:
            raise ValueError("not an Ed25519 public key (64 hex digits)") from None

    def private_text(self) -> str:
        assert self.private is not None
        return self.private.private_bytes(
            Encoding.Raw, PrivateFormat.Raw, NoEncryption()
        ).hex()

    @classmethod
    def from_private_text(cls, text: str) -> CommandKey:
        try:
            private = Ed25519PrivateKey.from_private_bytes(bytes.fromhex(text.strip()))
        except ValueError:
            raise ValueError("not an Ed25519 private key (64 hex digits)") from None
        return cls(private.public_key(), private)

    @classmethod
    def from_file(cls, path: str | Path, private: bool) -> CommandKey:
        """The ground station's private key (``private``: refused when other users may
        read it) or its public key (refused when other users may change it)."""
        path = Path(path)
        what = "ground-station private key" if private else "ground-station public key"
        try:
            text = path.read_text(encoding="ascii")
            mode = path.stat().st_mode
        except (OSError, UnicodeDecodeError) as err:
            why = getattr(err, "strerror", None) or "not a key file"
            raise ValueError(f"{path}: cannot read the {what} ({why})") from None
        if private and mode & 0o077:
            raise ValueError(f"{path}: the {what} is readable by other users; chmod 600 it")
        if mode & 0o022:
            raise ValueError(f"{path}: the {what} is writable by other users; chmod 644 it")
        try:
            return cls.from_private_text(text) if private else cls.from_public_text(text)
        except ValueError as err:
            raise ValueError(f"{path}: {err}") from None


def _signed_material(key_id: str, ts: float, nonce: bytes, body: bytes) -> bytes:
    return _COMMAND_DOMAIN + key_id.encode() + struct.pack("<d", ts) + nonce + body


class CommandSigner:
    """Seals commands with the ground station's private key."""

    def __init__(
        self,
        key: CommandKey,
        clock: Callable[[], float],
        nonce: Callable[[int], bytes] = secrets.token_bytes,
    ) -> None:
        if key.private is None:
            raise ValueError("signing commands needs the ground station's private key")
        self._key, self._clock, self._nonce = key, clock, nonce

    def seal(self, body: bytes) -> bytes:
        ts, nonce, key_id = self._clock(), self._nonce(NONCE_BYTES), self._key.key_id
        assert self._key.private is not None
        signature = self._key.private.sign(_signed_material(key_id, ts, nonce, body))
        return _encoder.encode((_COMMAND_TAG, key_id, ts, nonce, body, signature))


class CommandVerifier:
    """Checks commands against the ground station's public key; a replay is caught as by
    ``Verifier``. The key can be replaced (a rotation the old key signed)."""

    def __init__(
        self,
        key: CommandKey,
        clock: Callable[[], float],
        window_s: float = 5.0,
        max_nonces: int = 200_000,
    ) -> None:
        self.key = key
        self._window = _Window(clock, window_s, max_nonces)

    def open(self, data: bytes) -> bytes:
        try:
            tag, key_id, ts, nonce, body, signature = _decoder.decode(data)
        except (msgspec.DecodeError, msgspec.ValidationError, ValueError, TypeError):
            raise Rejected("unsigned") from None
        if tag == _TAG:  # the fleet key's: what any drone holds, a captured one too
            raise Rejected("not signed by the ground station")
        if tag != _COMMAND_TAG or len(nonce) != NONCE_BYTES or len(signature) != 64:
            raise Rejected("unsigned")
        if key_id != self.key.key_id:
            raise Rejected("wrong key")
        try:
            self.key.public.verify(signature, _signed_material(key_id, ts, nonce, body))
        except InvalidSignature:
            raise Rejected("bad signature") from None
        self._window.admit(ts, nonce)
        return body
