"""The lab frame (ENU, body FLU) against MAVLink's frame (NED, body FRD), in one tested place.

The lab and its mocap are East-North-Up with a Forward-Left-Up body; PX4 and ArduPilot are
North-East-Down with a Forward-Right-Down body. Every MAVLink field that carries a position,
velocity, yaw, yaw rate or attitude passes through these functions and nowhere else.

Mapping the axes: x_ned = y_enu, y_ned = x_enu, z_ned = -z_enu (the same swap is its own inverse).
Yaw: ENU yaw is counter-clockwise from East, NED yaw clockwise from North, so
yaw_ned = pi/2 - yaw_enu and a yaw rate changes sign.
"""

from __future__ import annotations

import math

from scipy.spatial.transform import Rotation

Vector3 = tuple[float, float, float]
Quaternion = tuple[float, float, float, float]  # x, y, z, w

# The world change ENU -> NED is a half turn about the axis (1, 1, 0)/sqrt(2); the body change
# FLU -> FRD is a half turn about the forward axis. Both are their own inverses.
_WORLD_ENU_TO_NED = Rotation.from_quat((math.sqrt(0.5), math.sqrt(0.5), 0.0, 0.0))
_BODY_FLU_TO_FRD = Rotation.from_quat((1.0, 0.0, 0.0, 0.0))


def enu_to_ned(v: Vector3) -> Vector3:
    """A position or velocity in the lab frame, as NED."""
    return (float(v[1]), float(v[0]), -float(v[2]))


def ned_to_enu(v: Vector3) -> Vector3:
    """A NED position or velocity, in the lab frame."""
    return (float(v[1]), float(v[0]), -float(v[2]))


def wrap_pi(angle: float) -> float:
    """An angle in (-pi, pi]."""
    wrapped = math.remainder(angle, 2.0 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


def yaw_enu_to_ned(yaw_enu: float) -> float:
    """Heading in radians: counter-clockwise from East -> clockwise from North."""
    return wrap_pi(math.pi / 2.0 - yaw_enu)


def yaw_ned_to_enu(yaw_ned: float) -> float:
    return wrap_pi(math.pi / 2.0 - yaw_ned)


def yaw_rate_enu_to_ned(rate: float) -> float:
    """Yaw rate (any unit): counter-clockwise about Up is clockwise about Down negated."""
    return -rate


def quat_enu_to_ned(q: Quaternion) -> Quaternion:
    """Attitude of a FLU body in ENU (x, y, z, w) -> attitude of its FRD body in NED (x, y, z, w)."""
    r = _WORLD_ENU_TO_NED * Rotation.from_quat(q) * _BODY_FLU_TO_FRD
    return tuple(float(c) for c in r.as_quat(canonical=True))


def quat_ned_to_enu(q: Quaternion) -> Quaternion:
    r = _WORLD_ENU_TO_NED * Rotation.from_quat(q) * _BODY_FLU_TO_FRD
    return tuple(float(c) for c in r.as_quat(canonical=True))


def euler_ned_from_quat_enu(q: Quaternion) -> Vector3:
    """(roll, pitch, yaw) in radians of the NED/FRD attitude, as VISION_POSITION_ESTIMATE wants it."""
    r = _WORLD_ENU_TO_NED * Rotation.from_quat(q) * _BODY_FLU_TO_FRD
    yaw, pitch, roll = r.as_euler("ZYX")
    return (float(roll), float(pitch), float(yaw))


def quat_enu_from_euler_ned(roll: float, pitch: float, yaw: float) -> Quaternion:
    """The lab-frame quaternion of a NED/FRD attitude given as roll, pitch, yaw (radians)."""
    return quat_ned_to_enu(tuple(Rotation.from_euler("ZYX", (yaw, pitch, roll)).as_quat()))
