"""`cfswarm dry-run --distributed` as a user runs it: agent processes over Zenoh on loopback, teams of two and one
per vehicle; the flight replays bit for bit in-process, with an agent killed mid-flight too (docs/distribution.md
§4-5, §9)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cfswarm.deploy.agent.launcher import AGENT_NICENESS
from cfswarm.deploy.config import default_dry_run_config_path
from cfswarm.deploy.recording import topics
from cfswarm.deploy.recording.reader import FlightLog
from cfswarm.deploy.station.exit_codes import ExitCode

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[2]


def cfswarm(*args, timeout=180) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "cfswarm", *map(str, args)], capture_output=True, text=True, timeout=timeout, cwd=ROOT
    )


def agent_of(parent: int, name: str) -> int | None:
    """The pid of the `cfswarm agent ... --name NAME` child of `parent`, read from /proc."""
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
            argv = Path(f"/proc/{entry}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == parent and b"agent" in argv and name.encode() in argv:
            return int(entry)
    return None


def generous_deadlines(tmp_path, agents_per_process: int = 1) -> Path:
    """The dry-run mission with deadlines a loaded shared machine keeps (an agent that misses one hovers that
    step, and the flight's exit status says so); --distributed keeps them and sets the endpoints and key."""
    config = tmp_path / "generous.toml"
    config.write_text(
        default_dry_run_config_path().read_text()
        + f"\n[distribution]\nround_deadline_s = 0.5\nreply_deadline_s = 2.0\nagents_per_process = {agents_per_process}\n"
    )
    return config


def test_a_distributed_dry_run_of_agent_teams_lands_every_vehicle_and_replays_bit_identically(tmp_path):
    log = tmp_path / "distributed.mcap"
    config = generous_deadlines(tmp_path, agents_per_process=2)  # cf1 and cf2 in one process, cf3 in another
    flown = cfswarm("dry-run", config, "--distributed", "--duration", "2", "--no-view", "--yes", "--log", log)
    # 8: a loaded machine made an agent miss a step's deadline (it hovered that step); its answer is in the log
    assert flown.returncode in (ExitCode.COMPLETED, ExitCode.POLICY_FAILED), flown.stdout + flown.stderr
    assert "2 agent processes over Zenoh on loopback (tcp/127.0.0.1:" in flown.stdout, flown.stdout
    assert ", teams of up to 2 agents" in flown.stdout
    assert flown.stdout.count(": landed (mission complete at") == 3, flown.stdout
    with FlightLog.open(log) as recorded:
        missing = {
            (m.data["step"], name)
            for m in recorded.messages([topics.GP_STATE])
            for name, agent in m.data["agents"].items()
            if agent["missing"]
        }
        late = {(m.data["step"], m.data["agent"]) for m in recorded.messages([topics.GP_LATE])}
    assert (flown.returncode == ExitCode.POLICY_FAILED) == bool(missing), (flown.returncode, missing)
    assert missing <= late, missing - late  # every late agent's answer came and was recorded (docs/distribution.md §5)
    replayed = cfswarm("replay", log, "--verify")
    assert replayed.returncode == 0, replayed.stdout + replayed.stderr
    assert "bit-identical: 10 /gp/state, 10 /action" in replayed.stdout


def test_a_killed_agent_lands_its_vehicle_the_others_fly_on_and_the_flight_replays(tmp_path):
    log = tmp_path / "killed.mcap"
    out = tmp_path / "dry-run.out"
    with out.open("w") as sink:
        flight = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "cfswarm",
                "dry-run",
                str(generous_deadlines(tmp_path)),
                "--distributed",
                "--duration",
                "5",
                "--no-view",
                "--yes",
                "--log",
                str(log),
            ],
            stdout=sink,
            stderr=subprocess.STDOUT,
            cwd=ROOT,
            text=True,
        )
        try:
            deadline = time.monotonic() + 120
            while "taking off" not in out.read_text() and time.monotonic() < deadline and flight.poll() is None:
                time.sleep(0.1)
            time.sleep(4.0)  # into the mission (takeoff 2 s, the first policy steps)
            victim = agent_of(flight.pid, "cf3")
            assert victim is not None, out.read_text()
            # the launcher's agents yield the CPU to the station and the virtual lab (docs/distribution.md §5)
            niced = min(os.getpriority(os.PRIO_PROCESS, 0) + AGENT_NICENESS, 19)
            assert os.getpriority(os.PRIO_PROCESS, victim) == niced
            os.kill(victim, signal.SIGKILL)
            flight.wait(180)
        finally:
            if flight.poll() is None:
                flight.kill()
                flight.wait()
    text = out.read_text()
    assert "cf3: its agent process left the flight: landing it" in text, text
    assert text.count(": landed (mission complete at") == 2, text  # cf1 and cf2 carry on to the end
    assert "cf3: landed (an agent process was lost, its vehicle landed: its agent process left the flight at" in text
    # its own exit status, not the operator's 9 (docs/distribution.md §5)
    assert flight.returncode == 11, text
    replayed = cfswarm("replay", log, "--verify")
    assert replayed.returncode == 0, replayed.stdout + replayed.stderr
    assert "bit-identical: 25 /gp/state, 25 /action" in replayed.stdout, replayed.stdout
