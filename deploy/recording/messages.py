"""The JSON topics' messages as dataclasses: the one description of what each JSON channel carries.

The loop writes plain dicts shaped like these (cheap on its thread; the recorder packs numpy arrays itself),
`topics.JSON_TOPICS` generates each channel's JSON Schema from them (`json_schema`), and the tests validate
every message a flight records against its channel's schema. A field written but not declared here, declared
but of another type, or required but never written fails there, so schema and messages cannot drift.
Where the recorded object is a dataclass of its own (a mocap frame, a vehicle's telemetry and status, the run's
metadata) that class is the declaration.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass
from enum import Enum
from typing import Any, Mapping, Union

from cfswarm.deploy.radio.base import Telemetry, VehicleStatus
from cfswarm.mocap.frame import MocapFrame

Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]


class SetpointKind(str, Enum):
    """What a setpoint asks of a vehicle (deploy/station/streaming.py sends them; `/setpoint` records them)."""

    VELOCITY = "velocity"
    TAKEOFF = "takeoff"
    LAND = "land"
    STOP = "stop"
    TRAJECTORY = "trajectory"  # the high-level commander starts the uploaded trajectory (docs/lab-config.md §6)


@dataclass(frozen=True)
class PackedArray:
    """A numpy array as the recorder writes it: its raw bytes, bit-exact (recorder.pack_array)."""

    dtype: str
    shape: list[int]
    base64: str


@dataclass(frozen=True)
class SensorDraw:
    position: Vec2  # policy frame, where the agent measured
    value: float  # y_i = phi(x_i) + n_i


@dataclass(frozen=True)
class SensorDraws:
    """virtual sensor draws y_i = phi(x_i) + n_i at the policy-frame position x_i"""

    t_ns: int
    step: int
    agents: dict[str, SensorDraw]


@dataclass(frozen=True)
class ConsensusState:
    weight: float  # the receiver's consensus weight of the sender
    samples: int  # the sender's fused samples


@dataclass(frozen=True)
class ConsensusMessage:
    sender: str
    receiver: str
    state: ConsensusState


@dataclass(frozen=True)
class ConsensusMessages:
    """the GP-state messages delivered this step, sender -> receiver"""

    t_ns: int
    step: int
    messages: list[ConsensusMessage]


@dataclass(frozen=True)
class ObservationInput:
    position: Vec2
    velocity: Vec2
    neighbours: list[str]


@dataclass(frozen=True)
class ObservationInputs:
    """what each agent's observation was built from, in the policy frame"""

    t_ns: int
    step: int
    agents: dict[str, ObservationInput]


@dataclass(frozen=True)
class Actions:
    """the policy's shielded action per agent that measured, in the policy frame (null: non-finite)"""

    t_ns: int
    step: int
    agents: dict[str, Vec2]


@dataclass(frozen=True)
class AgentSetpoint:
    mode: SetpointKind
    velocity: Vec3 | None = None  # velocity, m/s
    height_m: float | None = None  # takeoff
    duration_s: float | None = None  # takeoff, land
    limited_by: list[str] | None = None  # which safety filters changed a velocity (absent: none)


@dataclass(frozen=True)
class Setpoints:
    """the setpoints sent, lab frame, after the safety filter (limited_by: which filters acted)"""

    t_ns: int
    agents: dict[str, AgentSetpoint]


@dataclass(frozen=True)
class TelemetryMessage:
    """one vehicle's telemetry and the status the loop decided on from it (replay's input)"""

    t_ns: int
    agent: str
    telemetry: Telemetry
    status: VehicleStatus


@dataclass(frozen=True)
class AgentTracker:
    valid: bool
    age_ms: float | None  # since that body's last good frame; null: never seen
    position: Vec3 | None
    velocity: Vec3 | None
    outliers: int
    mode: str  # deploy.station.phases.AgentMode after the tick
    verdict: str  # deploy.station.safety.Verdict


@dataclass(frozen=True)
class TrackerHealth:
    """per-agent tracker state and health, one message per tick (its log time is the tick's clock)"""

    t_ns: int
    agents: dict[str, AgentTracker]


@dataclass(frozen=True)
class AgentGpState:
    samples: int
    matrix_upper: PackedArray  # the upper triangle of the information matrix, row by row
    vector: PackedArray
    # a distributed step's (docs/distribution.md §4): senders heard per round, no answer, came back empty
    heard: list[list[int]] | None = None
    missing: bool | None = None
    fresh: bool | None = None


@dataclass(frozen=True)
class GpState:
    """each agent's GP state after fusion and consensus (replay checks it)"""

    t_ns: int
    step: int
    started_t_ns: int  # the tick the step started on; it was applied on this message's tick
    agents: dict[str, AgentGpState]


@dataclass(frozen=True)
class GpLateAnswer:
    """an agent's answer to a distributed step that came after the step's deadline, recorded on the tick it came:
    the step flew without it (NaN in /gp/state), but the agent's node ran the step's rounds, and replay runs them
    too from `heard` (docs/distribution.md §5)"""

    t_ns: int
    step: int  # the step it answers
    agent: str
    heard: list[list[int]]  # senders heard per round
    fresh: bool  # its first step after a restart: an empty belief
    samples: int  # its GP state after the step's rounds
    matrix_upper: PackedArray
    vector: PackedArray


@dataclass(frozen=True)
class RadioStats:
    """one radio over the last second (virtual lab): transactions/s against the budget, share of time busy,
    broadcasts, stream packets dropped or late, requests delayed (docs/radio-model.md §4)"""

    t_ns: int
    radio: str
    dongle: str
    crazyflies: int
    packets_per_s: float
    budget_per_s: float
    load: float
    broadcast_share: float
    uplink_per_s: float
    downlink_per_s: float
    dropped: int
    late: int
    requests_delayed: int
    delay_p50_ms: float
    delay_p99_ms: float
    queued: int


class ScriptCommandKind(str, Enum):
    """What a script asks of one vehicle (deploy/station/script_policy.py flies it, docs/script-api.md §1)."""

    HOVER = "hover"
    GO_TO = "go_to"  # fly to a point and stop there, keeping the margins (the classical controller's steering)
    VELOCITY = "velocity"  # a streamed velocity, lab m/s
    POSITION = "position"  # a streamed position with its feed-forward velocity


@dataclass(frozen=True)
class ScriptCommand:
    kind: ScriptCommandKind = ScriptCommandKind.HOVER
    position_m: Vec2 | None = None  # lab frame: go_to's goal, a streamed position
    velocity_mps: Vec2 = (0.0, 0.0)  # lab frame: a streamed velocity, a position's feed-forward


@dataclass(frozen=True)
class ScriptStep:
    """the script's command of each vehicle that a policy step of a script's flight flew (replay's input:
    it flies them again, docs/script-api.md §3)"""

    t_ns: int
    step: int
    agents: dict[str, ScriptCommand]


@dataclass(frozen=True)
class RunMessage:
    """the run's parameters, written once at the start (also in the file's metadata)"""

    config: dict[str, Any]
    seeds: dict[str, int]
    mode: str
    software_version: str
    started_wall_ns: int
    started_clock_ns: int
    name: str  # the operator's name for the flight (--name)
    note: str  # the operator's note (--note)


MESSAGE_TYPES: Mapping[str, type] = types.MappingProxyType(
    {
        "/mocap/frame": MocapFrame,
        "/sensor": SensorDraws,
        "/consensus/messages": ConsensusMessages,
        "/observation/inputs": ObservationInputs,
        "/action": Actions,
        "/setpoint": Setpoints,
        "/telemetry": TelemetryMessage,
        "/tracker": TrackerHealth,
        "/gp/state": GpState,
        "/gp/late": GpLateAnswer,
        "/radio/stats": RadioStats,
        "/run": RunMessage,
        "/script/commands": ScriptStep,
    }
)
"""Each JSON topic's message class (topics.py names the topics; it checks that both list the same)."""


def json_schema(cls: type) -> dict[str, Any]:
    """The JSON Schema of a dataclass's JSON form: a closed object, its fields without a default required.

    float is "number or null" (the recorder writes a non-finite float as null), tuples and lists are arrays
    (a fixed-length tuple of that length), dict[str, X] an object of X, an Enum its values, X | None adds null.
    """
    return _schema(cls)


def _schema(kind: Any) -> dict[str, Any]:
    if dataclasses.is_dataclass(kind) and isinstance(kind, type):
        hints = typing.get_type_hints(kind)
        fields = dataclasses.fields(kind)
        schema: dict[str, Any] = {
            "type": "object",
            "properties": {f.name: _schema(hints[f.name]) for f in fields},
            "required": [
                f.name for f in fields if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
            ],
            "additionalProperties": False,
        }
        if kind.__doc__ and not kind.__doc__.startswith(f"{kind.__name__}("):  # not dataclass's generated one
            schema["description"] = " ".join(kind.__doc__.split())
        return schema
    if isinstance(kind, type) and issubclass(kind, Enum):
        return {"enum": [member.value for member in kind]}
    if kind is bool:
        return {"type": "boolean"}
    if kind is int:
        return {"type": "integer"}
    if kind is float:
        return {"type": ["number", "null"]}
    if kind is str:
        return {"type": "string"}
    if kind is Any:
        return {}
    origin, args = typing.get_origin(kind), typing.get_args(kind)
    if origin in (Union, types.UnionType):
        options = [a for a in args if a is not type(None)]
        if len(options) != 1:
            raise TypeError(f"no JSON schema for the union {kind}")
        return {"anyOf": [_schema(options[0]), {"type": "null"}]}
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return {"type": "array", "items": _schema(args[0])}
        return {
            "type": "array",
            "prefixItems": [_schema(a) for a in args],
            "minItems": len(args),
            "maxItems": len(args),
        }
    if origin is list:
        return {"type": "array", "items": _schema(args[0])}
    if origin is dict and args[0] is str:
        return {"type": "object", "additionalProperties": _schema(args[1]), "description": "keyed by name"}
    raise TypeError(f"no JSON schema for {kind!r}")
