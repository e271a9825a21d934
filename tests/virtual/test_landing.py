"""What ends a flight in the virtual Crazyflie under load (docs/lab-path.md §6.2): physics keeps stepping however busy the
event loop is, and an idle planner's null setpoint (F crtp_commander_high_level.c) stops the motors at once."""

from __future__ import annotations

import struct
import time

import pytest

from cfswarm.deploy.virtual.high_level import CMD_STOP, CMD_TAKEOFF_2
from cfswarm.deploy.virtual.swarm import MAX_PHYSICS_LAG_S, MAX_STEP_S, PhysicsClock

HIGH_LEVEL_PORT = 8


def _steps(clock: PhysicsClock, now: float) -> list[float]:
    lengths = []
    while (step := clock.due(now)) is not None:
        lengths.append(step[1])
    return lengths


def test_on_time_a_step_is_one_period_and_falls_due_a_period_later():
    clock = PhysicsClock(0.004, next_s=10.0)
    assert clock.due(9.999) is None
    assert clock.due(10.001) == (10.0, 0.004)
    assert clock.due(10.003) is None and clock.next_s == pytest.approx(10.004)


def test_behind_the_clock_a_step_covers_the_time_owed_up_to_the_longest_step():
    clock = PhysicsClock(0.004, next_s=10.0)
    # 10 ms owed: one step of 10 ms, then the step due now (the simulated time always runs up to a period ahead)
    assert _steps(clock, 10.010) == pytest.approx([0.010, 0.004])
    clock = PhysicsClock(0.004, next_s=10.0)
    # 50 ms owed: 20 ms at most per step, and nothing of it is dropped
    assert _steps(clock, 10.050) == pytest.approx([MAX_STEP_S, MAX_STEP_S, 0.010, 0.004])
    assert clock.next_s == pytest.approx(10.054) and clock.overruns == 0


def test_a_lag_beyond_the_stall_limit_is_given_up_and_counted():
    clock = PhysicsClock(0.004, next_s=10.0)
    now = 10.0 + MAX_PHYSICS_LAG_S + 0.2
    for _ in range(5):  # one turn's steps
        clock.due(now)
    clock.give_up_lag(now)
    assert clock.overruns == 1 and clock.next_s == now
    clock.give_up_lag(now + 0.01)  # a lag within the limit is owed, not given up
    assert clock.overruns == 1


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
