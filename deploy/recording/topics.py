"""The flight log's topics: what each channel carries, and builders for Foxglove's typed messages.

Two kinds of channel:
- Foxglove typed channels (protobuf, encoded by foxglove-sdk) for what Foxglove should show without any
  configuration: `/tf`, `/poses`, `/scene`, `/gp/<agent>/mean`, `/gp/<agent>/std`, `/events`.
- JSON channels (schema encoding `jsonschema`) for what replay needs bit for bit. Python's json writes
  floats with repr(), so a float64 survives the round trip exactly. JSON has no NaN: the recorder
  writes a non-finite number as null (see recorder.encode_json).

Every JSON message carries `t_ns`, the tick's time: the host's monotonic clock in ns at the receipt of the
tick's mocap frame, or at the tick when none came (fly and dry-run both run in real time; a replay re-uses
the recorded times). It is also the MCAP log time. Per-policy-step messages carry `step`, the policy
step index. Agent-keyed objects use the vehicle names of the configuration.

Add a JSON topic by adding a constant, its message dataclass in messages.py (MESSAGE_TYPES) and its schema name
here; a typed topic by an entry in TYPED_TOPICS (or a pattern in `typed_message_type`).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from enum import Enum
from types import MappingProxyType
from typing import Any, Mapping, Sequence

import numpy as np
from foxglove.messages import (
    Color,
    CylinderPrimitive,
    FrameTransform,
    FrameTransforms,
    Grid,
    LinePrimitive,
    LinePrimitiveLineType,
    Log,
    LogLevel,
    PackedElementField,
    PackedElementFieldNumericType,
    Point3,
    Pose,
    PosesInFrame,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    Vector2,
    Vector3,
)

from cfswarm.deploy.radio.base import Telemetry
from cfswarm.deploy.recording.messages import MESSAGE_TYPES, json_schema

WORLD_FRAME = "world"
"""The lab frame (the mocap world, ENU metres); every typed message is expressed in it."""

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]  # x, y, z, w

# -- JSON channels (replay's inputs and the pipeline's outputs) -------------------------------------------
MOCAP_FRAME = "/mocap/frame"
SENSOR = "/sensor"
CONSENSUS_MESSAGES = "/consensus/messages"
OBSERVATION_INPUTS = "/observation/inputs"
ACTION = "/action"
SETPOINT = "/setpoint"
TELEMETRY = "/telemetry"
TRACKER = "/tracker"
GP_STATE = "/gp/state"
GP_LATE = "/gp/late"  # a distributed step's answer that came after its deadline (docs/distribution.md §5)
RADIO_STATS = "/radio/stats"
RUN = "/run"
SCRIPT_COMMANDS = "/script/commands"  # a script's flight only (docs/script-api.md §3)

# -- Foxglove typed channels -------------------------------------------------------------------------------
TF = "/tf"
POSES = "/poses"
SCENE = "/scene"
EVENTS = "/events"


def gp_mean_topic(agent: str) -> str:
    return f"/gp/{agent}/mean"


def gp_std_topic(agent: str) -> str:
    return f"/gp/{agent}/std"


@dataclass(frozen=True)
class JsonTopic:
    topic: str
    schema_name: str
    schema: Mapping[str, Any]

    def schema_json(self) -> bytes:
        return json.dumps({"title": self.schema_name, **self.schema}, sort_keys=True).encode()


_SCHEMA_NAMES = {
    MOCAP_FRAME: "cfswarm.MocapFrame",
    SENSOR: "cfswarm.SensorDraws",
    CONSENSUS_MESSAGES: "cfswarm.ConsensusMessages",
    OBSERVATION_INPUTS: "cfswarm.ObservationInputs",
    ACTION: "cfswarm.Actions",
    SETPOINT: "cfswarm.Setpoints",
    TELEMETRY: "cfswarm.Telemetry",
    TRACKER: "cfswarm.TrackerHealth",
    GP_STATE: "cfswarm.GpState",
    GP_LATE: "cfswarm.GpLateAnswer",
    RADIO_STATS: "cfswarm.RadioStats",
    RUN: "cfswarm.Run",
    SCRIPT_COMMANDS: "cfswarm.ScriptStep",
}

# Each schema is generated from the dataclass that declares the topic's message (messages.py): one source of truth.
JSON_TOPICS: Mapping[str, JsonTopic] = MappingProxyType(
    {topic: JsonTopic(topic, name, json_schema(MESSAGE_TYPES[topic])) for topic, name in _SCHEMA_NAMES.items()}
)

TYPED_TOPICS: Mapping[str, type] = MappingProxyType(
    {TF: FrameTransforms, POSES: PosesInFrame, SCENE: SceneUpdate, EVENTS: Log}
)


def typed_message_type(topic: str) -> type | None:
    """The Foxglove message class a typed topic carries, or None for a JSON or unknown topic."""
    if topic in TYPED_TOPICS:
        return TYPED_TOPICS[topic]
    parts = topic.split("/")
    if len(parts) == 4 and parts[0] == "" and parts[1] == "gp" and parts[2] and parts[3] in ("mean", "std"):
        return Grid
    return None


# -- builders: the loop hands plain tuples and arrays, these make Foxglove messages --------------------------
def timestamp(t_ns: int) -> Timestamp:
    return Timestamp(sec=t_ns // 1_000_000_000, nsec=t_ns % 1_000_000_000)


def _pose(position: Sequence[float], quaternion: Sequence[float] = (0.0, 0.0, 0.0, 1.0)) -> Pose:
    x, y, z = position
    qx, qy, qz, qw = quaternion
    return Pose(position=Vector3(x=x, y=y, z=z), orientation=Quaternion(x=qx, y=qy, z=qz, w=qw))


def transforms_message(t_ns: int, poses: Mapping[str, tuple[Vec3, Quat]]) -> FrameTransforms:
    """world -> <vehicle name> for each body, so Foxglove's 3D panel draws a frame per Crazyflie."""
    stamp = timestamp(t_ns)
    return FrameTransforms(
        transforms=[
            FrameTransform(
                timestamp=stamp,
                parent_frame_id=WORLD_FRAME,
                child_frame_id=name,
                translation=Vector3(x=p[0], y=p[1], z=p[2]),
                rotation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]),
            )
            for name, (p, q) in poses.items()
        ]
    )


def poses_message(t_ns: int, poses: Sequence[tuple[Vec3, Quat]]) -> PosesInFrame:
    """All vehicles' poses in the world frame, in the configuration's vehicle order."""
    return PosesInFrame(timestamp=timestamp(t_ns), frame_id=WORLD_FRAME, poses=[_pose(p, q) for p, q in poses])


@dataclass(frozen=True)
class MapPlacement:
    """Where the policy frame's [-1,1]^2 lies in the lab: centre (x, y) and half-size in metres."""

    centre: tuple[float, float]
    half_size: float
    altitude: float = 0.0


def grid_message(t_ns: int, values: np.ndarray, placement: MapPlacement) -> Grid:
    """A GP map as a Foxglove Grid in the world frame.

    `values` has shape (rows, columns) with rows along +y and columns along +x of the policy frame, row 0
    at y = -1 (docs/algorithm.md §5); cells are stored as little-endian float32 for display (replay
    checks `/gp/state`, not the maps).
    """
    rows, columns = values.shape
    cx, cy = placement.centre
    side = 2.0 * placement.half_size
    origin = (cx - placement.half_size, cy - placement.half_size, placement.altitude)
    return Grid(
        timestamp=timestamp(t_ns),
        frame_id=WORLD_FRAME,
        pose=_pose(origin),
        column_count=columns,
        cell_size=Vector2(x=side / columns, y=side / rows),
        row_stride=4 * columns,
        cell_stride=4,
        fields=[PackedElementField(name="value", offset=0, type=PackedElementFieldNumericType.Float32)],
        data=np.ascontiguousarray(values, dtype="<f4").tobytes(),
    )


def grid_values(grid: Any) -> np.ndarray:
    """The (rows, columns) float32 array of a decoded Grid written by grid_message."""
    columns = grid.column_count
    return np.frombuffer(grid.data, dtype="<f4").reshape(-1, columns)


TARGET_ENTITY = "target/"
OBSTACLE_ENTITY = "obstacle/"
GEOFENCE_ENTITY = "geofence"
LINKS_ENTITY = "links"

_TARGET_COLOR = Color(r=1.0, g=0.78, b=0.1, a=0.9)
_OBSTACLE_COLOR = Color(r=0.45, g=0.45, b=0.5, a=0.8)
_FENCE_COLOR = Color(r=0.9, g=0.2, b=0.2, a=0.8)
_LINK_COLOR = Color(r=0.2, g=0.6, b=1.0, a=0.8)


def _box_edges(lower: Vec3, upper: Vec3) -> list[Point3]:
    corners = [(x, y, z) for x in (lower[0], upper[0]) for y in (lower[1], upper[1]) for z in (lower[2], upper[2])]
    # Corners i and j share an edge when their indices differ in exactly one bit (x, y or z).
    pairs = [(i, j) for i in range(8) for j in range(i + 1, 8) if bin(i ^ j).count("1") == 1]
    return [Point3(x=c[0], y=c[1], z=c[2]) for i, j in pairs for c in (corners[i], corners[j])]


def scene_message(
    t_ns: int,
    targets: Sequence[Vec3],
    obstacles: Sequence[tuple[Vec3, float]],
    fence: tuple[Vec3, Vec3],
    links: Sequence[tuple[Vec3, Vec3]],
    *,
    target_diameter: float = 0.15,
    obstacle_height: float = 1.0,
) -> SceneUpdate:
    """Targets (spheres `target/<i>`), obstacles (cylinders `obstacle/<i>`: centre and radius, standing on
    the floor), the geofence box (`geofence`, lower and upper corners) and the communication links between
    agents (`links`, one segment per pair in range)."""
    stamp = timestamp(t_ns)
    entities = [
        SceneEntity(
            timestamp=stamp,
            frame_id=WORLD_FRAME,
            id=f"{TARGET_ENTITY}{i}",
            spheres=[
                SpherePrimitive(
                    pose=_pose(p),
                    size=Vector3(x=target_diameter, y=target_diameter, z=target_diameter),
                    color=_TARGET_COLOR,
                )
            ],
            texts=[
                TextPrimitive(
                    pose=_pose((p[0], p[1], p[2] + target_diameter)),
                    billboard=True,
                    font_size=14.0,
                    scale_invariant=True,
                    color=_TARGET_COLOR,
                    text=f"T{i}",
                )
            ],
        )
        for i, p in enumerate(targets)
    ]
    entities += [
        SceneEntity(
            timestamp=stamp,
            frame_id=WORLD_FRAME,
            id=f"{OBSTACLE_ENTITY}{i}",
            cylinders=[
                CylinderPrimitive(
                    pose=_pose((c[0], c[1], obstacle_height / 2)),
                    size=Vector3(x=2 * r, y=2 * r, z=obstacle_height),
                    bottom_scale=1.0,
                    top_scale=1.0,
                    color=_OBSTACLE_COLOR,
                )
            ],
        )
        for i, (c, r) in enumerate(obstacles)
    ]
    entities.append(
        SceneEntity(
            timestamp=stamp,
            frame_id=WORLD_FRAME,
            id=GEOFENCE_ENTITY,
            lines=[
                LinePrimitive(
                    type=LinePrimitiveLineType.LineList,
                    thickness=2.0,
                    scale_invariant=True,
                    points=_box_edges(*fence),
                    color=_FENCE_COLOR,
                )
            ],
        )
    )
    # Each agent is an end of up to N-1 links: its point is written once and the segments index it
    # (LinePrimitive.indices), which keeps a 30-agent full graph at 30 points rather than 870.
    ends: dict[tuple[float, ...], int] = {}
    indices = [ends.setdefault(tuple(end), len(ends)) for pair in links for end in pair]
    entities.append(
        SceneEntity(
            timestamp=stamp,
            frame_id=WORLD_FRAME,
            id=LINKS_ENTITY,
            lines=[
                LinePrimitive(
                    type=LinePrimitiveLineType.LineList,
                    thickness=1.5,
                    scale_invariant=True,
                    points=[Point3(x=p[0], y=p[1], z=p[2]) for p in ends],
                    indices=indices,
                    color=_LINK_COLOR,
                )
            ],
        )
    )
    return SceneUpdate(entities=entities)


class EventLevel(Enum):
    INFO = LogLevel.Info
    WARNING = LogLevel.Warning
    ERROR = LogLevel.Error


def event_message(t_ns: int, level: EventLevel, text: str, source: str = "cfswarm") -> Log:
    """One event for `/events` (Foxglove's Log panel); `source` names the agent or the stage."""
    return Log(timestamp=timestamp(t_ns), level=level.value, message=text, name=source)


def telemetry_message(t_ns: int, agent: str, telemetry: Telemetry) -> dict:
    """The `/telemetry` message of one vehicle's Telemetry."""
    return {"t_ns": t_ns, "agent": agent, "telemetry": asdict(telemetry)}
