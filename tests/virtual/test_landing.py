"""What ends a flight in the virtual Crazyflie under load (docs/lab-path.md §6.2): physics keeps stepping however busy the
event loop is, and an idle planner's null setpoint (F crtp_commander_high_level.c) stops the motors at once."""

from __future__ import annotations

import struct
import time

from cfswarm.deploy.virtual.high_level import CMD_STOP, CMD_TAKEOFF_2

HIGH_LEVEL_PORT = 8


def test_physics_steps_while_every_loop_turn_outlasts_the_catch_up_budget(swarm):
    """Each turn serves a vehicle that takes 4 ms (twice the catch-up budget), as datagrams and log timers of 49
    vehicles on a loaded machine do: the world must still move, at least one physics step per turn."""
    vcf = swarm.crazyflies[0]
    real_service, steps = vcf.service, []
    real_step = swarm.physics.step

    def slow_service(now, horizon=None):
        real_service(now, horizon)
        time.sleep(0.004)
        vcf.deadline = 0.0  # due again on the next turn

    def counted_step(*args):
        steps.append(time.monotonic())
        real_step(*args)

    swarm.physics.step = counted_step
    vcf.service = slow_service
    vcf.deadline = 0.0
    swarm._wake()
    time.sleep(0.5)
    vcf.service = real_service
    swarm.physics.step = real_step
    assert len(steps) > 20, f"{len(steps)} physics steps in 0.5 s of 4 ms turns"


def test_a_high_level_stop_in_flight_stops_the_motors_without_a_lock(swarm, raw):
    """F: a stopped (IDLE) planner outputs the null setpoint every cycle, which the commander takes while the high-level
    commander holds the priority, so the vehicle drops at once and its commander watchdog stays fed (no lock 2 s
    later). The virtual one had kept flying the planner's last setpoint until the watchdog locked it."""
    vcf = swarm.crazyflies[0]
    raw.send(HIGH_LEVEL_PORT, 0, struct.pack("<BBff?f", CMD_TAKEOFF_2, 0, 0.3, 0.0, True, 1.0))
    assert swarm.wait_until(lambda: vcf.is_flying and vcf.true_position[2] > 0.25, 3.0), vcf.true_position
    raw.send(HIGH_LEVEL_PORT, 0, struct.pack("<BB", CMD_STOP, 0))
    stopped = time.monotonic()
    assert swarm.wait_until(lambda: not vcf.is_flying, 1.5), "still flying 1.5 s after a high-level stop"
    assert time.monotonic() - stopped < 1.5
    time.sleep(0.8)  # past the 2 s watchdog had the commander been left without a setpoint
    assert vcf.true_position[2] < 0.01 and not vcf.supervisor.locked, (vcf.true_position, vcf.supervisor.lock_reason)
