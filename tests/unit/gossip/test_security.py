"""Signed envelopes: every refusal reason, key files, and fuzzed input."""

from __future__ import annotations

import os

import pytest
from hypothesis import given
from hypothesis import strategies as st

from swarmctl.gossip.security import FleetKey, Rejected, Signer, Verifier


class Clock:
    def __init__(self, now: float = 1_000_000.0) -> None:
        self.now = now

    def __call__(self) -> float:
        return self.now


KEY = FleetKey(b"k" * 32)
OTHER = FleetKey(b"o" * 32)


def reason(verifier: Verifier, data: bytes) -> str:
    with pytest.raises(Rejected) as err:
        verifier.open(data)
    return err.value.reason


def test_a_sealed_message_opens_once():
    clock = Clock()
    sealed = Signer(KEY, clock).seal(b"hello")
    verifier = Verifier(KEY, clock, window_s=5.0)
    assert verifier.open(sealed) == b"hello"
    assert reason(verifier, sealed) == "replayed"


def test_each_refusal_reason():
    clock = Clock()
    verifier = Verifier(KEY, clock, window_s=5.0)
    assert reason(verifier, b"hello") == "unsigned"
    assert reason(verifier, Signer(OTHER, clock).seal(b"hello")) == "wrong key"
    sealed = bytearray(Signer(KEY, clock).seal(b"hello"))
    sealed[-36] ^= 1  # a bit of the body ("hello", just before the 34-byte MAC) flipped
    assert reason(verifier, bytes(sealed)) == "bad signature"
    old = Signer(KEY, Clock(clock.now - 5.01)).seal(b"hello")
    future = Signer(KEY, Clock(clock.now + 5.01)).seal(b"hello")
    assert reason(verifier, old) == "expired" and reason(verifier, future) == "expired"
    edge = Signer(KEY, Clock(clock.now - 4.99)).seal(b"hello")
    assert verifier.open(edge) == b"hello"


def test_nonces_are_forgotten_after_the_window_but_replays_then_expire():
    clock = Clock()
    signer, verifier = Signer(KEY, clock), Verifier(KEY, clock, window_s=1.0)
    first = signer.seal(b"a")
    verifier.open(first)
    clock.now += 2.0
    verifier.open(signer.seal(b"b"))  # prunes the first nonce
    assert reason(verifier, first) == "expired"  # the replay is still refused


def test_a_flood_of_nonces_is_refused_not_forgotten():
    clock = Clock()
    signer, verifier = Signer(KEY, clock), Verifier(KEY, clock, window_s=5.0, max_nonces=3)
    for _ in range(3):
        verifier.open(signer.seal(b"x"))
    assert reason(verifier, signer.seal(b"x")) == "replay cache full"


def test_key_files(tmp_path):
    hex_file = tmp_path / "fleet.key"
    hex_file.write_text(os.urandom(32).hex() + "\n")
    hex_file.chmod(0o600)
    raw_file = tmp_path / "raw.key"
    raw_file.write_bytes(os.urandom(48))
    assert len(FleetKey.from_file(hex_file).secret) == 32
    assert len(FleetKey.from_file(raw_file).secret) == 48
    short = tmp_path / "short.key"
    short.write_text("abcd")
    with pytest.raises(ValueError, match="at least 32 bytes"):
        FleetKey.from_file(short)
    with pytest.raises(ValueError, match="cannot read fleet key"):
        FleetKey.from_file(tmp_path / "missing.key")
    assert FleetKey(b"k" * 32).key_id == KEY.key_id != OTHER.key_id


@given(st.binary(max_size=200))
def test_fuzzed_envelopes_are_refused_never_crash(data):
    with pytest.raises(Rejected):
        Verifier(KEY, Clock()).open(data)
