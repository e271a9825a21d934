"""What ends a flight in the virtual Crazyflie under load (docs/lab-path.md §6.2): physics keeps stepping however busy the
event loop is, and an idle planner's null setpoint (F crtp_commander_high_level.c) stops the motors at once."""

from __future__ import annotations

import struct
import time

from cfswarm.deploy.virtual.high_level import CMD_STOP, CMD_TAKEOFF_2

HIGH_LEVEL_PORT = 8


def test_physics_keeps_the_clocks_pace_while_every_loop_turn_outlasts_the_catch_up_budget(swarm):
    """Each turn serves a vehicle that takes 8 ms (4 times the catch-up budget, 2 physics periods) and each step takes
    2.5 ms, as 49 vehicles' datagrams, log timers and steps do on a loaded machine: the world must neither stand still
    (no step ran) nor move in slow motion (one 4 ms step per 10.5 ms turn); a longer step integrates the time owed."""
    vcf = swarm.crazyflies[0]
    real_service, real_step = vcf.service, swarm.physics.step
    simulated = []

    def slow_service(now, horizon=None):
        real_service(now, horizon)
        time.sleep(0.008)
        vcf.deadline = 0.0  # due again on the next turn

    def timed_step(est_position, est_velocity, est_yaw_deg, dt):
        simulated.append(dt)
        time.sleep(0.0025)
        real_step(est_position, est_velocity, est_yaw_deg, dt)

    swarm.physics.step = timed_step
    vcf.service = slow_service
    vcf.deadline = 0.0
    swarm._wake()
    t0 = time.monotonic()
    time.sleep(1.0)
    vcf.service = real_service
    swarm.physics.step = real_step
    wall_s, simulated_s = time.monotonic() - t0, sum(simulated)
    assert simulated_s > 0.6 * wall_s, f"{simulated_s:.2f} s simulated in {wall_s:.2f} s ({len(simulated)} steps)"


def test_a_high_level_stop_in_flight_stops_the_motors_without_a_lock(swarm, raw):
    """F: a stopped (IDLE) planner outputs the null setpoint every cycle, which the commander takes while the high-level
    commander holds the priority, so the vehicle drops at once and its commander watchdog stays fed (no lock 2 s
    later). The virtual one had kept flying the planner's last setpoint until the watchdog locked it."""
    vcf = swarm.crazyflies[0]
    raw.send(HIGH_LEVEL_PORT, 0, struct.pack("<BBff?f", CMD_TAKEOFF_2, 0, 0.3, 0.0, True, 1.0))
    assert swarm.wait_until(lambda: vcf.is_flying and vcf.true_position[2] > 0.25, 3.0), vcf.true_position
    raw.send(HIGH_LEVEL_PORT, 0, struct.pack("<BB", CMD_STOP, 0))
    assert swarm.wait_until(lambda: not vcf.physics.thrust_over_idle[0], 0.5), "motors still driven after a stop"
    assert swarm.wait_until(lambda: vcf.true_position[2] < 0.01, 1.0), vcf.true_position
    # Past the 2 s watchdog had the commander been left without a setpoint while F held the flying state (it holds it
    # 2 s after the motors stopped, docs/lab-path.md §11; this drop from 0.3 m ends it sooner as a crash).
    time.sleep(2.2)
    assert not vcf.is_flying and not vcf.supervisor.locked, vcf.supervisor.lock_reason
