"""Connection sequence with unmodified cflib: TOCs, cache, params, sessions, probes (docs/crtp.md §1)."""

from __future__ import annotations

import struct
import time

import pytest

from cfswarm.deploy.virtual import VirtualSwarm
from cfswarm.deploy.virtual.toc import toc_crc


def test_cflib_connects_uncached_then_cached_and_reads_every_param(swarm, connect):
    vcf = swarm.crazyflies[0]
    t0 = time.monotonic()
    with connect(swarm.uris[0]) as scf:
        uncached = time.monotonic() - t0
        params = scf.cf.param
        assert scf.cf.platform.get_protocol_version() == 12
        for spec in vcf.params.toc.entries:
            assert params.get_value(spec.full_name) == str(vcf.params.get(spec.full_name)), spec.full_name
        log_names = {f"{group}.{name}" for group, names in scf.cf.log.toc.toc.items() for name in names}
        assert {"stateEstimate.x", "kalman.varPX", "pm.vbatMV", "supervisor.info", "locSrv.qw"} <= log_names
    toc_requests = vcf.stats.counts[(5, 0)] + vcf.stats.counts[(2, 0)]
    t0 = time.monotonic()
    with connect(swarm.uris[0]) as scf:
        cached = time.monotonic() - t0
        assert scf.cf.param.get_value("cpu.flash") == "1024"
    # A cache hit asks for the TOC info only, never the items.
    assert vcf.stats.counts[(5, 0)] + vcf.stats.counts[(2, 0)] == toc_requests + 2
    assert uncached < 5.0 and cached < 5.0  # generous; bench/bench_virtual.py measures them


def test_toc_crcs_are_distinct_stable_and_structural(swarm):
    a, b = swarm.crazyflies
    assert a.log_service.toc.crc == b.log_service.toc.crc
    assert a.params.toc.crc == b.params.toc.crc
    assert a.log_service.toc.crc != a.params.toc.crc
    before = a.params.toc.crc
    a.params.set(a.params.toc.ident("ring.effect"), 3)
    assert a.params.toc.crc == before  # values never enter the CRC
    entries = list(a.params.toc.entries)
    assert toc_crc("param", entries[::-1]) != before  # order does


def test_log_and_param_toc_info_replies_have_exact_layouts(raw, swarm):
    vcf = swarm.crazyflies[0]
    count, crc, max_blocks, max_ops = struct.unpack("<HIBB", raw.request(5, 0, b"\x03")[1:])
    assert (count, crc, max_blocks, max_ops) == (len(vcf.log_service.toc), vcf.log_service.toc.crc, 16, 128)
    reply = raw.request(2, 0, b"\x03")
    assert len(reply) == 7 and struct.unpack("<HI", reply[1:]) == (len(vcf.params.toc), vcf.params.toc.crc)
    item = raw.request(5, 0, struct.pack("<BH", 2, 0))
    assert item[:4] == struct.pack("<BHB", 2, 0, 7) and item[4:] == b"stateEstimate\0x\0"
    assert raw.request(13, 1, b"\x00") == struct.pack("<Bi", 0, 12)
    assert raw.request(15, 1, b"\x00")[:18] == b"Bitcraze Crazyflie"
    assert raw.request(5, 1, b"\x05") == b"\x05\x00\x00"  # log reset: always 3 bytes


def test_probe_is_answered_and_does_not_take_over_a_live_session(swarm, connect, raw_link):
    vcf = swarm.crazyflies[0]
    with connect(swarm.uris[0]) as scf:
        sessions = set(vcf.sessions)
        probe = raw_link(swarm.uris[0])
        probe.send_raw(b"\xff")
        assert probe.receive() is not None
        assert set(vcf.sessions) == sessions
        assert scf.cf.param.get_value("ring.effect") == "6"
    assert vcf.stats.probes == 1


def test_two_swarms_side_by_side_get_their_own_ports(raw_link):
    with VirtualSwarm(count=2, base_port=0) as one, VirtualSwarm(count=2, base_port=0) as two:
        assert len(set(one.uris) | set(two.uris)) == 4
        for uri in one.uris + two.uris:
            assert raw_link(uri).ping() is not None


def test_bind_conflict_names_the_port_and_the_fix():
    with VirtualSwarm(count=1, base_port=0) as one:
        port = int(one.uris[0].rsplit(":", 1)[1])
        try:
            VirtualSwarm(count=1, base_port=port).start()
        except OSError as exc:
            assert str(port) in str(exc) and "--base-port" in str(exc)
        else:
            raise AssertionError("a second swarm on a taken port must fail")


def test_connection_is_served_while_physics_lags(swarm, connect):
    """Each physics step made 30 ms slow (longer than the 20 ms a step may integrate when behind, so physics falls
    further behind every turn): cflib still connects and talks."""
    real_step = swarm.physics.step

    def slow_step(*args):
        time.sleep(0.03)
        real_step(*args)

    swarm.physics.step = slow_step
    t0 = time.monotonic()
    with connect(swarm.uris[1]) as scf:
        assert scf.cf.param.get_value("cpu.flash") == "1024"
    assert time.monotonic() - t0 < 15.0
    assert swarm.physics_overruns > 0


def test_bad_construction_arguments_are_refused_clearly():
    from cfswarm.mocap.truth import TruthBoard

    with pytest.raises(ValueError, match="IPv4"):
        VirtualSwarm(count=1, host="localhost")
    with pytest.raises(ValueError, match="start positions"):
        VirtualSwarm(count=2, start_positions=[(0, 0, 0)])
    board = TruthBoard.create(["cf1"])
    try:
        with pytest.raises(ValueError, match="cf2"):
            VirtualSwarm(count=2, truth_board=board)
    finally:
        board.close()


def test_cflib_swarm_with_cached_factory_drives_the_virtual_swarm(tmp_path):
    from cflib.crazyflie.swarm import CachedCfFactory, Swarm

    with VirtualSwarm(count=3, base_port=0) as virtual:
        with Swarm(virtual.uris, factory=CachedCfFactory(rw_cache=str(tmp_path))) as swarm:
            positions = swarm.get_estimated_positions()
            assert {uri: (p.x, p.y, p.z) for uri, p in positions.items()} == {
                cf.uri: pytest.approx(cf.estimated_position, abs=1e-3) for cf in virtual.crazyflies
            }
            swarm.parallel_safe(lambda scf: scf.cf.param.set_value("led.bitmask", 3))
            assert virtual.wait_until(lambda: all(cf.params.get("led.bitmask") == 3 for cf in virtual.crazyflies), 2.0)
