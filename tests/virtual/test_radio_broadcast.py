"""Packed positions and poses against the firmware's layout (docs/radio-model.md §5), and broadcast through
the virtual radio: every Crazyflie of the radio hears it and keeps only its own entry."""

from __future__ import annotations

import math
import socket
import struct
import threading
import time

import pytest

from cfswarm.deploy.pose_forwarding import BroadcastPoseForwarder
from cfswarm.deploy.radio.broadcast import UdpBroadcaster, encode_poses, encode_positions
from cfswarm.deploy.virtual import VirtualSwarm, localization
from cfswarm.deploy.virtual.crazyflie import Broadcast
from cfswarm.mocap.frame import BodyPose, MocapFrame
from cfswarm.mocap.tracker import Tracker


def test_packed_positions_are_the_firmware_items_four_per_packet():
    entries = [(1, (1.0, -2.0, 0.5))] + [(k, (0.0, 0.0, 0.001 * k)) for k in range(2, 6)]
    packets = encode_positions(entries)
    # port 6 channel 2 (EXT_POSITION_PACKED), link bits set as cflib sets them; then {u8 id; i16 x, y, z mm}
    assert packets[0].hex() == ("6e" + "01e80330f8f401" + "02000000000200" + "03000000000300" + "04000000000400")
    assert packets[1].hex() == "6e" + "05000000000500"
    assert all(len(p) <= 31 for p in packets)


def test_packed_poses_are_type_9_two_per_packet_with_the_firmware_quaternion():
    packets = encode_poses([(7, (0.25, 0.0, -1.0), (0.0, 0.0, 0.0, 1.0))] * 3)
    # port 6 channel 1 (generic), type 9, then {u8 id; i16 x, y, z mm; u32 quat}: identity = largest index 3
    item = "07" + "fa00" + "0000" + "18fc" + "000000c0"
    assert packets[0].hex() == "6d09" + item + item
    assert packets[1].hex() == "6d09" + item
    assert len(packets[0]) == 2 + 2 * 11


def test_entries_a_packet_cannot_carry_are_left_out():
    assert encode_positions([(1, (math.nan, 0.0, 0.0)), (2, (40.0, 0.0, 0.0))]) == []
    assert encode_poses([(1, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0))]) == []


def test_the_virtual_firmware_reads_its_own_entry_of_a_packed_pose():
    half = math.sqrt(0.5)
    packet = encode_poses([(3, (0.1, 0.2, 0.3), (0.0, 0.0, half, half)), (4, (-1.0, 2.0, 0.5), (0.0, 0.0, 0.0, 1.0))])[
        0
    ]
    entries = localization.packed_entries(packet[0] & 3, packet[1:])
    assert sorted(entries) == [3, 4] and all(len(own) == 1 for own in entries.values())
    assert entries[4][0].position == pytest.approx((-1.0, 2.0, 0.5))
    assert entries[3][0].quaternion == pytest.approx((0.0, 0.0, half, half), abs=2e-3)


def test_a_crazyflie_applies_every_entry_with_its_id_in_order_and_none_other():
    """F's packed handlers loop over all the items and enqueue each one that carries the Crazyflie's id."""
    packet = encode_positions([(2, (0.1, 0.0, 0.0)), (1, (0.5, 0.0, 0.0)), (2, (0.2, 0.0, 0.0))])[0]
    with VirtualSwarm(count=1, base_port=0, radio_ids=[2]) as swarm:
        cf = swarm.crazyflies[0]
        applied = []
        measure = swarm.estimator.measure_position
        swarm.estimator.measure_position = lambda i, p, s: (applied.append(tuple(p)), measure(i, p, s))
        cf.call_soon(lambda now: cf.on_broadcast(Broadcast(packet), now))
        swarm._wake()
        assert swarm.wait_until(lambda: len(applied) == 2, 1.0), applied
    assert applied == [pytest.approx((0.1, 0.0, 0.0)), pytest.approx((0.2, 0.0, 0.0))]
    assert cf.last_ext_position.tolist() == pytest.approx([0.2, 0.0, 0.0])
    assert Broadcast(b"").packet is None and Broadcast(bytes((0xF3,))).packet is None  # dropped unread


def test_broadcast_forwarder_reaches_every_crazyflie_of_its_radio():
    names = [f"cf{k}" for k in range(1, 7)]
    radios = ["radio://0/80/2M"] * 4 + ["radio://1/90/2M"] * 2
    ids = [1, 2, 3, 4, 1, 2]
    with VirtualSwarm(count=6, base_port=0, body_names=names, radios=radios, radio_ids=ids) as swarm:
        tracker = Tracker({n: n for n in names})
        groups = {"radio://0/80/2M": list(zip(names[:4], ids[:4])), "radio://1/90/2M": list(zip(names[4:], ids[4:]))}
        broadcasters = {radio: UdpBroadcaster(radio, uri) for radio, uri in swarm.broadcast_uris.items()}
        assert all(b._sock.getsockname()[0] == "127.0.0.1" for b in broadcasters.values())  # not 0.0.0.0
        forwarder = BroadcastPoseForwarder(groups, broadcasters, tracker)
        try:
            bodies = {n: BodyPose((0.1 * k, -0.2 * k, 0.3), (0.0, 0.0, 0.0, 1.0), True) for k, n in enumerate(names)}
            forwarder.forward(tracker.update(MocapFrame(1_000_000, bodies)))
            assert swarm.wait_until(
                lambda: (
                    all(cf.stats.broadcasts >= 2 for cf in swarm.crazyflies[:4])
                    and all(cf.stats.broadcasts >= 1 for cf in swarm.crazyflies[4:])
                ),
                2.0,
            )
        finally:
            forwarder.close()
        for k, cf in enumerate(swarm.crazyflies):
            assert cf.last_ext_position.tolist() == pytest.approx([0.1 * k, -0.2 * k, 0.3], abs=1e-3)
        stats = {s["radio"]: s for s in swarm.radio_stats()}
        assert stats["radio://0/80/2M"]["broadcasts"] == 2 and stats["radio://1/90/2M"]["broadcasts"] == 1
        assert forwarder.stats.packets == 3 and set(forwarder.stats.sent.values()) == {1}


def test_a_busy_dongle_never_holds_up_the_tick_and_the_newest_frame_wins():
    import threading
    import time

    from cfswarm.deploy.radio.broadcast import LatestFrameSender

    sent, release = [], threading.Event()

    def slow_dongle(packets):  # the first frame waits for the dongle until released
        release.wait(2.0)
        sent.append(packets)

    sender = LatestFrameSender("radio://0/80/2M", slow_dongle)
    try:
        started = time.monotonic()
        for frame in range(5):
            sender.send([bytes((frame,))])
            time.sleep(0.01)  # the sender thread takes frame 0 and blocks in the dongle
        assert time.monotonic() - started < 0.5  # the tick's sends returned at once
        release.set()
        deadline = time.monotonic() + 2.0
        while len(sent) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        sender.close()
    assert sent == [[b"\x00"], [b"\x04"]]  # frames 1-3 were replaced by newer ones while the dongle was busy
    assert sender.replaced == 3


def test_a_pose_broadcast_is_delivered_before_the_turns_unicast_datagrams_are_read():
    """A frame's poses must not wait for the 49 Crazyflies' own traffic of the same loop turn (BENCHMARKS.md, swarm
    scale): a broadcast and a unicast datagram that arrive together are served broadcast first."""
    radio = "radio://0/80/2M"
    with VirtualSwarm(count=2, base_port=0, radios=[radio, radio], radio_ids=[1, 2]) as swarm:
        order = []
        unicast_cf = swarm.crazyflies[1]
        read = unicast_cf.on_readable
        unicast_cf.on_readable = lambda now: (order.append("unicast"), read(now))
        measure = swarm.estimator.measure_position
        swarm.estimator.measure_position = lambda i, p, s: (order.append("pose"), measure(i, p, s))
        busy = threading.Event()
        # Hold the loop in one turn while both datagrams arrive, so that the next turn finds both readable.
        swarm.crazyflies[0].call_soon(lambda now: (busy.set(), time.sleep(0.1)))
        swarm._wake()
        assert busy.wait(1.0)
        host, port = swarm.broadcast_uris[radio].removeprefix("udp://").rsplit(":", 1)
        client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            client.bind(("127.0.0.1", 0))
            client.sendto(bytes((0x7C,)) + struct.pack("<Bffff", 1, 0.0, 0.0, 0.0, 0.0), _address(unicast_cf.uri))
            client.sendto(encode_positions([(1, (0.3, 0.0, 0.0))])[0], (host, int(port)))
            assert swarm.wait_until(lambda: "pose" in order and "unicast" in order, 2.0), order
        finally:
            client.close()
    assert order.index("pose") < order.index("unicast"), order


def _address(uri: str) -> tuple[str, int]:
    host, port = uri.removeprefix("udp://").rsplit(":", 1)
    return host, int(port)
