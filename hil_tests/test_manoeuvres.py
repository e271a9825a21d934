"""Takeoff, land and stop get through a lossy link (docs/lab-path.md §7-8): the cflib backend repeats them until
the vehicle's telemetry confirms them, and says how it went. Virtual only: the loss is the virtual lab's fault
injection, which drops every fire-and-forget packet (setpoints, high-level commands) with the given chance."""

from __future__ import annotations

import time

import pytest

from cfswarm.deploy.radio.cflib_manoeuvre import STOP_REPEATS

pytestmark = pytest.mark.usefixtures("virtual_only")

LOSE_ALL = 1.0  # every fire-and-forget packet of the vehicle lost: what the first sends of a manoeuvre meet here


@pytest.fixture
def virtual_only(rig):
    rig.require_virtual("injects packet loss into the Crazyflie")


def lossy(vehicle, uplink: float, downlink: float = 0.0) -> None:
    from cfswarm.deploy.virtual import FaultConfig

    vehicle.set_faults(FaultConfig(uplink_loss=uplink, downlink_loss=downlink))


def reports_of(link, manoeuvre: str, timeout_s: float = 3.0):
    deadline, found = time.monotonic() + timeout_s, []
    while not found and time.monotonic() < deadline:
        found = [r for r in link.manoeuvre_reports() if r.manoeuvre == manoeuvre]
        time.sleep(0.05)
    return found


def hover_after_streaming(link, take_off, height=0.5):
    """In the air on streamed setpoints, as in a mission: the planner is stopped, the commander at CRTP priority."""
    start, _hover = take_off(link, height, 1.0)
    for _ in range(10):
        link.send_velocity((0.0, 0.0, 0.0))
        time.sleep(0.05)
    return start


def test_a_landing_sent_while_every_packet_is_lost_still_lands_the_vehicle(rig, link, wait_until, take_off):
    vehicle = rig.truth(0)
    start = hover_after_streaming(link, take_off)
    lossy(vehicle, LOSE_ALL)
    link.land(1.5, height_m=start[2])
    time.sleep(0.35)  # the first sends (notify-setpoint-stop and land, both unacknowledged) are all lost
    lossy(vehicle, 0.3, 0.3)
    [report] = reports_of(link, "land")
    assert report.confirmed is True and report.sends >= 3, report.describe()
    assert "descending" in report.detail or "not flying" in report.detail
    wait_until(link, lambda t: t.position[2] < start[2] + 0.05, 4.0, "the vehicle on the ground")
    lossy(vehicle, 0.0)
    time.sleep(0.3)
    assert not vehicle.supervisor.locked and not vehicle.supervisor.crashed, vehicle.supervisor.lock_reason
    assert vehicle.true_position[2] < start[2] + 0.05


def test_a_landing_that_never_gets_through_is_reported_not_confirmed(rig, link, take_off):
    vehicle = rig.truth(0)
    start = hover_after_streaming(link, take_off)
    lossy(vehicle, LOSE_ALL)
    sends_before = link.manoeuvre_sends
    link.land(1.5, height_m=start[2])
    [report] = reports_of(link, "land", timeout_s=4.0)
    assert report.confirmed is False and "never confirmed" in report.detail, report.describe()
    assert report.sends >= 8 and link.manoeuvre_sends - sends_before == report.sends
    assert "NOT confirmed" in report.describe()


def test_a_takeoff_whose_first_sends_are_lost_still_takes_off(rig, link, wait_until):
    vehicle = rig.truth(0)
    start = wait_until(link, lambda t: True, 2.0, "a position report").position
    link.arm()
    lossy(vehicle, LOSE_ALL)
    link.takeoff(start[2] + 0.5, 1.0)
    time.sleep(0.35)
    lossy(vehicle, 0.0)
    [report] = reports_of(link, "takeoff")
    assert report.confirmed is True and report.sends >= 3 and "planner active" in report.detail, report.describe()
    wait_until(link, lambda t: abs(t.position[2] - start[2] - 0.5) < 0.05, 5.0, "hover")
    link.land(1.0, height_m=start[2])


def test_a_stop_is_repeated_so_that_one_that_is_lost_still_stops_the_motors(rig, link, wait_until, take_off):
    vehicle = rig.truth(0)
    start = hover_after_streaming(link, take_off)
    lossy(vehicle, LOSE_ALL)
    link.stop()
    time.sleep(0.12)  # the first stops are lost
    lossy(vehicle, 0.0)
    [report] = reports_of(link, "stop")
    assert report.sends == STOP_REPEATS and report.confirmed is None, report.describe()
    wait_until(link, lambda t: t.position[2] < start[2] + 0.05, 3.0, "the vehicle on the ground")
    assert vehicle.true_position[2] < start[2] + 0.05


def test_a_stop_while_still_flying_leaves_the_vehicle_ready_to_fly_again(rig, link, wait_until, take_off):
    """A landing that did not touch down, stopped at the floor: the motors stop while the vehicle still counts as
    flying (2 s after its last thrust). The stop hands the commander to the stopped planner, whose null setpoint
    feeds the commander watchdog, so the vehicle neither levels out nor locks: the next flight needs no reboot.
    A bare stop setpoint locked it 2.5 s later (docs/lab-path.md §11)."""
    vehicle = rig.truth(0)
    start = hover_after_streaming(link, take_off, height=0.06)  # low: its drop is no crash
    link.stop()
    wait_until(link, lambda t: t.position[2] < start[2] + 0.02, 2.0, "the vehicle on the floor")
    assert vehicle.supervisor.flying, "the firmware's flying state outlasts the motors by 2 s"
    time.sleep(3.0)
    assert not vehicle.supervisor.flying and not vehicle.supervisor.crashed
    assert not vehicle.supervisor.locked, vehicle.supervisor.lock_reason


def test_a_streamed_setpoint_ends_the_repeats_of_a_manoeuvre(rig, link, take_off):
    hover_after_streaming(link, take_off)
    lossy(rig.truth(0), LOSE_ALL)
    link.land(1.5)
    sends = link.manoeuvre_sends
    link.send_velocity((0.0, 0.0, 0.0))  # the station took the vehicle back: the landing must not fight it
    time.sleep(0.4)
    assert link.manoeuvre_sends == sends
    lossy(rig.truth(0), 0.0)
    link.land(1.5)
