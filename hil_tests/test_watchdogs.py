"""The firmware's safety nets, driven through the cflib backend.

- setpoint watchdog: no streamed setpoint for 500 ms while flying levels the vehicle out (x/y given
  up, altitude kept); 2000 ms stops the motors and locks it until a reboot;
- emergency stop: latches (locked) until a reboot;
- emergency-stop keep-alive: once armed by a first keep-alive, a gap over 1000 ms stops the vehicle; the
  swarm's keeper thread sends it while the ground station says it is alive (docs/lab-path.md §3).

Every test here drops a hovering Crazyflie on purpose (`destructive`: on hardware only with the second
confirmation, hil_tests/conftest.py) and ends with a locked one that must be rebooted before the next.
"""

from __future__ import annotations

import dataclasses
import time

import pytest

from cfswarm.deploy.radio.cflib_keeper import STATION_SILENCE_S
from cfswarm.deploy.radio.cflib_link import CflibLink
from cfswarm.deploy.radio.cflib_streamer import PeriodicSender, PeriodicTask

pytestmark = [pytest.mark.hardware, pytest.mark.destructive]  # flies the lab's Crazyflies when configured

HEIGHT = 0.4


def record(link, duration_s):
    """(seconds since call, telemetry) at 50 Hz, from the log."""
    began = time.monotonic()
    samples = []
    while (elapsed := time.monotonic() - began) < duration_s:
        samples.append((elapsed, link.telemetry()))
        time.sleep(0.02)
    return samples


def at(samples, t):
    return min(samples, key=lambda sample: abs(sample[0] - t))[1]


def test_setpoint_watchdog_levels_out_after_500_ms_and_locks_after_2000_ms(link, wait_until, take_off):
    start, hover = take_off(link, HEIGHT)
    target = (hover[0] + 3.0, hover[1], hover[2])  # far enough that tracking would keep accelerating
    with PeriodicSender([PeriodicTask("position", 0.02, lambda: link.send_position(target))]):
        time.sleep(0.3)
    # The last setpoint left at t = 0.
    samples = record(link, 3.5)

    levelled = [t for s, t in samples if 0.6 <= s <= 1.8]
    assert all(t.flying and not t.locked for t in levelled), "must still fly, unlocked, between 0.5 s and 2 s"
    assert all(abs(t.position[2] - hover[2]) < 0.15 for t in levelled), "levelling out keeps the altitude"
    vx_early, vx_late = at(samples, 0.7).velocity[0], at(samples, 1.7).velocity[0]
    assert vx_late <= vx_early + 0.02, f"still accelerating towards the target: vx {vx_early:.2f} -> {vx_late:.2f}"
    assert at(samples, 1.8).position[0] < target[0] - 1.0, "levelled out, it coasts instead of reaching the target"

    assert not at(samples, 1.9).locked
    assert at(samples, 3.0).locked, "no setpoint for 2 s must lock the vehicle"
    wait_until(link, lambda t: t.position[2] < start[2] + 0.05 and not t.flying, 3.0, "fallen to the ground")


def test_emergency_stop_latches(link, rig, wait_until, hold_for, link_config, take_off):
    start, _hover = take_off(link, HEIGHT)
    link.emergency_stop()
    wait_until(link, lambda t: t.locked, 1.0, "locked after the emergency stop")
    wait_until(link, lambda t: t.position[2] < start[2] + 0.05 and not t.flying, 3.0, "fallen to the ground")

    link.takeoff(start[2] + HEIGHT, 1.0)  # refused: the latch holds until a reboot
    hold_for(link, 1.5, lambda t: t.position[2] < start[2] + 0.05 and t.locked, "the emergency-stop latch")

    if rig.is_virtual:
        link.close()
        rig.virtual.crazyflies[0].reboot()
        again = CflibLink("cf0", rig.uris[0], link_config)
        again.connect(10.0)
        try:
            assert wait_until(again, lambda t: t.locked is not None, 2.0, "a supervisor report").locked is False
        finally:
            again.close()


def test_keep_alive_watchdog_stops_a_vehicle_whose_ground_station_went_quiet(
    rig, swarm_factory, link_config, wait_until, hold_for, take_off
):
    swarm = swarm_factory(rig, config=dataclasses.replace(link_config, estop_watchdog=True))
    swarm.reset_estimators(timeout_s=15.0)
    link = swarm[0]
    start, _hover = take_off(link, HEIGHT)
    # The station's heartbeat stalls for 0.7 s at a time (a slow tick): the keeper's keep-alives hold.
    with PeriodicSender([PeriodicTask("station heartbeat", 0.7, link.keep_alive)]):
        hold_for(link, 2.5, lambda t: t.flying and not t.locked, "flight while the station is slow but alive")
    quiet_since = time.monotonic()
    wait_until(link, lambda t: t.locked, 3.5, "locked after the station went quiet")
    # The keeper feeds for STATION_SILENCE_S after the last heartbeat, then the firmware's 1000 ms run out.
    assert time.monotonic() - quiet_since > 1.0 + STATION_SILENCE_S - 0.8
    assert swarm.keeper.keep_alives_sent > 8
    wait_until(link, lambda t: t.position[2] < start[2] + 0.05 and not t.flying, 3.0, "fallen to the ground")
