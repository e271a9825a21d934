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

from cfswarm.consensus.zenoh_transport import write_flight_key
from cfswarm.deploy.agent.settings import participant_settings
from cfswarm.deploy.agent.station_side import DistributedPipeline
from cfswarm.deploy.config import default_dry_run_config_path, load_config
from cfswarm.deploy.station.loop import Seeds
from cfswarm.deploy.station.planner import PolicyPipeline, StepInputs
from cfswarm.deploy.station.runner import make_policy

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def distributed_config(tmp_path):
    import socket

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    write_flight_key(tmp_path / "flight.key")
    text = default_dry_run_config_path().read_text()
    text += (
        f'\n[distribution]\nmode = "zenoh"\nkey_file = "{tmp_path / "flight.key"}"\n'
        f'station = "tcp/127.0.0.1:{port}"\nprefix = "cfswarm/test-{port}"\nround_deadline_s = 1.0\n'
        f"reply_deadline_s = 4.0\n"
    )  # generous: the shared machine may starve an agent for a while
    path = tmp_path / "distributed.toml"
    path.write_text(text)
    return path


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


def step_inputs(step: int, n: int) -> StepInputs:
    rng = np.random.default_rng(100 + step)
    return StepInputs(
        step,
        1_000_000_000 + step * 200_000_000,
        rng.uniform(-0.9, 0.9, (n, 2)),
        np.ones(n, dtype=bool),
        rng.uniform(-0.05, 0.05, (n, 2)),
    )


def test_agent_processes_match_the_in_process_pipeline_through_a_kill_and_a_restart(distributed_config):
    cfg = load_config(distributed_config)
    names = [v.name for v in cfg.vehicles]
    seeds = Seeds.from_mission_seed(cfg.mission.seed)
    policy, environment = make_policy(cfg, seeds.policy)
    station = DistributedPipeline(cfg, policy, environment, seeds.sensor, participant_settings(cfg, station=True))
    agents = {"cf1": start_agent(distributed_config, "cf1"), "team": start_agent(distributed_config, "cf2", "cf3")}
    plans = []
    try:
        assert station.wait_for_agents(60.0), f"members: {sorted(station.bus.members())}"
        for step in range(3):
            plans.append(station.plan(step_inputs(step, len(names))))
        assert all(not station.missing[s] for s in range(3)), station.missing

        agents["team"].send_signal(signal.SIGKILL)
        agents["team"].wait(10)
        deadline = time.monotonic() + 10
        while station.lost_agents() != {1, 2} and time.monotonic() < deadline:
            time.sleep(0.02)
        plans.append(station.plan(step_inputs(3, len(names))))
        assert station.missing[3] == (1, 2)
        assert np.all(np.isnan(plans[3].actions[1:]))
        assert station.heard[3] == {(0, 0): ()}, station.heard[3]  # cf1 excluded both after the deadline

        agents["team"] = start_agent(distributed_config, "cf2", "cf3")
        assert station.bus.wait_for_members([1, 2], 60.0, channel="ready")
        for step in range(4, 6):
            plans.append(station.plan(step_inputs(step, len(names))))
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

    replay_policy, _ = make_policy(cfg, seeds.policy)
    replay = PolicyPipeline(cfg, replay_policy, environment, seeds.sensor)
    replay.heard, replay.missing, replay.fresh = station.heard, station.missing, station.fresh
    for step, flown in enumerate(plans):
        again = replay.plan(step_inputs(step, len(names)))
        for field in ("matrices", "vectors", "mean", "std", "samples"):
            assert np.array_equal(getattr(again.beliefs, field), getattr(flown.beliefs, field), equal_nan=True), (
                step,
                field,
            )
        assert np.array_equal(again.actions, flown.actions, equal_nan=True), (step, again.actions, flown.actions)
        assert np.array_equal(again.observation.images, flown.observation.images, equal_nan=True), step
    # the distributed pipeline computed something: the agents' beliefs carry samples and moved the actions
    assert np.all(plans[2].beliefs.samples == 3)
    assert np.any(plans[5].actions != 0)
