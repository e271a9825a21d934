"""How a flight ends, through the real commands: the exit status (deploy/station/exit_codes.py) and the
summary's line per vehicle.

Stop signals to the real `cfswarm dry-run` process: SIGINT (Ctrl-C), SIGTERM (a service manager,
`timeout`) and SIGHUP (a closed terminal, sent to the whole process group) each land everyone; a second
signal stops the motors; before takeoff one closes the set-up. In every case the exit status says what
happened, the log is indexed and replays bit for bit, and no shared-memory segment or child process of
the run is left behind. Then a safety landing (garbage on the mocap data port), a link lost in flight (a
`cfswarm virtual-lab` told to silence one Crazyflie), a refused preflight, nothing to connect to, and a
policy whose every step fails."""

from __future__ import annotations

import hashlib
import os
import re
import signal
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cfswarm.deploy.commands._flight import print_summary
from cfswarm.deploy.config import default_dry_run_config_path
from cfswarm.deploy.fault_campaign import alive, descendants, udp_ports
from cfswarm.deploy.recording import topics
from cfswarm.deploy.recording.reader import FlightLog
from cfswarm.deploy.station.exit_codes import ExitCode
from cfswarm.deploy.station.replay import replay
from cfswarm.mocap import natnet
from cfswarm.mocap.emulator import free_udp_port
from cfswarm.mocap.frame import BodyPose
from cfswarm.policy.env import EnvConfig
from hil_tests.virtual_flight import fly_virtual, short_config

pytestmark = pytest.mark.slow


TAKEOFF_S = LAND_S = 1.0  # the flights' takeoff and landing: what they check needs no longer ones
IN_MISSION_S = TAKEOFF_S + 0.5 + 1.5  # from the log's creation (at takeoff): settled, 1.5 s into the mission


def short_config_file(tmp_path: Path, duration_s: float) -> Path:
    """The dry-run's configuration with a `duration_s` mission and the short takeoff and landing."""
    path = tmp_path / "short.toml"
    path.write_text(
        default_dry_run_config_path()
        .read_text()
        .replace("duration_s = 20.0", f"duration_s = {duration_s}")
        .replace("seed = 42", f"seed = 42\ntakeoff_duration_s = {TAKEOFF_S}\nland_duration_s = {LAND_S}")
    )
    assert f"duration_s = {duration_s}" in path.read_text() and f"land_duration_s = {LAND_S}" in path.read_text()
    return path


def start_dry_run(log: Path, *extra: str) -> subprocess.Popen:
    # Its own session, as a terminal's job is its own process group: killpg reaches its children too.
    config = short_config_file(log.parent, 30.0)
    return subprocess.Popen(
        [sys.executable, "-m", "cfswarm", "dry-run", str(config), "--no-view", "--log", str(log), *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )


def wait_for(condition, timeout_s: float, what: str, process: subprocess.Popen | None = None) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        if process is not None and process.poll() is not None:
            out, err = process.communicate()
            pytest.fail(f"the dry-run ended (exit {process.returncode}) before {what}:\n{out}\n{err}")
        time.sleep(0.05)


def shared_memory_of(pid: int) -> set[str]:
    """The /dev/shm segments the process has mapped."""
    maps = Path(f"/proc/{pid}/maps").read_text()
    return {line.split()[-1] for line in maps.splitlines() if "/dev/shm/" in line}


def fly_and_signal(tmp_path: Path, signals: list[int], to_group: bool = False, before_takeoff: bool = False):
    log = tmp_path / "signalled.mcap"
    process = start_dry_run(log)
    try:
        if before_takeoff:
            wait_for(lambda: descendants(process.pid), 60, "the virtual lab's first child process", process)
        else:
            wait_for(log.exists, 90, "the flight log (written from takeoff on)", process)
            time.sleep(IN_MISSION_S)
        segments, children = shared_memory_of(process.pid), descendants(process.pid)
        for signum in signals:
            (os.killpg if to_group else os.kill)(process.pid, signum)
            time.sleep(0.3)
        out, err = process.communicate(timeout=90)
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()
    wait_for(lambda: not any(alive(pid) for pid in children), 10, f"children {children} to end")
    leaked = {name for name in segments if Path(name).exists()}
    assert not leaked, f"shared memory left behind: {leaked}"
    return process.returncode, out, err, log, segments


@pytest.mark.parametrize(
    "signum, to_group",
    [(signal.SIGINT, False), (signal.SIGTERM, False), (signal.SIGHUP, True)],
    ids=["SIGINT", "SIGTERM", "SIGHUP-group"],
)
def test_a_stop_signal_lands_everyone_and_the_log_replays(tmp_path, signum, to_group):
    code, out, err, log, segments = fly_and_signal(tmp_path, [signum], to_group)
    assert code == ExitCode.OPERATOR_ABORT, out + err
    assert segments, "the dry-run mapped no truth board: nothing was checked"
    name = signal.Signals(signum).name
    assert f"operator: {name} received in flight" in out, out
    assert out.count("aborted by the operator") >= 3 and out.count(": landed") == 3, out
    with FlightLog.open(log) as flight_log:  # indexed: the reader opens it without recover
        events = [(m.data.name, m.data.message) for m in flight_log.messages([topics.EVENTS])]
    assert ("operator", "land all") in events and ("signal", f"{name} received: land all") in events, events
    report = replay(log)
    assert report.identical, report.divergence


def test_a_second_signal_stops_the_motors(tmp_path):
    code, out, err, log, _ = fly_and_signal(tmp_path, [signal.SIGTERM, signal.SIGINT])
    assert code == ExitCode.MOTORS_STOPPED, out + err
    assert out.count(": stopped") == 3 and "SIGTERM, SIGINT received in flight" in out, out
    assert replay(log).identical


def test_a_signal_before_takeoff_closes_the_lab_and_writes_no_log(tmp_path):
    code, out, err, log, _ = fly_and_signal(tmp_path, [signal.SIGTERM], before_takeoff=True)
    assert code == ExitCode.OPERATOR_ABORT, out + err
    assert "SIGTERM before takeoff: nothing took off" in err and "Traceback" not in err, err
    assert not log.exists()


def cfswarm(*args, **popen) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "cfswarm", *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **popen,
    )


def test_garbage_on_the_mocap_data_port_lands_everyone_early_and_says_why(tmp_path):
    log = tmp_path / "stale.mcap"
    flight = cfswarm("dry-run", short_config_file(tmp_path, 8.0), "--no-view", "--log", log)
    wait_for(log.exists, 90, "the flight log", flight)
    time.sleep(IN_MISSION_S)
    # A frame whose rigid-body count is absurd: the client's parser runs out of its memory limit and its
    # worker dies, again and again while the garbage lasts, so no frame reaches the station.
    good = natnet.frame_of_data(5, [(1, BodyPose((9.0, 9.0, 9.0)))], 0.0, 0)
    absurd = good[:16] + struct.pack("<i", 10**8) + good[20:]
    mocap_ports = udp_ports(descendants(flight.pid))
    assert mocap_ports, "found no UDP port of the mocap worker or emulator"
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as garbage:
        end = time.monotonic() + 3.0
        while time.monotonic() < end:
            for port in mocap_ports:
                garbage.sendto(absurd, ("127.0.0.1", port))
            time.sleep(0.02)
    out, err = flight.communicate(timeout=120)
    assert flight.returncode == ExitCode.LANDED_EARLY, out + err
    assert "exit 5: landed early by the safety layer" in out
    assert out.count("landed (landed early by the safety layer: mocap stale at") == 3, out
    with FlightLog.open(log) as flight_log:
        levels = {m.data.message: m.data.level for m in flight_log.messages([topics.EVENTS])}
    assert levels["cf1: mission -> landing (mocap stale)"] == topics.EventLevel.WARNING.value
    assert levels["cf1: landing -> landed (landed)"] == topics.EventLevel.INFO.value
    assert replay(log).identical


def test_a_link_lost_in_flight_is_exit_6_and_names_the_dropped_vehicle(tmp_path):
    config = short_config_file(tmp_path, 8.0)
    lab_config = tmp_path / "lab.toml"
    lab = cfswarm("virtual-lab", config, "--write-config", lab_config, stdin=subprocess.PIPE)
    try:
        wait_for(lab_config.exists, 90, "the virtual lab's configuration", lab)
        log = tmp_path / "lost.mcap"
        flight = cfswarm("fly", lab_config, "--no-view", "--yes", "--log", log)
        wait_for(log.exists, 90, "the flight log", flight)
        time.sleep(IN_MISSION_S)
        lab.stdin.write("cf2 outage=1\n")
        lab.stdin.flush()
        out, err = flight.communicate(timeout=120)
    finally:
        lab.terminate()
        lab.communicate(timeout=30)
    assert flight.returncode == ExitCode.LINK_LOST, out + err
    assert "  cf2: dropped (link lost, vehicle dropped: link lost" in out, out
    assert out.count("landed (mission complete at") == 2, out


def test_a_refused_preflight_is_exit_4_and_an_unreachable_lab_exit_3(tmp_path):
    config = tmp_path / "high_battery_threshold.toml"
    config.write_text(
        default_dry_run_config_path().read_text().replace("battery_warning_v = 3.5", "battery_warning_v = 4.3")
    )
    refused = cfswarm("dry-run", config, "--no-view", "--log", tmp_path / "never.mcap")
    out, err = refused.communicate(timeout=120)
    assert refused.returncode == ExitCode.PREFLIGHT_REFUSED, out + err
    assert "preflight failed, nothing took off" in out and not (tmp_path / "never.mcap").exists()
    nowhere = tmp_path / "nowhere.toml"
    text = default_dry_run_config_path().read_text()
    for port in (19851, 19852, 19853):  # nothing listens on a free port
        text = text.replace(f'uri = "udp://127.0.0.1:{port}"', f'uri = "udp://127.0.0.1:{free_udp_port()}"')
    nowhere.write_text(text)
    unreachable = cfswarm("check", nowhere)
    out, err = unreachable.communicate(timeout=120)
    assert unreachable.returncode == ExitCode.CONNECT_FAILED, out + err
    assert "check: " in err and "cf1" in err, err  # the error names the vehicle (cflib's own noise aside)


class Failing:
    """A policy whose every step raises."""

    name = "failing"

    def reset(self, seed=None) -> None:
        """Stateless."""

    def act(self, observation):
        raise RuntimeError("the model is broken")


def test_a_policy_whose_every_step_fails_is_exit_8_not_success(tmp_path, toc_cache, capsys):
    summary, _ = fly_virtual(short_config(1.0), toc_cache, tmp_path / "failing.mcap", policy=(Failing(), EnvConfig()))
    assert summary.final_modes == {"cf1": "landed", "cf2": "landed", "cf3": "landed"}, summary.events
    assert summary.outcome.failed_steps == summary.policy_steps > 0
    assert print_summary(summary) == ExitCode.POLICY_FAILED
    printed = capsys.readouterr().out
    assert f"policy: {summary.policy_steps} of {summary.policy_steps} steps failed" in printed
    assert "exit 8: policy steps failed" in printed


def test_an_exported_policy_that_outputs_nan_is_exit_8_through_the_real_command(tmp_path):
    import json

    import torch

    class NanActor(torch.nn.Module):
        def forward(self, image: torch.Tensor, velocity: torch.Tensor) -> torch.Tensor:
            return velocity * float("nan")

    shipped = Path(__file__).resolve().parents[1] / "policy/models/maddpg_a3t3o2.json"
    model = tmp_path / "nan_actor.pt"
    torch.jit.save(torch.jit.script(NanActor()), str(model))
    metadata = json.loads(shipped.read_text())
    metadata["files"] = {"torchscript": {"name": model.name, "sha256": hashlib.sha256(model.read_bytes()).hexdigest()}}
    (tmp_path / "nan_actor.json").write_text(json.dumps(metadata))
    config = tmp_path / "nan.toml"
    config.write_text(
        default_dry_run_config_path()
        .read_text()
        .replace('policy = "classical"', f'policy = "{tmp_path / "nan_actor.json"}"')
    )
    log = tmp_path / "nan.mcap"
    flight = cfswarm("dry-run", config, "--duration", "1", "--no-view", "--log", log)
    out, err = flight.communicate(timeout=120)
    assert flight.returncode == ExitCode.POLICY_FAILED, out + err
    assert "exit 8: policy steps failed" in out and out.count(": landed (mission complete at") == 3, out
    counts = re.search(r"policy: 0 of (\d+) steps failed, (\d+) non-finite actions", out)
    assert counts and int(counts[2]) == 3 * int(counts[1]) > 0, out  # every agent's action, every step
