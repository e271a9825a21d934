"""The virtual supervisor's flying state and its disarm timeouts, step by step as F supervisor.c runs them
(docs/lab-path.md §11): flying follows the motors, held 2 s after the last one ran above idle thrust."""

from __future__ import annotations

from cfswarm.deploy.virtual.supervisor import IS_FLYING_HYSTERESIS_S, Bit, Supervisor

STEP_S = 0.004  # the virtual physics step
PREFLIGHT_S, LANDING_S = 30.0, 3.0  # F's prefltTimeout and landedTimeout defaults


def _run(supervisor: Supervisor, start_s: float, end_s: float, thrust: bool) -> float:
    """Steps the supervisor from start_s to end_s with the motors above idle (thrust) or not; returns end_s."""
    for k in range(round((end_s - start_s) / STEP_S)):
        supervisor.update(start_s + k * STEP_S, thrust, True, 0.0, 1.5, PREFLIGHT_S, LANDING_S)
    return end_s


def _flying_bit(supervisor: Supervisor) -> bool:
    return bool(supervisor.bitfield(False, False) >> Bit.FLYING & 1)


def test_flying_starts_with_the_motors_on_the_floor_and_lasts_two_seconds_after_them():
    supervisor = Supervisor()
    t = _run(supervisor, 0.0, 1.0, thrust=False)
    assert not supervisor.flying
    supervisor.update(t, True, True, 0.0, 1.5, PREFLIGHT_S, LANDING_S)  # one step above idle, still on the floor
    assert supervisor.flying and _flying_bit(supervisor)
    t = _run(supervisor, t, t + 1.0, thrust=True)
    motors_idle = t
    t = _run(supervisor, t, t + IS_FLYING_HYSTERESIS_S - 0.1, thrust=False)
    assert supervisor.flying and _flying_bit(supervisor), "the flying state must outlast the motors by 2 s"
    _run(supervisor, t, motors_idle + IS_FLYING_HYSTERESIS_S + 0.1, thrust=False)
    assert not supervisor.flying and not _flying_bit(supervisor)
    assert supervisor.armed, "a Crazyflie that arms itself stays armed after landing"


def test_without_auto_arm_a_landing_disarms_after_the_landing_timeout_not_the_preflight_one():
    supervisor = Supervisor(auto_arm=False)
    assert supervisor.request_arming(True, now=0.0)
    t = _run(supervisor, 0.0, 40.0, thrust=True)  # a flight longer than the preflight timeout
    landed = t - STEP_S + IS_FLYING_HYSTERESIS_S  # the first step at which flying has lapsed
    t = _run(supervisor, t, landed + LANDING_S - 0.1, thrust=False)
    assert not supervisor.flying and supervisor.armed, "landed, within the landing timeout: still armed"
    _run(supervisor, t, landed + LANDING_S + 0.1, thrust=False)
    assert not supervisor.armed


def test_motors_again_within_the_landing_timeout_fly_on_and_keep_the_arming():
    supervisor = Supervisor(auto_arm=False)
    assert supervisor.request_arming(True, now=0.0)
    t = _run(supervisor, 0.0, 1.0, thrust=True)
    t = _run(supervisor, t, t + IS_FLYING_HYSTERESIS_S + 2.0, thrust=False)  # landed 2 s ago
    assert not supervisor.flying and supervisor.armed
    t = _run(supervisor, t, t + 0.5, thrust=True)  # takes off again: Landed -> Flying
    t = _run(supervisor, t, t + IS_FLYING_HYSTERESIS_S - 0.1, thrust=False)
    assert supervisor.flying and supervisor.armed


def test_armed_without_flying_disarms_after_the_preflight_timeout():
    supervisor = Supervisor(auto_arm=False)
    assert supervisor.request_arming(True, now=0.0)
    t = _run(supervisor, 0.0, PREFLIGHT_S - 0.1, thrust=False)
    assert supervisor.armed
    _run(supervisor, t, PREFLIGHT_S + 0.1, thrust=False)
    assert not supervisor.armed


def test_a_vehicle_left_without_setpoints_levels_out_flying_and_locks_though_its_motors_stopped():
    """A bare stop setpoint in flight: the motors stop, the commander watchdog warns after 0.5 s while the flying state
    is held, and F's WarningLevelOut never leads to Landed, so the lock comes at 2 s (cflib's examples send
    notify_setpoint_stop after a stop setpoint to avoid it)."""
    supervisor = Supervisor()
    t = _run(supervisor, 0.0, 1.0, thrust=True)
    stopped = t
    while t < stopped + 1.9:
        supervisor.commander_watchdog(t - stopped)
        supervisor.update(t, False, True, 0.0, 1.5, PREFLIGHT_S, LANDING_S)
        t += STEP_S
    assert supervisor.levelling_out and supervisor.flying and not supervisor.locked
    while t < stopped + IS_FLYING_HYSTERESIS_S + 0.1:
        supervisor.commander_watchdog(t - stopped)
        supervisor.update(t, False, True, 0.0, 1.5, PREFLIGHT_S, LANDING_S)
        t += STEP_S
    assert supervisor.locked and supervisor.lock_reason.startswith("commander watchdog")
    assert not supervisor.flying, "F's Locked state is not flying"


def test_a_landed_vehicle_has_no_commander_watchdog():
    supervisor = Supervisor()
    t = _run(supervisor, 0.0, 1.0, thrust=True)
    t = _run(supervisor, t, t + IS_FLYING_HYSTERESIS_S + 0.1, thrust=False)
    assert not supervisor.flying
    assert supervisor.commander_watchdog(60.0) == 0 and not supervisor.locked


def test_a_disarm_is_always_granted_and_in_flight_it_locks_the_vehicle():
    """F supervisorRequestArming grants every disarm; Flying leaves on "not armed" for ExceptFreeFall, then Locked."""
    grounded = Supervisor(auto_arm=False)
    assert grounded.request_arming(True, now=0.0)
    assert grounded.request_arming(False, now=0.1) and not grounded.armed and not grounded.locked

    flying = Supervisor(auto_arm=False)
    assert flying.request_arming(True, now=0.0)
    _run(flying, 0.0, 1.0, thrust=True)
    assert flying.flying
    assert flying.request_arming(False, now=1.0), "a disarm in flight is granted, as F does"
    assert not flying.armed and flying.locked and flying.lock_reason == "disarmed in flight"
    _run(flying, 1.0, 1.1, thrust=False)
    assert not flying.flying, "F's Locked state is not flying"
