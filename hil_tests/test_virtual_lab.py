"""`cfswarm virtual-lab`: one persistent lab that check, fly and a reboot use in turn, as a lab session does,
with vehicles that keep their state between flights; stopped cleanly by any of the usual signals."""

from __future__ import annotations

import dataclasses
import re
import signal
import socket
import time
from pathlib import Path

import pytest

from cfswarm.deploy.config import load_config
from cfswarm.deploy.station.exit_codes import ExitCode
from hil_tests.virtual_lab_process import VirtualLabProcess, cfswarm

pytestmark = pytest.mark.slow

LAB_CONFIG = Path(__file__).resolve().parents[1] / "deploy/configs/lab_a3t3o2.toml"


def short_lab_config(tmp_path: Path, duration_s: float = 3.0) -> Path:
    config = tmp_path / "lab.toml"
    config.write_text(LAB_CONFIG.read_text().replace("duration_s = 20.0", f"duration_s = {duration_s}"))
    return config


def checked_positions(output: str) -> dict[str, tuple[float, ...]]:
    return {
        name: tuple(float(v) for v in xyz.split(","))
        for name, xyz in re.findall(r"(\w+)\s+tracked\s+rigid body '\w+' at \(([^)]*)\) m", output)
    }


def port_is_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        try:
            probe.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def assert_differs_only_in_addresses(config: Path, written: Path, uris: dict[str, str]) -> None:
    source, served = load_config(config), load_config(written)
    assert served.mocap.type == "optitrack" and served.mocap.host == "127.0.0.1"
    assert [v.uri for v in served.vehicles] == [uris[v.name] for v in source.vehicles]
    assert all(v.uri.startswith("radio://") for v in source.vehicles)
    put_back = dataclasses.replace(
        served,
        mocap=source.mocap,
        radio=source.radio,
        vehicles=tuple(
            dataclasses.replace(v, uri=s.uri, radio=s.radio, radio_id=s.radio_id)
            for v, s in zip(served.vehicles, source.vehicles)
        ),
    )
    assert put_back == source


def test_check_fly_reboot_fly_against_one_lab_keeps_the_vehicles_state(tmp_path):
    config = short_lab_config(tmp_path)
    with VirtualLabProcess(config, tmp_path / "virtual.toml") as lab:
        first = cfswarm("check", lab.out)
        assert first.returncode == 0, first.stdout + first.stderr
        before = checked_positions(first.stdout)
        assert sorted(before) == ["cf1", "cf2", "cf3"]
        flown = cfswarm("fly", lab.out, "--yes", "--no-view", "--log", tmp_path / "flight0.mcap")
        assert flown.returncode == 0, flown.stdout + flown.stderr
        assert flown.stdout.count(": landed") == 3
        # Power-cycle them by hand: their estimates restart, they stay where they landed.
        for name in before:
            assert lab.command(f"{name} reboot") == f"{name}: rebooted"
        checked = cfswarm("check", lab.out)
        assert checked.returncode == 0, checked.stdout + checked.stderr
        after = checked_positions(checked.stdout)
        # The next flight starts where the last one landed: the lab's vehicles moved and stayed there.
        moved = [max(abs(a - b) for a, b in zip(before[name], after[name])) for name in before]
        assert max(moved) > 0.05, (before, after)
        assert all(abs(after[name][2]) < 0.05 for name in before)
        again = cfswarm("fly", lab.out, "--yes", "--no-view", "--log", tmp_path / "flight1.mcap")
        assert again.returncode == 0, again.stdout + again.stderr
        assert again.stdout.count(": landed") == 3
        output = lab.stop()
        assert lab.process.returncode == 0, output
    assert "virtual-lab stopped" in output
    assert not Path("/dev/shm", lab.truth_block).exists()
    assert port_is_free(lab.mocap_port) and all(port_is_free(int(uri.rsplit(":", 1)[1])) for uri in lab.uris.values())


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGHUP])
def test_the_lab_writes_its_config_takes_fault_commands_and_an_interrupt_or_hangup_stops_it_cleanly(tmp_path, signum):
    """One lab each: the configuration it writes (into a folder it creates) differs only in addresses, a bad
    fault command is refused with the fix and a good one applied, and the signal stops it cleanly."""
    config = short_lab_config(tmp_path)
    with VirtualLabProcess(config, tmp_path / "out" / "virtual.toml") as lab:
        assert_differs_only_in_addresses(config, lab.out, lab.uris)
        assert "expected key=value" in lab.command("cf1 outage")
        assert "no virtual Crazyflie named 'cf7'" in lab.command("cf7 outage=1")
        assert lab.command("cf2 outage=1,downlink_loss=0.5") == "cf2: faults now downlink_loss=0.5, outage=True"
        output = lab.stop(signum)
    assert lab.process.returncode == 0, output
    assert "virtual-lab stopped" in output and "Traceback" not in output
    assert not Path("/dev/shm", lab.truth_block).exists() and port_is_free(lab.mocap_port)


def test_bad_fault_options_are_refused_with_the_fix(tmp_path):
    refused = cfswarm(
        "virtual-lab", short_lab_config(tmp_path), "--write-config", tmp_path / "x.toml", "--swap-bodies", "cf1,cf9"
    )
    assert refused.returncode == 2 and "no vehicle named 'cf9'" in refused.stderr and "cf1, cf2, cf3" in refused.stderr
    assert not (tmp_path / "x.toml").exists()


def failed_checks(output: str) -> list[tuple[str, str]]:
    return re.findall(r"\[FAIL\]\s+(\w+)\s+(\w[\w ]*?)\s{2,}", output)


def test_preflight_refuses_a_misaligned_body_swapped_bodies_and_a_missing_deck(tmp_path):
    """Each vehicle's yaw and identity are checked against its own body (docs/lab-config.md §3); its firmware,
    decks and stored parameters are read through cflib, with a user's own cflib script in between (§5)."""
    import cflib.crtp
    from cflib.crazyflie import Crazyflie
    from cflib.crazyflie.syncCrazyflie import SyncCrazyflie

    config = tmp_path / "decks.toml"
    config.write_text(
        short_lab_config(tmp_path)
        .read_text()
        .replace("send_orientation = true", 'send_orientation = true\nrequired_decks = ["bcLighthouse4"]')
    )
    options = ("--misalign", "cf3:40", "--deck", "cf1:bcLighthouse4,bcFlow2")
    with VirtualLabProcess(config, tmp_path / "virtual.toml", *options) as lab:
        cflib.crtp.init_drivers()
        with SyncCrazyflie(lab.uris["cf2"], cf=Crazyflie(rw_cache=str(tmp_path / "cache"))) as scf:
            stored = []
            scf.cf.param.set_value("ring.effect", 3)
            time.sleep(0.2)
            scf.cf.param.persistent_store("ring.effect", lambda name, ok: stored.append(ok))
            deadline = time.monotonic() + 5
            while not stored and time.monotonic() < deadline:
                time.sleep(0.05)
        assert stored == [True]
        misaligned = cfswarm("check", lab.out)
        assert misaligned.returncode == ExitCode.PREFLIGHT_REFUSED, misaligned.stdout
        missing_decks = [("cf2", "decks"), ("cf3", "decks")]
        assert sorted(failed_checks(misaligned.stdout)) == [*missing_decks, ("cf3", "yaw")], misaligned.stdout
        assert "rigid body 'cf3' has yaw 40 deg, the vehicle stands at 0 deg" in misaligned.stdout
        assert (
            "cf1  firmware             protocol 12, firmware 02a18fc2, decks bcFlow2, bcLighthouse4"
            in misaligned.stdout
        )
        assert "stored parameters ring.effect=3" in misaligned.stdout.split("cf2  firmware")[1].splitlines()[0]
        assert "bcLighthouse4 not detected (it has none)" in misaligned.stdout
        assert lab.command("swap cf1 cf2").startswith("swap: the mocap now reports cf1's and cf2's bodies")
        swapped = cfswarm("check", lab.out)
        # refused before any pose reaches them, so they keep their own belief for the check after the fix
        assert sorted(failed_checks(swapped.stdout)) == [
            ("cf1", "estimator converged"),
            ("cf1", "identity"),
            ("cf2", "decks"),
            ("cf2", "estimator converged"),
            ("cf2", "identity"),
            ("cf3", "decks"),
            ("cf3", "yaw"),
        ], swapped.stdout
        assert "its own estimate" in swapped.stdout and "is at cf2's rigid body 'cf2'" in swapped.stdout
        lab.command("swap cf1 cf2")
        back = cfswarm("check", lab.out)
        assert sorted(failed_checks(back.stdout)) == [*missing_decks, ("cf3", "yaw")], back.stdout
        lab.stop()
