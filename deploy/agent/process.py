"""One agent of a distributed flight: its GP node, its consensus rounds with its neighbours over Zenoh, its
copy of the policy (docs/distribution.md §5).

Each policy step the station publishes a StepBroadcast; the agent runs, for its own row, the stages the
in-process pipeline runs for every agent (fuse_own_reading, consensus_rounds, belief_maps, build_observation,
act) and publishes an AgentReply with its raw action, its state and what it heard. A backlog of steps is
skipped to the newest one: an old step's action is of no use to anyone. A skipped step's reading is still fused
and answered (no rounds, no action): the station records that answer, too late for the flight, so a replay
fuses the same readings (docs/distribution.md §5).
"""

from __future__ import annotations

import logging
import queue
import threading
from dataclasses import dataclass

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


class Agent:
    """Agent `index` of `cfg`'s vehicles, on its own FlightBus; `run()` answers steps until told to stop."""

    def __init__(
        self,
        cfg: FlightConfig,
        index: int,
        policy: Policy,
        environment: EnvConfig,
        settings: ZenohSettings,
        policy_seed: int,
    ):
        self.n = len(cfg.vehicles)
        self.index = index
        self.gp = flight_gp(cfg, environment)
        self.spec = environment.observation_spec
        self.grid = MapGrid(self.spec.image_size, self.spec.image_size)
        self.node = GPNode(index, range(self.n), basis=self.gp.basis(), config=self.gp.gp_config())
        self.obstacles = policy_obstacles(cfg)
        self.policy = policy
        policy.reset(policy_seed)  # the station's seed: every copy draws what the in-process policy draws
        self.settings = settings
        self._inbox: queue.Queue[StepBroadcast] = queue.Queue()
        self.steps = 0
        self.skipped = 0
        self.bus = FlightBus(settings, index, list(range(self.n)) + [STATION])
        try:
            self.transport = ZenohTransport(self.bus, index)
            self.bus.subscribe("pose", self._on_broadcast)
            self.bus.join()
            # ready once it sees every agent and the station (its direct links are up), or after PEERS_WAIT_S
            # (a restarted agent cannot wait for one that is dead)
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
            _log.warning("agent %d: a step broadcast refused: %s", self.index, error)

    def step(self, broadcast: StepBroadcast) -> AgentReply:
        """This agent's row of PolicyPipeline.decide for one step (without the shield: the station's)."""
        readings, graph, i = broadcast.readings, broadcast.graph, self.index
        fresh = self.steps + self.skipped == 0
        team = team_size(graph)
        fuse_own_reading(self.node, readings, team)
        rounds = []
        if graph.active[i]:
            rounds = consensus_rounds(
                self.node,
                self.transport,
                broadcast.step,
                broadcast.t_ns,
                neighbour_weights(graph, i),
                self.gp.consensus_rounds,
                self.settings.round_deadline_s,
            )
        mean, std = belief_maps(
            self.node.basis, self.node.config, self.grid, self.node.sums.matrix[None], self.node.sums.vector[None], team
        )
        # its own row only: the observation and the policy give a row the bits of the in-process batch's row,
        # whatever the other rows (docs/distribution.md §8)
        observation = build_observation(
            mean,
            std,
            readings.positions,
            broadcast.velocities[i : i + 1],
            graph.adjacency[i : i + 1],
            self.obstacles,
            self.spec,
            rows=(i,),
        )
        actions, error = act(self.policy, observation, 1)
        self.steps += 1
        state = self.node.to_message(broadcast.t_ns).encode()
        return AgentReply(
            broadcast.step, i, (float(actions[0, 0]), float(actions[0, 1])), state, tuple(rounds), fresh, error
        )

    def skip(self, broadcast: StepBroadcast) -> AgentReply:
        """A step this agent is too far behind for: its own reading fused (its next steps build on it), no rounds
        (its neighbours have excluded it by now), no action."""
        fresh = self.steps + self.skipped == 0
        fuse_own_reading(self.node, broadcast.readings, team_size(broadcast.graph))
        self.skipped += 1
        state = self.node.to_message(broadcast.t_ns).encode()
        return AgentReply(broadcast.step, self.index, (float("nan"), float("nan")), state, (), fresh)

    def run(self, stop: threading.Event) -> AgentStats:
        while not stop.is_set():
            try:
                broadcast = self._inbox.get(timeout=0.1)
            except queue.Empty:
                continue
            while not self._inbox.empty():  # behind: act on the newest step only
                self.bus.put("action", broadcast.step, 0, self.skip(broadcast).encode())
                broadcast = self._inbox.get_nowait()
            reply = self.step(broadcast)
            self.bus.put("action", broadcast.step, 0, reply.encode())
        return AgentStats(self.steps, self.skipped, dict(self.bus.rejected))

    def close(self) -> None:
        self.bus.close()
