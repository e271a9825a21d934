"""Flights through the cflib backend: arming, high-level takeoff, go_to, an uploaded trajectory, landing,
and a velocity-streaming flight. Every position is checked through the Crazyflie's log (its estimate);
on a virtual Crazyflie the true position is checked too."""

from __future__ import annotations

import math
import statistics
import time

import pytest

from cfswarm.deploy.radio.cflib_streamer import PeriodicSender, PeriodicTask
from cfswarm.deploy.radio.cflib_trajectory import TrajectoryPiece

pytestmark = pytest.mark.hardware  # flies the CFSWARM_HARDWARE_CONFIG lab's Crazyflies when set

HEIGHT = 0.5  # above the starting point


def near(target, tolerance):
    return lambda t: sum((a - b) ** 2 for a, b in zip(t.position, target)) ** 0.5 < tolerance


def distance(a, b) -> float:
    return sum((x - y) ** 2 for x, y in zip(a, b)) ** 0.5


def land(link, wait_until, start):
    link.land(1.5, height_m=start[2])
    wait_until(link, lambda t: t.position[2] < start[2] + 0.05 and t.flying is False, 6.0, "landed, motors off")


def test_arming(link, wait_until):
    link.arm(timeout_s=3.0)
    telemetry = wait_until(link, lambda t: t.armed, 1.0, "the armed bit")
    assert not telemetry.locked and not telemetry.flying


def test_high_level_takeoff_go_to_trajectory_and_land(link, rig, wait_until, take_off):
    start, hover = take_off(link, HEIGHT, 1.5)

    waypoint = (hover[0] + 0.3, hover[1] + 0.2, hover[2] + 0.1)
    link.go_to(waypoint, 1.5)
    wait_until(link, near(waypoint, 0.05), 4.0, f"go_to {waypoint}")

    far = (waypoint[0] - 0.4, waypoint[1], waypoint[2])
    pieces = [TrajectoryPiece.line(waypoint, far, 1.5), TrajectoryPiece.line(far, waypoint, 1.5)]
    link.upload_trajectory(pieces, trajectory_id=1)
    link.start_trajectory(1)
    began = time.monotonic()
    track = []
    while time.monotonic() - began < 3.6:
        telemetry = link.telemetry()
        track.append((time.monotonic() - began, telemetry.position))
        time.sleep(0.02)
    closest_to_far = min(distance(position, far) for _, position in track)
    assert closest_to_far < 0.12, f"the trajectory never came within 12 cm of its far end {far}"

    def planned(t: float):
        t = min(max(t, 0.0), 3.0)
        return pieces[0].evaluate(t) if t < 1.5 else pieces[1].evaluate(t - 1.5)

    for t, position in track:  # every logged position lies near the planned path, up to 0.5 s behind it
        nearest = min(distance(position, planned(t - lag / 20)) for lag in range(-2, 11))
        assert nearest < 0.1, f"at {t:.2f} s, {position} is {nearest:.3f} m off the planned path"
    wait_until(link, near(waypoint, 0.05), 1.0, "back at the trajectory's end")

    land(link, wait_until, start)
    if rig.is_virtual:
        truth = rig.truth(0).true_position
        assert distance(truth, link.telemetry().position) < 0.05
        assert not rig.truth(0).is_flying


def test_velocity_streaming_flight(link, wait_until, rig, take_off):
    start, hover = take_off(link, HEIGHT, 1.5)
    before = link.telemetry().position
    velocity = (0.3, -0.2, 0.0)
    speeds = []

    def moved():
        return [b - a for a, b in zip(before, link.telemetry().position)]

    # Stream until 0.4 m flown rather than for a fixed time: a starved simulator loses simulated time.
    with PeriodicSender([PeriodicTask("velocity", 0.02, lambda: link.send_velocity(velocity))]) as sender:
        deadline = time.monotonic() + 8.0
        while math.hypot(*moved()[:2]) < 0.4 and time.monotonic() < deadline:
            speeds.append(math.hypot(*link.telemetry().velocity[:2]))
            time.sleep(0.02)
    assert not sender.errors
    dx, dy, dz = moved()
    assert math.hypot(dx, dy) >= 0.4, f"moved only {(dx, dy, dz)} under {velocity} m/s in 8 s"
    heading_error = abs(math.degrees(math.atan2(dy, dx) - math.atan2(velocity[1], velocity[0])))
    assert heading_error < 15, f"moved {(dx, dy)}, commanded {velocity[:2]}: {heading_error:.0f} deg off"
    assert abs(dz) < 0.1
    cruise = sorted(speeds)[len(speeds) // 2 :]  # the faster half: past the acceleration
    assert abs(statistics.median(cruise) - math.hypot(*velocity[:2])) < 0.08, f"logged speeds {cruise}"

    with PeriodicSender([PeriodicTask("hold", 0.02, lambda: link.send_velocity((0.0, 0.0, 0.0)))]):
        wait_until(link, lambda t: math.hypot(*t.velocity) < 0.1, 3.0, "stopped by a zero-velocity hold")

    # The high-level land after streaming only works if the backend released the CRTP priority.
    here = link.telemetry().position
    land(link, wait_until, (here[0], here[1], start[2]))
