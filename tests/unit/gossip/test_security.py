"""Signed envelopes: every refusal reason, the fleet key and the ground station's command
key, their files, and fuzzed input."""

from __future__ import annotations

import os

import pytest
from hypothesis import given
from hypothesis import strategies as st

from swarmctl.gossip.keyfiles import init_keys, write_file
from swarmctl.gossip.security import (
    CommandKey,
    CommandSigner,
    CommandVerifier,
    FleetKey,
    Rejected,
    Signer,
    Verifier,
)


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


# --- the ground station's command key -----------------------------------------------------
GROUND = CommandKey.generate()


def command_reason(verifier: CommandVerifier, data: bytes) -> str:
    with pytest.raises(Rejected) as err:
        verifier.open(data)
    return err.value.reason


def test_a_command_opens_once_with_the_public_key_and_each_refusal_is_named():
    clock = Clock()
    verifier = CommandVerifier(GROUND.verifying(), clock, window_s=5.0)
    sealed = CommandSigner(GROUND, clock).seal(b"hold")
    assert verifier.open(sealed) == b"hold"
    assert command_reason(verifier, sealed) == "replayed"
    assert command_reason(verifier, b"hold") == "unsigned"
    # the fleet key is on every drone: a captured one must command nothing
    assert (
        command_reason(verifier, Signer(KEY, clock).seal(b"hold"))
        == "not signed by the ground station"
    )
    other = CommandSigner(CommandKey.generate(), clock).seal(b"hold")
    assert command_reason(verifier, other) == "wrong key"
    flipped = bytearray(CommandSigner(GROUND, clock).seal(b"hold"))
    flipped[-70] ^= 1  # the body's last byte, just before the 66-byte signature
    assert command_reason(verifier, bytes(flipped)) == "bad signature"
    late = CommandSigner(GROUND, Clock(clock.now - 5.01)).seal(b"hold")
    assert command_reason(verifier, late) == "expired"


def test_a_drone_holding_the_public_key_cannot_sign():
    with pytest.raises(ValueError, match="private key"):
        CommandSigner(GROUND.verifying(), Clock())


def test_keys_init_writes_three_files_with_safe_modes_and_never_overwrites(tmp_path):
    files = init_keys(tmp_path / "keys")
    modes = {p.name: p.stat().st_mode & 0o777 for p in (files.fleet, files.secret, files.public)}
    assert modes == {"fleet.key": 0o600, "gcs.key": 0o600, "gcs.pub": 0o644}
    secret = CommandKey.from_file(files.secret, private=True)
    public = CommandKey.from_file(files.public, private=False)
    assert secret.key_id == public.key_id and public.private is None
    assert len(FleetKey.from_file(files.fleet).secret) == 32
    before = files.secret.read_bytes()
    with pytest.raises(ValueError, match=r"fleet\.key, gcs\.key, gcs\.pub already there"):
        init_keys(tmp_path / "keys")
    assert files.secret.read_bytes() == before
    assert sorted(p.name for p in (tmp_path / "keys").iterdir()) == [
        "fleet.key",
        "gcs.key",
        "gcs.pub",
    ]


def test_command_key_files_others_may_read_or_change_are_refused(tmp_path):
    files = init_keys(tmp_path)
    files.secret.chmod(0o640)
    with pytest.raises(ValueError, match=r"gcs\.key: the ground-station private key is readable"):
        CommandKey.from_file(files.secret, private=True)
    files.public.chmod(0o666)  # anyone could put their own key there
    with pytest.raises(ValueError, match=r"gcs\.pub: the ground-station public key is writable"):
        CommandKey.from_file(files.public, private=False)
    files.public.chmod(0o644)
    files.public.write_text("not a key\n")
    with pytest.raises(ValueError, match=r"gcs\.pub: not an Ed25519 public key"):
        CommandKey.from_file(files.public, private=False)
    with pytest.raises(ValueError, match="cannot read the ground-station private key"):
        CommandKey.from_file(tmp_path / "missing.key", private=True)


def test_a_key_write_is_whole_or_not_at_all(tmp_path, monkeypatch):
    path = tmp_path / "gcs.pub"
    write_file(path, "old", 0o644)

    def full(*_):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(OSError, match="No space left"):
        write_file(path, "new", 0o644)
    assert path.read_text() == "old\n" and [p.name for p in tmp_path.iterdir()] == ["gcs.pub"]
