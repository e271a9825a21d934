"""The round protocol over real Zenoh sessions (one per agent, in threads): a neighbour that misses a round's
deadline is excluded that round, the exclusion is published, and the in-process consensus stage given the
recorded `heard` sets computes the same GP states bit for bit (docs/distribution.md §4)."""

from __future__ import annotations

import json
import threading
import time

import numpy as np

from cfswarm.consensus.grid import MapGrid
from cfswarm.consensus.node import GPNode
from cfswarm.consensus.zenoh_transport import STATION, ZenohTransport, consensus_rounds
from cfswarm.deploy.station.belief import ConsensusNodes, build_graph, fuse_own_reading, neighbour_weights, team_size
from cfswarm.deploy.station.sensing import SensorReadings
from cfswarm.policy.env import GPParams

N = 3
GP = GPParams(consensus_rounds=2, d_comm=5.0)  # everyone hears everyone
DEADLINE_S = 1.0
SLOW = (1, 2)  # (step, agent): this agent starts step 1 after its neighbours' first deadline


def readings(step: int) -> SensorReadings:
    rng = np.random.default_rng(step)
    positions = rng.uniform(-0.8, 0.8, (N, 2))
    return SensorReadings(step, positions, rng.normal(size=N), np.ones(N, dtype=bool), np.zeros((1, 2)))


def test_a_slow_neighbour_is_excluded_and_the_in_process_stage_reproduces_the_rounds(flight):
    buses = [flight.participant(i, list(range(N)) + [STATION]) for i in range(N)]
    transports = [ZenohTransport(bus) for bus in buses]
    exclusions: list[dict] = []
    buses[0].subscribe("exclusion", lambda sealed: exclusions.append(json.loads(sealed.body)))
    for bus in buses:
        bus.join()
    for bus in buses:
        assert bus.wait_for_members(range(N), 10.0)
    basis, config = GP.basis(), GP.gp_config()
    nodes = [GPNode(i, range(N), basis=basis, config=config) for i in range(N)]
    records: list = []
    states: dict[int, np.ndarray] = {}

    def agent(i: int, step: int) -> None:
        if (step, i) == SLOW:
            time.sleep(DEADLINE_S * 1.5)
        graph = build_graph(readings(step).positions, np.ones(N, dtype=bool), GP)
        fuse_own_reading(nodes[i], readings(step), team_size(graph))
        records.extend(
            consensus_rounds(
                [nodes[i]], transports[i], step, step, {i: neighbour_weights(graph, i)}, GP.consensus_rounds, DEADLINE_S
            )
        )

    for step in range(3):
        threads = [threading.Thread(target=agent, args=(i, step)) for i in range(N)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(30)
        states[step] = np.stack([node.sums.matrix.copy() for node in nodes])

    excluded = {(r.step, r.round_index, r.agent): r.excluded for r in records if r.excluded}
    assert excluded == {(1, 0, 0): (2,), (1, 0, 1): (2,)}, excluded
    assert sum(bus.rejected["late"] for bus in buses) == 2  # the slow agent's round-0 state, at both
    deadline = time.monotonic() + 10
    while len(exclusions) < 1 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert exclusions == [{"step": 1, "round": 0, "agent": 1, "heard": [0], "excluded": [2]}]

    heard = {(r.step, r.round_index, r.agent): r.heard for r in records}
    in_process = ConsensusNodes(N, GP, MapGrid(8, 8))
    for step in range(3):
        graph = build_graph(readings(step).positions, np.ones(N, dtype=bool), GP)
        of_step = {(round_index, agent): senders for (s, round_index, agent), senders in heard.items() if s == step}
        beliefs = in_process.step(readings(step), graph, heard=of_step)
        np.testing.assert_array_equal(beliefs.matrices, states[step])
    # and the exclusions mattered: without them the in-process states differ
    plain = ConsensusNodes(N, GP, MapGrid(8, 8))
    for step in range(2):
        beliefs = plain.step(readings(step), build_graph(readings(step).positions, np.ones(N, dtype=bool), GP))
    assert not np.array_equal(beliefs.matrices, states[1])


def test_a_partition_is_survived_within_the_deadline_and_replays(flight):
    """Agents 0, 1 on one Zenoh network, agent 2 alone on another, while the graph links everyone: every round
    ends by its deadline with the other side excluded, and the in-process stage reproduces both sides."""
    participants = list(range(N)) + [STATION]
    buses = [flight.participant(i, participants) for i in range(2)] + [flight.isolated(2, participants)]
    transports = [ZenohTransport(bus) for bus in buses]
    for bus in buses:
        bus.join()
    assert buses[0].wait_for_members([0, 1], 10.0) and not buses[0].wait_for_members([2], 0.5)
    basis, config = GP.basis(), GP.gp_config()
    nodes = [GPNode(i, range(N), basis=basis, config=config) for i in range(N)]
    records: list = []

    def agent(i: int) -> None:
        graph = build_graph(readings(0).positions, np.ones(N, dtype=bool), GP)
        fuse_own_reading(nodes[i], readings(0), team_size(graph))
        records.extend(
            consensus_rounds(
                [nodes[i]], transports[i], 0, 0, {i: neighbour_weights(graph, i)}, GP.consensus_rounds, 0.3
            )
        )

    started = time.monotonic()
    threads = [threading.Thread(target=agent, args=(i,)) for i in range(N)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(30)
    assert time.monotonic() - started < GP.consensus_rounds * 0.3 + 5.0  # nobody waited past the deadlines
    excluded = {(r.round_index, r.agent): r.excluded for r in records}
    assert excluded == {(0, 0): (2,), (0, 1): (2,), (0, 2): (0, 1), (1, 0): (2,), (1, 1): (2,), (1, 2): (0, 1)}
    heard = {(r.round_index, r.agent): r.heard for r in records}
    beliefs = ConsensusNodes(N, GP, MapGrid(8, 8)).step(
        readings(0), build_graph(readings(0).positions, np.ones(N, dtype=bool), GP), heard=heard
    )
    np.testing.assert_array_equal(beliefs.matrices, np.stack([node.sums.matrix for node in nodes]))
