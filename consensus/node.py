"""One agent's GP node for the ground station: fuse own measurements, exchange states, predict maps.

A node runs the same math as the batched team (gp.py) on a single state. A consensus round with
nodes is: every node publishes `to_message()`, then every node `merge()`s what its neighbours
published, with the round's weights. Invalid messages are refused, counted in `rejected` and logged;
the node goes on with the states it accepted (their weights fall back to its own state).
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence

import numpy as np

from .basis import KLBasis, kl_basis
from .gp import GPConfig, GPSums, Posterior, accumulate, grid_projector, merge_states, posterior, predict_points
from .grid import MapGrid
from .message import GPStateMessage, MessageError, validate_all
from .transport import Transport

_log = logging.getLogger(__name__)


class GPNode:
    """Agent `agent_id` of a team whose members are `roster` (the ids it accepts messages from).

    team_size is the N in c = sigma_n^2 / N; it defaults to the roster's size. Tell the node when the
    team changes (set `team_size`), e.g. after an agent has dropped out for good.
    """

    def __init__(
        self,
        agent_id: int,
        roster: Iterable[int],
        basis: KLBasis | None = None,
        config: GPConfig = GPConfig(),
        team_size: int | None = None,
    ) -> None:
        self.agent_id = int(agent_id)
        self.roster = frozenset(int(i) for i in roster) | {self.agent_id}
        self.basis = basis if basis is not None else kl_basis()
        self.config = config
        self.team_size = len(self.roster) if team_size is None else int(team_size)
        self.sums = GPSums.zeros((), self.basis.dim)
        self.rejected: Counter[str] = Counter()
        self.missing = 0  # neighbours given a weight whose message did not arrive or was refused

    def fuse(self, x: np.ndarray, y: np.ndarray | float) -> None:
        """Fuse own measurements y (K,) (or a scalar) taken at x (K, 2) (or (2,))."""
        points = np.atleast_2d(np.asarray(x, dtype=np.float64))
        values = np.atleast_1d(np.asarray(y, dtype=np.float64))
        if points.shape != (values.shape[0], 2):
            raise ValueError(f"fuse needs x of shape (K, 2) and y of shape (K,), got {points.shape} and {values.shape}")
        self.fuse_features(self.basis.features(points), values)

    def fuse_features(self, features: np.ndarray, values: np.ndarray) -> None:
        """Fuse own measurements with precomputed Phi(x) (K, E) and y (K,)."""
        if not (np.all(np.isfinite(features)) and np.all(np.isfinite(values))):
            raise ValueError(f"node {self.agent_id}: refusing to fuse a NaN or inf measurement")
        accumulate(self.sums, features, values)

    def to_message(self, t_ns: int) -> GPStateMessage:
        return GPStateMessage.from_state(
            self.agent_id, int(self.sums.samples), self.sums.matrix, self.sums.vector, t_ns
        )

    def publish(self, transport: Transport, t_ns: int) -> None:
        transport.publish(self.to_message(t_ns))

    def receive_and_merge(self, transport: Transport, weights: Mapping[int, float], min_t_ns: int | None = None) -> int:
        """Read the neighbours named in `weights` from `transport` and merge them."""
        return self.merge(transport.receive(weights.keys()), weights, min_t_ns)

    def merge(
        self, messages: Sequence[GPStateMessage | bytes], weights: Mapping[int, float], min_t_ns: int | None = None
    ) -> int:
        """One consensus round: state <- W_ii state + sum_j W_ij state_j over the accepted messages, in ascending
        sender order (gp.merge_states, which the station's consensus stage runs for all its agents at once).

        weights maps neighbour id -> W_ij (this node's row of a doubly-stochastic W, W_ii implied as
        1 - sum). Messages stamped before min_t_ns are refused as stale: merging a state a neighbour
        has already mixed on would count its samples twice. Returns how many messages were merged.
        """
        return merge_team([self], [messages], [weights], min_t_ns)[0]

    def accept(
        self, messages: Sequence[GPStateMessage | bytes], weights: Mapping[int, float], min_t_ns: int | None
    ) -> dict[int, GPStateMessage]:
        """The messages this node merges this round, by sender; the others refused by reason (counted, logged once
        per reason) and the neighbours with a weight but no accepted message counted in `missing`."""
        weight_values = np.array([float(w) for w in weights.values()], dtype=np.float64)
        if not (
            np.all(np.isfinite(weight_values)) and np.all(weight_values >= 0) and weight_values.sum() <= 1.0 + 1e-12
        ):
            raise ValueError(
                f"node {self.agent_id}: consensus weights must be finite, >= 0 and sum to <= 1, got {dict(weights)}"
            )
        accepted = self._accept(messages, weights, min_t_ns)
        self.missing += len(set(weights) - set(accepted))
        return accepted

    def _accept(
        self, messages: Sequence[GPStateMessage | bytes], weights: Mapping[int, float], min_t_ns: int | None
    ) -> dict[int, GPStateMessage]:
        decoded: list[GPStateMessage] = []
        for item in messages:
            try:
                decoded.append(item if isinstance(item, GPStateMessage) else GPStateMessage.decode(item))
            except MessageError as error:
                self._reject(error)
        valid: list[GPStateMessage] = []
        for message, verdict in zip(decoded, validate_all(decoded, self.basis.dim)):  # one batched PSD test
            try:
                if verdict is not None:
                    raise verdict
                if message.sender == self.agent_id:
                    raise MessageError("own_sender", f"a message claims to come from node {self.agent_id} itself")
                if message.sender not in self.roster:
                    raise MessageError(
                        "unknown_sender", f"sender {message.sender} is not on the roster {sorted(self.roster)}"
                    )
                if message.sender not in weights:
                    raise MessageError("not_neighbour", f"no consensus weight for sender {message.sender} this round")
                if min_t_ns is not None and message.t_ns < min_t_ns:
                    raise MessageError(
                        "stale", f"sender {message.sender}'s state of t_ns {message.t_ns} predates {min_t_ns}"
                    )
            except MessageError as error:
                self._reject(error)
                continue
            valid.append(message)
        counts = Counter(m.sender for m in valid)
        accepted = {}
        for message in valid:
            if counts[message.sender] > 1:
                # two states from one sender in one round: neither can be trusted over the other
                self._reject(
                    MessageError(
                        "duplicate_sender", f"sender {message.sender} sent {counts[message.sender]} states in one round"
                    )
                )
            else:
                accepted[message.sender] = message
        return accepted

    def _reject(self, error: MessageError) -> None:
        self.rejected[error.reason] += 1
        log = _log.warning if self.rejected[error.reason] == 1 else _log.debug  # once per reason, then quietly
        log("node %d: %s", self.agent_id, error)

    # -- prediction --------------------------------------------------------------------------
    def posterior(self) -> Posterior:
        return posterior(self.basis, self.sums.matrix, self.sums.vector, self.team_size, self.config.noise_var)

    def maps(self, grid: MapGrid) -> tuple[np.ndarray, np.ndarray]:
        """Mean and std maps (H, W)."""
        return grid_projector(self.basis, grid).maps(self.posterior(), self.config.var_mode)

    def predict(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean and std at points (P, 2) -> (P,), (P,)."""
        return predict_points(self.basis, self.posterior(), points, self.config.var_mode)


def merge_team(
    nodes: Sequence[GPNode],
    messages: Sequence[Sequence[GPStateMessage | bytes]],
    weights: Sequence[Mapping[int, float]],
    min_t_ns: int | None = None,
) -> list[int]:
    """GPNode.merge of several nodes of one process (a team of agents, docs/distribution.md §9) in one merge_states
    call: node k accepts from messages[k] with its row weights[k] as its own merge does, and the accepted states are
    mixed at once, each message object once however many nodes heard it. A node's result has the bits of its own
    merge: merge_states' rows do not depend on the other rows or on the zero weights of the senders a node did not
    hear, and every row sums its sources in ascending sender order. Returns how many messages each node merged."""
    if not nodes:
        return []
    if len({node.basis.dim for node in nodes}) > 1:
        raise ValueError("the nodes of one merge need one basis dimension")
    accepted = [node.accept(batch, row, min_t_ns) for node, batch, row in zip(nodes, messages, weights)]
    distinct = {id(message): message for taken in accepted for message in taken.values()}
    sources = sorted(distinct.values(), key=lambda message: message.sender)  # merge_states' order
    column = {id(message): k for k, message in enumerate(sources)}
    table = np.zeros((len(nodes), len(sources)))
    for k, (taken, row) in enumerate(zip(accepted, weights)):
        for sender, message in taken.items():
            table[k, column[id(message)]] = row[sender]
    dim = nodes[0].basis.dim
    matrix, vector = merge_states(
        np.stack([node.sums.matrix for node in nodes]),
        np.stack([node.sums.vector for node in nodes]),
        table,
        (
            np.array([message.matrix() for message in sources]).reshape(-1, dim, dim),
            np.array([message.vector for message in sources]).reshape(-1, dim),
        ),
    )
    for k, node in enumerate(nodes):
        node.sums.matrix, node.sums.vector = matrix[k], vector[k]
    return [len(taken) for taken in accepted]
