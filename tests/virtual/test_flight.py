"""Flying through unmodified cflib: high-level commander, trajectories, streaming, watchdogs, supervisor."""

from __future__ import annotations

import math
import struct
import time

import numpy as np
import pytest
from cflib.crazyflie.mem import MemoryElement, Poly4D
from cflib.utils.reset_estimator import reset_estimator

from cfswarm.deploy.virtual import VirtualSwarm
from cfswarm.deploy.virtual.supervisor import Bit


def _near(actual, expected, tol):
    return np.linalg.norm(np.subtract(actual, expected)) < tol


def test_takeoff_go_to_land_with_mocap(swarm, connect, mocap):
    vcf = swarm.crazyflies[1]
    start = vcf.true_position
    with connect(swarm.uris[1]) as scf:
        mocap(scf, vcf)
        hl = scf.cf.high_level_commander
        hl.takeoff(1.0, 1.5)
        assert swarm.wait_until(lambda: vcf.is_flying, 1.0)
        assert swarm.wait_until(lambda: _near(vcf.true_position, (start[0], start[1], 1.0), 0.05), 4.0)
        assert swarm.wait_until(lambda: scf.cf.supervisor.is_flying and scf.cf.supervisor.hl_control_active, 2.0)
        hl.go_to(start[0] + 0.5, start[1] - 0.5, 1.2, math.pi / 2, 2.0)
        assert swarm.wait_until(lambda: _near(vcf.true_position, (start[0] + 0.5, start[1] - 0.5, 1.2), 0.05), 4.0)
        assert _near(vcf.estimated_position, vcf.true_position, 0.02)

        def yaw_deg():
            qx, qy, qz, qw = vcf.true_quaternion
            return math.degrees(math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz)))

        assert swarm.wait_until(lambda: abs(yaw_deg() - 90) < 3, 3.0), yaw_deg()
        assert swarm.wait_until(lambda: scf.cf.supervisor.hl_traj_finished, 2.0)
        hl.land(0.0, 2.0)
        assert swarm.wait_until(lambda: vcf.high_level.state.name == "IDLE", 3.0)  # the plan ended, motors off
        assert swarm.wait_until(lambda: vcf.true_position[2] == pytest.approx(0.0, abs=1e-6), 1.0)
        assert vcf.is_flying  # at rest, and F holds it 2 s after the motors stopped (docs/lab-path.md §11)
        assert swarm.wait_until(lambda: not vcf.is_flying and not scf.cf.supervisor.is_flying, 3.0)
        assert not vcf.supervisor.crashed


def test_uploaded_poly4d_trajectory_is_flown(swarm, connect, mocap):
    vcf = swarm.crazyflies[0]
    # A 2 s piece: x(t) = 0.25 t (ramps 0 -> 0.5 m), z constant 1 m.
    piece = Poly4D(
        2.0,
        Poly4D.Poly([0.0, 0.25] + [0.0] * 6),
        Poly4D.Poly([0.0] * 8),
        Poly4D.Poly([1.0] + [0.0] * 7),
        Poly4D.Poly([0.0] * 8),
    )
    with connect(swarm.uris[0]) as scf:
        mocap(scf, vcf)
        memory = scf.cf.mem.get_mems(MemoryElement.TYPE_TRAJ)[0]
        memory.trajectory = [piece]
        assert memory.write_data_sync()
        expected = struct.pack("<32ff", *([0.0, 0.25] + [0.0] * 14 + [1.0] + [0.0] * 15), 2.0)
        assert bytes(vcf.memory.trajectory[:132]) == expected
        hl = scf.cf.high_level_commander
        hl.define_trajectory(3, 0, 1)
        hl.takeoff(1.0, 1.5)
        assert swarm.wait_until(lambda: vcf.true_position[2] > 0.97 and vcf.high_level.state.name == "FLYING", 4.0)
        hl.start_trajectory(3, time_scale=1.0, relative_position=True)
        x0 = vcf.true_position[0]
        time.sleep(1.0)
        assert 0.1 < vcf.true_position[0] - x0 < 0.4  # under way, about halfway
        assert swarm.wait_until(lambda: vcf.high_level.trajectory_finished, 3.0)
        time.sleep(0.3)
        assert vcf.true_position[0] - x0 == pytest.approx(0.5, abs=0.05)
        assert vcf.true_position[2] == pytest.approx(1.0, abs=0.05)
        assert swarm.wait_until(lambda: scf.cf.supervisor.hl_traj_finished, 2.0)
        hl.land(0.0, 1.5)
        assert swarm.wait_until(lambda: not vcf.is_flying, 5.0)  # the landing, then F's 2 s hysteresis


def test_trajectory_memory_reads_back_what_was_written(swarm, connect, raw_link):
    vcf = swarm.crazyflies[0]
    with connect(swarm.uris[0]) as scf:
        memory = scf.cf.mem.get_mems(MemoryElement.TYPE_TRAJ)[0]
        assert memory.size == 4096
        pieces = [
            Poly4D(
                1.0 + i,
                Poly4D.Poly([float(i)] * 8),
                Poly4D.Poly([0.5] * 8),
                Poly4D.Poly([1.0] * 8),
                Poly4D.Poly([0.0] * 8),
            )
            for i in range(3)
        ]
        memory.trajectory = pieces
        assert memory.write_data_sync()
    raw_bytes = bytes(vcf.memory.trajectory[: 3 * 132])
    assert (
        struct.unpack_from("<32ff", raw_bytes, 132)[0] == 1.0 and struct.unpack_from("<32ff", raw_bytes, 132)[32] == 2.0
    )
    raw = raw_link(swarm.uris[0])  # mem read, p4/c1, in chunks of at most 24 bytes
    chunks = [raw.request(4, 1, struct.pack("<BIB", 0, addr, 24)) for addr in range(0, 3 * 132, 24)]
    assert all(c[:6] == struct.pack("<BIB", 0, addr, 0) for c, addr in zip(chunks, range(0, 3 * 132, 24)))
    assert b"".join(c[6:] for c in chunks)[: 3 * 132] == raw_bytes


def test_velocity_streaming_then_watchdogs_level_out_and_lock(swarm, connect, mocap):
    vcf = swarm.crazyflies[0]
    with connect(swarm.uris[0]) as scf:
        mocap(scf, vcf)
        commander = scf.cf.commander
        for _ in range(60):  # climb at 0.5 m/s for 1.2 s
            commander.send_velocity_world_setpoint(0.0, 0.0, 0.5, 0.0)
            time.sleep(0.02)
        for _ in range(50):  # then 0.4 m/s along x for 1 s
            commander.send_velocity_world_setpoint(0.4, 0.0, 0.0, 0.0)
            time.sleep(0.02)
        assert vcf.is_flying and vcf.true_velocity[0] == pytest.approx(0.4, abs=0.08)
        z = vcf.true_position[2]
        assert z > 0.4
        time.sleep(0.8)  # past 500 ms: level out, still flying, horizontal velocity decays under drag only
        assert vcf.is_flying and not vcf.is_locked
        assert vcf.physics.targets.tilt_mode[0] and vcf.physics.targets.tilt_rad[0].tolist() == [0.0, 0.0]
        assert swarm.wait_until(lambda: vcf.is_locked, 2.0)  # past 2000 ms: motors off, locked
        assert vcf.supervisor.lock_reason.startswith("commander watchdog")
        assert swarm.wait_until(lambda: not vcf.is_flying, 5.0)
        assert swarm.wait_until(lambda: scf.cf.supervisor.is_locked, 2.0)
        commander.send_hover_setpoint(0.0, 0.0, 0.0, 0.5)
        time.sleep(0.3)
        assert not vcf.is_flying  # locked until reboot
    vcf.reboot()
    assert swarm.wait_until(lambda: not vcf.is_locked, 1.0)


def test_hover_setpoints_then_notify_stop_hands_over_to_high_level(swarm, connect, mocap):
    vcf = swarm.crazyflies[0]
    with connect(swarm.uris[0]) as scf:
        mocap(scf, vcf)
        for _ in range(100):
            scf.cf.commander.send_hover_setpoint(0.0, 0.0, 0.0, 0.6)
            time.sleep(0.02)
        assert vcf.true_position[2] == pytest.approx(0.6, abs=0.05)
        scf.cf.high_level_commander.go_to(0.0, 0.0, 0.9, 0.0, 1.0)
        time.sleep(0.5)
        assert vcf.true_position[2] < 0.7  # CRTP priority still holds: the HL plan is not flown
        scf.cf.commander.send_notify_setpoint_stop()
        scf.cf.high_level_commander.go_to(0.0, 0.0, 0.9, 0.0, 1.0)
        time.sleep(1.5)
        assert vcf.true_position[2] == pytest.approx(0.9, abs=0.05)
        assert not vcf.is_locked  # the HL refreshes the watchdog itself
        scf.cf.high_level_commander.land(0.0, 1.5)
        assert swarm.wait_until(lambda: not vcf.is_flying, 5.0)


def test_emergency_stop_and_keep_alive_watchdog(swarm, connect, mocap):
    a, b = swarm.crazyflies
    with connect(swarm.uris[0]) as one, connect(swarm.uris[1]) as two:
        mocap(one, a)
        mocap(two, b)
        one.cf.high_level_commander.takeoff(0.5, 1.0)
        two.cf.high_level_commander.takeoff(0.5, 1.0)
        time.sleep(1.3)
        assert a.is_flying and b.is_flying
        one.cf.supervisor.send_emergency_stop()
        assert swarm.wait_until(lambda: a.is_locked, 0.5)
        for _ in range(5):  # the watchdog, fed every 0.3 s, holds
            two.cf.supervisor.send_emergency_stop_watchdog()
            time.sleep(0.3)
        assert b.is_flying and not b.is_locked
        assert swarm.wait_until(lambda: b.is_locked, 1.5)  # stop feeding: fires after 1 s
        assert b.supervisor.lock_reason == "emergency-stop watchdog expired"
        assert swarm.wait_until(lambda: not a.is_flying and not b.is_flying, 5.0)


def test_explicit_arming_and_crash_recovery():
    with VirtualSwarm(count=1, base_port=0, require_arming=True) as swarm:
        vcf = swarm.crazyflies[0]
        assert not vcf.supervisor.armed and not vcf.supervisor_bits & (1 << Bit.AUTO_ARM)
        vcf.supervisor.tumbled = False
        vcf.supervisor.crashed = True
        assert not vcf.supervisor.can_fly
        assert vcf.supervisor.request_crash_recovery() and not vcf.supervisor.crashed
        assert vcf.supervisor.request_arming(True, time.monotonic()) and vcf.supervisor.can_fly


def test_cflib_arming_request_and_reset_estimator_with_mocap(connect, mocap):
    with VirtualSwarm(count=1, base_port=0, require_arming=True, start_positions=[(1.0, -1.0, 0.0)]) as swarm:
        vcf = swarm.crazyflies[0]
        with connect(swarm.uris[0]) as scf:
            mocap(scf, vcf)
            assert not scf.cf.supervisor.is_armed
            scf.cf.supervisor.send_arming_request(True)
            assert swarm.wait_until(lambda: vcf.supervisor.armed, 1.0)
            # cflib caches the bitfield for 0.1 s and gives up on a fetch after 0.2 s.
            assert swarm.wait_until(lambda: scf.cf.supervisor.is_armed and scf.cf.supervisor.can_fly, 2.0)
            t0 = time.monotonic()
            reset_estimator(scf)  # needs converging kalman.varP*
            assert time.monotonic() - t0 < 12.0
            assert _near(vcf.estimated_position, (1.0, -1.0, 0.0), 0.01)


def test_stabilizer_stop_param_is_an_emergency_stop(swarm, connect, mocap):
    vcf = swarm.crazyflies[0]
    with connect(swarm.uris[0]) as scf:
        mocap(scf, vcf)
        scf.cf.high_level_commander.takeoff(0.5, 1.0)
        time.sleep(1.2)
        scf.cf.param.set_value("stabilizer.stop", 1)
        assert swarm.wait_until(lambda: vcf.is_locked, 1.0)
        assert vcf.supervisor.lock_reason == "stabilizer.stop"
        assert swarm.wait_until(lambda: not vcf.is_flying, 5.0)  # fell
        scf.cf.high_level_commander.takeoff(0.5, 1.0)
        time.sleep(0.5)
        assert not vcf.is_flying and not vcf.high_level.active  # refused (EBUSY) while locked


def test_crash_then_recovery_through_cflib(swarm, connect, mocap):
    vcf = swarm.crazyflies[0]
    with connect(swarm.uris[0]) as scf:
        mocap(scf, vcf)
        scf.cf.high_level_commander.takeoff(1.0, 1.0)
        time.sleep(1.3)
        vcf.physics.motor_failed[vcf.index] = True  # a momentary motor cut: it drops and crashes
        assert swarm.wait_until(lambda: vcf.supervisor.crashed, 2.0)
        vcf.physics.motor_failed[vcf.index] = False
        scf.cf.supervisor.send_crash_recovery_request()
        time.sleep(0.2)
        assert vcf.supervisor.crashed  # still tumbled: recovery refused
        assert swarm.wait_until(lambda: not vcf.supervisor.tumbled, 3.0)
        scf.cf.supervisor.send_crash_recovery_request()
        assert swarm.wait_until(lambda: not vcf.supervisor.crashed, 1.0)
        assert swarm.wait_until(lambda: scf.cf.supervisor.can_fly, 2.0)  # cflib waits 0.2 s per fetch
        scf.cf.high_level_commander.takeoff(0.5, 1.0)
        assert swarm.wait_until(lambda: vcf.is_flying, 1.5)
        scf.cf.high_level_commander.land(0.0, 1.0)
