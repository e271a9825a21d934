"""Bad input over raw UDP: handled as the firmware does, counted, and never stalls anyone (issue 2 §2)."""

from __future__ import annotations

import random
import struct

from cfswarm.deploy.virtual.crazyflie import LinkStats


def _still_serving(raw, swarm, vcf_index=0) -> None:
    assert raw.ping() is not None
    ident = swarm.crazyflies[vcf_index].params.toc.ident("cpu.flash")
    assert raw.request(2, 1, struct.pack("<H", ident)) == struct.pack("<HBH", ident, 0, 1024)


def test_empty_oversized_and_unknown_datagrams_are_counted(raw, swarm):
    vcf = swarm.crazyflies[0]
    raw.send_raw(b"")
    raw.send_raw(bytes(100))
    raw.send(1, 0, b"\x01\x02")  # port 1 has no service
    raw.send(12, 2, b"")
    raw.send(5, 3, b"\x00")  # log has no channel 3
    raw.send(7, 0, b"\x07\x00")  # a position setpoint cut short
    raw.send(7, 0, b"\x63" + bytes(16))  # unknown setpoint type
    raw.send(2, 1, b"")  # param read without an id
    _still_serving(raw, swarm)
    stats: LinkStats = vcf.stats
    assert stats.garbled >= 5 and stats.unknown_port == 2 and stats.unknown_channel == 1
    assert swarm.loop_errors == 0


def test_out_of_range_ids_get_the_firmware_answers(raw, swarm):
    vcf = swarm.crazyflies[0]
    assert raw.request(5, 0, struct.pack("<BH", 2, 9999)) == b"\x02"  # F: [cmd] only
    assert raw.request(2, 0, struct.pack("<BH", 2, 9999)) == b"\x02"
    assert raw.request(4, 1, struct.pack("<BIB", 0, 4090, 20)) == struct.pack("<BIB", 0, 4090, 5)  # EIO
    assert raw.request(4, 1, struct.pack("<BIB", 7, 0, 4)) == struct.pack("<BIB", 7, 0, 5)
    assert raw.request(4, 0, b"\x02\x09") == b"\x02\x09"  # mem info past the count: id only
    assert vcf.stats.out_of_range >= 2
    _still_serving(raw, swarm)


def test_random_garbage_on_every_port_never_stalls_the_swarm(swarm, raw_link):
    rng = random.Random(1234)
    victim, neighbour = (raw_link(uri) for uri in swarm.uris)
    for _ in range(3000):
        length = rng.choice((0, 1, 2, 3, 5, 8, 14, 20, 31, 32, 64))
        victim.send_raw(bytes(rng.getrandbits(8) for _ in range(length)))
    # Whatever that did to the first vehicle's state, both still answer.
    victim.drain()
    for link, index in ((victim, 0), (neighbour, 1)):
        _still_serving(link, swarm, index)
    assert swarm.loop_errors == 0
    # The kernel's receive buffer (rmem_max) may overflow under a flood like this; what arrives is served.
    assert swarm.crazyflies[0].stats.rx >= 1000
    assert swarm.running
