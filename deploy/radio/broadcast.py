"""Broadcast positions: the firmware's packed external positions, several Crazyflies per packet, once per
frame per radio and never acknowledged (docs/radio-model.md §5, §6).

`encode_positions` / `encode_poses` build the CRTP packets byte for byte as crazyflie-firmware's
crtp_localization_service.c reads them; a broadcaster sends them: `UdpBroadcaster` to a virtual radio's
broadcast port, `CrazyradioBroadcaster` through the dongle cflib's own links already share (in the station
process, or in the radio worker that holds the dongle: `radio_worker.WorkerBroadcaster`).
"""

from __future__ import annotations

import logging
import math
import socket
import struct
import threading
from collections.abc import Iterable, Mapping, Sequence
from typing import Protocol

from cfswarm.deploy.config import FlightConfig
from cfswarm.deploy.radio.base import LinkError, Quaternion, Vector3
from cfswarm.deploy.radio.crazyradio import POSES_PER_PACKET, POSITIONS_PER_PACKET
from cfswarm.deploy.radio.radio_worker import RadioWorker, WorkerBroadcaster

logger = logging.getLogger(__name__)

LOCALIZATION_PORT = 6
POSITION_PACKED_CHANNEL, GENERIC_CHANNEL = 2, 1
EXT_POSE_PACKED = 9
POSITION_ITEM, POSE_ITEM = struct.Struct("<Bhhh"), struct.Struct("<BhhhI")
MM_LIMIT = 32767  # int16 millimetres
BROADCAST_ADDRESS = (0xFF, 0xE7, 0xE7, 0xE7, 0xE7)  # the Crazyflie's broadcast pipe, as cflib orders addresses


def _header(channel: int) -> int:
    # As cflib's CRTPPacket.header: port, the two link bits set, channel.
    return (LOCALIZATION_PORT & 0x0F) << 4 | 0x3 << 2 | (channel & 0x03)


def _millimetres(position: Vector3) -> tuple[int, int, int] | None:
    """int16 mm, or None for a position the packet cannot carry (non-finite, beyond +-32.767 m)."""
    if not all(math.isfinite(v) for v in position):
        return None
    mm = tuple(int(round(v * 1000.0)) for v in position)
    return mm if all(-MM_LIMIT - 1 <= v <= MM_LIMIT for v in mm) else None


def can_carry(position: Vector3, quaternion: Quaternion | None = None) -> bool:
    """Whether a packed entry can carry this pose: finite, within int16 millimetres, a unit quaternion."""
    if _millimetres(position) is None:
        return False
    if quaternion is None:
        return True
    return all(math.isfinite(q) for q in quaternion) and 0.9 < math.sqrt(sum(q * q for q in quaternion)) < 1.1


def encode_positions(entries: Iterable[tuple[int, Vector3]]) -> list[bytes]:
    """Packed positions (port 6 channel 2): 4 x {id, x, y, z mm} per packet. Entries that cannot be carried
    are left out (the caller counts them: that Crazyflie gets no pose this frame, as if untracked)."""
    items = [
        POSITION_ITEM.pack(ident, *mm) for ident, position in entries if (mm := _millimetres(position)) is not None
    ]
    header = bytes((_header(POSITION_PACKED_CHANNEL),))
    return [header + b"".join(items[k : k + POSITIONS_PER_PACKET]) for k in range(0, len(items), POSITIONS_PER_PACKET)]


def encode_poses(entries: Iterable[tuple[int, Vector3, Quaternion]]) -> list[bytes]:
    """Packed poses (port 6 channel 1, type 9): 2 x {id, x, y, z mm, compressed quaternion} per packet."""
    from cflib.utils.encoding import compress_quaternion

    items = []
    for ident, position, quaternion in entries:
        if not can_carry(position, quaternion):  # cflib's compression assumes a unit quaternion
            continue
        norm = math.sqrt(sum(q * q for q in quaternion))
        items.append(
            POSE_ITEM.pack(ident, *_millimetres(position), compress_quaternion([q / norm for q in quaternion]))
        )
    head = bytes((_header(GENERIC_CHANNEL), EXT_POSE_PACKED))
    return [head + b"".join(items[k : k + POSES_PER_PACKET]) for k in range(0, len(items), POSES_PER_PACKET)]


class Broadcaster(Protocol):
    """Sends CRTP packets (header byte + payload) to every Crazyflie of one radio, without acknowledgement."""

    name: str

    def send(self, packets: Sequence[bytes]) -> None: ...

    def close(self) -> None: ...


class UdpBroadcaster:
    """To a virtual radio's broadcast port (deploy/virtual/radio.py), one datagram per packet."""

    def __init__(self, name: str, uri: str):
        self.name = name
        host, _, port = uri.removeprefix("udp://").partition(":")
        try:
            self._address = (host, int(port))
        except ValueError:
            raise LinkError(f"radio {name!r}: broadcast address {uri!r} is not udp://HOST:PORT") from None
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if host.startswith("127."):  # the first sendto would bind an unbound socket to 0.0.0.0 (lab rule: loopback)
            self._sock.bind(("127.0.0.1", 0))

    def send(self, packets: Sequence[bytes]) -> None:
        try:
            for packet in packets:
                self._sock.sendto(packet, self._address)
        except OSError as error:
            raise LinkError(f"radio {self.name!r}: broadcast to {self._address} failed: {error}") from error

    def close(self) -> None:
        self._sock.close()


class LatestFrameSender:
    """Hands a frame's packets to `send_frame` on a thread of its own, so the tick never waits on a dongle that
    is busy with the links' traffic; a frame still waiting when the next arrives is replaced (the newer poses
    win) and counted in `replaced`."""

    def __init__(self, name: str, send_frame):
        self.name = name
        self.replaced = 0
        self.errors = 0
        self._send_frame = send_frame
        self._pending: Sequence[bytes] | None = None
        self._closed = False
        self._ready = threading.Condition()
        self._thread = threading.Thread(target=self._run, name=f"broadcast {name}", daemon=True)
        self._thread.start()

    def send(self, packets: Sequence[bytes]) -> None:
        with self._ready:
            if self._pending is not None:
                self.replaced += 1
            self._pending = packets
            self._ready.notify()

    def _run(self) -> None:
        while True:
            with self._ready:
                while self._pending is None and not self._closed:
                    self._ready.wait()
                if self._closed:
                    return
                packets, self._pending = self._pending, None
            try:
                self._send_frame(packets)
            except LinkError as error:  # counted; the next frame tries again
                self.errors += 1
                if self.errors == 1:
                    logger.warning("%s", error)

    def close(self) -> None:
        with self._ready:
            self._closed = True
            self._ready.notify()
        self._thread.join(2.0)


class CrazyradioBroadcaster:
    """Through the Crazyradio that cflib's links of this radio use: cflib's RadioManager hands out another
    instance of the same dongle (docs/radio-model.md §6). The automatic retry count is set to 0 around a
    frame's packets (nothing acknowledges a broadcast) and back to cflib's 3 after. Each send waits for the
    dongle between the links' packets, so frames go out from a LatestFrameSender's thread."""

    def __init__(self, name: str):
        from cflib.crtp.radiodriver import RadioDriver, RadioManager, _nr_of_arc_retries

        self.name = name
        devid, channel, datarate, _address, _rate_limit = RadioDriver.parse_uri(name)
        self._restore_arc = _nr_of_arc_retries
        try:
            self._radio = RadioManager.open(devid)
        except Exception as error:  # noqa: BLE001 - pyusb raises several kinds; say which dongle and how to fix
            raise LinkError(
                f"radio {name!r}: cannot open Crazyradio {devid} for broadcasts: {error}; "
                'is it plugged in, or set [radio] positions = "unicast"'
            ) from error
        self._radio.set_channel(channel)
        self._radio.set_data_rate(datarate)
        self._radio.set_address(BROADCAST_ADDRESS)
        self._sender = LatestFrameSender(name, self._send_frame)

    def send(self, packets: Sequence[bytes]) -> None:
        self._sender.send(packets)

    def _send_frame(self, packets: Sequence[bytes]) -> None:
        try:
            self._radio.set_arc(0)
            for packet in packets:
                self._radio.send_packet(packet)
        except Exception as error:  # noqa: BLE001 - a USB error must not stop the tick
            raise LinkError(f"radio {self.name!r}: broadcast failed: {error}") from error
        finally:
            self._radio.set_arc(self._restore_arc)

    def close(self) -> None:
        self._sender.close()
        self._radio.close()


def open_broadcasters(
    cfg: FlightConfig, radios: Iterable[str], workers: Mapping[str, RadioWorker] | None = None
) -> dict[str, Broadcaster]:
    """One broadcaster per radio name: to the udp address [radio.broadcast] gives it (a virtual radio, even one
    named radio://... in a dry-run), else through the Crazyradio a radio:// name says: by the radio worker that
    holds it when `workers` names one for the radio, else from this process."""
    opened: dict[str, Broadcaster] = {}
    workers = workers or {}
    try:
        for radio in radios:
            if radio in cfg.radio.broadcast:
                opened[radio] = UdpBroadcaster(radio, cfg.radio.broadcast[radio])
            elif radio.startswith("radio://") and radio in workers:
                opened[radio] = WorkerBroadcaster(workers[radio], radio)
            elif radio.startswith("radio://"):
                opened[radio] = CrazyradioBroadcaster(radio)
            else:
                raise LinkError(
                    f"radio {radio!r}: no broadcast address; add it to [radio.broadcast] or set "
                    '[radio] positions = "unicast"'
                )
    except BaseException:
        for broadcaster in opened.values():
            broadcaster.close()
        raise
    return opened


__all__ = [
    "Broadcaster",
    "CrazyradioBroadcaster",
    "LatestFrameSender",
    "UdpBroadcaster",
    "can_carry",
    "encode_poses",
    "encode_positions",
    "open_broadcasters",
]
