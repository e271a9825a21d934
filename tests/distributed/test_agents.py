"""Agent processes (`cfswarm agent`) and the station's distributed pipeline over real Zenoh on loopback: cf1 alone,
cf2 and cf3 a team in one process (docs/distribution.md §9). The in-process pipeline given the recorded
heard/missing/fresh sets computes the same GP states, actions and observations bit for bit; the team's process
killed mid-flight has both its agents excluded by their neighbour, both hover, and restarted they rejoin with fresh
beliefs (docs/distribution.md §4-5)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cfswarm.deploy.agent.settings import participant_settings
from cfswarm.deploy.agent.station_side import DistributedPipeline
from cfswarm.deploy.config import load_config
from cfswarm.deploy.station.loop import Seeds
from cfswarm.deploy.station.runner import make_policy

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def distributed_config(distributed):
    return distributed.config("agents", 1.0, 4.0)  # generous: the shared machine may starve an agent for a while


def start_agent(config: Path, *names: str) -> subprocess.Popen:
    return subprocess.Popen(
        [str(Path(sys.executable).with_name("cfswarm")), "agent", str(config)]
        + [argument for name in names for argument in ("--name", name)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        cwd=ROOT,
        env={**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"},
    )


def test_agent_processes_match_the_in_process_pipeline_through_a_kill_and_a_restart(distributed_config, distributed):
    cfg = load_config(distributed_config)
    names = [v.name for v in cfg.vehicles]
    inputs = [distributed.step_inputs(step, len(names), seed=100, spread=0.9) for step in range(6)]
    seeds = Seeds.from_mission_seed(cfg.mission.seed)
    policy, environment = make_policy(cfg, seeds.policy)
    station = DistributedPipeline(cfg, policy, environment, seeds.sensor, participant_settings(cfg, station=True))
    agents = {"cf1": start_agent(distributed_config, "cf1"), "team": start_agent(distributed_config, "cf2", "cf3")}
    plans = []
    try:
        assert station.wait_for_agents(60.0), f"members: {sorted(station.bus.members())}"
        for step in range(3):
            plans.append(station.plan(inputs[step]))
        assert all(not station.missing[s] for s in range(3)), station.missing

        agents["team"].send_signal(signal.SIGKILL)
        agents["team"].wait(10)
        deadline = time.monotonic() + 10
        while station.lost_agents() != {1, 2} and time.monotonic() < deadline:
            time.sleep(0.02)
        plans.append(station.plan(inputs[3]))
        assert station.missing[3] == (1, 2)
        assert np.all(np.isnan(plans[3].actions[1:]))
        assert station.heard[3] == {(0, 0): ()}, station.heard[3]  # cf1 excluded both after the deadline

        agents["team"] = start_agent(distributed_config, "cf2", "cf3")
        assert station.bus.wait_for_members([1, 2], 60.0, channel="ready")
        for step in range(4, 6):
            plans.append(station.plan(inputs[step]))
        assert station.missing[4] == () and station.fresh[4] == (1, 2), (station.missing, station.fresh)
        assert station.heard[4][(0, 0)] == (1, 2)  # rejoined: their neighbour hears them again
    finally:
        station.close()
        for process in agents.values():
            process.send_signal(signal.SIGTERM)
        outputs = {name: process.communicate(timeout=30)[0] for name, process in agents.items()}
    for name in ("cf1", "team"):
        assert agents[name].returncode == 0, outputs[name]
        assert "steps answered" in outputs[name], outputs[name]
    assert "agent cf2,cf3 joined" in outputs["team"], outputs["team"]

    distributed.assert_replays_bit_for_bit(plans, distributed.replay(cfg, seeds, station, inputs))
    # the distributed pipeline computed something: the agents' beliefs carry samples and moved the actions
    assert np.all(plans[2].beliefs.samples == 3)
    assert np.any(plans[5].actions != 0)
