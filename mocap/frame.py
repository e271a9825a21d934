"""The messages every mocap source yields, in the lab frame (ENU metres)."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class BodyPose:
    """One rigid body in one frame. Quaternion order is (x, y, z, w)."""

    position: tuple[float, float, float]
    quaternion: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    tracked: bool = True


@dataclass(frozen=True)
class MocapFrame:
    """A frame as the host received it.

    `t_ns` is the host's monotonic receipt time (time.monotonic_ns()): libmotioncapture's Python
    bindings expose no device timestamp, so receipt time is the only clock every source shares.
    """

    t_ns: int
    bodies: dict[str, BodyPose] = field(default_factory=dict)
    frame_number: int = -1


def frame_to_dict(frame: MocapFrame) -> dict:
    """The JSON form of a frame, as the flight log's `/mocap/frame` channel stores it.

    Python's json writes floats with repr(), so a frame survives the round trip bit for bit,
    which replay relies on.
    """
    return {
        "t_ns": frame.t_ns,
        "frame_number": frame.frame_number,
        "bodies": {
            name: {"position": list(pose.position), "quaternion": list(pose.quaternion), "tracked": pose.tracked}
            for name, pose in frame.bodies.items()
        },
    }


def frame_from_dict(data: dict) -> MocapFrame:
    bodies = {
        name: BodyPose(tuple(body["position"]), tuple(body["quaternion"]), bool(body["tracked"]))
        for name, body in data["bodies"].items()
    }
    return MocapFrame(int(data["t_ns"]), bodies, int(data.get("frame_number", -1)))
