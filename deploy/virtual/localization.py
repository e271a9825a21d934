"""Localization, port 6: external position/pose into the estimator, legacy emergency stop
(docs/crtp.md §5; F crtp_localization_service.c)."""

from __future__ import annotations

import struct
from dataclasses import dataclass

from cfswarm.deploy.virtual.commander import decompress_quaternion

EXTPOS_CHANNEL, GENERIC_CHANNEL, EXTPOS_PACKED_CHANNEL = 0, 1, 2
TYPE_EMERGENCY_STOP, TYPE_EMERGENCY_STOP_WATCHDOG = 3, 4
TYPE_EXT_POSE, TYPE_EXT_POSE_PACKED = 8, 9


@dataclass(frozen=True)
class ExternalPosition:
    position: tuple[float, float, float]
    quaternion: tuple[float, float, float, float] | None = None  # x, y, z, w


@dataclass(frozen=True)
class LegacyEmergency:
    watchdog: bool  # False: stop now; True: keep-alive


def decode(channel: int, payload: bytes) -> ExternalPosition | LegacyEmergency | None:
    """One localization packet addressed to this vehicle alone; None for one it ignores (LPS, Lighthouse). Packed
    packets, which address several vehicles, are `packed_entries`'."""
    if channel == EXTPOS_CHANNEL and len(payload) >= 12:
        return ExternalPosition(struct.unpack_from("<fff", payload))
    if channel == GENERIC_CHANNEL:
        kind = payload[0]
        if kind == TYPE_EXT_POSE and len(payload) >= 29:
            x, y, z, qx, qy, qz, qw = struct.unpack_from("<7f", payload, 1)
            return ExternalPosition((x, y, z), (qx, qy, qz, qw))
        if kind in (TYPE_EMERGENCY_STOP, TYPE_EMERGENCY_STOP_WATCHDOG):
            return LegacyEmergency(kind == TYPE_EMERGENCY_STOP_WATCHDOG)
    return None


def packed_entries(channel: int, payload: bytes) -> dict[int, tuple[ExternalPosition, ...]] | None:
    """The entries of a packed external position (channel 2) or pose (generic type 9) packet by the radio id each
    one addresses, in order; None for any other packet. A Crazyflie applies every entry with its own id and no other
    (F crtp_localization_service.c, extPositionPackedHandler and extPosePackedHandler), so one decoding serves all the
    Crazyflies that hear a broadcast (deploy/virtual/radio.py)."""
    if channel == EXTPOS_PACKED_CHANNEL:
        body, size, item = payload, 7, _PACKED_POSITION
    elif channel == GENERIC_CHANNEL and payload[:1] == bytes((TYPE_EXT_POSE_PACKED,)):
        body, size, item = payload[1:], 11, _PACKED_POSE
    else:
        return None
    entries: dict[int, tuple[ExternalPosition, ...]] = {}
    for values in item.iter_unpack(body[: len(body) - len(body) % size]):
        ident, x, y, z = values[:4]
        quaternion = decompress_quaternion(values[4]) if len(values) == 5 else None
        entries[ident] = (*entries.get(ident, ()), ExternalPosition((x / 1000.0, y / 1000.0, z / 1000.0), quaternion))
    return entries


_PACKED_POSITION = struct.Struct("<Bhhh")
_PACKED_POSE = struct.Struct("<BhhhI")
