"""Per-agent nodes over a transport: same results as the batched team; invalid messages refused."""

import logging

import numpy as np
import pytest

from cfswarm.consensus import (
    GPNode,
    GPStateMessage,
    GPTeam,
    InProcessBus,
    InProcessTransport,
    MapGrid,
    comm_graph,
    consensus_weights,
)
from tests.consensus.gp_messages import changed_message, valid_message

GRID = MapGrid(12, 12)


def _network(n):
    bus = InProcessBus()
    nodes = [GPNode(i, range(n)) for i in range(n)]
    transports = [InProcessTransport(bus, i) for i in range(n)]
    return bus, nodes, transports


def _round(nodes, transports, weights, t_ns):
    for node, transport in zip(nodes, transports):
        node.publish(transport, t_ns)
    for i, (node, transport) in enumerate(zip(nodes, transports)):
        row = {j: weights[i, j] for j in range(len(nodes)) if j != i and weights[i, j] > 0}
        node.receive_and_merge(transport, row)


def test_nodes_over_a_transport_match_the_batched_team(rng):
    n = 5
    _, nodes, transports = _network(n)
    team = GPTeam(n)
    positions = rng.uniform(-1, 1, (n, 2))
    for step in range(15):
        y = rng.normal(0.2, 0.3, n)
        team.fuse(positions, y)
        for node, x, value in zip(nodes, positions, y):
            node.fuse(x, value)
        weights = consensus_weights(comm_graph(positions, d_comm=1.0))
        team.consensus(weights, rounds=2)
        for r in range(2):
            _round(nodes, transports, weights, t_ns=step * 100 + r)
        positions = np.clip(positions + rng.normal(0, 0.1, positions.shape), -1, 1)
    team_mean, team_std = team.maps(GRID)
    for i, node in enumerate(nodes):
        np.testing.assert_allclose(node.sums.matrix, team.sums.matrix[i], rtol=1e-10, atol=1e-11)
        mean, std = node.maps(GRID)
        np.testing.assert_allclose(mean, team_mean[i], atol=1e-10)
        np.testing.assert_allclose(std, team_std[i], atol=1e-10)
        assert not node.rejected


def test_message_round_trips_bit_exactly(rng):
    node = GPNode(7, range(10))
    node.fuse(rng.uniform(-1, 1, (4, 2)), rng.normal(size=4))
    message = node.to_message(t_ns=123456789)
    decoded = GPStateMessage.decode(message.encode())
    assert (decoded.sender, decoded.sample_count, decoded.t_ns, decoded.version) == (7, 4, 123456789, 1)
    assert np.array_equal(decoded.matrix(), node.sums.matrix)
    assert np.array_equal(decoded.vector, node.sums.vector)
    assert len(message.encode()) == 28 + 8 * (820 + 40)


def test_invalid_messages_are_refused_counted_and_logged_and_the_node_goes_on(rng, caplog):
    node = GPNode(0, range(4))
    node.fuse([0.1, 0.2], 0.5)
    good = valid_message(1, rng)
    nan_upper = good.sums_upper.copy()
    nan_upper[3] = np.nan
    inf_vector = good.vector.copy()
    inf_vector[0] = np.inf
    garbled = bytearray(valid_message(2, rng).encode())
    garbled[0:4] = b"XXXX"
    future = bytearray(valid_message(2, rng).encode())
    future[4:6] = (2).to_bytes(2, "little")
    bad = [
        changed_message(valid_message(2, rng), sums_upper=nan_upper),  # non_finite
        changed_message(valid_message(2, rng), vector=inf_vector),  # non_finite
        changed_message(valid_message(2, rng), vector=np.zeros(39)),  # shape
        changed_message(valid_message(2, rng), version=9),  # version
        bytes(future),  # version, on the wire
        bytes(garbled),  # malformed
        valid_message(2, rng).encode()[:-8],  # malformed (truncated)
        valid_message(8, rng),  # unknown_sender (not on the roster 0..3)
        valid_message(0, rng),  # own_sender
        valid_message(3, rng),  # duplicate_sender ...
        valid_message(3, rng),  # ... twice in one round
        valid_message(2, rng).encode(),  # not_neighbour (no weight for 2 in this round)
        changed_message(valid_message(1, rng), sums_upper=np.array(["a"] * 820)),  # malformed (not numbers)
    ]
    weights = {1: 0.25, 3: 0.25}
    before = node.sums.matrix.copy()
    with caplog.at_level(logging.WARNING, logger="cfswarm.consensus.node"):
        merged = node.merge([good.encode()] + bad, weights)
    assert merged == 1
    assert node.rejected == {
        "non_finite": 2,
        "shape": 1,
        "version": 2,
        "malformed": 3,
        "unknown_sender": 1,
        "own_sender": 1,
        "duplicate_sender": 2,
        "not_neighbour": 1,
    }
    assert node.missing == 1  # agent 3 had a weight, but no usable state
    np.testing.assert_allclose(node.sums.matrix, 0.75 * before + 0.25 * good.matrix(), rtol=1e-10, atol=1e-12)
    assert "duplicate_sender" in caplog.text and "non_finite" in caplog.text
    mean, std = node.maps(GRID)
    assert np.all(np.isfinite(mean)) and np.all(np.isfinite(std))


def test_node_refuses_bad_weights_and_bad_measurements():
    node = GPNode(0, range(3))
    with pytest.raises(ValueError, match="weights"):
        node.merge([], {1: 0.7, 2: 0.6})
    with pytest.raises(ValueError, match="NaN"):
        node.fuse([np.nan, 0.0], 1.0)
    with pytest.raises(ValueError, match="shape"):
        node.fuse([[0.0, 0.0]], [1.0, 2.0])


def test_transport_publishes_only_its_own_agent_and_returns_latest(rng):
    bus = InProcessBus()
    mine, other = InProcessTransport(bus, 1), InProcessTransport(bus, 2)
    with pytest.raises(ValueError, match="cannot publish"):
        mine.publish(valid_message(2, rng))
    first, second = valid_message(2, rng), valid_message(2, rng)
    other.publish(first)
    other.publish(second)
    assert mine.receive([2, 3]) == [second.encode()]


def test_non_psd_and_stale_states_are_refused(rng):
    node = GPNode(0, range(3))
    node.fuse([0.0, 0.0], 1.0)
    before = node.sums.matrix.copy()
    forged = valid_message(1, rng)
    upper = forged.sums_upper.copy()
    upper[0] = -5.0  # a negative diagonal entry: no set of samples sums to that
    stale = valid_message(2, rng)  # stamped t_ns = 5
    assert node.merge([changed_message(forged, sums_upper=upper), stale], {1: 0.3, 2: 0.3}, min_t_ns=10) == 0
    assert node.rejected == {"not_psd": 1, "stale": 1}
    assert np.array_equal(node.sums.matrix, before)


def test_a_late_joining_node_catches_up(rng):
    """Node 2 joins an ongoing pair with an empty state; the sums of all three stay the samples' sums."""
    _, nodes, transports = _network(3)
    complete = np.full((3, 3), 1 / 3)
    pair = np.array([[0.5, 0.5, 0.0], [0.5, 0.5, 0.0], [0.0, 0.0, 1.0]])
    total = np.zeros((40, 40))
    for step in range(12):
        joined = step >= 6
        for node in nodes[: 3 if joined else 2]:
            x = rng.uniform(-1, 1, 2)
            node.fuse(x, 0.5)
            phi = node.basis.features(x)
            total += np.outer(phi, phi)
        _round(nodes, transports, complete if joined else pair, t_ns=step)
        np.testing.assert_allclose(sum(n.sums.matrix for n in nodes), total, rtol=1e-12, atol=1e-12)
    means = [node.maps(GRID)[0] for node in nodes]
    np.testing.assert_allclose(means[2], means[0], atol=1e-12)
