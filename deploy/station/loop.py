"""The ground-station loop: one tick (docs/architecture.md §2) from a mocap frame to setpoints and the log.

`Station.tick` is the whole pipeline, stage after stage; each stage is a small function or object with
typed inputs and outputs. The tick reads only its TickInput (recorded) and the station's own state, and
its clock is the input's `t_ns`, so a replay of the recorded inputs reproduces every output bit for bit.
Sending setpoints and recording are the tick's only side effects; a replay runs without vehicles. The mocap
poses reach the Crazyflies off the tick, as each frame arrives (deploy/pose_forwarding.py, docs/radio-model.md
§10), so that a late tick delays no pose.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from cfswarm.deploy.config import FlightConfig, WorkspaceConfig
from cfswarm.deploy.radio.base import VehicleLink, VehicleStatus
from cfswarm.deploy.recording.messages import SetpointKind
from cfswarm.deploy.station.belief import Beliefs, CommGraph
from cfswarm.deploy.station.command import VelocityCommand, map_actions
from cfswarm.deploy.station.events import Severity, StationEvent, mode_change_event
from cfswarm.deploy.station.flight_log import StationRecorder
from cfswarm.deploy.station.inputs import TickInput
from cfswarm.deploy.station.phases import (
    SETTLE_S,
    AgentMode,
    FlightSchedule,
    Manoeuvre,
    ModeChange,
    ModeSupervisor,
    Phase,
    Touchdown,
)
from cfswarm.deploy.station.safety import AgentHealthInput, SafeSetpoints, Verdict, assess_health, filter_velocities
from cfswarm.deploy.station.planner import (
    InlinePlanner,
    LateAnswer,
    LivePlanner,
    Plan,
    PolicyPipeline,
    StepExchange,
    StepInputs,
    StepTiming,
)
from cfswarm.deploy.station.sensing import SensorReadings
from cfswarm.deploy.station.streaming import Setpoint, SetpointStreamer, stream_period_ns
from cfswarm.mocap.tracker import AgentTrack, Tracker
from cfswarm.policy.env import EnvConfig
from cfswarm.policy.interface import Policy
from cfswarm.policy.observation import Observation
from cfswarm.policy.physics import PhysicsParams

# At the end of the takeoff, at least this share of the takeoff height on the mocap: clearly off the floor, with
# room for a late climb (a PX4 vehicle starts about 1.2 s after the command, behind its offboard warm-up).
LIFTOFF_HEIGHT_FRACTION = 0.25
KEEP_ALIVE_PERIOD_NS = 250_000_000  # the station's heartbeat to the links' keepers, well inside their 1 s silence


@dataclass(frozen=True)
class Seeds:
    """Every random draw of a run comes from these (recorded in the log)."""

    sensor: int
    policy: int

    @classmethod
    def from_mission_seed(cls, seed: int) -> "Seeds":
        sensor, policy = np.random.SeedSequence(seed).generate_state(2)
        return cls(int(sensor), int(policy))

    def as_dict(self) -> dict[str, int]:
        return {"sensor": self.sensor, "policy": self.policy}


@dataclass(frozen=True)
class PolicyStep:
    """The policy-side outputs of one mission step."""

    step: int
    started_ns: int  # the tick the step started on (it is applied on the tick that outputs it)
    readings: SensorReadings
    graph: CommGraph
    beliefs: Beliefs
    observation: Observation
    actions: np.ndarray  # (N, 2) raw policy output, policy frame
    command: VelocityCommand
    error: str | None = None  # the policy raised this step: every agent hovered
    exchange: StepExchange | None = None  # what a distributed step's agents heard (docs/distribution.md §4)


@dataclass(frozen=True)
class Tracking:
    """The tracker stage: every agent's track at this tick, and the agents this frame gave a valid pose."""

    tracks: dict[str, AgentTrack]
    updated: tuple[str, ...]


@dataclass(frozen=True)
class Supervision:
    """The health and mode stage: verdicts, this tick's mode changes and every agent's mode after them."""

    phase: Phase
    verdicts: tuple[Verdict, ...]
    changes: tuple[ModeChange, ...]
    modes: tuple[AgentMode, ...]


@dataclass(frozen=True)
class Streaming:
    """The safety filter's output: what this tick sends (the filter ran only on stream ticks: `safe`)."""

    safe: SafeSetpoints | None
    setpoints: tuple[Setpoint, ...]
    keep_alive: bool


@dataclass(frozen=True)
class TickOutput:
    """Everything one tick produced: what the recorder, the live view and the outcome read."""

    t_ns: int
    phase: Phase
    tracks: dict[str, AgentTrack]
    verdicts: tuple[Verdict, ...]
    changes: tuple[ModeChange, ...]
    modes: tuple[AgentMode, ...]  # after this tick's changes
    policy_step: PolicyStep | None
    safe: SafeSetpoints | None
    setpoints: tuple[Setpoint, ...]
    keep_alive: bool
    events: tuple[StationEvent, ...]
    late_answers: tuple[LateAnswer, ...] = ()  # a distributed step's replies that came after its deadline


class StepClock:
    """When policy steps start: at the schedule's step times, one at a time as the planner allows."""

    def __init__(self) -> None:
        self.next_step = 0  # the steps started so far

    def due(
        self, t_ns: int, schedule: FlightSchedule, supervision: Supervision, planner: InlinePlanner | LivePlanner
    ) -> bool:
        return (
            supervision.phase is Phase.MISSION
            and self.next_step < schedule.steps
            and t_ns >= schedule.step_time_ns(self.next_step)
            and AgentMode.MISSION in supervision.modes
            and planner.may_start(self.next_step, t_ns)
        )

    def late_events(self, t_ns: int, schedule: FlightSchedule) -> list[StationEvent]:
        late_ms = (t_ns - schedule.step_time_ns(self.next_step)) / 1e6
        if late_ms <= schedule.step_ns / 2e6:
            return []
        return [
            StationEvent(
                t_ns,
                Severity.WARNING,
                f"policy step {self.next_step} starts {late_ms:.0f} ms late: the previous step overran",
                "planner",
            )
        ]

    def take(self) -> int:
        """The index of the step that starts now."""
        self.next_step += 1
        return self.next_step - 1


class CommandStage:
    """Command mapping: each policy step's actions to velocities, held between steps (the MPE velocity in the
    policy frame, which the next step integrates from, and the lab's m/s, which the safety filter reads)."""

    def __init__(self, n_agents: int, workspace: WorkspaceConfig, physics: PhysicsParams):
        self.workspace = workspace
        self.physics = physics
        self.policy_velocity = np.zeros((n_agents, 2))
        self.lab_velocity = np.zeros((n_agents, 2))

    def release(self, changes: Sequence[ModeChange]) -> None:
        """An agent that left the mission this tick holds no velocity any more."""
        for change in changes:
            if change.old is AgentMode.MISSION:
                self.lab_velocity[change.agent] = 0.0
                self.policy_velocity[change.agent] = 0.0

    def apply(self, started_ns: int, plan: Plan, modes: Sequence[AgentMode]) -> PolicyStep:
        """The step's commands for the agents still in the mission when it is applied."""
        in_mission = np.array([mode is AgentMode.MISSION for mode in modes]) & plan.readings.measured
        command = map_actions(plan.actions, self.policy_velocity, self.workspace, self.physics)
        self.policy_velocity = np.where(in_mission[:, None], command.policy_velocity, 0.0)
        self.lab_velocity = np.where(in_mission[:, None], command.lab_velocity, 0.0)
        return PolicyStep(
            plan.step,
            started_ns,
            plan.readings,
            plan.graph,
            plan.beliefs,
            plan.observation,
            plan.actions,
            command,
            plan.error,
            plan.exchange,
        )


class SafetyStage:
    """The safety filter at the stream rate, manoeuvres on mode changes, and the keep-alive's period."""

    def __init__(self, cfg: FlightConfig, altitudes_m: np.ndarray):
        self.cfg = cfg
        self.altitudes_m = altitudes_m
        self.period_ns = stream_period_ns(cfg)
        self.next_stream_ns: int | None = None  # None: the first tick streams
        self.last_stream_ns: int | None = None
        self.next_keep_alive_ns: int | None = None
        self.last_setpoint = np.zeros((len(cfg.vehicles), 3))  # (N, 3) m/s, the last velocities sent
        # A trajectory mission is flown by each vehicle's high-level commander (docs/lab-config.md §6): started
        # when its takeoff ends, never streamed a velocity (which would take over from the trajectory); the
        # health verdicts still land it, and its landing replaces the trajectory onboard.
        self.flies_trajectory = cfg.mission.kind == "trajectory"

    def filter(
        self, t_ns: int, tracks: dict[str, AgentTrack], supervision: Supervision, lab_velocity: np.ndarray
    ) -> Streaming:
        """Manoeuvres of this tick's mode changes now; velocity setpoints for mission agents at the stream rate."""
        setpoints = [self._manoeuvre(change) for change in supervision.changes if change.manoeuvre is not None]
        if self.flies_trajectory:
            setpoints += [
                Setpoint(c.agent, SetpointKind.TRAJECTORY)
                for c in supervision.changes
                if c.old is AgentMode.TAKING_OFF and c.new is AgentMode.MISSION
            ]
        safe = None
        if self.next_stream_ns is None or t_ns >= self.next_stream_ns:
            next_ns = t_ns if self.next_stream_ns is None else self.next_stream_ns
            while next_ns <= t_ns:
                next_ns += self.period_ns
            self.next_stream_ns = next_ns
            period = (self.period_ns if self.last_stream_ns is None else t_ns - self.last_stream_ns) / 1e9
            self.last_stream_ns = t_ns
            commanded = np.array([m is AgentMode.MISSION and not self.flies_trajectory for m in supervision.modes])
            airborne = np.array([m.airborne for m in supervision.modes])
            positions = np.array([tracks[v.name].position or (np.nan,) * 3 for v in self.cfg.vehicles])
            safe = filter_velocities(
                lab_velocity,
                self.last_setpoint,
                positions,
                commanded,
                airborne,
                self.altitudes_m,
                period,
                self.cfg.safety,
            )
            self.last_setpoint = safe.velocity
            for i in np.flatnonzero(commanded):
                limited = tuple(
                    name
                    for name, flags in (
                        ("speed", safe.speed_limited),
                        ("accel", safe.accel_limited),
                        ("separation", safe.separation_limited),
                        ("geofence", safe.geofence_limited),
                    )
                    if flags[i]
                )
                setpoints.append(
                    Setpoint(int(i), SetpointKind.VELOCITY, tuple(safe.velocity[i].tolist()), limited_by=limited)
                )
        keep_alive = self.next_keep_alive_ns is None or t_ns >= self.next_keep_alive_ns
        if keep_alive:
            self.next_keep_alive_ns = t_ns + KEEP_ALIVE_PERIOD_NS
        return Streaming(safe, tuple(setpoints), keep_alive)

    def _manoeuvre(self, change: ModeChange) -> Setpoint:
        mission = self.cfg.mission
        if change.manoeuvre is Manoeuvre.TAKEOFF:
            return Setpoint(
                change.agent,
                SetpointKind.TAKEOFF,
                height_m=float(self.altitudes_m[change.agent]),
                duration_s=mission.takeoff_duration_s,
            )
        if change.manoeuvre is Manoeuvre.LAND:
            return Setpoint(change.agent, SetpointKind.LAND, duration_s=mission.land_duration_s)
        return Setpoint(change.agent, SetpointKind.STOP)


class Station:
    """One flight's pipeline, fed one TickInput per tick."""

    def __init__(
        self,
        cfg: FlightConfig,
        policy: Policy,
        seeds: Seeds,
        environment: EnvConfig,
        links: Sequence[VehicleLink] | None = None,
        recorder: StationRecorder | None = None,
        step_timings: dict[int, StepTiming] | None = None,
        pipeline: PolicyPipeline | None = None,
    ):
        """With `links` a flight: setpoints are sent, policy steps run on a worker. Without, nothing
        is sent and steps run inline: on the ticks of `step_timings` (a replay), or when due (tests).
        `pipeline`: a distributed flight's (its agents run the consensus and the policy, docs/distribution.md §5)."""
        self.cfg = cfg
        self.names = [v.name for v in cfg.vehicles]
        n = len(self.names)
        policy.reset(seeds.policy)
        self.seeds = seeds
        self.tracker = Tracker({v.name: v.rigid_body for v in cfg.vehicles})
        pipeline = pipeline or PolicyPipeline(cfg, policy, environment, seeds.sensor)
        self.planner: InlinePlanner | LivePlanner = (
            LivePlanner(pipeline) if links is not None else InlinePlanner(pipeline, step_timings)
        )
        self.supervisor = ModeSupervisor(
            n,
            round((cfg.mission.land_duration_s + SETTLE_S) * 1e9),
            cfg.safety.link_recovery,
            round(cfg.safety.link_give_up_s * 1e9),
        )
        self.links = list(links) if links is not None else None
        self.streamer = SetpointStreamer(self.links) if self.links is not None else None
        self.recorder = recorder
        self.schedule: FlightSchedule | None = None  # set on the first tick: the flight's clock starts there
        self.last_tick_ns = -1
        self.steps = StepClock()
        # the command mapping integrates the policy's own dynamics (docs/policy.md §2)
        self.commands = CommandStage(n, cfg.workspace, environment.physics)
        # Each vehicle's own altitude and battery levels (its own, its type's or the flight's: docs/lab-config.md §2)
        self.altitudes_m = np.array([cfg.takeoff_height_m(v) for v in cfg.vehicles])
        self.safety = SafetyStage(cfg, self.altitudes_m)
        self.vehicle_safety = [
            dataclasses.replace(cfg.safety, battery_warning_v=warning, battery_critical_v=critical)
            for warning, critical in map(cfg.battery_limits, cfg.vehicles)
        ]

    # ---------------------------------------------------------------------------------------------
    def tick(self, inputs: TickInput) -> TickOutput:
        """tracker -> health and modes -> on policy steps: [sensor -> graph -> consensus
        -> observation -> policy] (planner.py) -> command mapping -> safety filter -> streaming -> recorder."""
        t = inputs.t_ns
        schedule = self.start_clock(t)
        tracking = self.track(inputs)
        supervision = self.supervise(inputs, tracking.tracks, schedule)
        self.commands.release(supervision.changes)
        events = [mode_change_event(t, self.names[c.agent], c) for c in supervision.changes]
        if self.steps.due(t, schedule, supervision, self.planner):
            events += self.steps.late_events(t, schedule)
            self.planner.start(self.step_inputs(t, tracking.tracks, supervision.modes))
        finished = self.planner.due(t)
        step = self.commands.apply(*finished, supervision.modes) if finished is not None else None
        events += self.step_events(t, step)
        streaming = self.safety.filter(t, tracking.tracks, supervision, self.commands.lab_velocity)
        events += self.stream(t, streaming)
        output = TickOutput(
            t,
            supervision.phase,
            tracking.tracks,
            supervision.verdicts,
            supervision.changes,
            supervision.modes,
            step,
            streaming.safe,
            streaming.setpoints,
            streaming.keep_alive,
            tuple(events),
            self.planner.pipeline.late_answers(),
        )
        if self.recorder is not None:
            self.recorder.record(inputs, output)
        return output

    def close(self) -> None:
        self.planner.close()

    def lost_agents(self) -> frozenset[int]:
        """The agents whose process has left a distributed flight (their vehicles must land); none in-process."""
        return self.planner.pipeline.lost_agents()

    @property
    def done(self) -> bool:
        return self.supervisor.done

    @property
    def modes(self) -> list[AgentMode]:
        return self.supervisor.modes

    # -- stages -----------------------------------------------------------------------------------
    def start_clock(self, t_ns: int) -> FlightSchedule:
        """The flight's schedule, from its first tick; every tick's time must follow the previous one's."""
        if t_ns <= self.last_tick_ns:
            raise ValueError(f"tick time {t_ns} does not follow the previous tick's {self.last_tick_ns}")
        self.last_tick_ns = t_ns
        if self.schedule is None:
            self.schedule = FlightSchedule.from_config(self.cfg, t_ns)
        return self.schedule

    def track(self, inputs: TickInput) -> Tracking:
        """The tracker's view of every agent at this tick, and the agents this frame gave a valid pose."""
        updated = self.tracker.update(inputs.frame) if inputs.frame is not None else []
        return Tracking(self.tracker.tracks(inputs.t_ns), tuple(updated))

    def supervise(self, inputs: TickInput, tracks: dict[str, AgentTrack], schedule: FlightSchedule) -> Supervision:
        """Health verdicts, then each agent's mode on the schedule (first tick: takeoff), its takeoff and its
        touchdown checked against the mocap height and its own flying state (docs/lab-path.md §4, §9)."""
        t = inputs.t_ns
        verdicts = tuple(
            assess_health(self._health_input(tracks[name], status), safety)
            for name, status, safety in zip(self.names, inputs.vehicles, self.vehicle_safety)
        )
        phase = schedule.phase(t)
        liftoff = [
            self._not_airborne(i, tracks[name], status)
            for i, (name, status) in enumerate(zip(self.names, inputs.vehicles))
        ]
        operators = [inputs.operator_for(i) for i in range(len(self.names))]
        touchdown = [
            Touchdown(
                tracks[name].position[2] if tracks[name].tracked and tracks[name].position else None, status.flying
            )
            for name, status in zip(self.names, inputs.vehicles)
        ]
        changes = self.supervisor.update(t, phase, verdicts, operators, liftoff, touchdown)
        return Supervision(phase, verdicts, tuple(changes), tuple(self.supervisor.modes))

    def _not_airborne(self, agent: int, track: AgentTrack, status: VehicleStatus) -> str | None:
        """Why this agent is not seen in the air after its takeoff, or None: its own flying state (when it
        reports one) and its mocap height against the takeoff height (docs/lab-path.md §4)."""
        target = float(self.altitudes_m[agent])
        height = None if track.position is None else track.position[2]
        if status.flying is False:
            armed = "" if status.armed is None else (", armed" if status.armed else ", not armed")
            return f"it reports not flying{armed}, mocap height {_height(height)} of {target:.2f} m"
        if height is None or height < LIFTOFF_HEIGHT_FRACTION * target:
            return f"mocap height {_height(height)}, below {LIFTOFF_HEIGHT_FRACTION:.0%} of {target:.2f} m"
        return None

    @staticmethod
    def _health_input(track: AgentTrack, status: VehicleStatus) -> AgentHealthInput:
        age = float("inf") if track.age_ms is None else track.age_ms / 1e3
        return AgentHealthInput(age, track.position, status.link_up, status.battery_v, status.locked)

    def step_inputs(self, t_ns: int, tracks: dict[str, AgentTrack], modes: Sequence[AgentMode]) -> StepInputs:
        """Each mission agent's position in the policy frame, and its MPE velocity, for the step that starts now."""
        measured = np.array([mode is AgentMode.MISSION for mode in modes])
        positions = np.array(
            [
                self.cfg.workspace.to_policy(tracks[n].position[:2]) if tracks[n].position else (0.0, 0.0)
                for n in self.names
            ],
            dtype=np.float64,
        )
        return StepInputs(self.steps.take(), t_ns, positions, measured, self.commands.policy_velocity.copy())

    def step_events(self, t_ns: int, step: PolicyStep | None) -> list[StationEvent]:
        if step is None:
            return []
        if step.error is not None:
            return [
                StationEvent(
                    t_ns,
                    Severity.ERROR,
                    f"policy step {step.step} failed ({step.error}): every agent hovers",
                    "planner",
                )
            ]
        invalid = step.command.invalid_action & step.readings.measured
        return [
            StationEvent(
                t_ns,
                Severity.WARNING,
                f"{self.names[i]}: non-finite action {step.actions[i].tolist()}: hovering",
                "planner",
            )
            for i in np.flatnonzero(invalid)
        ]

    def stream(self, t_ns: int, streaming: Streaming) -> list[StationEvent]:
        """Send the tick's setpoints and keep-alive; a failed send is an event, never raised; so is a manoeuvre
        the radio layer had to repeat (docs/lab-path.md §8)."""
        if self.streamer is None:
            return []
        problems = self.streamer.send(streaming.setpoints, streaming.keep_alive)
        return [
            StationEvent(t_ns, Severity.WARNING, text, "streaming") for text in problems
        ] + self.streamer.manoeuvre_events(t_ns)


def _height(z: float | None) -> str:
    return "unknown" if z is None else f"{z:.2f} m"
