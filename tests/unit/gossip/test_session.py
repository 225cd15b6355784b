"""What a node checks before it joins: unsigned states only on loopback, and the keys."""

from __future__ import annotations

import pytest

from swarmctl.config import load_config
from swarmctl.gossip.session import SessionError, ZenohOptions, check_unsigned_states, command_key
from tests.keys import write_keys

UNSIGNED = load_config("configs/live.yaml").with_overrides({"gossip.sign_states": False})


@pytest.mark.parametrize(
    "zenoh",
    [
        ZenohOptions(mode="client", connect=("tcp/127.0.0.1:7447",)),
        ZenohOptions(mode="client", connect=("tcp/[::1]:7447", "tcp/localhost:7448")),
        ZenohOptions(mode="peer", listen=("tcp/127.0.0.1:0",), connect=("udp/127.0.0.1:9#x",)),
    ],
)
def test_unsigned_states_are_allowed_on_loopback(zenoh):
    assert zenoh.loopback_only()
    check_unsigned_states(UNSIGNED, zenoh)


@pytest.mark.parametrize(
    "zenoh",
    [
        ZenohOptions(mode="client", connect=("tcp/127.0.0.1:7447", "tcp/10.0.0.5:7447")),
        ZenohOptions(mode="peer", connect=("tcp/127.0.0.1:7447",)),  # listens everywhere
        ZenohOptions(mode="client", listen=("tcp/0.0.0.0:7447",)),
        ZenohOptions(file="configs/zenoh/peer.json5"),  # a radio network's file
        ZenohOptions(mode="client"),  # nothing named: nothing to judge
    ],
)
def test_unsigned_states_off_loopback_are_refused_before_anything_opens(zenoh):
    assert not zenoh.loopback_only()
    with pytest.raises(SessionError, match="sign_states: false is allowed only on loopback"):
        check_unsigned_states(UNSIGNED, zenoh)
    check_unsigned_states(load_config("configs/live.yaml"), zenoh)  # signed: any network


def test_a_drone_needs_the_public_key_and_only_a_commanding_station_the_private_one(tmp_path):
    config = load_config("configs/live.yaml").with_overrides(write_keys(tmp_path))
    assert command_key(config, private=False).private is None
    assert command_key(config, private=True).private is not None
    (tmp_path / "gcs.key").unlink()
    with pytest.raises(SessionError, match=r"gcs\.key: cannot read the ground-station private"):
        command_key(config, private=True)
    assert command_key(config, private=False).private is None  # a drone needs none
