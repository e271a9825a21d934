"""The recorder stage: what one tick writes to the flight log, on the topics of deploy/recording/topics.py.

Replay's inputs: `/mocap/frame` (each frame the tick consumed), `/tracker` (one per tick: its log time is
the tick's clock, frame or not), `/telemetry` (a vehicle's status whenever it changed, with its full
telemetry; at least every 100 ms), and operator requests on `/events` (source "operator" for all,
"operator/<vehicle>" for one). The pipeline's
outputs that replay checks: `/gp/state`, `/action`, `/setpoint`. For people and Foxglove: `/sensor`, `/consensus/messages`,
`/observation/inputs`, GP maps, `/tf`, `/poses`, `/scene` and events. The configuration's
`logging.record` picks the groups; what replay needs is always written.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

import numpy as np

from cfswarm.deploy.config import FlightConfig
from cfswarm.deploy.recording import topics
from cfswarm.deploy.station.events import Severity, StationEvent
from cfswarm.deploy.station.belief import CommGraph
from cfswarm.deploy.station.inputs import Operator, TickInput
from cfswarm.deploy.station.sensing import SensorReadings
from cfswarm.deploy.station.streaming import Setpoint, stream_period_ns
from cfswarm.mocap.frame import frame_to_dict
from cfswarm.mocap.tracker import AgentTrack

if TYPE_CHECKING:
    from cfswarm.deploy.station.loop import PolicyStep, TickOutput
    from cfswarm.deploy.station.planner import LateAnswer

OPERATOR_SOURCE = "operator"  # the request for every vehicle; "operator/<vehicle>" the one for that vehicle


def operator_source(vehicle: str) -> str:
    return f"{OPERATOR_SOURCE}/{vehicle}"


POLICY_SOURCE = "policy"  # an event at the start: runner.policy_fingerprint of the policy that flew
TELEMETRY_PERIOD_NS = 100_000_000


def _vec(values) -> list | None:
    return None if values is None else [float(v) for v in values]


def gp_state_dict(beliefs, i: int) -> dict:
    rows, cols = np.triu_indices(beliefs.matrices.shape[-1])
    # numpy arrays travel as packed raw bytes (recorder.encode_json): bit-exact and cheap to write.
    return {
        "samples": int(beliefs.samples[i]),
        "matrix_upper": beliefs.matrices[i][rows, cols],
        "vector": beliefs.vectors[i].copy(),
    }


def gp_state_message(t_ns: int, names: list[str], step: "PolicyStep") -> dict:
    """`/gp/state`: every agent's GP state after the step, with what it heard when the step was distributed
    (docs/distribution.md §4)."""
    exchange = step.exchange
    return {
        "t_ns": t_ns,
        "step": step.step,
        "started_t_ns": step.started_ns,
        "agents": {
            name: {**gp_state_dict(step.beliefs, i), **(exchange.agent_record(i) if exchange is not None else {})}
            for i, name in enumerate(names)
        },
    }


def action_message(t_ns: int, names: list[str], step: "PolicyStep") -> dict:
    """`/action`: the (shielded) action of every agent that measured this step."""
    return {
        "t_ns": t_ns,
        "step": step.step,
        "agents": {names[i]: step.actions[i].tolist() for i in np.flatnonzero(step.readings.measured)},
    }


def setpoint_message(t_ns: int, names: list[str], setpoints: Sequence[Setpoint]) -> dict:
    """`/setpoint`: the setpoints this tick sent."""
    return {"t_ns": t_ns, "agents": {names[s.agent]: setpoint_dict(s) for s in setpoints}}


def late_answer_message(t_ns: int, names: list[str], late: "LateAnswer") -> dict:
    """`/gp/late`: a distributed step's reply that came after the step's deadline (docs/distribution.md §5)."""
    rows, cols = np.triu_indices(late.matrix.shape[-1])
    return {
        "t_ns": t_ns,
        "step": late.step,
        "agent": names[late.agent],
        "heard": [list(senders) for senders in late.heard],
        "fresh": late.fresh,
        "samples": late.samples,
        "matrix_upper": late.matrix[rows, cols],
        "vector": late.vector.copy(),
    }


def read_distributed_records(pipeline, names: list[str], gp_states, late_answers=()) -> None:
    """The inverse of StepExchange.agent_record over a log's GP_STATE messages, into the pipeline that replays them;
    then its GP_LATE messages: an agent that was missing from a step ran the step's rounds all the same, so the
    replay's node runs them too (docs/distribution.md §5)."""
    for state in gp_states:
        step = int(state["step"])
        for i, name in enumerate(names):
            record = state["agents"].get(name, {})
            if "heard" not in record:
                continue
            pipeline.heard.setdefault(step, {}).update(
                {(r, i): tuple(int(j) for j in senders) for r, senders in enumerate(record["heard"])}
            )
            if record["missing"]:
                pipeline.missing[step] = (*pipeline.missing.get(step, ()), i)
            if record["fresh"]:
                pipeline.fresh[step] = (*pipeline.fresh.get(step, ()), i)
    for late in late_answers:
        if late["agent"] not in names:  # as above: only the configuration's vehicles replay
            continue
        step, i = int(late["step"]), names.index(late["agent"])
        pipeline.heard.setdefault(step, {}).update(
            {(r, i): tuple(int(j) for j in senders) for r, senders in enumerate(late["heard"])}
        )
        if late["fresh"]:
            pipeline.fresh[step] = (*pipeline.fresh.get(step, ()), i)


def setpoint_dict(setpoint) -> dict:
    message = {"mode": setpoint.kind.value}
    if setpoint.velocity is not None:
        message["velocity"] = list(setpoint.velocity)
    if setpoint.height_m is not None:
        message["height_m"] = setpoint.height_m
    if setpoint.duration_s is not None:
        message["duration_s"] = setpoint.duration_s
    if setpoint.limited_by:
        message["limited_by"] = list(setpoint.limited_by)
    return message


class StationRecorder:
    """Turns each tick into log messages for a deploy.recording.Recorder."""

    def __init__(self, recorder, cfg: FlightConfig):
        self.recorder = recorder
        self.cfg = cfg
        self.names = [v.name for v in cfg.vehicles]
        self._last_status: list = [None] * len(self.names)
        self._next_telemetry_ns = [0] * len(self.names)
        ws = cfg.workspace
        self.placement = topics.MapPlacement(ws.centre_m, ws.half_size_m, 0.0)
        self._next_pose_ns = 0
        self._pose_period_ns = stream_period_ns(cfg)  # /tf and /poses at the setpoint rate
        self._operator = Operator.NONE
        self._requests: dict[str, Operator] = {}

    def write(self, topic: str, t_ns: int, message) -> None:
        self.recorder.write(topic, t_ns, message)

    def event(self, event: StationEvent) -> None:
        """One StationEvent on /events: its severity as the Log's level, its source as the Log's name."""
        self.write(
            topics.EVENTS,
            event.t_ns,
            topics.event_message(event.t_ns, topics.EventLevel[event.severity.name], event.text, event.source),
        )

    def record(self, inputs: TickInput, output: "TickOutput") -> None:
        t = output.t_ns
        cfg = self.cfg
        if inputs.frame is not None:
            self.write(topics.MOCAP_FRAME, t, frame_to_dict(inputs.frame))
        if inputs.operator is not self._operator:  # replay holds the last request, as the loop does
            self._operator = inputs.operator
            self.event(StationEvent(t, Severity.WARNING, inputs.operator.value, OPERATOR_SOURCE))
        for name, request in zip(self.names, inputs.requests):
            if request is not self._requests.get(name, Operator.NONE):
                self._requests[name] = request
                self.event(StationEvent(t, Severity.WARNING, request.value, operator_source(name)))
        self.write(
            topics.TRACKER,
            t,
            {
                "t_ns": t,
                "agents": {
                    name: {
                        "valid": track.tracked,
                        "age_ms": track.age_ms,
                        "position": _vec(track.position),
                        "velocity": _vec(track.velocity),
                        "outliers": track.rejected,
                        "mode": output.modes[i].value,
                        "verdict": output.verdicts[i].value,
                    }
                    for i, (name, track) in enumerate(output.tracks.items())
                },
            },
        )
        for i, (status, telemetry) in enumerate(zip(inputs.vehicles, inputs.telemetry)):
            # Replay needs every change of the status; plots are served by at most 10 Hz of the rest.
            if status != self._last_status[i] or t >= self._next_telemetry_ns[i]:
                self._last_status[i] = status
                self._next_telemetry_ns[i] = t + TELEMETRY_PERIOD_NS
                self.write(
                    topics.TELEMETRY,
                    t,
                    {**topics.telemetry_message(t, self.names[i], telemetry), "status": status.to_dict()},
                )
        for event in output.events:
            self.event(event)
        if output.policy_step is not None:
            self._record_step(t, output.policy_step, output.tracks)
        if output.setpoints:
            self.write(topics.SETPOINT, t, setpoint_message(t, self.names, output.setpoints))
        for late in output.late_answers:
            self.write(topics.GP_LATE, t, late_answer_message(t, self.names, late))
        if t >= self._next_pose_ns and cfg.records("scene"):
            self._next_pose_ns = t + self._pose_period_ns
            tracked = {
                name: (track.position, track.quaternion or (0.0, 0.0, 0.0, 1.0))
                for name, track in output.tracks.items()
                if track.position is not None
            }
            self.write(topics.TF, t, topics.transforms_message(t, tracked))
            self.write(topics.POSES, t, topics.poses_message(t, list(tracked.values())))

    def _record_step(self, t: int, step: "PolicyStep", tracks: dict[str, AgentTrack]) -> None:
        cfg, names, k = self.cfg, self.names, step.step
        readings, beliefs, graph = step.readings, step.beliefs, step.graph
        measured = np.flatnonzero(readings.measured)
        self.write(topics.GP_STATE, t, gp_state_message(t, names, step))
        self.write(topics.ACTION, t, action_message(t, names, step))
        if cfg.records("sensor"):
            self.write(
                topics.SENSOR,
                t,
                {
                    "t_ns": t,
                    "step": k,
                    "agents": {
                        names[i]: {"position": readings.positions[i].tolist(), "value": float(readings.values[i])}
                        for i in measured
                    },
                },
            )
        if cfg.records("consensus"):
            self.write(
                topics.CONSENSUS_MESSAGES,
                t,
                {
                    "t_ns": t,
                    "step": k,
                    "messages": [
                        {
                            "sender": names[j],
                            "receiver": names[i],
                            "state": {"weight": float(graph.weights[i, j]), "samples": int(beliefs.samples[j])},
                        }
                        for i, j in zip(*np.nonzero(graph.adjacency))
                    ],
                },
            )
        if cfg.records("observations"):
            self.write(
                topics.OBSERVATION_INPUTS,
                t,
                {
                    "t_ns": t,
                    "step": k,
                    "agents": {
                        names[i]: {
                            "position": readings.positions[i].tolist(),
                            "velocity": step.observation.velocities[i].tolist(),
                            "neighbours": [names[j] for j in np.flatnonzero(graph.adjacency[i])],
                        }
                        for i in measured
                    },
                },
            )
        if cfg.records("maps"):
            for i in measured:
                self.write(topics.gp_mean_topic(names[i]), t, topics.grid_message(t, beliefs.mean[i], self.placement))
                self.write(topics.gp_std_topic(names[i]), t, topics.grid_message(t, beliefs.std[i], self.placement))
        if cfg.records("scene"):
            self._record_scene(t, readings, graph, tracks)

    def _record_scene(self, t: int, readings: SensorReadings, graph: CommGraph, tracks: dict[str, AgentTrack]) -> None:
        ws, cfg = self.cfg.workspace, self.cfg
        targets = [(*ws.to_lab(tuple(p)), 0.0) for p in readings.targets]
        obstacles = [((*o.position_m, 0.0), o.radius_m) for o in cfg.mission.obstacles]
        lab = {i: tracks[name].position for i, name in enumerate(self.names)}
        links = [
            (lab[i], lab[j])
            for i, j in zip(*np.nonzero(np.triu(graph.adjacency)))
            if lab[i] is not None and lab[j] is not None
        ]
        self.write(
            topics.SCENE,
            t,
            topics.scene_message(t, targets, obstacles, (cfg.safety.geofence_min_m, cfg.safety.geofence_max_m), links),
        )
