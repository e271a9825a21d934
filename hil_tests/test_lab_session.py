"""The lab session of issue 18, end to end: ten flights in a row against one `cfswarm virtual-lab`, as a lab
flies them, each started from preflight by `cfswarm fly --yes` without touching a drone.

The lab has a Crazyflie whose firmware needs arming (cf2), a flight during which cf3's link drops for 1 s,
and, before one attempt, two rigid bodies whose names the mocap swaps. Checked: every flight starts from
preflight; the swapped bodies are refused before anything takes off, and the next attempt with the names
fixed flies; cf2 is armed and flies every time; the dropout lands cf3 instead of dropping it while the
others fly on; every log holds the preflight that let it start and says what happened.
"""

from __future__ import annotations

import re
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest
import tomli_w

from cfswarm.deploy.recording import topics
from cfswarm.deploy.recording.reader import FlightLog
from cfswarm.deploy.station.exit_codes import ExitCode
from hil_tests.virtual_lab_process import VirtualLabProcess, cfswarm

pytestmark = pytest.mark.slow

LAB_CONFIG = Path(__file__).resolve().parents[1] / "deploy/configs/lab_a3t3o2.toml"
FLIGHTS = 10
SWAPPED_BEFORE = 4  # the attempt before this flight runs with cf1's and cf2's bodies swapped
DROPOUT_IN = 7  # the flight in which cf3's link drops for 1 s
MISSION_S = 3.0  # the dropout flight's: cf3's link drops 1 s into it, for 1 s, and the others fly on to its end
SHORT_MISSION_S = 1.0  # every other flight's: its preflight, arming and landing need no longer a mission
TAKEOFF_S, LAND_S = 1.5, 2.0  # a 1 m descent in 1 s hits the floor hard enough for the firmware to call it a crash


def session_config(tmp_path: Path) -> Path:
    config = tmp_path / "session.toml"
    text = LAB_CONFIG.read_text().replace("duration_s = 20.0", f"duration_s = {MISSION_S}")
    text = text.replace("seed = 42", f"seed = 42\ntakeoff_duration_s = {TAKEOFF_S}\nland_duration_s = {LAND_S}")
    # Several engineers' tests share two cores: the emulator's frames can be late by far more than a lab's.
    text = text.replace("mocap_stale_s = 0.25", "mocap_stale_s = 1.0")
    config.write_text(text)
    return config


def with_mission_s(config: Path, duration_s: float, out: Path) -> Path:
    """`config` with a mission of `duration_s` (the lab's written configuration: nothing else changed)."""
    document = tomllib.loads(config.read_text())
    document["mission"]["duration_s"] = duration_s
    out.write_text(tomli_w.dumps(document))
    return out


def events(log: Path) -> list[tuple[str, str]]:
    with FlightLog.open(log) as flight:
        return [(m.data.name, m.data.message) for m in flight.messages([topics.EVENTS])]


def flew(log: Path, agent: str) -> tuple[bool, bool]:
    """(armed at some point, flying at some point) of `agent`, from the log's telemetry."""
    armed = flying = False
    with FlightLog.open(log) as flight:
        for message in flight.messages([topics.TELEMETRY]):
            if message.data["agent"] == agent:
                armed |= bool(message.data["telemetry"]["armed"])
                flying |= bool(message.data["telemetry"]["flying"])
    return armed, flying


def fly_with_dropout(lab: VirtualLabProcess, log: Path) -> subprocess.CompletedProcess:
    """A flight during which cf3's link is silent for 1 s in the middle of the mission."""
    child = subprocess.Popen(
        [sys.executable, "-u", "-m", "cfswarm", "fly", str(lab.out), "--yes", "--no-view", "--log", str(log)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        stdin=subprocess.DEVNULL,
    )
    lines = []
    for line in child.stdout:  # "taking off" comes after the preflight passed
        lines.append(line)
        if "taking off" in line:
            break
    time.sleep(TAKEOFF_S + 0.5 + 1.0)  # takeoff, settle, one second into the mission
    assert lab.command("cf3 outage=1") == "cf3: faults now outage=True"
    time.sleep(1.0)
    assert lab.command("cf3 outage=0") == "cf3: faults now outage=False"
    out, _ = child.communicate(timeout=60)
    return subprocess.CompletedProcess(child.args, child.returncode, "".join(lines) + out, "")


def test_ten_flights_in_a_row_against_one_virtual_lab(tmp_path):
    config = session_config(tmp_path)
    with VirtualLabProcess(config, tmp_path / "virtual.toml", "--require-arming", "cf2") as lab:
        short = with_mission_s(lab.out, SHORT_MISSION_S, tmp_path / "short.toml")
        logs = []
        for n in range(1, FLIGHTS + 1):
            if n == SWAPPED_BEFORE:
                lab.command("swap cf1 cf2")
                refused = cfswarm("fly", short, "--yes", "--no-view", "--log", tmp_path / "refused.mcap")
                lab.command("swap cf1 cf2")  # the names fixed in the mocap
                assert refused.returncode == ExitCode.PREFLIGHT_REFUSED, refused.stdout + refused.stderr
                assert re.search(
                    r"\[FAIL\]\s+cf1\s+identity\s+its own estimate .* is at cf2's rigid body", refused.stdout
                ), refused.stdout
                assert "taking off" not in refused.stdout and not (tmp_path / "refused.mcap").exists()
            log = tmp_path / f"flight{n:02d}.mcap"
            if n == DROPOUT_IN:
                flown = fly_with_dropout(lab, log)
            else:
                flown = cfswarm("fly", short, "--yes", "--no-view", "--log", log)
            output = flown.stdout + flown.stderr
            assert "preflight passed" in output and "taking off" in output, output
            assert log.is_file(), output
            logs.append((n, flown, log))
        final = lab.stop()
        assert lab.process.returncode == 0, final

    for n, flown, log in logs:
        output = flown.stdout + flown.stderr
        logged = events(log)
        # The log starts with the preflight that let the flight start, identity and firmware included.
        preflight = [message for source, message in logged if source == "preflight"]
        for name in ("cf1", "cf2", "cf3"):
            assert any(m.startswith(f"{name} identity:") for m in preflight), (n, preflight)
            assert any(m.startswith(f"{name} firmware: protocol 12") for m in preflight), (n, preflight)
        assert flew(log, "cf2") == (True, True), f"flight {n}: cf2 (arming required) did not arm and fly\n{output}"
        if n == DROPOUT_IN:
            assert flown.returncode == ExitCode.LANDED_EARLY, output
            assert re.search(r"cf3: landed \(landed early by the safety layer: link", output), output
            assert "cf1: landed (mission complete" in output and "cf2: landed (mission complete" in output
            messages = [message for _, message in logged]
            assert any(m.startswith("cf3:") and "link lost" in m for m in messages), messages
            assert any(m.startswith("cf3:") and "-> landing" in m for m in messages), messages
            assert not any("dropped" in m for m in messages if m.startswith("cf3:")), messages
        else:
            assert flown.returncode == ExitCode.COMPLETED, output
            assert output.count("landed (mission complete") == 3, output
            assert any("-> landed" in message for _, message in logged), logged
