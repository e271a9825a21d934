"""The station's end of a distributed policy step (docs/distribution.md §5): the same pipeline as in-process
(sensor -> graph -> [consensus -> observation -> policy] -> shield), with the bracketed part done by the agent
processes. The station publishes the step's inputs, waits for the agents' replies up to the step's deadline,
and builds the beliefs (belief_maps of the agents' states) and the observation itself, for the log.

An agent in the mission that does not answer in time gets a NaN action (the command mapping hovers it) and
NaN beliefs, and is named in `missing`; `heard` keeps what every agent heard in every round, `fresh` the agents
that came back with an empty belief: a replay needs all three to compute the same (docs/distribution.md §4). A reply
that comes after its step's deadline is too late for the flight, not for the log: its node ran the step's rounds,
and `late_answers` hands it to the recorder, so a replay runs them too (docs/distribution.md §5).
"""

from __future__ import annotations

import logging
import threading
import time

import numpy as np

from cfswarm.consensus.message import GPStateMessage, MessageError
from cfswarm.consensus.zenoh_transport import STATION, FlightBus, Sealed, ZenohSettings
from cfswarm.deploy.agent.protocol import AgentReply, ProtocolError, StepBroadcast
from cfswarm.deploy.config import FlightConfig
from cfswarm.deploy.station.belief import Beliefs, CommGraph, belief_maps, blank_agents, team_size
from cfswarm.deploy.station.planner import LateAnswer, PolicyPipeline, StepInputs
from cfswarm.deploy.station.sensing import SensorReadings
from cfswarm.policy.env import EnvConfig
from cfswarm.policy.interface import Policy
from cfswarm.policy.observation import build_observation

_log = logging.getLogger(__name__)


class DistributedPipeline(PolicyPipeline):
    """PolicyPipeline whose decide() stage runs in the agent processes."""

    def __init__(
        self, cfg: FlightConfig, policy: Policy, environment: EnvConfig, sensor_seed: int, settings: ZenohSettings
    ):
        super().__init__(cfg, policy, environment, sensor_seed)
        self.n = len(cfg.vehicles)
        self.step_deadline_s = self.gp.consensus_rounds * settings.round_deadline_s + cfg.distribution.reply_deadline_s
        self._replies: dict[int, dict[int, AgentReply]] = {}
        self._arrived = threading.Condition()
        self._current = -1
        self._closed = -1  # the last step whose replies decide() took: a reply to it or an earlier step is late
        self._late: list[AgentReply] = []  # late replies that late_answers() has not handed over yet
        self._awaited: set[int] = set()  # the mission agents whose replies decide() waits for
        self.bus = FlightBus(settings, (STATION,), range(self.n))
        try:
            self.bus.subscribe("action", self._on_reply)
            self.bus.join()
        except BaseException:
            self.bus.close()
            raise

    def lost_agents(self) -> frozenset[int]:
        """The agents whose liveliness token is gone (their process died or left): their vehicles land."""
        return frozenset(range(self.n)) - self.bus.members()

    def wait_for_agents(self, timeout_s: float) -> bool:
        """Every agent ready: its subscriptions in place and its links to the others up (docs/distribution.md §2)."""
        return self.bus.wait_for_members(range(self.n), timeout_s, channel="ready")

    def _on_reply(self, sealed: Sealed) -> None:
        try:
            reply = AgentReply.decode(sealed.body)
        except ProtocolError as error:
            self.bus.count_rejection("malformed")
            _log.warning("an agent reply refused: %s", error)
            return
        if reply.agent != sealed.sender or reply.step != sealed.step:
            self.bus.count_rejection("sender_mismatch")
            return
        with self._arrived:
            if reply.step <= self._closed:
                self.bus.count_rejection("late")  # for the flight; the log still records it (late_answers)
                self._late.append(reply)
                return
            self._replies.setdefault(reply.step, {})[reply.agent] = reply
            if reply.step == self._current and self._awaited <= self._replies[reply.step].keys():
                self._arrived.notify_all()  # once, when the step's last awaited reply is in

    def decide(self, inputs: StepInputs, readings: SensorReadings, graph: CommGraph):
        step = inputs.step
        # a mission agent whose process is gone (its token vanished) cannot answer: waiting for it would hold every
        # step to its deadline while its vehicle lands
        wanted = set(np.flatnonzero(readings.measured).tolist()) - self.lost_agents()
        with self._arrived:
            self._current, self._awaited = step, wanted
            self._replies = {s: r for s, r in self._replies.items() if s >= step}
        self.bus.put(
            "pose", STATION, step, 0, StepBroadcast(step, inputs.t_ns, readings, graph, inputs.velocities).encode()
        )
        deadline = time.monotonic() + self.step_deadline_s
        with self._arrived:
            while not wanted <= self._replies.get(step, {}).keys():
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._arrived.wait(left)
            replies = dict(self._replies.get(step, {}))
            self._closed = step
        replies = {agent: reply for agent, reply in replies.items() if self._valid_state(reply)}
        self.missing[step] = tuple(sorted(set(range(self.n)) - replies.keys()))
        self.fresh[step] = tuple(sorted(a for a, r in replies.items() if r.fresh and step > 0))
        self.heard[step] = {(r.round_index, r.agent): r.heard for reply in replies.values() for r in reply.rounds}
        late = sorted(wanted - replies.keys())
        if late:
            _log.warning(
                "policy step %d: no action from agent(s) %s within %.0f ms: they hover",
                step,
                late,
                self.step_deadline_s * 1e3,
            )
        beliefs = self.beliefs(replies, team_size(graph))
        observation = build_observation(
            beliefs.mean, beliefs.std, readings.positions, inputs.velocities, graph.adjacency, self.obstacles, self.spec
        )
        actions = np.full((self.n, 2), np.nan)
        for agent, reply in replies.items():
            actions[agent] = reply.action
        return beliefs, observation, actions, None

    def late_answers(self) -> tuple[LateAnswer, ...]:
        """The replies that came after their step's deadline since the last call, in arrival order."""
        with self._arrived:
            late, self._late = self._late, []
        answers = []
        for reply in late:
            if not self._valid_state(reply):
                continue
            message = GPStateMessage.decode(reply.state)
            by_round = {r.round_index: r.heard for r in reply.rounds}
            answers.append(
                LateAnswer(
                    reply.step,
                    reply.agent,
                    tuple(by_round.get(r, ()) for r in range(self.gp.consensus_rounds)),
                    reply.fresh and reply.step > 0,  # as decide() reads it: the first step is fresh for all
                    message.sample_count,
                    message.matrix(),
                    message.vector,
                )
            )
        return tuple(answers)

    def _valid_state(self, reply: AgentReply) -> bool:
        try:
            GPStateMessage.decode(reply.state).validate(self.consensus.basis.dim)
        except MessageError as error:
            self.bus.count_rejection("malformed")
            _log.warning("agent %d's state of step %d refused: %s", reply.agent, reply.step, error)
            return False
        return True

    def beliefs(self, replies: dict[int, AgentReply], team: int) -> Beliefs:
        """The agents' states as Beliefs; NaN for an agent that did not answer."""
        dim = self.consensus.basis.dim
        size = self.spec.image_size
        matrices, vectors = np.zeros((self.n, dim, dim)), np.zeros((self.n, dim))
        mean, std = np.zeros((self.n, size, size)), np.zeros((self.n, size, size))
        samples, merged = np.zeros(self.n, dtype=np.int64), np.zeros(self.n, dtype=np.int64)
        present = sorted(replies)
        for agent in present:
            message = GPStateMessage.decode(replies[agent].state)
            matrices[agent], vectors[agent] = message.matrix(), message.vector
            samples[agent] = message.sample_count
            merged[agent] = sum(len(r.heard) for r in replies[agent].rounds)
        if present:
            mean[present], std[present] = belief_maps(
                self.consensus.basis,
                self.consensus.config,
                self.consensus.grid,
                matrices[present],
                vectors[present],
                team,
            )
        beliefs = Beliefs(mean=mean, std=std, samples=samples, matrices=matrices, vectors=vectors, merged=merged)
        missing = sorted(set(range(self.n)) - set(present))
        return blank_agents(beliefs, missing) if missing else beliefs

    def close(self) -> None:
        self.bus.close()
