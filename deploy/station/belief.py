"""The communication-graph and consensus stages: one GP node per agent, talking over a Transport.

The graph links two mission agents closer than d_comm (policy frame) and carries the consensus weights of
the rule the policy was trained with (its metadata's GP settings, docs/policy.md §2); both rules are doubly
stochastic, so every round preserves the network's sums (docs/algorithm.md §4.3). An agent that is not in the mission
(landing, dropped) has no links: it has left the graph, and the team size N of the others' GP shrinks
to the agents still in it. In this process the states are ours: one batched fusion and one batched merge per
round serve every agent, with no wire form in between (a distributed flight's agents exchange the wire form over
Zenoh, and each runs the same fusion and merge functions on its own row: fuse_own_reading, gp.merge_states).
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from dataclasses import dataclass

import numpy as np
from cfswarm.consensus.basis import KLBasis
from cfswarm.consensus.gp import GPConfig, GPSums, accumulate, grid_projector, merge_states, posterior
from cfswarm.consensus.graph import comm_graph
from cfswarm.consensus.grid import MapGrid
from cfswarm.consensus.node import GPNode
from cfswarm.deploy.station.sensing import SensorReadings
from cfswarm.policy.env import GPParams


@dataclass(frozen=True)
class CommGraph:
    adjacency: np.ndarray  # (N, N) bool, i hears j
    weights: np.ndarray  # (N, N) consensus weights on the links, self weight on the diagonal
    active: np.ndarray  # (N,) bool: the agents in the graph


def build_graph(positions: np.ndarray, active: np.ndarray, gp: GPParams) -> CommGraph:
    """positions (N, 2) policy frame; only `active` agents get links, weighted by the policy's rule."""
    adjacency = comm_graph(positions, gp.d_comm, active=active)
    return CommGraph(adjacency, gp.weights(adjacency), active.copy())


@dataclass(frozen=True)
class Beliefs:
    """Every agent's GP after this step's fusion and consensus."""

    mean: np.ndarray  # (N, H, W) policy-frame maps, unclipped
    std: np.ndarray  # (N, H, W)
    samples: np.ndarray  # (N,) own measurements each node has fused
    matrices: np.ndarray  # (N, E, E) the un-normalised states (what replay compares)
    vectors: np.ndarray  # (N, E)
    merged: np.ndarray  # (N,) messages each node merged this step


def team_size(graph: CommGraph) -> int:
    """The N of c = sigma_n^2 / N: the agents in the graph (at least one)."""
    return max(int(graph.active.sum()), 1)


def reading_features(basis: KLBasis, readings: SensorReadings) -> np.ndarray:
    """Phi(x) (N, E) at every agent's measurement point, in one call for all N. A BLAS product's rounding depends
    on its shape (one row goes through gemv, N rows through gemm), so an agent that needs only its own row
    computes all N too: its row is then the station's, bit for bit."""
    return basis.features(readings.positions)


def fuse_own_reading(node: GPNode, readings: SensorReadings, team: int) -> None:
    """A node's share of the step before its rounds: the team size, and its own reading when it measured
    (ConsensusNodes.step fuses the same row the same way for every agent at once)."""
    node.team_size = team
    i = node.agent_id
    if readings.measured[i]:
        node.fuse_features(reading_features(node.basis, readings)[i : i + 1], readings.values[i : i + 1])


def neighbour_weights(graph: CommGraph, agent: int) -> dict[int, float]:
    """Agent `agent`'s row of the round's weights: neighbour id -> W_ij, in ascending id order."""
    return {int(j): float(graph.weights[agent, j]) for j in np.flatnonzero(graph.adjacency[agent])}


def merged_links(
    graph: CommGraph, round_index: int, heard: Mapping[tuple[int, int], Collection[int]] | None
) -> np.ndarray:
    """(N, N) bool: agent i merges agent j's state in this round. Every link, or with `heard` (a distributed
    flight's record, read from its log) the links to the senders each agent heard: a recorded sender without a
    link was not merged (the node refused it as not_neighbour), an id outside the team was never received."""
    if heard is None:
        return graph.adjacency
    n = len(graph.adjacency)
    heard_mask = np.zeros_like(graph.adjacency)
    for (r, i), senders in heard.items():
        if r == round_index and 0 <= i < n:
            heard_mask[i, [j for j in senders if 0 <= j < n]] = True
    return graph.adjacency & heard_mask


class ConsensusNodes:
    """The consensus stage of every agent's GP node, batched over agents: `step(readings, graph)` fuses,
    merges and predicts maps. The states are `sums` (N,); agent i's row is what its own GPNode would hold."""

    def __init__(self, n_agents: int, gp: GPParams, grid: MapGrid):
        self.basis = gp.basis()
        self.config = gp.gp_config()
        self.sums = GPSums.zeros((n_agents,), self.basis.dim)
        self.grid = grid
        self.rounds = gp.consensus_rounds

    def restart(self, agent: int) -> None:
        """Agent `agent`'s node starts over with an empty belief (its process was restarted)."""
        self.sums.clear(np.arange(len(self.sums.samples)) == agent)

    def fuse(self, readings: SensorReadings) -> None:
        """Every agent that measured fuses its reading, as fuse_own_reading does for one node."""
        rows = np.flatnonzero(readings.measured)
        features, values = reading_features(self.basis, readings)[rows], readings.values[rows]
        bad = rows[~(np.all(np.isfinite(features), axis=-1) & np.isfinite(values))]
        if len(bad):
            raise ValueError(f"nodes {bad.tolist()}: refusing to fuse a NaN or inf measurement")
        own = GPSums(self.sums.matrix[rows], self.sums.vector[rows], self.sums.samples[rows])
        accumulate(own, features[:, None, :], values[:, None])
        self.sums.matrix[rows], self.sums.vector[rows], self.sums.samples[rows] = own.matrix, own.vector, own.samples

    def step(
        self,
        readings: SensorReadings,
        graph: CommGraph,
        heard: Mapping[tuple[int, int], Collection[int]] | None = None,
    ) -> Beliefs:
        """heard[(round, agent)]: the neighbours whose state that agent received in that round of a distributed
        flight (its log's record); the others are excluded as they were (docs/distribution.md §4)."""
        team = team_size(graph)
        self.fuse(readings)
        merged = np.zeros(len(self.sums.samples), dtype=np.int64)
        for r in range(self.rounds):
            links = merged_links(graph, r, heard)
            merged += links.sum(axis=1)
            weights = np.where(links, graph.weights, 0.0)
            self.sums.matrix, self.sums.vector = merge_states(self.sums.matrix, self.sums.vector, weights)
        mean, std = belief_maps(self.basis, self.config, self.grid, self.sums.matrix, self.sums.vector, team)
        return Beliefs(
            mean=mean,
            std=std,
            samples=self.sums.samples.copy(),  # copies: the next step fuses into these arrays, the recorder
            matrices=self.sums.matrix.copy(),  # may still be writing this step's
            vectors=self.sums.vector.copy(),
            merged=merged,
        )


def blank_agents(beliefs: Beliefs, agents: list[int]) -> Beliefs:
    """Beliefs with the rows of `agents` (which gave no answer in a distributed step) NaN and their counts -1."""
    out = {
        name: np.array(getattr(beliefs, name), dtype=np.float64 if name not in ("samples", "merged") else np.int64)
        for name in ("mean", "std", "samples", "matrices", "vectors", "merged")
    }
    for name in ("mean", "std", "matrices", "vectors"):
        out[name][agents] = np.nan
    out["samples"][agents] = -1
    out["merged"][agents] = 0
    return Beliefs(**out)


def belief_maps(
    basis: KLBasis, config: GPConfig, grid: MapGrid, matrices: np.ndarray, vectors: np.ndarray, team: int
) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std maps (K, H, W) of K states (K, E, E), (K, E), in one batched call: the same per-agent
    BLAS/LAPACK calls as node.maps(), so bit-identical, without K times the Python overhead."""
    post = posterior(basis, matrices, vectors, team, config.noise_var)
    return grid_projector(basis, grid).maps(post, config.var_mode)
