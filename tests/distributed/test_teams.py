"""A team of agents in one process (docs/distribution.md §9): cf1 and cf2 share one Zenoh session, cf3 is on its
own; each agent merges a co-located and a remote neighbour every round, and the in-process pipeline given the
recorded heard/missing/fresh sets computes the same GP states, actions and observations bit for bit. When the team's
session ends (its process died), the station sees both members gone and the remaining agent excludes them."""

from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np
import pytest

from cfswarm.consensus.message import GPStateMessage
from cfswarm.consensus.node import GPNode, merge_team
from cfswarm.deploy.agent.launcher import agent_command, agent_teams
from cfswarm.deploy.agent.settings import participant_settings
from cfswarm.deploy.agent.station_side import DistributedPipeline
from cfswarm.deploy.config import ConfigError, default_dry_run_config_path, load_config, loads_config
from cfswarm.deploy.station.loop import Seeds
from cfswarm.deploy.station.runner import make_policy

TEAMS = ((0, 1), (2,))
STEPS = 3


@pytest.fixture
def cfg(distributed):
    # generous deadlines: a loaded machine
    return load_config(distributed.config("team", 1.0, 4.0, "agents_per_process = 2\n"))


def test_a_team_merges_co_located_and_remote_neighbours_and_replays_bit_for_bit(cfg, distributed):
    n = len(cfg.vehicles)
    inputs = [distributed.step_inputs(step, n, seed=300) for step in range(STEPS + 1)]
    seeds = Seeds.from_mission_seed(cfg.mission.seed)
    policy, environment = make_policy(cfg, seeds.policy)
    station = DistributedPipeline(cfg, policy, environment, seeds.sensor, participant_settings(cfg, station=True))
    stop, runners, teams, plans = threading.Event(), [], [], []
    try:
        teams = distributed.start_teams(cfg, seeds, TEAMS)
        runners = [threading.Thread(target=team.run, args=(stop,), daemon=True) for team in teams]
        for runner in runners:
            runner.start()
        assert station.wait_for_agents(30.0), f"members: {sorted(station.bus.members())}"
        for step in range(STEPS):
            plans.append(station.plan(inputs[step]))
        assert all(station.missing[s] == () for s in range(STEPS)), station.missing
        for step in range(STEPS):  # each member heard its team mate (in memory) and the remote agent (over Zenoh)
            assert station.heard[step][(0, 0)] == (1, 2) and station.heard[step][(0, 1)] == (0, 2), station.heard
            assert station.heard[step][(0, 2)] == (0, 1), station.heard
        assert not teams[0].bus.rejected and not teams[1].bus.rejected

        teams[0].close()  # the team's process dies: both members' tokens go with its session
        deadline = time.monotonic() + 10
        while station.lost_agents() != {0, 1} and time.monotonic() < deadline:
            time.sleep(0.02)
        assert station.lost_agents() == {0, 1}
        plans.append(station.plan(inputs[STEPS]))
        assert station.missing[STEPS] == (0, 1) and np.all(np.isnan(plans[STEPS].actions[:2]))
        assert station.heard[STEPS][(0, 2)] == (), station.heard[STEPS]  # it excluded both after the deadline
    finally:
        stop.set()
        for runner in runners:
            runner.join(10.0)
        for team in teams:
            team.close()
        station.close()

    distributed.assert_replays_bit_for_bit(plans, distributed.replay(cfg, seeds, station, inputs))
    assert np.all(plans[STEPS - 1].beliefs.samples == STEPS)  # the rounds carried every reading to everyone
    assert np.any(plans[STEPS - 1].actions != 0)


def test_the_dry_run_groups_its_vehicles_into_teams(cfg):
    assert agent_teams(cfg) == [("cf1", "cf2"), ("cf3",)]
    command = agent_command(default_dry_run_config_path(), ("cf1", "cf2"))
    assert command[command.index("agent") :][2:6] == ["--name", "cf1", "--name", "cf2"]
    one_each = dataclasses.replace(cfg, distribution=dataclasses.replace(cfg.distribution, agents_per_process=1))
    assert agent_teams(one_each) == [("cf1",), ("cf2",), ("cf3",)]


@pytest.mark.parametrize("value, why", [("0", r"an integer in \[1"), ("true", "an integer"), ("4", "at most 3")])
def test_agents_per_process_is_checked_naming_the_key(value, why):
    text = default_dry_run_config_path().read_text() + f"\n[distribution]\nagents_per_process = {value}\n"
    with pytest.raises(ConfigError, match=f"distribution.agents_per_process.*{why}"):
        loads_config(text)


def test_a_teams_merge_in_one_call_has_each_nodes_own_bits_and_refusals():
    """merge_team (docs/distribution.md §9) against each node's own merge: different rows, a neighbour one node did
    not hear, a state refused (NaN) and one from a sender outside a node's row; bytes and refusal counts equal."""
    rng = np.random.default_rng(5)

    def fused(i: int) -> GPNode:
        node = GPNode(i, range(6))
        node.fuse(rng.uniform(-1, 1, (4, 2)), rng.normal(size=4))
        return node

    team, alone = [fused(i) for i in range(3)], []
    for node in team:
        twin = GPNode(node.agent_id, range(6))
        twin.sums.matrix, twin.sums.vector = node.sums.matrix.copy(), node.sums.vector.copy()
        alone.append(twin)
    states = {node.agent_id: node.to_message(7) for node in team} | {j: fused(j).to_message(7) for j in (3, 4)}
    bad = states[4]
    states[5] = GPStateMessage(5, 1, np.full_like(bad.sums_upper, np.nan), bad.vector, 7)  # refused: non_finite
    rows = [{1: 0.2, 2: 0.1, 3: 0.3, 5: 0.1}, {0: 0.25, 3: 0.25, 4: 0.25}, {0: 0.1, 1: 0.1}]
    heard = [[states[s] for s in (1, 2, 3, 5)], [states[s] for s in (0, 3, 4)], [states[s] for s in (0, 1, 4)]]
    merged = merge_team(team, heard, rows)
    assert merged == [node.merge(batch, row) for node, batch, row in zip(alone, heard, rows)] == [3, 3, 2]
    for node, twin in zip(team, alone):
        assert node.sums.matrix.tobytes() == twin.sums.matrix.tobytes()
        assert node.sums.vector.tobytes() == twin.sums.vector.tobytes()
        assert node.rejected == twin.rejected and node.missing == twin.missing
    assert team[0].rejected == {"non_finite": 1} and team[2].rejected == {"not_neighbour": 1}
    assert not np.array_equal(team[0].sums.matrix, states[0].matrix())  # the round changed something
