"""Param port with real cflib and raw requests: read, write echo, types, persistence, push (docs/crtp.md §3)."""

from __future__ import annotations

import struct
import threading

import pytest

ENOENT = 2


def test_write_and_read_back_every_type(swarm, connect):
    vcf = swarm.crazyflies[0]
    values = {
        "typeTest.u8": 7,
        "typeTest.u16": 65000,
        "typeTest.u32": 123456789,
        "typeTest.u64": 2**50,
        "typeTest.i8": -7,
        "typeTest.i16": -1234,
        "typeTest.i32": -123456,
        "typeTest.i64": -(2**50),
        "typeTest.fp16": 0.25,
        "typeTest.float": -1.5,
        "typeTest.double": 1e-12,
    }
    with connect(swarm.uris[0]) as scf:
        param = scf.cf.param
        for name, value in values.items():
            param.set_value(name, value)
        for name, value in values.items():
            assert swarm.wait_until(lambda name=name, value=value: vcf.params.get(name) == value, timeout_s=2.0), name
            # cflib's get_value reads its cache, which takes the value from the write's echo on its own thread: on a
            # loaded machine the Crazyflie holds the value before cflib has read the echo (1.5, the default, seen)
            assert swarm.wait_until(
                lambda name=name, value=value: float(param.get_value(name)) == pytest.approx(value), timeout_s=2.0
            ), f"{name}: cflib has {param.get_value(name)}"
    with connect(swarm.uris[0]) as scf:  # read from the Crazyflie again on a new connection
        for name, value in values.items():
            assert float(scf.cf.param.get_value(name)) == pytest.approx(value), name


def test_write_is_echoed_byte_for_byte_and_readonly_unknown_handled(raw, swarm):
    toc = swarm.crazyflies[0].params.toc
    ident = toc.ident("pid_attitude.pitch_kd")
    request = struct.pack("<Hf", ident, 0.75)
    assert raw.request(2, 2, request) == request
    assert raw.request(2, 1, struct.pack("<H", ident)) == struct.pack("<HBf", ident, 0, 0.75)
    flash = toc.ident("cpu.flash")
    raw.send(2, 2, struct.pack("<HH", flash, 5))
    assert raw.receive(0.3) is None  # F sends nothing for a read-only param
    assert swarm.crazyflies[0].params.get("cpu.flash") == 1024
    assert raw.request(2, 1, struct.pack("<H", 5000)) == struct.pack("<HB", 5000, ENOENT)
    assert swarm.crazyflies[0].stats.out_of_range == 1


def test_extended_types_and_defaults_over_raw_misc(raw, swarm):
    toc = swarm.crazyflies[0].params.toc
    ring = toc.ident("ring.effect")
    plain = toc.ident("led.bitmask")
    assert toc.entries[ring].toc_type_byte & 0x10 and not toc.entries[plain].toc_type_byte & 0x10
    assert raw.request(2, 3, struct.pack("<BH", 7, ring)) == struct.pack("<BHBB", 7, ring, 0, 1)
    assert raw.request(2, 3, struct.pack("<BH", 7, 999)) == struct.pack("<BHB", 7, 999, ENOENT)
    assert raw.request(2, 3, struct.pack("<BH", 8, ring)) == struct.pack("<BHBB", 8, ring, 0, 6)


def test_persistent_store_survives_reboot_and_clear_restores_default(swarm, connect):
    vcf = swarm.crazyflies[0]
    with connect(swarm.uris[0]) as scf:
        param = scf.cf.param
        done = threading.Event()
        results = {}

        def callback(name, value):
            results[name] = value
            done.set()

        param.set_value("ring.effect", 10)
        assert swarm.wait_until(lambda: vcf.params.get("ring.effect") == 10, timeout_s=2.0)
        param.persistent_store("ring.effect", callback)
        assert done.wait(2.0) and results["ring.effect"] is True
        done.clear()
        param.persistent_get_state("ring.effect", callback)
        assert done.wait(2.0)
        state = results["ring.effect"]
        assert state.is_stored and state.default_value == 6 and state.stored_value == 10
        done.clear()
        param.get_default_value("ring.effect", callback)
        assert done.wait(2.0) and results["ring.effect"] == 6
        param.set_value("ring.effect", 3)
        assert swarm.wait_until(lambda: vcf.params.get("ring.effect") == 3, timeout_s=2.0)
    vcf.reboot()
    assert swarm.wait_until(lambda: vcf.params.get("ring.effect") == 10, timeout_s=2.0)  # stored value loaded
    assert vcf.params.get("pid_attitude.pitch_kd") == 0.0
    with connect(swarm.uris[0]) as scf:
        assert scf.cf.param.get_value("ring.effect") == "10"
        done = threading.Event()
        scf.cf.param.persistent_clear("ring.effect", lambda name, ok: done.set())
        assert done.wait(2.0)
    vcf.reboot()
    assert swarm.wait_until(lambda: vcf.params.get("ring.effect") == 6, timeout_s=2.0)


def test_value_updated_push_reaches_cflib_cache_and_callbacks(swarm, connect):
    vcf = swarm.crazyflies[0]
    with connect(swarm.uris[0]) as scf:
        seen = threading.Event()
        scf.cf.param.add_update_callback(group="led", name="bitmask", cb=lambda name, value: seen.set())
        vcf.set_param("led.bitmask", 42)
        assert seen.wait(2.0)
        assert scf.cf.param.get_value("led.bitmask") == "42"


def test_persistent_commands_on_a_plain_param_answer_enoent(raw, swarm):
    plain = swarm.crazyflies[0].params.toc.ident("led.bitmask")
    for cmd in (3, 4, 5):
        assert raw.request(2, 3, struct.pack("<BH", cmd, plain)) == struct.pack("<BHB", cmd, plain, ENOENT)
