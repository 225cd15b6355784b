"""Channel, role, root and beacon epoch of one drone (swarmctl.agent.membership)."""

from __future__ import annotations

import math

import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from swarmctl.agent.membership import ELECTION_RESOLUTION, Membership, beacon_rank
from swarmctl.gossip.messages import Flag, NodeState, Role, RootBeacon

TIMEOUT, GRACE = 3.0, 10.0


def state(
    node: int,
    channel: int = 0,
    cohesion: float = 30.0,
    role: Role = Role.MONITOR,
    flags: Flag = Flag.NONE,
) -> NodeState:
    return NodeState(
        id=node,
        channel=channel,
        role=role,
        t=0.0,
        seq=1,
        pos=(100.0 + node, 100.0),
        centre=(100.0 + node, 100.0),
        vel=(0.0, 0.0),
        alt_m=20.0,
        cohesion=cohesion,
        battery=0.9,
        mode="guided",
        flags=int(flags),
    )


def beacon(channel: int, root: int, epoch: int, target=None, centre=(50.0, 60.0)) -> RootBeacon:
    return RootBeacon(channel, root, 1.0, 1, centre, target, epoch)


def test_start_as_root_or_monitor():
    root = Membership.start(0, 0, now=5.0)
    assert root.is_root and root.channel == 0 and root.epoch == 1 and root.root_id == 0
    assert root.joined_at == 5.0 and root.target is None
    member = Membership.start(4, 0, now=5.0)
    assert not member.is_root and member.channel == 0 and member.epoch == 0
    assert member.root_id is None and member.root_centre is None
    assert member.root_heard_at == -math.inf
    b = root.beacon((10.0, 20.0), 7.0, 3)
    assert b == RootBeacon(0, 0, 7.0, 3, (10.0, 20.0), None, 1, founded=5.0)
    assert member.founded is None  # until its root's beacon says


def test_relocate_bumps_the_epoch_once_per_new_target():
    m = Membership.start(0, 0, 0.0)
    m.relocate((300.0, 300.0))
    assert m.target == (300.0, 300.0) and m.epoch == 2
    m.relocate((300.0, 300.0))  # the same target again (a retried command)
    assert m.epoch == 2
    m.relocate((400.0, 300.0))
    assert m.target == (400.0, 300.0) and m.epoch == 3
    assert m.beacon((0.0, 0.0), 1.0, 1).target == (400.0, 300.0)


def test_reached_clears_the_target_only_on_arrival():
    m = Membership.start(0, 0, 0.0)
    m.reached((1.0, 1.0))  # no target: nothing to clear
    assert m.target is None and m.epoch == 1
    m.relocate((300.0, 300.0))
    m.reached((299.0, 300.0))
    assert m.target == (300.0, 300.0) and m.epoch == 2
    m.reached((300.0, 300.0))
    assert m.target is None and m.epoch == 3
    assert m.beacon((300.0, 300.0), 1.0, 2).target is None


def test_take_channel_of_my_own_id_makes_me_a_root():
    m = Membership.start(3, 0, 0.0)
    m.hear_beacon(beacon(0, 0, epoch=4), 1.0)
    m.take_channel(3, now=2.0, as_root=True)
    assert m.is_root and m.channel == 3 and m.root_id == 3 and m.joined_at == 2.0
    assert m.epoch >= 1 and m.root_centre is None and m.target is None
    epoch = m.epoch
    m.take_channel(3, now=9.0, as_root=True)  # repeated: nothing changes
    assert (m.is_root, m.channel, m.epoch, m.joined_at) == (True, 3, epoch, 2.0)


def test_joining_a_channel_named_after_me_makes_me_its_monitor_not_its_root():
    """Drone 0 founded channel 0, was split off to channel 7 and meets channel 0 again (or
    is merged back): it follows channel 0's root, it does not take the channel over."""
    m = Membership.start(0, 0, 0.0)
    m.take_channel(7, now=5.0)  # split off as a member
    m.take_channel(0, now=9.0)  # joined back (met, merged, rolled back)
    assert not m.is_root and m.channel == 0 and m.root_id is None and m.epoch == 0
    m.hear_beacon(beacon(0, 3, epoch=4), 10.0)
    assert m.root_id == 3 and not m.is_root


def test_asked_to_join_the_channel_i_lead_i_stay_its_root():
    """A split's rollback (merge_into the old channel) reaching the root that channel
    elected meanwhile must not leave the channel without one."""
    m = Membership.start(4, 0, 0.0)
    m.elect([], my_cohesion=10.0, now=3.0)
    snapshot = (m.channel, m.is_root, m.root_id, m.epoch, m.founded)
    m.take_channel(0, now=6.0)
    assert (m.channel, m.is_root, m.root_id, m.epoch, m.founded) == snapshot == (0, True, 4,
                                                                                 1, 3.0)


def test_a_member_of_a_split_keeps_it_apart_even_if_its_new_root_is_never_heard():
    m = Membership.start(2, 0, now=0.0)
    m.take_channel(7, now=300.0, split=True)  # set_channel 7: a member of the split
    assert not m.is_root and (m.founded, m.apart) == (None, True)
    m.elect([], my_cohesion=10.0, now=310.0)  # root 7 lost before its beacon came
    assert m.is_root and (m.founded, m.apart) == (310.0, True)
    assert m.joins_on_contact((0, 0), (0, 0), [at(1, 0, 5.0)], BEACONS, 60.0) is None


def test_take_channel_of_another_id_makes_me_a_monitor_waiting_for_its_beacon():
    m = Membership.start(0, 0, 0.0)
    m.relocate((300.0, 300.0))
    m.take_channel(7, now=4.0)
    assert not m.is_root and m.channel == 7 and m.root_id is None and m.target is None
    assert m.root_centre is None and m.root_heard_at == -math.inf and m.joined_at == 4.0
    m.hear_beacon(beacon(7, 7, epoch=2), 5.0)
    snapshot = (m.channel, m.is_root, m.root_id, m.epoch, m.root_heard_at, m.joined_at)
    m.take_channel(7, now=6.0)  # repeated: still following the root it found
    assert (m.channel, m.is_root, m.root_id, m.epoch, m.root_heard_at, m.joined_at) == snapshot


def test_a_monitor_adopts_its_channels_beacon():
    m = Membership.start(3, 0, 0.0)
    m.hear_beacon(beacon(0, 0, epoch=2, target=(400.0, 410.0), centre=(55.0, 66.0)), 8.0)
    assert m.root_id == 0 and m.epoch == 2 and m.root_heard_at == 8.0
    assert m.root_centre == (55.0, 66.0) and m.root_target == (400.0, 410.0)
    m.hear_beacon(None, 9.0)  # nothing fresh
    m.hear_beacon(beacon(5, 5, epoch=9), 9.0)  # another channel's
    assert m.root_id == 0 and m.epoch == 2 and m.root_heard_at == 8.0


@pytest.mark.parametrize(
    ("other", "steps_down"),
    [
        (beacon(0, 7, epoch=3), True),  # higher epoch
        (beacon(0, 1, epoch=2), True),  # same epoch, lower root id
        (beacon(0, 9, epoch=2), False),  # same epoch, higher root id
        (beacon(0, 1, epoch=1), False),  # older epoch
        (beacon(0, 5, epoch=2), False),  # my own beacon echoed back
    ],
)
def test_a_root_steps_down_only_for_a_better_claim(other, steps_down):
    # node 5 leads channel 0 (it won an election there), relocating
    m = Membership(5, channel=0, is_root=True, epoch=2, target=(200.0, 200.0), root_id=5)
    m.hear_beacon(other, 3.0)
    assert m.is_root is not steps_down
    if steps_down:
        assert m.root_id == other.root and m.epoch == other.epoch and m.target is None
        assert m.root_heard_at == 3.0
    else:
        assert m.root_id == 5 and m.epoch == 2 and m.target == (200.0, 200.0)
    assert (beacon_rank(other) > (2, -5)) is steps_down


def test_a_monitor_follows_its_root_into_the_channel_it_merged_into():
    m = Membership.start(3, 0, 0.0)
    m.hear_beacon(beacon(0, 0, epoch=1), 1.0)
    m.hear_root_state([state(0, channel=0, role=Role.ROOT), state(4)], 2.0)
    assert m.channel == 0  # still its root
    m.hear_root_state([state(8, channel=6), state(0, channel=6, role=Role.ROOT)], 2.5)
    assert m.channel == 0  # a root of another channel is not "my root merged"
    m.hear_root_state([state(0, channel=6, role=Role.MONITOR)], 3.0)
    assert m.channel == 6 and not m.is_root and m.root_id is None and m.joined_at == 3.0
    root = Membership.start(0, 0, 0.0)
    root.hear_root_state([state(0, channel=6)], 3.0)  # a root follows nobody
    assert root.channel == 0 and root.is_root


def test_root_lost_after_the_timeout_once_a_beacon_was_heard():
    m = Membership.start(3, 0, now=0.0)
    m.hear_beacon(beacon(0, 0, epoch=1), 1.0)
    assert not m.root_lost([], 1.0 + TIMEOUT - 0.1, TIMEOUT, GRACE)
    assert m.root_lost([], 1.0 + TIMEOUT + 0.1, TIMEOUT, GRACE)


def test_root_lost_waits_for_the_grace_when_no_beacon_was_ever_heard():
    m = Membership.start(3, 0, now=100.0)
    assert not m.root_lost([], 100.0 + TIMEOUT + 1.0, TIMEOUT, GRACE)  # not the timeout
    assert not m.root_lost([], 100.0 + GRACE - 0.1, TIMEOUT, GRACE)
    assert m.root_lost([], 100.0 + GRACE + 0.1, TIMEOUT, GRACE)
    m.take_channel(7, now=200.0)  # a new channel: a new grace
    assert not m.root_lost([], 200.0 + GRACE - 0.1, TIMEOUT, GRACE)


@pytest.mark.parametrize("flag", [Flag.LEAVING, Flag.VEHICLE_LINK_LOST, Flag.ON_GROUND])
def test_root_lost_at_once_when_the_root_leaves(flag):
    m = Membership.start(3, 0, now=0.0)
    m.hear_beacon(beacon(0, 0, epoch=1), 1.0)
    assert not m.root_lost([state(0, role=Role.ROOT)], 1.1, TIMEOUT, GRACE)
    assert not m.root_lost([state(4, flags=flag)], 1.1, TIMEOUT, GRACE)  # not my root
    assert m.root_lost([state(0, role=Role.ROOT, flags=flag)], 1.1, TIMEOUT, GRACE)
    root = Membership.start(0, 0, 0.0)
    assert not root.root_lost([], 1e6, TIMEOUT, GRACE)  # a root is never without one


def member_of_lost_root(node: int = 3) -> Membership:
    m = Membership.start(node, 0, now=0.0)
    m.hear_beacon(beacon(0, 0, epoch=4), 1.0)
    return m


def test_elect_the_highest_cohesion():
    m = member_of_lost_root()
    heard = [state(1, cohesion=30.0), state(2, cohesion=36.0), state(4, cohesion=33.0)]
    winner = m.elect(heard, my_cohesion=31.0, now=10.0)
    assert winner == 2 and not m.is_root and m.root_id == 2
    assert m.root_heard_at == 10.0 and m.elections == 1
    assert not m.root_lost(heard, 10.0 + TIMEOUT - 0.1, TIMEOUT, GRACE)  # time to hear 2


def test_near_ties_go_to_the_lowest_id():
    m = member_of_lost_root(3)
    # 36.02 and 35.98 are within ELECTION_RESOLUTION of each other: 2 wins over 8
    heard = [state(8, cohesion=36.02), state(2, cohesion=35.98), state(1, cohesion=20.0)]
    assert abs(36.02 - 35.98) < ELECTION_RESOLUTION
    assert m.elect(heard, my_cohesion=30.0, now=10.0) == 2
    # a clear difference still wins whatever the ids
    m = member_of_lost_root(3)
    heard = [state(8, cohesion=36.5), state(2, cohesion=35.9)]
    assert m.elect(heard, my_cohesion=30.0, now=10.0) == 8


def test_elect_excludes_the_lost_root_other_channels_and_nodes_that_cannot_lead():
    m = member_of_lost_root(3)
    heard = [
        state(0, cohesion=40.0, role=Role.ROOT),  # the lost root
        state(1, channel=5, cohesion=39.0),  # another channel
        state(2, cohesion=38.0, flags=Flag.LEAVING),
        state(4, cohesion=38.0, flags=Flag.VEHICLE_LINK_LOST),
        state(6, cohesion=37.0, flags=Flag.ON_GROUND),
        state(7, cohesion=31.0, flags=Flag.HOLDING),  # holding: cannot lead
        state(8, cohesion=31.0, flags=Flag.LOW_BATTERY),  # about to leave: cannot lead
        state(9, cohesion=30.0),
    ]
    assert m.elect(heard, my_cohesion=25.0, now=10.0) == 9


def test_winning_the_election_makes_me_root_with_a_higher_epoch():
    m = member_of_lost_root(3)
    before = m.epoch
    heard = [state(1, cohesion=30.0), state(4, cohesion=33.0)]
    assert m.elect(heard, my_cohesion=35.0, now=10.0) == 3
    assert m.is_root and m.root_id == 3 and m.target is None and m.epoch > before
    b = m.beacon((100.0, 100.0), 10.0, 1)
    assert b.root == 3 and b.channel == 0 and beacon_rank(b) > beacon_rank(beacon(0, 0, 4))
    assert not m.root_lost([], 1e6, TIMEOUT, GRACE)
    # a member that elected me follows my beacon (its epoch is not above mine)
    other = member_of_lost_root(4)
    assert other.elect([state(3, cohesion=35.0), state(1, cohesion=30.0)], 33.0, 10.0) == 3
    other.hear_beacon(b, 11.0)
    assert other.root_id == 3 and other.epoch == b.epoch and not other.is_root


def test_alone_i_elect_myself():
    m = member_of_lost_root(3)
    assert m.elect([], my_cohesion=0.0, now=10.0) == 3 and m.is_root


@given(
    st.lists(
        st.tuples(
            st.integers(1, 60),
            st.floats(0.0, 40.0),
            st.sampled_from([Flag.NONE, Flag.LEAVING, Flag.HOLDING, Flag.ON_GROUND]),
            st.sampled_from([0, 0, 0, 5]),
        ),
        min_size=2,
        max_size=12,
        unique_by=lambda r: r[0],
    ),
    st.data(),
)
def test_members_with_the_same_view_elect_the_same_node(rows, data):
    """Every member computes the winner from the same states (each one's own C being the
    one it announces): they all pick the same node, and it is one of the candidates."""
    view = [state(i, channel=ch, cohesion=c, flags=f) for i, c, f, ch in rows]
    view.append(state(0, cohesion=40.0, role=Role.ROOT, flags=Flag.LEAVING))  # the lost root
    members = [s for s in view if s.channel == 0 and s.id != 0 and not s.flags & Flag.LEAVING]
    members = [s for s in members if not s.flags & (Flag.ON_GROUND | Flag.HOLDING)]
    assume(len(members) >= 2)
    a, b = data.draw(st.lists(st.sampled_from(members), min_size=2, max_size=2, unique=True))
    winners = set()
    for me in (a, b):
        m = member_of_lost_root(me.id)
        assert m.root_lost(view, 2.0, TIMEOUT, GRACE)  # the root announced LEAVING
        winners.add(m.elect([s for s in view if s.id != me.id], me.cohesion, 2.0))
    assert len(winners) == 1
    (winner,) = winners
    assert winner in {s.id for s in members}
    best = max(s.cohesion for s in members)
    w = next(s for s in members if s.id == winner)
    assert w.cohesion >= best - ELECTION_RESOLUTION


def test_the_lattice_begins_once_and_its_time_travels_in_the_beacon():
    """Coverage mode: the root's first monitoring period starts its network's lattice; the
    beacon carries that time to the members, a split's new root keeps it (its network is
    already open), and so does a root elected from the members."""
    root = Membership.start(0, 0, now=0.0)
    assert root.lattice_age(50.0) == 0.0  # not begun: compact
    root.begin_lattice(100.0)
    root.begin_lattice(130.0)  # once only
    assert root.lattice_t0 == 100.0 and root.lattice_age(130.0) == 30.0
    b = root.beacon((10.0, 20.0), 130.0, 4)
    assert b.lattice_t0 == 100.0
    member = Membership.start(3, 0, now=0.0)
    member.hear_beacon(b, 130.0)
    assert member.lattice_t0 == 100.0
    member.hear_beacon(beacon(0, 0, epoch=2), 131.0)  # a beacon without one keeps it
    assert member.lattice_t0 == 100.0
    member.take_channel(3, 140.0, as_root=True)  # split: 3 founds channel 3
    assert member.is_root and member.lattice_t0 == 100.0
    member.begin_lattice(140.0)
    assert member.beacon((0.0, 0.0), 141.0, 1).lattice_t0 == 100.0
    elected = Membership.start(5, 0, now=0.0)
    elected.hear_beacon(b, 130.0)
    assert elected.elect([], 10.0, 140.0) == 5 and elected.is_root
    elected.begin_lattice(140.0)
    assert elected.lattice_t0 == 100.0


def test_the_lattice_time_is_taken_on_my_clock_the_earliest_kept_and_forgotten_on_the_ground():
    """A member's clock may be off the root's: the beacon says how long ago the lattice
    began (its t minus its lattice_t0, both the root's), which the member puts on its own
    clock. A restarted root's later start does not re-open a net already open, and a
    landed drone forgets it: its next flight forms a new net."""
    member = Membership.start(3, 0, now=0.0)
    b = RootBeacon(0, 0, 130.0, 4, (10.0, 20.0), None, 1, 100.0)  # begun 30 s ago
    member.hear_beacon(b, 1130.0)  # my clock runs 1000 s ahead of the root's
    assert member.lattice_t0 == 1100.0 and member.lattice_age(1140.0) == 40.0
    restarted = RootBeacon(0, 0, 150.0, 5, (10.0, 20.0), None, 1, 149.0)
    member.hear_beacon(restarted, 1150.0)
    assert member.lattice_t0 == 1100.0
    member.forget_lattice()
    assert member.lattice_t0 is None and member.lattice_age(2000.0) == 0.0


def test_an_elected_root_keeps_the_blocks_target_in_coverage_mode_only():
    for anchored, expected in ((True, (400.0, 410.0)), (False, None)):
        m = Membership.start(3, 0, now=0.0)
        m.anchored = anchored
        m.hear_beacon(beacon(0, 0, epoch=2, target=(400.0, 410.0)), 1.0)
        assert m.elect([], my_cohesion=10.0, now=10.0) == 3
        assert m.is_root and m.target == expected


# --- networks that meet (partitions heal) ------------------------------------------------
def network(
    channel: int, root: int, founded: float, *, apart=False, target=None, centre=(50.0, 60.0)
) -> RootBeacon:
    return RootBeacon(channel, root, 1.0, 1, centre, target, 1, None, founded, apart)


def member_of(b: RootBeacon, node: int = 9) -> Membership:
    m = Membership.start(node, b.root, now=0.0)
    m.hear_beacon(b, heard_at=1.0)
    return m


def at(node: int, channel: int, x: float, flags: Flag = Flag.NONE) -> NodeState:
    s = state(node, channel, flags=flags)
    return NodeState(**{**{f: getattr(s, f) for f in s.__struct_fields__}, "pos": (x, 0.0)})


YOUNG, OLD = network(5, 5, founded=200.0), network(0, 0, founded=100.0)
BEACONS = {5: YOUNG, 0: OLD}.get


def test_the_younger_network_joins_the_older_one_it_meets():
    m = member_of(YOUNG)
    assert (m.founded, m.apart) == (200.0, False)  # from its root's beacon
    heard = [at(1, 0, 50.0), at(2, 5, 10.0)]
    assert m.joins_on_contact((0.0, 0.0), (0.0, 0.0), heard, BEACONS, reach_m=60.0) == 0
    # out of reach, or only drones not in the network: nothing
    assert m.joins_on_contact((0.0, 0.0), (0.0, 0.0), heard, BEACONS, reach_m=40.0) is None
    landed = [at(1, 0, 50.0, Flag.ON_GROUND)]
    assert m.joins_on_contact((0.0, 0.0), (0.0, 0.0), landed, BEACONS, 60.0) is None
    # the older one never joins the younger
    old = member_of(OLD, node=3)
    assert old.joins_on_contact((0.0, 0.0), (0.0, 0.0), [at(2, 5, 1.0)], BEACONS, 60.0) is None


def test_equal_age_goes_to_the_lower_channel_and_the_oldest_of_several_wins():
    twin = network(2, 2, founded=200.0)
    beacons = {5: YOUNG, 2: twin, 0: OLD}.get
    m = member_of(YOUNG)
    assert m.joins_on_contact((0.0, 0.0), (0.0, 0.0), [at(1, 2, 5.0)], beacons, 60.0) == 2
    heard = [at(1, 2, 5.0), at(3, 0, 30.0)]
    assert m.joins_on_contact((0.0, 0.0), (0.0, 0.0), heard, beacons, 60.0) == 0


def test_a_network_split_off_on_purpose_stays_apart_until_relocated_again():
    root = Membership.start(7, 0, now=0.0)
    root.take_channel(7, now=300.0, as_root=True, split=True)  # the ground station's split
    assert root.is_root and (root.founded, root.apart) == (300.0, True)
    root.relocate((500.0, 500.0), keep_apart=True)  # the split's own relocation
    b = root.beacon((500.0, 500.0), 301.0, 1)
    assert b.apart and b.founded == 300.0
    near_old = [at(1, 0, 5.0)]
    assert root.joins_on_contact((0.0, 0.0), (500.0, 500.0), near_old, BEACONS, 60.0) is None
    # its members, from its beacon, stay apart too
    split_member = member_of(b)
    assert split_member.apart
    assert split_member.joins_on_contact((0, 0), (0, 0), near_old, BEACONS, 60.0) is None
    # and a younger network does not join an older one that was split off on purpose
    apart_old = network(3, 3, founded=150.0, apart=True)
    young = member_of(YOUNG)
    beacons = {5: YOUNG, 3: apart_old}.get
    assert young.joins_on_contact((0, 0), (0, 0), [at(1, 3, 5.0)], beacons, 60.0) is None
    root.relocate((10.0, 0.0))  # the operator moves it again: the split is forgotten
    assert not root.apart
    # on its way it is not taken in; arrived, it joins the older network it meets
    assert root.joins_on_contact((0.0, 0.0), (300.0, 0.0), near_old, BEACONS, 60.0) is None
    root.reached((10.0, 0.0))
    assert root.joins_on_contact((0.0, 0.0), (10.0, 0.0), near_old, BEACONS, 60.0) == 0


def test_networks_on_their_way_or_unknown_are_not_joined():
    m = member_of(YOUNG)
    moving = network(0, 0, founded=100.0, target=(400.0, 0.0), centre=(0.0, 0.0))
    unknown = RootBeacon(0, 0, 1.0, 1, (0.0, 0.0), None, 1)  # an older agent: no founding
    for b in (moving, unknown, None):
        beacons = {5: YOUNG, 0: b}.get
        assert m.joins_on_contact((0.0, 0.0), (0.0, 0.0), [at(1, 0, 5.0)], beacons, 60.0) is None
    # a member whose own root is on its way (its beacon's target) is not taken in either
    leaving = member_of(network(5, 5, founded=200.0, target=(900.0, 0.0), centre=(0.0, 0.0)))
    assert leaving.joins_on_contact((0, 0), (0, 0), [at(1, 0, 5.0)], BEACONS, 60.0) is None
    waiting = Membership.start(9, 5, now=0.0)  # its own root not heard yet: no decision
    assert waiting.joins_on_contact((0, 0), (0, 0), [at(1, 0, 5.0)], BEACONS, 60.0) is None


def test_an_elected_root_keeps_its_networks_founding_and_apartness():
    m = member_of(network(5, 5, founded=200.0, apart=True), node=6)
    m.elect([state(6, 5, cohesion=40.0)], my_cohesion=50.0, now=10.0)
    assert m.is_root and (m.founded, m.apart) == (200.0, True)
    b = m.beacon((0.0, 0.0), 11.0, 1)
    assert (b.founded, b.apart) == (200.0, True)
    orphan = Membership.start(8, 5, now=0.0)  # never heard the root: the channel starts again
    orphan.elect([state(9, 5)], my_cohesion=50.0, now=12.0)
    assert orphan.is_root and orphan.founded == 12.0
