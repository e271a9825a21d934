"""The lab path through the real stack (virtual Crazyflies over unmodified cflib, NatNet emulator, real
libmotioncapture client): a locked Crazyflie rebooted from preflight, a link that drops and recovers,
firmware that needs arming, a vehicle that does not lift off."""

from __future__ import annotations

import time

import pytest

from cfswarm.deploy.config import default_dry_run_config_path, load_config
from cfswarm.deploy.radio.factory import VehicleSwarm
from cfswarm.deploy.station.runner import PREFLIGHT_TIMEOUT_S, fly, mocap_source
from cfswarm.deploy.station.virtual_lab import VirtualLab
from hil_tests.virtual_flight import fly_virtual, short_config

pytestmark = pytest.mark.slow


def test_preflight_reboots_a_locked_crazyflie_when_confirmed_and_refuses_it_otherwise(toc_cache):
    cfg = short_config(2.0)
    asked = []
    with VirtualLab(cfg) as lab:
        locked = lab.swarm.crazyflies[1]
        locked.call_soon(lambda now: locked.supervisor.lock("emergency stop"))
        source = mocap_source(lab.cfg)

        def check(reboot: bool):
            """`cfswarm check`'s preflight, answering the question to reboot the locked ones with `reboot`."""

            def confirm(names: list[str]) -> bool:
                asked.append(names)
                return reboot

            with VehicleSwarm(lab.cfg.vehicles, toc_cache) as swarm:
                return fly(lab.cfg, swarm, source, "check", check_only=True, show_view=False, confirm_reboot=confirm)

        try:
            asking = time.monotonic()
            refused = check(reboot=False)
            # A lock is final (docs/lab-path.md §10): connect and preflight end well before the timeout alone
            assert time.monotonic() - asking < PREFLIGHT_TIMEOUT_S
            assert not refused.preflight.passed and refused.preflight.locked_vehicles() == ["cf2"]
            assert locked.is_locked
            boots = locked.boot_time
            summary = check(reboot=True)
        finally:
            source.close()
        assert asked == [["cf2"], ["cf2"]]
        assert summary.preflight.passed, summary.preflight.failures()
        assert not locked.is_locked and locked.boot_time > boots and locked.stats.nrf_commands == 2


def test_a_1_s_dropout_mid_flight_lands_that_vehicle_the_others_fly_on_and_the_log_replays(tmp_path, toc_cache):
    from cfswarm.deploy.recording import topics
    from cfswarm.deploy.recording.reader import FlightLog
    from cfswarm.deploy.station.replay import replay
    from cfswarm.deploy.virtual import FaultConfig

    log_path = tmp_path / "dropout.mcap"
    dropout = {}

    def inject(lab, output):
        t = output.t_ns / 1e9
        if output.policy_step is not None and output.policy_step.step == 2 and "from" not in dropout:
            lab.swarm.set_faults(FaultConfig(outage=True), index=1)
            dropout["from"] = t
        elif "from" in dropout and "to" not in dropout and t - dropout["from"] >= 1.0:
            lab.swarm.set_faults(FaultConfig(), index=1)
            dropout["to"] = t
        dropout["locked"] = dropout.get("locked", False) or lab.swarm.crazyflies[1].is_locked
        dropout["crashed"] = [cf.supervisor.crashed for cf in lab.swarm.crazyflies]

    # 1.5 s landings: a 1 s landing from 1 m is faster than the controller follows, and every vehicle then
    # touches down at 1.4 m/s, so close to the crash speed that load decides (docs/lab-path.md §6.1).
    config = short_config(duration_s=4.0, land_duration_s=1.5)
    summary, _ = fly_virtual(config, toc_cache, log_path, on_tick=inject)
    assert summary.final_modes == {"cf1": "landed", "cf2": "landed", "cf3": "landed"}, summary.events
    assert not dropout["locked"]  # the e-stop watchdog is not armed by default: the dropout cut nothing
    assert dropout["crashed"] == [False, False, False]  # each landed on its planner, none fell
    with FlightLog.open(log_path) as log:
        events = [m.data.message for m in log.messages([topics.EVENTS])]
    assert "cf2: mission -> link lost (link lost)" in events
    assert any(e.startswith("cf2: link lost -> landing (link back after ") for e in events), events
    assert "cf1: mission -> landing (mission complete)" in events
    assert "cf3: mission -> landing (mission complete)" in events
    assert replay(log_path).identical


def test_firmware_that_needs_arming_is_armed_and_flies_and_one_that_does_not_lift_off_is_landed(tmp_path, toc_cache):
    from cfswarm.deploy.recording import topics
    from cfswarm.deploy.recording.reader import FlightLog
    from cfswarm.deploy.station.virtual_lab import LabFaults
    from cfswarm.deploy.virtual import FaultConfig
    from cfswarm.deploy.virtual.supervisor import Bit

    log_path = tmp_path / "arming.mcap"
    bits = {}

    def watch(lab, output):
        if output.t_ns and "cf2" not in bits:
            bits["cf2"] = lab.swarm.crazyflies[1].supervisor_bits

    faults = LabFaults(require_arming=frozenset({"cf2"}), link={"cf3": FaultConfig(motor_failure=True)})
    summary, lab = fly_virtual(
        short_config(duration_s=1.5), toc_cache, log_path, on_tick=watch, lab_options={"lab_faults": faults}
    )
    assert not bits["cf2"] & (1 << Bit.AUTO_ARM) and bits["cf2"] & (1 << Bit.ARMED)  # armed by the flight
    assert summary.final_modes == {"cf1": "landed", "cf2": "landed", "cf3": "landed"}, summary.events
    with FlightLog.open(log_path) as log:
        events = [m.data.message for m in log.messages([topics.EVENTS])]
    assert "cf2: mission -> landing (mission complete)" in events
    # Its motors are commanded but produce no thrust: F's flying state follows the commands (docs/lab-path.md §11), so
    # it reports flying and the mocap tells that it stayed on the floor.
    lifted = [e for e in events if e.startswith("cf3: taking off -> landing (did not lift off: mocap height 0.00 m")]
    assert lifted, [e for e in events if e.startswith("cf3")]
    assert "cf1: taking off -> mission (mission start)" in events


def test_reboot_and_off_commands_switch_a_labs_crazyflies_over_the_radio_commands(tmp_path):
    import subprocess
    import sys

    from cfswarm.deploy.virtual.platform import Power

    def cfswarm(*args):
        return subprocess.run(
            [sys.executable, "-m", "cfswarm", *map(str, args)],
            capture_output=True,
            text=True,
            timeout=60,
            stdin=subprocess.DEVNULL,
        )

    source = default_dry_run_config_path()
    with VirtualLab(load_config(source)) as lab:
        config = tmp_path / "lab.toml"
        lab.write_config(source, config)
        locked, other = lab.swarm.crazyflies[1], lab.swarm.crazyflies[2]
        locked.call_soon(lambda now: locked.supervisor.lock("emergency-stop watchdog expired"))
        assert lab.swarm.wait_until(lambda: locked.is_locked, 1.0)
        boots = other.boot_time
        rebooted = cfswarm("reboot", config, "--vehicle", "cf2")
        assert rebooted.returncode == 0, rebooted.stdout + rebooted.stderr
        assert "rebooted 1 Crazyflie" in rebooted.stdout
        assert not locked.is_locked and other.boot_time == boots  # only the one named
        off = cfswarm("off", config)
        assert off.returncode == 0, off.stdout + off.stderr
        assert all(cf.power is Power.SYSTEM_OFF for cf in lab.swarm.crazyflies)
        assert cfswarm("reboot", config).returncode == 0
        assert all(cf.power is Power.ON for cf in lab.swarm.crazyflies)
        unknown = cfswarm("reboot", config, "--vehicle", "cf9")
        assert unknown.returncode == 2 and "no vehicle named 'cf9'" in unknown.stderr
        lab.swarm.crazyflies[0].set_faults(lab.swarm.crazyflies[0].faults.replace(outage=True))
        silent = cfswarm("off", config, "--vehicle", "cf1")
        assert silent.returncode == 3 and "cf1 (udp://" in silent.stderr and "no acknowledgement" in silent.stderr


def test_with_the_watchdog_armed_every_crazyflie_locks_after_a_flight_and_the_next_preflight_reboots_it(toc_cache):
    cfg = short_config(duration_s=1.0, estop_watchdog=True)
    with VirtualLab(cfg) as lab:
        source = mocap_source(lab.cfg)
        summaries = []
        try:
            for _ in range(2):
                with VehicleSwarm(lab.cfg.vehicles, toc_cache, estop_watchdog=True) as swarm:
                    summaries.append(
                        fly(
                            lab.cfg,
                            swarm,
                            source,
                            "test",
                            record=False,
                            show_view=False,
                            confirm_reboot=lambda names: True,
                        )
                    )
                # The links are closed: no keep-alive any more, and the firmware cannot disarm the watchdog.
                assert lab.swarm.wait_until(lambda: all(cf.is_locked for cf in lab.swarm.crazyflies), 3.0)
            power_commands = [cf.stats.nrf_commands for cf in lab.swarm.crazyflies]
        finally:
            source.close()
    for summary in summaries:
        assert summary.preflight.passed and set(summary.final_modes.values()) == {"landed"}, summary.events
    assert power_commands == [2, 2, 2]  # each rebooted once (SYSOFF, SYSON), before flight 2
