"""The policy side of a tick: virtual sensor -> communication graph -> consensus nodes -> observation ->
shared policy -> shield, for one policy step, and the planners that decide on which ticks a step starts and ends.

With 10-30 agents a step takes a large part of a second; done on the loop thread it would starve the
setpoint stream and the pose forwarding (a Crazyflie levels off after 500 ms without a setpoint). So in
flight (`LivePlanner`) a step starts on the first tick at or after its time (once the previous one is
applied), runs on a worker while the loop keeps streaming the held command, and is applied on the first
tick after it finished. A step that overruns its period delays the next; the mission still ends on time.
The log records each step's start and apply ticks, and a replay (`InlinePlanner`) plans inline and
starts and applies every step on exactly those ticks, so it reproduces the flight bit for bit.
"""

from __future__ import annotations

from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from cfswarm.consensus.grid import MapGrid
from cfswarm.deploy.config import FlightConfig
from cfswarm.deploy.station.belief import Beliefs, CommGraph, ConsensusNodes, blank_agents, build_graph
from cfswarm.deploy.station.contract import flight_gp
from cfswarm.deploy.station.sensing import SensorReadings, VirtualSensing
from cfswarm.policy.env import EnvConfig
from cfswarm.policy.interface import Policy
from cfswarm.policy.observation import Observation, build_observation
from cfswarm.policy.shield import shield_actions


@dataclass(frozen=True)
class StepInputs:
    """What a policy step reads, taken on the tick it starts."""

    step: int
    t_ns: int
    positions: np.ndarray  # (N, 2) policy frame
    measured: np.ndarray  # (N,) bool: the agents flying the mission
    velocities: np.ndarray  # (N, 2) MPE velocities, policy frame


@dataclass(frozen=True)
class StepExchange:
    """What a distributed step's agents exchanged (docs/distribution.md §4): the senders each agent heard in each
    round, the agents that gave no answer, those that came back with an empty belief."""

    rounds: int
    heard: dict[tuple[int, int], tuple[int, ...]]  # (round, agent) -> senders
    missing: tuple[int, ...]
    fresh: tuple[int, ...]

    def agent_record(self, agent: int) -> dict[str, object]:
        """Agent i's part of the step's /gp/state record. A missing agent's heard sets are empty and it is not fresh,
        as the station knew it when the step flew: a replay that knows more from its late answer (/gp/late) writes
        the same."""
        missing = agent in self.missing
        return {
            "heard": [[] if missing else list(self.heard.get((r, agent), ())) for r in range(self.rounds)],
            "missing": missing,
            "fresh": not missing and agent in self.fresh,
        }


@dataclass(frozen=True)
class LateAnswer:
    """An agent's answer to a distributed step that came after the step's deadline (docs/distribution.md §5). The
    step flew without it (the agent was `missing`), but the agent's node ran the step's rounds and goes on from
    their result: a replay runs its node through them from `heard`, so the log records it when it comes."""

    step: int
    agent: int
    heard: tuple[tuple[int, ...], ...]  # senders heard, per round
    fresh: bool  # its first step after a restart: its belief began empty
    samples: int  # its GP state after the rounds
    matrix: np.ndarray  # (E, E)
    vector: np.ndarray  # (E,)


@dataclass(frozen=True)
class Plan:
    """The outputs of one policy step's stages."""

    step: int
    readings: SensorReadings
    graph: CommGraph
    beliefs: Beliefs
    observation: Observation
    actions: np.ndarray  # (N, 2) the policy's output after the shield, policy frame
    error: str | None = None  # the policy raised: every agent hovers this step
    exchange: StepExchange | None = None  # a distributed step's (flown or replayed); None in-process


class PolicyPipeline:
    """Sensor, graph, one GP node per agent, observation and policy; `plan` runs them in that order."""

    def __init__(self, cfg: FlightConfig, policy: Policy, environment: EnvConfig, sensor_seed: int):
        """`environment`: what the policy was trained under (docs/policy.md §2); every stage is built from it."""
        n = len(cfg.vehicles)
        spec = environment.observation_spec
        self.sensing = VirtualSensing(cfg, sensor_seed, environment.physics)
        self.gp = flight_gp(cfg, environment)
        self.consensus = ConsensusNodes(n, self.gp, MapGrid(spec.image_size, spec.image_size))
        self.policy = policy
        self.spec = spec
        self.physics = environment.physics
        self.obstacles = policy_obstacles(cfg)
        # A distributed step's record (docs/distribution.md §4), step -> ...: what each agent heard in each round,
        # (round, agent) -> senders; the agents that gave no answer; those that came back with an empty belief
        self.heard: dict[int, dict[tuple[int, int], tuple[int, ...]]] = {}
        self.missing: dict[int, tuple[int, ...]] = {}
        self.fresh: dict[int, tuple[int, ...]] = {}

    def plan(self, inputs: StepInputs) -> Plan:
        readings = self.sensing.measure(inputs.step, inputs.positions, inputs.measured)
        graph = build_graph(readings.positions, readings.measured, self.gp)
        beliefs, observation, actions, error = self.decide(inputs, readings, graph)
        # every policy flies shielded: the approach-speed bound the classical controller keeps (docs/policy.md §3)
        actions = shield_actions(
            actions, readings.positions, inputs.velocities, graph.adjacency, self.obstacles, self.physics
        )
        return Plan(inputs.step, readings, graph, beliefs, observation, actions, error, self.exchange(inputs.step))

    def exchange(self, step: int) -> StepExchange | None:
        """The step's distributed record: what the agents answered (flight) or what the log says they did (replay)."""
        heard = self.heard.get(step)
        if heard is None:
            return None
        return StepExchange(self.gp.consensus_rounds, dict(heard), self.missing.get(step, ()), self.fresh.get(step, ()))

    def lost_agents(self) -> frozenset[int]:
        """Every agent runs in this process: none can be lost."""
        return frozenset()

    def late_answers(self) -> tuple[LateAnswer, ...]:
        """The answers that came after their step's deadline since the last call: none in this process."""
        return ()

    def decide(self, inputs: StepInputs, readings: SensorReadings, graph: CommGraph):
        """consensus -> observation -> policy, every agent in this process. A distributed flight's agents run
        the same stages, one agent each (docs/distribution.md §5); `heard` holds what each of them heard in
        each round of a step, when this pipeline replays a distributed flight."""
        for agent in self.fresh.get(inputs.step, ()):
            self.consensus.restart(agent)
        beliefs = self.consensus.step(readings, graph, self.heard.get(inputs.step))
        missing = list(self.missing.get(inputs.step, ()))
        if missing:
            beliefs = blank_agents(beliefs, missing)
        observation = build_observation(
            beliefs.mean, beliefs.std, readings.positions, inputs.velocities, graph.adjacency, self.obstacles, self.spec
        )
        actions, error = act(self.policy, observation, len(inputs.measured))
        actions[missing] = np.nan
        return beliefs, observation, actions, error


def warm_up(cfg: FlightConfig, policy: Policy, environment: EnvConfig, sensor_seed: int) -> None:
    """One policy step of a throwaway pipeline over `cfg`'s agents, spread on a grid of the workspace: what a
    process does only on its first step (the grid projector and the explore kernel built and cached, BLAS and
    LAPACK starting their threads and buffers) done before takeoff instead of on the mission's first step
    (docs/flight-operations.md §8). `policy` must be an instance of its own: the step goes through its `act`."""
    n = len(cfg.vehicles)
    side = int(np.ceil(np.sqrt(n)))
    along = np.linspace(-0.8, 0.8, side)
    positions = np.stack(np.meshgrid(along, along), axis=-1).reshape(-1, 2)[:n]
    PolicyPipeline(cfg, policy, environment, sensor_seed).plan(
        StepInputs(0, 0, positions, np.ones(n, dtype=bool), np.zeros((n, 2)))
    )


def act(policy: Policy, observation: Observation, n_agents: int) -> tuple[np.ndarray, str | None]:
    """The policy's (N, 2) actions, or NaN for every agent and the error when it raises."""
    try:
        return np.asarray(policy.act(observation), dtype=np.float64).reshape(n_agents, 2), None
    except Exception as exc:  # noqa: BLE001 - a broken policy must not crash a flight: hover instead
        return np.full((n_agents, 2), np.nan), f"{type(exc).__name__}: {exc}"


def policy_obstacles(cfg: FlightConfig) -> np.ndarray:
    """(O, 2) the mission's obstacles in the policy frame."""
    return np.array([cfg.workspace.to_policy(o.position_m) for o in cfg.mission.obstacles], dtype=np.float64).reshape(
        -1, 2
    )


class LivePlanner:
    """One step at a time on a worker thread; `due(t_ns)` hands over the plan once it is done."""

    def __init__(self, pipeline: PolicyPipeline):
        self.pipeline = pipeline
        self._executor = ThreadPoolExecutor(1, thread_name_prefix="cfswarm-policy")
        self._pending: tuple[int, Future] | None = None  # (start tick, plan)

    def may_start(self, step: int, t_ns: int) -> bool:
        return self._pending is None

    def start(self, inputs: StepInputs) -> None:
        self._pending = (inputs.t_ns, self._executor.submit(self.pipeline.plan, inputs))

    def due(self, t_ns: int) -> tuple[int, Plan] | None:
        """(start tick, plan) when the pending step is done, else None."""
        if self._pending is None or not self._pending[1].done():
            return None
        started, future = self._pending
        self._pending = None
        return started, future.result()

    def close(self) -> None:
        self._executor.shutdown(wait=True, cancel_futures=True)


@dataclass(frozen=True)
class StepTiming:
    started_ns: int
    applied_ns: int


class InlinePlanner:
    """Plans on the loop thread. Given the step timings a flight log recorded (replay), it starts and
    applies each step on exactly those ticks; without them (tests, simulation) it starts a step when it
    is due and applies it on the same tick."""

    def __init__(self, pipeline: PolicyPipeline, timings: dict[int, StepTiming] | None = None):
        self.pipeline = pipeline
        self.timings = timings
        self._pending: tuple[int, int, Plan] | None = None  # (start tick, apply tick, plan)

    def may_start(self, step: int, t_ns: int) -> bool:
        if self._pending is not None:
            return False
        if self.timings is None:
            return True
        timing = self.timings.get(step)
        return timing is not None and timing.started_ns == t_ns

    def start(self, inputs: StepInputs) -> None:
        applied = inputs.t_ns if self.timings is None else self.timings[inputs.step].applied_ns
        self._pending = (inputs.t_ns, applied, self.pipeline.plan(inputs))

    def due(self, t_ns: int) -> tuple[int, Plan] | None:
        if self._pending is None or t_ns < self._pending[1]:
            return None
        started, _, plan = self._pending
        self._pending = None
        return started, plan

    def close(self) -> None:
        """Nothing runs in the background."""
