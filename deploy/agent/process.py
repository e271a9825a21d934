"""The agents of a distributed flight that one process hosts, a team of one or more: each its own GP node and its
consensus rounds with its neighbours over Zenoh, the team one copy of the policy (docs/distribution.md §5, §9).

Each policy step the station publishes a StepBroadcast; the team runs, for its members' rows, the stages the
in-process pipeline runs for every agent (fuse_own_reading, consensus_rounds, belief_maps, build_observation,
act) and publishes one AgentReply per member with its raw action, its state and what it heard. A backlog of steps
is skipped to the newest one: an old step's action is of no use to anyone. A skipped step's reading is still fused
and answered (no rounds, no action): the station records that answer, too late for the flight, so a replay
fuses the same readings (docs/distribution.md §5).
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from cfswarm.consensus.grid import MapGrid
from cfswarm.consensus.node import GPNode
from cfswarm.consensus.zenoh_transport import (
    STATION,
    FlightBus,
    Sealed,
    ZenohSettings,
    ZenohTransport,
    consensus_rounds,
)
from cfswarm.deploy.agent.protocol import AgentReply, ProtocolError, StepBroadcast
from cfswarm.deploy.config import FlightConfig
from cfswarm.deploy.station.belief import belief_maps, fuse_own_reading, neighbour_weights, team_size
from cfswarm.deploy.station.contract import flight_gp
from cfswarm.deploy.station.planner import act, policy_obstacles
from cfswarm.policy.env import EnvConfig
from cfswarm.policy.interface import Policy
from cfswarm.policy.observation import build_observation

_log = logging.getLogger(__name__)
PEERS_WAIT_S = 20.0


@dataclass(frozen=True)
class AgentStats:
    steps: int
    skipped: int
    rejected: dict[str, int]


class AgentTeam:
    """Agents `indices` of `cfg`'s vehicles on one FlightBus; `run()` answers steps until told to stop.

    What the members share is the process: the session, one check of each remote message, the step broadcast, and
    one call of the policy for their rows (a row's bits do not depend on the other rows, docs/distribution.md §8).
    Each keeps its own node, reading, rounds, exclusions, reply and liveliness tokens."""

    def __init__(
        self,
        cfg: FlightConfig,
        indices: Sequence[int],
        policy: Policy,
        environment: EnvConfig,
        settings: ZenohSettings,
        policy_seed: int,
    ):
        self.n = len(cfg.vehicles)
        self.indices = tuple(sorted(set(indices)))
        if not self.indices or not all(0 <= i < self.n for i in self.indices):
            raise ValueError(f"a team of agents {list(indices)} in a flight of {self.n}")
        self.gp = flight_gp(cfg, environment)
        self.spec = environment.observation_spec
        self.grid = MapGrid(self.spec.image_size, self.spec.image_size)
        basis, config = self.gp.basis(), self.gp.gp_config()
        self.nodes = [GPNode(i, range(self.n), basis=basis, config=config) for i in self.indices]
        self.obstacles = policy_obstacles(cfg)
        self.policy = policy
        policy.reset(policy_seed)  # the station's seed: the copy draws what the in-process policy draws
        self.settings = settings
        self._inbox: queue.Queue[StepBroadcast] = queue.Queue()
        self.steps = 0
        self.skipped = 0
        self.bus = FlightBus(settings, self.indices, list(range(self.n)) + [STATION])
        try:
            self.transport = ZenohTransport(self.bus)
            self.bus.subscribe("pose", self._on_broadcast)
            self.bus.join()
            # ready once it sees every agent and the station (its direct links are up), or after PEERS_WAIT_S
            # (a restarted team cannot wait for one that is dead)
            self.bus.wait_for_members([*range(self.n), STATION], PEERS_WAIT_S)
            self.bus.announce_ready()
        except BaseException:
            self.bus.close()
            raise

    def _on_broadcast(self, sealed: Sealed) -> None:
        if sealed.sender != STATION:
            self.bus.count_rejection("unknown_sender")
            return
        try:
            self._inbox.put(StepBroadcast.decode(sealed.body, self.n))
        except ProtocolError as error:
            self.bus.count_rejection("malformed")
            _log.warning("agents %s: a step broadcast refused: %s", list(self.indices), error)

    def step(self, broadcast: StepBroadcast) -> list[AgentReply]:
        """The members' rows of PolicyPipeline.decide for one step (without the shield: the station's)."""
        readings, graph, rows = broadcast.readings, broadcast.graph, self.indices
        fresh = self.steps + self.skipped == 0
        team = team_size(graph)
        for node in self.nodes:
            fuse_own_reading(node, readings, team)
        active = [node for node in self.nodes if graph.active[node.agent_id]]
        records = consensus_rounds(
            active,
            self.transport,
            broadcast.step,
            broadcast.t_ns,
            {node.agent_id: neighbour_weights(graph, node.agent_id) for node in active},
            self.gp.consensus_rounds,
            self.settings.round_deadline_s,
        )
        mean, std = belief_maps(
            self.nodes[0].basis,
            self.nodes[0].config,
            self.grid,
            np.stack([member.sums.matrix for member in self.nodes]),
            np.stack([member.sums.vector for member in self.nodes]),
            team,
        )
        # the members' rows only: the observation and the policy give a row the bits of the in-process batch's row,
        # whatever the other rows (docs/distribution.md §8)
        observation = build_observation(
            mean,
            std,
            readings.positions,
            broadcast.velocities[list(rows)],
            graph.adjacency[list(rows)],
            self.obstacles,
            self.spec,
            rows=rows,
        )
        actions, error = act(self.policy, observation, len(rows))
        self.steps += 1
        return [
            AgentReply(
                broadcast.step,
                member.agent_id,
                (float(actions[k, 0]), float(actions[k, 1])),
                member.to_message(broadcast.t_ns).encode(),
                tuple(r for r in records if r.agent == member.agent_id),
                fresh,
                error,
            )
            for k, member in enumerate(self.nodes)
        ]

    def skip(self, broadcast: StepBroadcast) -> list[AgentReply]:
        """A step this team is too far behind for: each member's own reading fused (its next steps build on it), no
        rounds (its neighbours have excluded it by now), no action."""
        fresh = self.steps + self.skipped == 0
        for node in self.nodes:
            fuse_own_reading(node, broadcast.readings, team_size(broadcast.graph))
        self.skipped += 1
        nan = (float("nan"), float("nan"))
        return [
            AgentReply(broadcast.step, member.agent_id, nan, member.to_message(broadcast.t_ns).encode(), (), fresh)
            for member in self.nodes
        ]

    def run(self, stop: threading.Event) -> AgentStats:
        while not stop.is_set():
            try:
                broadcast = self._inbox.get(timeout=0.1)
            except queue.Empty:
                continue
            while not self._inbox.empty():  # behind: act on the newest step only
                self._answer(self.skip(broadcast))
                broadcast = self._inbox.get_nowait()
            self._answer(self.step(broadcast))
        return AgentStats(self.steps, self.skipped, dict(self.bus.rejected))

    def _answer(self, replies: list[AgentReply]) -> None:
        for reply in replies:
            self.bus.put("action", reply.agent, reply.step, 0, reply.encode())

    def close(self) -> None:
        self.bus.close()
