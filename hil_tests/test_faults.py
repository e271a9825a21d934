"""Each fault of the virtual Crazyflie, seen through the cflib backend (virtual only: a real Crazyflie
cannot be told to lose packets or fail a motor)."""

from __future__ import annotations

import time

import pytest

from cfswarm.deploy.radio.base import LinkError

pytestmark = pytest.mark.usefixtures("virtual_only")


@pytest.fixture
def virtual_only(rig):
    rig.require_virtual("injects faults into the Crazyflie")


def faults():
    from cfswarm.deploy.virtual import FaultConfig

    return FaultConfig


def test_latency_and_jitter_show_in_the_link_latency_and_replies_still_arrive(rig, link, wait_until):
    rig.truth(0).set_faults(faults()(uplink_latency_ms=15, downlink_latency_ms=15, downlink_jitter_ms=10))
    # cflib reports the p95 of its last 100 pings (10 per second): a second of delayed pings dominates it.
    telemetry = wait_until(link, lambda t: (t.link_latency_ms or 0) > 30, 3.0, "link latency above 30 ms")
    assert telemetry.link_latency_ms < 40 + 210  # 30 ms fixed + up to 10 ms jitter; a loaded 2-core host adds more
    started = time.monotonic()
    assert link.read_param("stabilizer.estimator") == "2"
    assert time.monotonic() - started >= 0.03  # a request/reply is delayed, not dropped


def test_loss_drops_fire_and_forget_traffic_only(rig, link):
    rig.truth(0).set_faults(faults()(uplink_loss=0.4, downlink_loss=0.4))
    for _ in range(20):  # requests and replies are never lost: any lost one would hang cflib for ever
        assert link.read_param("stabilizer.estimator") == "2"
    before = link.telemetry_log.pose_stats.samples
    time.sleep(2.0)
    received = link.telemetry_log.pose_stats.samples - before
    assert 60 < received < 170, f"{received} of about 200 log samples with 40 % downlink loss"


def test_outage_silences_the_link_and_telemetry_comes_back_after_it(rig, link, wait_until):
    vehicle = rig.truth(0)
    vehicle.set_faults(faults()(outage=True))
    time.sleep(0.3)
    silent_from = link.telemetry_log.pose_stats.samples
    time.sleep(1.7)  # longer than the Crazyflie's 1 s "no client" timeout: it drops every log block
    assert link.telemetry_log.pose_stats.samples - silent_from <= 2
    assert time.monotonic_ns() - link.telemetry().t_ns > 1.5e9, "telemetry must look stale during an outage"
    vehicle.set_faults(faults()())
    # The backend sees pings answered but no log data, and creates its blocks again.
    wait_until(link, lambda t: time.monotonic_ns() - t.t_ns < 0.2e9, 5.0, "fresh telemetry after the outage")
    assert link.telemetry_log.revivals >= 1
    assert link.read_param("stabilizer.estimator") == "2"


def test_reboot_resets_the_vehicle_and_the_backend_restores_telemetry_and_estimator(rig, link, wait_until):
    link.set_param("stabilizer.controller", 2)
    rig.truth(0).reboot()
    wait_until(
        link,
        lambda t: time.monotonic_ns() - t.t_ns < 0.2e9 and link.telemetry_log.revivals >= 1,
        6.0,
        "telemetry after the reboot",
    )
    assert link.read_param("stabilizer.controller") != "2", "a reboot restores parameter defaults"
    time.sleep(0.3)
    assert link.read_param("stabilizer.estimator") == "2", "the backend re-applies its estimator choice"


def test_battery_sag_shows_in_the_battery_report(rig, link, wait_until, take_off):
    nominal = wait_until(link, lambda t: t.battery_v is not None, 2.0, "a battery report").battery_v
    rig.truth(0).set_faults(faults()(battery_sag_v=0.5))
    start, _hover = take_off(link, 0.5)
    sagged = wait_until(link, lambda t: t.battery_v < nominal - 0.3, 3.0, "battery sag under load").battery_v
    assert abs(sagged - rig.truth(0).battery_voltage) < 0.1
    link.land(1.2, height_m=start[2])


def test_motor_failure_makes_the_vehicle_fall(rig, link, wait_until, take_off):
    start, _hover = take_off(link, 0.5)
    rig.truth(0).set_faults(faults()(motor_failure=True))
    wait_until(link, lambda t: t.position[2] < start[2] + 0.05, 3.0, "the vehicle on the ground")
    assert rig.truth(0).true_position[2] < start[2] + 0.05


def test_dead_vehicle_during_connection_times_out_with_the_stage_reached(rig, link_config):
    from cfswarm.deploy.radio.cflib_link import CflibLink

    rig.truth(0).set_faults(faults()(outage=True))
    late = CflibLink("cf0", rig.uris[0], link_config)
    with pytest.raises(LinkError, match="no answer"):
        late.connect(1.0)


def test_a_vanished_crazyflie_shows_as_disconnected_with_the_reason(rig, link):
    """Closing the virtual Crazyflie's socket is what ECONNREFUSED looks like on loopback: cflib's
    connection_lost fires, and the link reports it (over radio, a lost Crazyflie shows as stale telemetry)."""
    rig.virtual.stop()
    deadline = time.monotonic() + 3.0
    while link.telemetry().connected and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not link.telemetry().connected
    assert "nothing is listening" in link.lost_reason
    link.send_velocity((0.0, 0.0, 0.0))  # sends on a lost link are dropped, never raised into the loop
