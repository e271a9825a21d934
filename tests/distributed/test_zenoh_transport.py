"""The Zenoh transport: loopback-only sockets, sealed GP states, forged and replayed states refused before
any node sees them, membership by liveliness, the round buffer (docs/distribution.md §1-3)."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest

from cfswarm.consensus.node import GPNode
from cfswarm.consensus.zenoh_transport import (
    STATION,
    DistributionError,
    ZenohSettings,
    ZenohTransport,
    check_endpoint,
    seal,
)

ROSTER = (0, 1, 2)


def own_sockets() -> dict[int, tuple[str, str, str]]:
    """inode -> (table, local address, state) of every inet socket this process holds, read from /proc."""
    inodes = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(int(target[8:-1]))
    found = {}
    for table in ("tcp", "tcp6", "udp", "udp6", "raw", "raw6"):
        with open(f"/proc/self/net/{table}") as rows:
            next(rows)
            for row in rows:
                fields = row.split()
                if int(fields[9]) in inodes:
                    found[int(fields[9])] = (table, fields[1], fields[3])
    return found


def is_loopback(table: str, local: str) -> bool:
    address = local.split(":")[0]
    if table.endswith("6"):
        return address in (
            "00000000000000000000000001000000",  # ::1
            "0000000000000000FFFF00000100007F",
        )  # ::ffff:127.0.0.1
    return bytes.fromhex(address)[::-1][0] == 127


def wait_until(condition, timeout_s: float = 10.0) -> bool:
    end = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > end:
            return False
        time.sleep(0.005)
    return True


def agents(flight, count: int = 2):
    buses = [flight.participant(i, ROSTER + (STATION,)) for i in range(count)]
    transports = [ZenohTransport(bus) for bus in buses]
    for bus in buses:
        bus.join()
    for bus in buses:
        assert bus.wait_for_members(range(count), 10.0), f"members seen by {bus.hosted}: {sorted(bus.members())}"
    return buses, transports


def node(i: int, seed: int) -> GPNode:
    out = GPNode(i, ROSTER)
    rng = np.random.default_rng(seed)
    out.fuse(rng.uniform(0, 1, (5, 2)), rng.normal(size=5))
    return out


@pytest.mark.parametrize(
    "endpoint",
    [
        "tcp/0.0.0.0:7450",
        "tcp/[::]:7450",
        "tcp/localhost:7450",
        "udp/127.0.0.1:1",
        "tcp/127.0.0.1",
        "tcp/224.0.0.224:7446",
        "tcp/127.0.0.1:99999",
    ],
)
def test_listen_endpoints_that_expose_the_flight_are_refused(endpoint):
    with pytest.raises(DistributionError, match="endpoint"):
        check_endpoint(endpoint, listen=True)


def test_settings_refuse_a_short_key_and_a_bad_prefix():
    with pytest.raises(DistributionError, match="16"):
        ZenohSettings(prefix="cfswarm/f1", key=b"short")
    with pytest.raises(DistributionError, match="prefix"):
        ZenohSettings(prefix="cfswarm/**", key=bytes(32))
    assert "key" not in repr(ZenohSettings(prefix="cfswarm/f1", key=bytes(32)).__repr__().split("prefix")[0])
    assert bytes(32).hex() not in repr(ZenohSettings(prefix="cfswarm/f1", key=bytes(32)))


def test_no_socket_is_bound_beyond_loopback(flight):
    before = set(own_sockets())
    buses, transports = agents(flight, 3)
    transports[0].start_round(1, 0)
    transports[0].publish(node(0, 1).to_message(1))
    opened = {inode: row for inode, row in own_sockets().items() if inode not in before}
    assert opened, "the sessions opened no socket at all: the check would see nothing"
    assert any(state == "0A" for _, _, state in opened.values()), "no listening socket among the sessions' sockets"
    exposed = {inode: row for inode, row in opened.items() if not is_loopback(row[0], row[1])}
    assert not exposed, f"sockets bound beyond loopback: {exposed}"
    assert not any(table.startswith("udp") for table, _, _ in opened.values()), "a UDP socket: multicast scouting?"


def test_gp_states_do_not_go_through_shared_memory(flight):
    """Zenoh's shared memory, on by default, sets up a pool per process on the first message over 3 KiB: that
    burst made the second step's states late at 30 agents (docs/distribution.md §2). With it off, a round of
    full-size states maps no Zenoh segment of /dev/shm."""
    buses, transports = agents(flight, 2)
    for step in range(1, 4):  # the pool was set up on the first large message or the ones after it
        for transport in transports:
            transport.start_round(step, 0)
        for i, transport in enumerate(transports):
            transport.publish(node(i, step).to_message(step))
        assert transports[0].wait([1], time.monotonic() + 10.0) == {1}
        assert len(transports[0].receive([1])[0].encode()) > 3072  # over the size Zenoh moves through shared memory
    segments = [line for line in Path("/proc/self/maps").read_text().splitlines() if line.endswith(".zenoh")]
    assert not segments, segments


def test_a_round_delivers_the_neighbours_states_and_they_merge(flight):
    buses, transports = agents(flight, 2)
    nodes = [node(0, 1), node(1, 2)]
    for transport in transports:
        transport.start_round(7, 0)
    for n, transport in zip(nodes, transports):
        transport.publish(n.to_message(7))
    assert transports[0].wait([1], time.monotonic() + 10.0) == {1}
    payload = transports[0].receive([1])
    assert len(payload) == 1
    assert payload[0].encode() == node(1, 2).to_message(7).encode()
    assert nodes[0].merge(payload, {1: 0.5}) == 1
    assert not buses[0].rejected


def test_a_forged_and_a_replayed_state_never_reach_a_node(flight):
    buses, transports = agents(flight, 2)
    outsider = flight.outsider()
    captured: list[bytes] = []
    outsider.declare_subscriber(f"{flight.prefix}/gp/1", lambda sample: captured.append(sample.payload.to_bytes()))
    time.sleep(0.3)  # the outsider's subscription reaches agent 1's session
    receiver = node(0, 1)
    honest = node(1, 2)
    for transport in transports:
        transport.start_round(3, 0)
    transports[1].publish(honest.to_message(3))
    assert transports[0].wait([1], time.monotonic() + 10.0) == {1}
    assert wait_until(lambda: captured), "the outsider never saw agent 1's state"
    assert receiver.merge(transports[0].receive([1]), {1: 0.5}) == 1
    before = receiver.sums.matrix.copy()

    # a forged state for the next round: well-formed, but sealed with another key
    transports[0].start_round(4, 0)
    forged_state = node(1, 99).to_message(4).encode()
    forged_key = f"{flight.prefix}/gp/1"
    outsider.put(forged_key, seal(os.urandom(32), forged_key, 1, 4, 0, forged_state))
    outsider.put(forged_key, forged_state)  # and one with no seal at all
    # agent 1's own earlier state, replayed byte for byte
    outsider.put(forged_key, captured[0])
    assert wait_until(lambda: sum(buses[0].rejected.values()) >= 3), dict(buses[0].rejected)
    assert buses[0].rejected["bad_mac"] == 1
    assert buses[0].rejected["malformed"] == 1
    assert buses[0].rejected["replay"] == 1
    assert transports[0].wait([1], time.monotonic() + 0.2) == frozenset()
    assert transports[0].receive([1]) == []
    assert receiver.merge(transports[0].receive([1]), {1: 0.5}) == 0
    np.testing.assert_array_equal(receiver.sums.matrix, before)


def test_a_sealed_state_on_another_senders_key_is_refused(flight):
    buses, transports = agents(flight, 2)
    transports[0].start_round(2, 0)
    transports[1].start_round(2, 0)
    # a member that speaks for another: agent 1's bus publishing agent 2's state
    buses[1].put("gp", 1, 2, 0, node(2, 5).to_message(2).encode())
    assert wait_until(lambda: buses[0].rejected["sender_mismatch"] == 1), dict(buses[0].rejected)
    assert transports[0].receive([1, 2]) == []


def test_a_team_hands_its_states_over_in_memory_and_refuses_a_remote_one_in_a_members_name(flight):
    """A session hosting agents 0 and 1 (docs/distribution.md §9): 0's state reaches 1 as the message itself, never
    over Zenoh; a sealed state on 0's key from another process (here one that holds the flight's key) is refused."""
    team = flight.participant((0, 1), ROSTER + (STATION,))
    other = flight.participant(2, ROSTER + (STATION,))
    transports = [ZenohTransport(team), ZenohTransport(other)]
    for bus in (team, other):
        bus.join()
    assert team.wait_for_members(ROSTER, 10.0) and other.wait_for_members(ROSTER, 10.0)
    for transport in transports:
        transport.start_round(4, 0)
    own = node(0, 1).to_message(4)
    transports[0].publish(own)
    assert transports[0].receive([0]) == [own]  # the object: nothing decoded, nothing sent to itself
    assert transports[1].wait([0], time.monotonic() + 10.0) == {0}  # and the remote agent got it over Zenoh
    twin = flight.outsider()
    key = f"{flight.prefix}/gp/0"
    twin.put(key, seal(flight.key, key, 0, 5, 0, node(0, 7).to_message(5).encode()))
    assert wait_until(lambda: team.rejected["hosted_sender"] == 1), dict(team.rejected)
    transports[0].start_round(5, 0)
    assert transports[0].receive([0]) == []
    with pytest.raises(ValueError, match="cannot speak for 2"):
        team.put("gp", 2, 5, 0, b"")


def test_a_state_of_a_closed_round_is_late_and_early_ones_wait(flight):
    buses, transports = agents(flight, 2)
    transports[0].start_round(5, 1)
    transports[1].start_round(5, 0)
    transports[1].publish(node(1, 2).to_message(5))
    assert wait_until(lambda: buses[0].rejected["late"] == 1), dict(buses[0].rejected)
    transports[1].start_round(6, 0)
    transports[1].publish(node(1, 2).to_message(6))
    assert transports[0].wait([1], time.monotonic() + 0.3) == frozenset()  # still in (5, 1)
    transports[0].start_round(6, 0)
    assert transports[0].wait([1], time.monotonic() + 10.0) == {1}


def test_membership_follows_the_liveliness_tokens(flight):
    buses, _ = agents(flight, 3)
    buses[2].close()
    assert wait_until(lambda: buses[0].members() == {0, 1}), sorted(buses[0].members())


def test_an_outsiders_token_gives_it_no_voice(flight):
    """Liveliness tokens are not sealed: an outsider can fake one (docs/distribution.md §3), so a token only
    tells who is there; whether a state is taken is the seal's decision."""
    buses, transports = agents(flight, 2)
    outsider = flight.outsider()
    token = outsider.liveliness().declare_token(f"{flight.prefix}/members/2")
    assert wait_until(lambda: 2 in buses[0].members(), 10.0)
    transports[0].start_round(1, 0)
    outsider.put(
        f"{flight.prefix}/gp/2",
        seal(os.urandom(32), f"{flight.prefix}/gp/2", 2, 1, 0, node(2, 3).to_message(1).encode()),
    )
    assert wait_until(lambda: buses[0].rejected["bad_mac"] == 1), dict(buses[0].rejected)
    assert transports[0].receive([2]) == []
    token.undeclare()
    assert wait_until(lambda: 2 not in buses[0].members(), 10.0)


def test_flight_key_files(tmp_path):
    from cfswarm.consensus.zenoh_transport import read_flight_key, write_flight_key

    path = tmp_path / "flight.key"
    write_flight_key(path)
    assert oct(path.stat().st_mode & 0o777) == "0o600"
    key = read_flight_key(path)
    assert len(key) == 32
    with pytest.raises(FileExistsError):
        write_flight_key(path)  # never overwrites the key of a flight
    path.chmod(0o644)
    with pytest.raises(DistributionError, match="chmod 600"):
        read_flight_key(path)
    bad = tmp_path / "bad.key"
    bad.write_text("not hex at all\n")
    bad.chmod(0o600)
    with pytest.raises(DistributionError, match="hex") as refused:
        read_flight_key(bad)
    assert "not hex" not in str(refused.value)
    with pytest.raises(DistributionError, match="cannot be read"):
        read_flight_key(tmp_path / "missing.key")
    with pytest.raises(DistributionError, match="not a key file"):  # not an endless read
        read_flight_key(Path("/dev/zero"))
