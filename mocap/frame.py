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
