"""Broadcast positions: the firmware's packed external positions, several Crazyflies per packet, once per
frame per radio and never acknowledged (docs/radio-model.md §5, §6); and all-vehicle commands (takeoff, land,
stop, the e-stop keep-alive), each repeated a few times 1 ms apart as Crazyswarm2 does (§11).

`encode_positions` / `encode_poses` build the CRTP packets byte for byte as crazyflie-firmware's
crtp_localization_service.c reads them; a broadcaster sends them: `UdpBroadcaster` to a virtual radio's
broadcast port, `CrazyradioBroadcaster` through the dongle cflib's own links already share (in the station
process, or in the radio worker that holds the dongle: `radio_worker.WorkerBroadcaster`).
"""

from __future__ import annotations

import logging
import math
import queue
import socket
import struct
import threading
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

from cfswarm.deploy.config import FlightConfig
from cfswarm.deploy.radio.base import LinkError, Quaternion, Vector3, require_finite
from cfswarm.deploy.radio.crazyradio import POSES_PER_PACKET, POSITIONS_PER_PACKET
from cfswarm.deploy.radio.radio_worker import RadioWorker, WorkerBroadcaster, WorkerLink

logger = logging.getLogger(__name__)

LOCALIZATION_PORT = 6
POSITION_PACKED_CHANNEL, GENERIC_CHANNEL = 2, 1
EXT_POSE_PACKED = 9
POSITION_ITEM, POSE_ITEM = struct.Struct("<Bhhh"), struct.Struct("<BhhhI")
MM_LIMIT = 32767  # int16 millimetres
BROADCAST_ADDRESS = (0xFF, 0xE7, 0xE7, 0xE7, 0xE7)  # the Crazyflie's broadcast pipe, as cflib orders addresses


def _header(channel: int, port: int = LOCALIZATION_PORT) -> int:
    # As cflib's CRTPPacket.header: port, the two link bits set, channel.
    return (port & 0x0F) << 4 | 0x3 << 2 | (channel & 0x03)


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


# ----- all-vehicle commands (docs/radio-model.md §11) -------------------------------------------------------
# The packets cflib sends one Crazyflie for a takeoff, a land, a stop and the e-stop keep-alive, byte for byte;
# the high-level commands carry group mask 0, which every Crazyflie takes as its own (ALL_GROUPS).


def _high_level(payload: bytes) -> bytes:
    from cflib.crtp.crtpstack import CRTPPort

    return bytes((_header(0, CRTPPort.SETPOINT_HL),)) + payload


def _generic_setpoint(channel: int, payload: bytes) -> bytes:
    from cflib.crtp.crtpstack import CRTPPort

    return bytes((_header(channel, CRTPPort.COMMANDER_GENERIC),)) + payload


def _notify_setpoint_stop() -> bytes:
    """p7/c1 notify-setpoint-stop (valid 0 ms): the streamed setpoints' priority falls, so the planner's count."""
    from cflib.crazyflie.commander import META_COMMAND_CHANNEL, TYPE_META_COMMAND_NOTIFY_SETPOINT_STOP

    return _generic_setpoint(META_COMMAND_CHANNEL, struct.pack("<BI", TYPE_META_COMMAND_NOTIFY_SETPOINT_STOP, 0))


def _planner_move(command: int, height_m: float, duration_s: float) -> bytes:
    """Takeoff 2 / land 2 `<BBff?f`: command, group mask, height (m, absolute), yaw 0 rad, use-current-yaw false,
    duration (s), as cflib's HighLevelCommander packs them."""
    from cflib.crazyflie.high_level_commander import HighLevelCommander

    require_finite("every Crazyflie", "broadcast takeoff or landing (height, duration)", (height_m, duration_s))
    return _high_level(struct.pack("<BBff?f", command, HighLevelCommander.ALL_GROUPS, height_m, 0.0, False, duration_s))


def encode_takeoff(height_m: float, duration_s: float) -> list[bytes]:
    """Every Crazyflie of the radio takes off: the notify-setpoint-stop, then the high-level takeoff, the two
    packets CflibLink sends one of them (docs/lab-path.md §7)."""
    from cflib.crazyflie.high_level_commander import HighLevelCommander

    return [_notify_setpoint_stop(), _planner_move(HighLevelCommander.COMMAND_TAKEOFF_2, height_m, duration_s)]


def encode_land(duration_s: float, height_m: float = 0.0) -> list[bytes]:
    """Every Crazyflie of the radio lands: the notify-setpoint-stop, then the high-level land."""
    from cflib.crazyflie.high_level_commander import HighLevelCommander

    return [_notify_setpoint_stop(), _planner_move(HighLevelCommander.COMMAND_LAND_2, height_m, duration_s)]


def encode_stop() -> list[bytes]:
    """Every Crazyflie of the radio stops its motors: the high-level stop, the stop setpoint (no latch), then the
    notify-setpoint-stop that hands the commander to the stopped planner (so that a vehicle still flying is not
    locked by the commander watchdog), the three packets CflibLink sends one of them (docs/lab-path.md §11)."""
    from cflib.crazyflie.commander import SET_SETPOINT_CHANNEL, TYPE_STOP
    from cflib.crazyflie.high_level_commander import HighLevelCommander

    return [
        _high_level(struct.pack("<BB", HighLevelCommander.COMMAND_STOP, HighLevelCommander.ALL_GROUPS)),
        _generic_setpoint(SET_SETPOINT_CHANNEL, struct.pack("<B", TYPE_STOP)),
        _notify_setpoint_stop(),
    ]


def encode_keep_alive() -> list[bytes]:
    """The e-stop watchdog's keep-alive, supervisor p9/c1 `[0x04]` (what cflib sends at protocol 12)."""
    from cflib.crazyflie.supervisor import CMD_EMERGENCY_STOP_WATCHDOG, SUPERVISOR_CH_COMMAND
    from cflib.crtp.crtpstack import CRTPPort

    return [bytes((_header(SUPERVISOR_CH_COMMAND, CRTPPort.SUPERVISOR), CMD_EMERGENCY_STOP_WATCHDOG))]


@dataclass(frozen=True)
class CommandRepeat:
    """How often each broadcast command goes out: nothing acknowledges a broadcast, so it is repeated (Crazyswarm2's
    defaults: 15 times, 1 ms apart, docs/radio-model.md §11)."""

    repeats: int = 15
    interval_s: float = 0.001


def send_repeated(send_packets, packets: Sequence[bytes], repeat: CommandRepeat) -> None:
    """`send_packets(packets)` `repeat.repeats` times, `repeat.interval_s` apart."""
    for k in range(repeat.repeats):
        if k:
            time.sleep(repeat.interval_s)
        send_packets(packets)


class CommandRepeater:
    """Hands each command to `send_burst(packets, repeat)`, which sends it `repeats` times `interval_s` apart, from a
    thread of its own, in the order given: the caller (the tick) never waits, and a command is never replaced, unlike
    a frame of poses. `close` sends what is still queued first (a last stop is not lost). `sent` counts the commands
    sent, `errors` the failed ones."""

    def __init__(self, name: str, send_burst):
        self.name = name
        self.sent = 0
        self.errors = 0
        self._send_burst = send_burst
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name=f"broadcast commands {name}", daemon=True)
        self._thread.start()

    def send(self, packets: Sequence[bytes], repeat: CommandRepeat) -> None:
        self._queue.put((list(packets), repeat))

    def _run(self) -> None:
        while (item := self._queue.get()) is not None:
            packets, repeat = item
            try:
                self._send_burst(packets, repeat)
                self.sent += 1
            except LinkError as error:  # counted; the next command tries again
                self.errors += 1
                if self.errors == 1:
                    logger.warning("%s", error)

    def close(self) -> None:
        self._queue.put(None)
        self._thread.join(2.0)


class Broadcaster(Protocol):
    """Sends CRTP packets (header byte + payload) to every Crazyflie of one radio, without acknowledgement: a
    frame's poses (`send`) or a command repeated (`send_command`)."""

    name: str

    def send(self, packets: Sequence[bytes]) -> None: ...

    def send_command(self, packets: Sequence[bytes], repeat: CommandRepeat) -> None: ...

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
        self.commands = CommandRepeater(name, lambda packets, repeat: send_repeated(self.send, packets, repeat))

    def send_command(self, packets: Sequence[bytes], repeat: CommandRepeat) -> None:
        self.commands.send(packets, repeat)

    def send(self, packets: Sequence[bytes]) -> None:
        try:
            for packet in packets:
                self._sock.sendto(packet, self._address)
        except OSError as error:
            raise LinkError(f"radio {self.name!r}: broadcast to {self._address} failed: {error}") from error

    def close(self) -> None:
        self.commands.close()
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
        self._dongle = threading.Lock()  # frames and commands leave from two threads; the retry count is global
        self._sender = LatestFrameSender(name, self._send_frame)
        self.commands = CommandRepeater(name, self._send_burst)

    def send(self, packets: Sequence[bytes]) -> None:
        self._sender.send(packets)

    def send_command(self, packets: Sequence[bytes], repeat: CommandRepeat) -> None:
        self.commands.send(packets, repeat)

    def _send_frame(self, packets: Sequence[bytes]) -> None:
        self._send_burst(packets, CommandRepeat(repeats=1))

    def _send_burst(self, packets: Sequence[bytes], repeat: CommandRepeat) -> None:
        """Every repeat under one retry count of 0: each set_arc is a USB control transfer (§6), two per repeat would
        cost the dongle more than the packets; a frame of poses waits for the burst (repeats x interval,
        docs/radio-model.md §11), the newest replacing any other meanwhile."""
        with self._dongle:
            try:
                self._radio.set_arc(0)
                send_repeated(self._send_packets, packets, repeat)
            except Exception as error:  # noqa: BLE001 - a USB error must not stop the tick
                raise LinkError(f"radio {self.name!r}: broadcast failed: {error}") from error
            finally:
                self._radio.set_arc(self._restore_arc)

    def _send_packets(self, packets: Sequence[bytes]) -> None:
        for packet in packets:
            self._radio.send_packet(packet)

    def close(self) -> None:
        self._sender.close()
        self.commands.close()
        self._radio.close()


class RadioCommands:
    """All-vehicle commands as broadcasts, per radio (`[radio.commands] mode = "broadcast"`, docs/radio-model.md
    §11). `groups`: radio -> the indices (into the flight's links) of its Crazyflies; `keep_alive`: the e-stop
    watchdog is armed, so its keep-alive goes out as one broadcast per radio too, from a thread of its own that
    feeds every radio while the station's heartbeat is fresh, as each swarm's LinkKeeper feeds its links
    (docs/lab-path.md §3). `owned`: the broadcasters opened for the commands alone, closed with them."""

    def __init__(
        self,
        groups: Mapping[str, Sequence[int]],
        broadcasters: Mapping[str, Broadcaster],
        repeat: CommandRepeat,
        keep_alive: bool,
        owned: Iterable[str] = (),
    ):
        from cfswarm.deploy.radio.cflib_keeper import KEEP_ALIVE_PERIOD_S, STATION_SILENCE_S

        self.groups = {radio: list(members) for radio, members in groups.items()}
        self.broadcasters = dict(broadcasters)
        self.repeat = repeat
        self.keep_alive = keep_alive
        self.sent: dict[str, int] = dict.fromkeys(self.groups, 0)  # commands per radio, each repeated
        self._owned = list(owned)
        self._heartbeat: float | None = None
        self._period_s, self._silence_s = KEEP_ALIVE_PERIOD_S, STATION_SILENCE_S
        self._stop = threading.Event()
        self._keeper = threading.Thread(target=self._feed, name="broadcast keep-alive", daemon=True)
        if keep_alive:
            self._keeper.start()

    @property
    def members(self) -> set[int]:
        """Every Crazyflie a radio's broadcast reaches."""
        return {k for members in self.groups.values() for k in members}

    def send(self, radio: str, packets: Sequence[bytes]) -> None:
        """One command to every Crazyflie of `radio`, repeated; LinkError when that radio's worker is gone."""
        self.broadcasters[radio].send_command(packets, self.repeat)
        self.sent[radio] += 1

    def heartbeat(self) -> None:
        """The station is alive: for the next STATION_SILENCE_S every radio's keep-alive goes out."""
        self._heartbeat = time.monotonic()

    def _feed(self) -> None:
        packets = encode_keep_alive()
        while not self._stop.wait(self._period_s):
            heartbeat = self._heartbeat
            if heartbeat is None or time.monotonic() - heartbeat > self._silence_s:
                continue  # a hung station goes quiet: the watchdog stops the Crazyflies
            for radio in self.groups:
                try:
                    self.send(radio, packets)
                except LinkError as error:  # that radio's worker is gone; the others are still fed
                    logger.warning("%s", error)

    def close(self) -> None:
        self._stop.set()
        if self._keeper.is_alive():
            self._keeper.join(2.0)
        for radio in self._owned:
            self.broadcasters[radio].close()


def open_radio_commands(
    cfg: FlightConfig, links: Sequence[object], shared: Mapping[str, Broadcaster] | None = None
) -> RadioCommands | None:
    """The flight's RadioCommands when `[radio.commands]` asks for broadcast (else None): through the broadcasters
    of `shared` (the pose forwarder's) where they serve the radio, else through broadcasters of their own, opened as
    the forwarder's are (a radio worker's dongle through that worker). LinkError naming the fix when one cannot be
    opened."""
    from cfswarm.deploy.radio.crazyradio import radio_groups

    commands = cfg.radio.commands
    if commands.mode != "broadcast":
        return None
    groups = radio_groups(cfg)
    shared = shared or {}
    missing = [radio for radio in groups if radio not in shared]
    workers = {radio: link.worker for radio in missing if isinstance(link := links[groups[radio][0]], WorkerLink)}
    try:
        opened = open_broadcasters(cfg, missing, workers)
    except LinkError as error:
        raise LinkError(
            f'[radio.commands] mode = "broadcast": {error}; or set [radio.commands] mode = "unicast"'
        ) from None
    return RadioCommands(
        groups,
        {**{radio: shared[radio] for radio in groups if radio in shared}, **opened},
        CommandRepeat(commands.repeats, commands.interval_ms / 1e3),
        keep_alive=cfg.safety.estop_watchdog,
        owned=opened,
    )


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
    "CommandRepeat",
    "CommandRepeater",
    "CrazyradioBroadcaster",
    "LatestFrameSender",
    "RadioCommands",
    "UdpBroadcaster",
    "can_carry",
    "encode_keep_alive",
    "encode_land",
    "encode_poses",
    "encode_positions",
    "encode_stop",
    "encode_takeoff",
    "open_broadcasters",
    "open_radio_commands",
]
