"""The station's consensus stage, batched over agents, computes bit for bit what each agent's own GPNode computes
from its neighbours' wire-form states (a distributed flight, docs/distribution.md §4): fusion, rounds with the
recorded heard sets (hostile ids in them included), agents leaving the graph, a restarted agent."""

from __future__ import annotations

import numpy as np
import pytest

from cfswarm.consensus.grid import MapGrid
from cfswarm.consensus.node import GPNode
from cfswarm.deploy.station.belief import (
    ConsensusNodes,
    build_graph,
    fuse_own_reading,
    neighbour_weights,
    team_size,
)
from cfswarm.deploy.station.sensing import SensorReadings
from cfswarm.policy.env import GPParams

N = 7
GP = GPParams(consensus_rounds=2, d_comm=1.1, consensus_weights="metropolis")  # a sparse graph, uneven weights


def readings(rng: np.random.Generator, step: int) -> SensorReadings:
    positions = rng.uniform(-0.9, 0.9, (N, 2))
    measured = np.ones(N, dtype=bool)
    measured[step % N] = False  # one agent without a reading each step
    values = np.where(measured, rng.normal(0.3, 0.4, N), np.nan)
    return SensorReadings(step, positions, values, measured, np.zeros((1, 2)))


def test_the_batched_stage_is_every_agents_node_bit_for_bit():
    rng = np.random.default_rng(11)
    stage = ConsensusNodes(N, GP, MapGrid(8, 8))
    nodes = [GPNode(i, range(N), basis=stage.basis, config=stage.config) for i in range(N)]
    for step in range(6):
        if step == 4:  # agent 2's process restarted
            stage.restart(2)
            nodes[2] = GPNode(2, range(N), basis=stage.basis, config=stage.config)
        reading = readings(rng, step)
        active = np.ones(N, dtype=bool)
        active[5] = step not in (2, 3)  # agent 5 leaves the graph for two steps
        graph = build_graph(reading.positions, active, GP)
        heard = None
        if step % 2:  # a distributed step: each agent heard a random part of its neighbours, plus hostile ids
            heard = {}
            for r in range(GP.consensus_rounds):
                for i in range(N):
                    neighbours = np.flatnonzero(graph.adjacency[i])
                    kept = neighbours[rng.random(len(neighbours)) < 0.6].tolist()
                    heard[(r, i)] = tuple(kept + ([99, -1, i] if i == 0 else []))
            heard[(0, 3)] = heard[(0, 3)] + tuple(j for j in range(N) if j != 3 and not graph.adjacency[3, j])
        beliefs = stage.step(reading, graph, heard)

        team = team_size(graph)
        merged = np.zeros(N, dtype=np.int64)
        for node in nodes:
            fuse_own_reading(node, reading, team)
        for r in range(GP.consensus_rounds):
            wire = {i: node.to_message(step).encode() for i, node in enumerate(nodes)}
            for i in np.flatnonzero(graph.active):
                weights = neighbour_weights(graph, int(i))
                senders = weights.keys() if heard is None else heard[(r, int(i))]
                delivered = [wire[j] for j in senders if j in wire and j != i]  # a transport drops unknown ids
                merged[i] += nodes[i].merge(delivered[::-1], weights)  # in any order: the node sorts
        assert beliefs.matrices.tobytes() == np.stack([node.sums.matrix for node in nodes]).tobytes(), step
        assert beliefs.vectors.tobytes() == np.stack([node.sums.vector for node in nodes]).tobytes(), step
        assert beliefs.samples.tolist() == [int(node.sums.samples) for node in nodes]
        assert beliefs.merged.tolist() == merged.tolist()
    assert beliefs.samples[2] < beliefs.samples[1]  # the restart emptied agent 2's belief
    assert nodes[3].rejected["not_neighbour"] > 0  # the non-neighbours in agent 3's record were refused
    assert np.all(np.isfinite(beliefs.mean)) and np.all(beliefs.std > 0)


def test_a_measurement_that_is_not_finite_is_refused_naming_the_agent():
    rng = np.random.default_rng(12)
    stage = ConsensusNodes(N, GP, MapGrid(8, 8))
    reading = readings(rng, 0)
    reading.values[4] = np.inf
    graph = build_graph(reading.positions, np.ones(N, dtype=bool), GP)
    with pytest.raises(ValueError, match=r"nodes \[4\]: refusing to fuse a NaN or inf"):
        stage.step(reading, graph)
