"""One virtual Crazyflie: its CRTP dispatcher, sessions, link faults and onboard firmware state.

It owns one UDP socket and is driven by the swarm's event loop (`swarm.py`): `on_readable` when a
datagram waits, `service` on every loop turn (delay lines, log timers, sessions) and `control_step`
once per physics step. Its true and estimated state live in rows of the swarm's batched physics and
estimator arrays.
"""

from __future__ import annotations

import collections
import logging
import math
import random
import socket
import struct
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from cfswarm.deploy.virtual import link, localization, platform, variables
from cfswarm.deploy.virtual.commander import (
    META_NOTIFY_SETPOINT_STOP,
    PRIORITY_CRTP,
    PRIORITY_HIGHLEVEL,
    SetpointArbiter,
    decode_generic,
    decode_legacy,
    quaternion_yaw_deg,
)
from cfswarm.deploy.virtual.crtp import MAX_PAYLOAD, OutOfRange, Packet, Port, is_fire_and_forget, is_null_header
from cfswarm.deploy.virtual.estimator import SwarmEstimator, wrap_deg
from cfswarm.deploy.virtual.faults import DelayLine, FaultConfig
from cfswarm.deploy.virtual.high_level import HighLevelCommander
from cfswarm.deploy.virtual.log import CONTROL_CHANNEL as LOG_CONTROL, TOC_CHANNEL as LOG_TOC, LogService, LogSession
from cfswarm.deploy.virtual.mem import MemoryService
from cfswarm.deploy.virtual.param import ParamService, ParamStore
from cfswarm.deploy.virtual.physics import GRAVITY, SwarmPhysics, euler_to_quaternion
from cfswarm.deploy.virtual.supervisor import SETPOINT_LEVEL_OUT_S, Supervisor, WatchdogStage

logger = logging.getLogger(__name__)

SESSION_TIMEOUT_S = 1.0  # CONFIG_RADIO_ACTIVITY_TIMEOUT_MS
MAX_DATAGRAM = 1 + MAX_PAYLOAD
READS_PER_TURN = 64  # datagrams drained per socket per loop turn, so one busy peer cannot starve the rest
# The ports a broadcast is served on: F serves every port (radiolink.c queues a broadcast as a unicast packet), but
# those of requests that cflib matches to a reply (log, param, mem, platform) make no sense without a session.
BROADCAST_PORTS = (Port.LOCALIZATION, Port.COMMANDER, Port.GENERIC_SETPOINT, Port.HIGH_LEVEL, Port.SUPERVISOR)
LOW_BATTERY_V, SHUTDOWN_BATTERY_V = 3.2, 3.0  # F PM_BAT_LOW_VOLTAGE, the cut-off


@dataclass
class Session:
    """One client, known by its address: its log blocks and when it last spoke."""

    address: tuple[str, int]
    log: LogSession
    last_rx: float


@dataclass
class LinkStats:
    rx: int = 0
    tx: int = 0
    dropped: int = 0  # by a loss or outage fault
    garbled: int = 0  # empty, oversized or malformed datagrams and payloads
    unknown_port: int = 0
    unknown_channel: int = 0
    out_of_range: int = 0  # TOC ids, block ids, mem ids past the end
    probes: int = 0
    unpowered: int = 0  # CRTP packets that reached no firmware: its STM32 was off (nRF51 commands)
    nrf_commands: int = 0
    broadcasts: int = 0  # received through its radio's broadcast
    sessions_expired: int = 0
    send_errors: int = 0
    counts: dict = field(default_factory=collections.Counter)  # per (port, channel) received

    def as_dict(self) -> dict:
        out = {k: v for k, v in self.__dict__.items() if k != "counts"}
        out["by_port"] = dict(self.counts)
        return out


# Linux's SO_TIMESTAMPNS (include/uapi/asm-generic/socket.h), which Python's socket module does not export;
# elsewhere datagrams are stamped when read.
SO_TIMESTAMPNS = 35 if sys.platform.startswith("linux") else None
_TIMESPEC = struct.Struct("@ll")
MAX_STAMP_AGE_S = 0.5  # no loop turn is later than this; an older stamp is a wall-clock step


def stamp_arrivals(sock: socket.socket) -> None:
    """Ask the kernel to stamp each datagram with its arrival (read by `receive_stamped`)."""
    if SO_TIMESTAMPNS is not None:
        sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)


def receive_stamped(sock: socket.socket, now: float) -> tuple[bytes, tuple[str, int], float]:
    """One datagram and when the kernel received it, on the monotonic clock. A loop that wakes late then
    still sees when each packet really arrived, so a shared radio queues the packets of a stall as they
    came, not all at once. `now` (the loop turn's time) is returned where the kernel gave no stamp."""
    data, ancillary, _flags, address = sock.recvmsg(2048, socket.CMSG_SPACE(_TIMESPEC.size))
    for level, kind, value in ancillary:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(value) >= _TIMESPEC.size:
            seconds, nanoseconds = _TIMESPEC.unpack_from(value)
            # How long it waited, from this read: counted from the turn's start instead, a busy turn dated every
            # packet read late in it too early by the time the turn had taken (under load, by tens of ms).
            read, waited = time.monotonic(), time.time() - (seconds + nanoseconds * 1e-9)
            # The stamp is wall-clock time: a clock step must not date a packet far back (its session would expire).
            return data, address, read - min(max(waited, 0.0), MAX_STAMP_AGE_S)
    return data, address, now


@dataclass
class Broadcast:
    """One broadcast datagram as every Crazyflie of its radio hears it, decoded once for all of them: `packet` is None
    for one the firmware drops unread (empty, longer than a CRTP packet, a null packet), `entries` a packed pose
    packet's entries by radio id (localization.packed_entries), else None. At 49 Crazyflies on 3 radios the radio
    delivers about 25,000 broadcasts a second; decoding each once per Crazyflie had been the swarm process's largest
    cost (BENCHMARKS.md, swarm scale)."""

    data: bytes
    packet: Packet | None = field(init=False)
    entries: dict[int, tuple[localization.ExternalPosition, ...]] | None = field(init=False)

    def __post_init__(self) -> None:
        valid = 0 < len(self.data) <= MAX_DATAGRAM and not is_null_header(self.data[0])
        self.packet = Packet.decode(self.data) if valid else None
        self.entries = None
        if self.packet is not None and self.packet.port == Port.LOCALIZATION and self.packet.payload:
            self.entries = localization.packed_entries(self.packet.channel, self.packet.payload)


class VirtualCrazyflie:
    """One Crazyflie 2.1 as its firmware and radio look to cflib; `index` is its row in the swarm's arrays."""

    def __init__(
        self,
        index: int,
        name: str,
        sock: socket.socket,
        physics: SwarmPhysics,
        estimator: SwarmEstimator,
        faults: FaultConfig | None = None,
        seed: int = 0,
        protocol_version: int = platform.PROTOCOL_VERSION,
        require_arming: bool = False,
    ):
        self.index = index
        self.name = name
        self.sock = sock
        host, port = sock.getsockname()[:2]
        self.uri = f"udp://{host}:{port}"
        self.physics = physics
        self.estimator = estimator
        self.protocol_version = protocol_version
        self._rng = random.Random(seed)
        self._faults = faults or FaultConfig()
        self.stats = LinkStats()
        self.radio = None  # the VirtualRadio it shares (set by the swarm); None: loopback without a radio model
        self.radio_id = index  # the last byte of its radio address: its entries in packed broadcasts
        self._uplink = DelayLine(self._rng)
        self._downlink = DelayLine(self._rng)
        self._pending_calls: collections.deque = collections.deque()  # run on the loop thread
        self.deadline = 0.0  # when `service` is next needed; the loop reads it
        start = tuple(float(v) for v in physics.position[index])
        self.params = ParamStore(variables.param_toc(start), on_change=self._param_changed)
        self.param_service = ParamService(self.params)
        self.log_service = LogService(variables.log_toc(self))
        self.memory = MemoryService()
        self.commander = SetpointArbiter()
        self.high_level = HighLevelCommander()
        self.supervisor = Supervisor(auto_arm=not require_arming)
        # (setpoint, level_out, motors_on) this vehicle's physics targets were last written for
        self._targets_of: tuple | None = None
        self.decks: frozenset[str] = frozenset()  # deck drivers detected at boot (their deck.* param reads 1)
        self.sessions: dict[tuple[str, int], Session] = {}
        self.power = platform.Power.ON
        self._reset_armed = False  # the nRF51's RESET_INIT came: a RESET may follow
        self._warned: set[str] = set()
        self._port_handlers = self._port_table()
        self._boot(time.monotonic())
        self.set_faults(self._faults)

    # public API ---------------------------------------------------------------------------
    @property
    def faults(self) -> FaultConfig:
        return self._faults

    def set_faults(self, faults: FaultConfig) -> None:
        """Change the faults now; safe from any thread."""
        self._faults = faults
        self.physics.extra_sag_v[self.index] = faults.battery_sag_v
        self.physics.motor_failed[self.index] = faults.motor_failure

    def set_decks(self, decks) -> None:
        """The decks seated on it: detected from the next boot on, as the firmware's deck discovery does."""
        unknown = {f"deck.{d}" for d in decks} - {entry.full_name for entry in self.params.toc.entries}
        if unknown:
            raise ValueError(f"{self.name}: this firmware has no deck driver {', '.join(sorted(unknown))}")
        self.decks = frozenset(decks)

    def reboot(self) -> None:
        """Restart the firmware: params to defaults (plus stored ones), no log blocks, motors off; socket kept."""
        self.call_soon(self._boot)

    def press_power_button(self) -> None:
        """Switch a platform that is off on again (after an nRF51 ALL_OFF nothing else can)."""
        self.call_soon(lambda now: None if self.power is platform.Power.ON else self._boot(now))

    def set_param(self, full_name: str, value: float) -> None:
        """Change a param as the firmware itself would, pushing VALUE_UPDATED to every client."""
        ident = self.params.toc.ident(full_name)
        self.call_soon(lambda now: self._firmware_sets_param(ident, value))

    @property
    def true_position(self) -> tuple[float, float, float]:
        return tuple(float(v) for v in self.physics.position[self.index])

    @property
    def true_velocity(self) -> tuple[float, float, float]:
        return tuple(float(v) for v in self.physics.velocity[self.index])

    @property
    def true_quaternion(self) -> tuple[float, float, float, float]:
        p, i = self.physics, self.index
        q = euler_to_quaternion(p.roll_rad[i], p.pitch_rad[i], math.radians(p.yaw_deg[i]))
        return tuple(float(v) for v in q)

    @property
    def estimated_position(self) -> tuple[float, float, float]:
        return tuple(float(v) for v in self.estimator.position[self.index])

    @property
    def is_flying(self) -> bool:
        return self.supervisor.flying

    @property
    def is_locked(self) -> bool:
        return self.supervisor.locked

    @property
    def battery_voltage(self) -> float:
        return float(self.physics.voltage[self.index])

    # values the log TOC reads -----------------------------------------------------------------
    @property
    def est_position(self) -> np.ndarray:
        return self.estimator.position[self.index]

    @property
    def est_velocity(self) -> np.ndarray:
        return self.estimator.velocity[self.index]

    @property
    def position_variance(self) -> np.ndarray:
        return self.estimator.var_p[self.index]

    @property
    def est_yaw_deg(self) -> float:
        return wrap_deg(float(self.physics.yaw_deg[self.index] + self.estimator.yaw_bias_deg[self.index]))

    @property
    def est_attitude_deg(self) -> tuple[float, float, float]:
        p, i = self.physics, self.index
        return math.degrees(p.roll_rad[i]), math.degrees(p.pitch_rad[i]), self.est_yaw_deg

    @property
    def est_quaternion(self) -> tuple[float, float, float, float]:
        roll, pitch, yaw = (math.radians(a) for a in self.est_attitude_deg)
        return tuple(float(v) for v in euler_to_quaternion(roll, pitch, yaw))

    @property
    def acceleration_g(self) -> np.ndarray:
        return self.physics.acceleration[self.index] / GRAVITY

    @property
    def angular_rate_dps(self) -> tuple[float, float, float]:
        return 0.0, 0.0, float(self.physics.yaw_rate_dps[self.index])

    @property
    def thrust_pwm(self) -> float:
        thrust = float(np.linalg.norm(self.physics.thrust[self.index]))
        return min(65535.0, thrust / self.physics.limits.max_thrust_n * 65535.0)

    @property
    def battery_level(self) -> int:
        fraction = (self.battery_voltage - SHUTDOWN_BATTERY_V) / (4.1 - SHUTDOWN_BATTERY_V)
        return int(round(100 * min(max(fraction, 0.0), 1.0)))

    @property
    def power_state(self) -> int:
        voltage = self.battery_voltage
        if voltage < SHUTDOWN_BATTERY_V:
            return 4
        return 3 if voltage < LOW_BATTERY_V else 0

    @property
    def supervisor_bits(self) -> int:
        return self.supervisor.bitfield(self.high_level.active, self.high_level.trajectory_finished)

    @property
    def rssi(self) -> int:
        return 35

    @property
    def is_connected(self) -> int:
        return int(bool(self.sessions))

    @property
    def last_ext_position(self) -> np.ndarray:
        return self._ext_position

    @property
    def last_ext_quaternion(self) -> np.ndarray:
        return self._ext_quaternion

    # boot and reactions -------------------------------------------------------------------
    def _boot(self, now: float) -> None:
        self.power = platform.Power.ON
        self.boot_time = now
        self.params.load_defaults()
        for deck in self.decks:
            self.params.set(self.params.toc.ident(f"deck.{deck}"), 1)
        self._preflight_timeout_s = self.params.get("supervisor.prefltTimeout") / 1000.0
        self._landing_timeout_s = self.params.get("supervisor.landedTimeout") / 1000.0
        self._set_state_bounds()
        for session in self.sessions.values():
            session.log.reset()
        self.sessions.clear()
        self.memory.reset()
        self.commander.reset()
        self.high_level.reset()
        self.supervisor.reset()
        self._ext_position = np.zeros(3)
        self._ext_quaternion = np.array([0.0, 0.0, 0.0, 1.0])
        self.estimator.reset(self.index, self._initial_position())

    def _set_state_bounds(self) -> None:
        self.estimator.max_position[self.index] = self.params.get("kalman.maxPos")
        self.estimator.max_velocity[self.index] = self.params.get("kalman.maxVel")

    def _initial_position(self) -> np.ndarray:
        return np.array([self.params.get(f"kalman.initial{axis}") for axis in "XYZ"])

    def _param_changed(self, ident: int, value: float) -> None:
        name = self.params.toc.entries[ident].full_name
        if name == "supervisor.prefltTimeout":
            self._preflight_timeout_s = value / 1000.0
        elif name == "supervisor.landedTimeout":
            self._landing_timeout_s = value / 1000.0
        elif name in ("kalman.maxPos", "kalman.maxVel"):
            self._set_state_bounds()
        elif name == "kalman.resetEstimation" and value:
            self.estimator.reset(self.index, self._initial_position(), rng_bias=False)
        elif name == "stabilizer.stop" and value:
            self.supervisor.lock("stabilizer.stop")

    def _firmware_sets_param(self, ident: int, value: float) -> None:
        self.params.set(ident, value)
        update = self.param_service.value_updated(ident)
        for address in list(self.sessions):
            self._send(update, address)

    # datagrams in -----------------------------------------------------------------------
    def on_readable(self, now: float) -> None:
        stamped = self.radio is not None  # the shared radio queues by arrival: the kernel's receive time
        for _ in range(READS_PER_TURN):
            try:
                if stamped:
                    data, address, arrived = receive_stamped(self.sock, now)
                else:
                    (data, address), arrived = self.sock.recvfrom(2048), now
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # e.g. ECONNREFUSED left by an earlier send to a closed client port
                self.stats.send_errors += 1
                logger.debug("%s: recvfrom: %s", self.name, exc)
                continue
            self._receive(data, address, arrived)

    def _receive(self, data: bytes, address: tuple[str, int], now: float) -> None:
        self.stats.rx += 1
        faults = self._faults
        if faults.outage:
            self.stats.dropped += 1
            return
        if not data or len(data) > MAX_DATAGRAM:
            self._bad("garbled", f"datagram of {len(data)} bytes from {address}")
            return
        if faults.uplink_loss and len(data) > 1 and is_fire_and_forget(data[0] >> 4, data[0] & 3, data[1:]):
            if self._rng.random() < faults.uplink_loss:
                self.stats.dropped += 1
                return
        if faults.uplink_latency_ms or faults.uplink_jitter_ms or len(self._uplink):
            self._uplink.push((data, address), now, faults.uplink_latency_ms, faults.uplink_jitter_ms)
        else:
            self._over_the_air(data, address, now)

    def _dispatch(self, data: bytes, address: tuple[str, int], now: float) -> None:
        if self.power is platform.Power.ALL_OFF:
            self.stats.unpowered += 1
            return
        if platform.is_nrf_command(data):
            self._nrf_command(data, address, now)
            return
        if self.power is not platform.Power.ON:
            # The nRF51 still acknowledges on a radio, but no firmware runs to answer: over UDP, silence.
            self.stats.unpowered += 1
            return
        if is_null_header(data[0]):
            if len(data) == 1:
                self.stats.probes += 1
                self._send_raw(link.PROBE_REPLY, address)
            return  # F drops null packets
        session = self.sessions.get(address)
        if session is None:
            session = Session(address, LogSession(self.log_service.toc), now)
            self.sessions[address] = session
        session.last_rx = now
        pk = Packet.decode(data)
        self.stats.counts[(pk.port, pk.channel)] += 1
        try:
            handled = self._handle(pk, session, now)
        except OutOfRange as exc:
            self._bad("out_of_range", str(exc))
            if exc.reply is not None:
                self._send(Packet(pk.port, pk.channel, exc.reply), session.address)
            return
        except (struct.error, IndexError, ValueError) as exc:
            self._bad("garbled", f"malformed port {pk.port} channel {pk.channel} payload {pk.payload.hex()}: {exc}")
            return
        if handled is False:
            self._bad("unknown_channel", f"port {pk.port} channel {pk.channel}")

    def _handle(self, pk: Packet, session: Session, now: float) -> bool | None:
        """Dispatch by port; returns False for a channel this firmware does not serve."""
        handler = self._port_handlers.get(pk.port)
        if handler is None:
            self._bad("unknown_port", f"port {pk.port} channel {pk.channel}")
            return None
        if not pk.payload and pk.port != Port.LINK:
            self._bad("garbled", f"empty payload on port {pk.port} channel {pk.channel}")
            return None
        reply = handler(pk.channel, pk.payload, session, now)
        if reply is False:
            return False
        if reply is not None:
            self._send(Packet(pk.port, pk.channel, reply), session.address)
        return None

    def _port_table(self) -> dict:
        """Port -> handler(channel, payload, session, now) -> reply payload, None, or False (no such channel)."""
        return {
            Port.LINK: lambda ch, payload, session, now: link.handle(ch, payload),
            Port.PLATFORM: self._on_platform,
            Port.LOG: self._on_log,
            Port.PARAM: lambda ch, payload, session, now: self.param_service.handle(Packet(Port.PARAM, ch, payload)),
            Port.MEM: lambda ch, payload, session, now: self.memory.handle(ch, payload),
            Port.COMMANDER: lambda ch, payload, session, now: self._legacy_setpoint(payload, now),
            Port.GENERIC_SETPOINT: lambda ch, payload, session, now: self._generic_setpoint(ch, payload, now),
            Port.HIGH_LEVEL: lambda ch, payload, session, now: self._high_level(payload, now),
            Port.LOCALIZATION: lambda ch, payload, session, now: self._localization(ch, payload, now),
            Port.SUPERVISOR: self._on_supervisor,
            Port.CONSOLE: lambda ch, payload, session, now: None,  # console is downlink only
        }

    def _on_platform(self, ch: int, payload: bytes, session: Session, now: float) -> bytes | None | bool:
        if ch == platform.VERSION_CHANNEL:
            return platform.version_reply(payload, self.protocol_version)
        if ch == platform.COMMAND_CHANNEL:
            return self._platform_command(payload, now)
        if ch == platform.APP_CHANNEL:
            return payload  # no app runs on the virtual firmware; echo like the app-channel example
        return False

    def _on_log(self, ch: int, payload: bytes, session: Session, now: float) -> bytes | None | bool:
        if ch == LOG_TOC:
            return self.log_service.toc_request(payload)
        if ch == LOG_CONTROL:
            return session.log.control(payload, now)
        return False

    def _on_supervisor(self, ch: int, payload: bytes, session: Session, now: float) -> bytes | None:
        reply = self.supervisor.handle(ch, payload, now, self.high_level.active, self.high_level.trajectory_finished)
        if self.supervisor.locked:
            self.commander.disable()
        return reply

    def _platform_command(self, payload: bytes, now: float) -> bytes | None:
        """Legacy p13/c0 (protocol < 12 arming and recovery), continuous wave, user notification."""
        cmd = payload[0]
        if cmd == platform.PLATFORM_ARM and len(payload) >= 2:
            ok = self.supervisor.request_arming(bool(payload[1]), now)
            return bytes((cmd, ok, self.supervisor.armed))
        if cmd == platform.PLATFORM_CRASH_RECOVERY:
            ok = self.supervisor.request_crash_recovery()
            return bytes((cmd, ok, not self.supervisor.crashed))
        if cmd == platform.PLATFORM_USER_NOTIFICATION:
            return payload
        return None

    def _nrf_command(self, data: bytes, address: tuple[str, int], now: float) -> None:
        """The nRF51's power and reset commands (docs/lab-path.md §1): acknowledged, then acted on."""
        self.stats.nrf_commands += 1
        cmd = data[2]
        if cmd == platform.NRF_RESET_INIT:
            self._reset_armed = True
            self._send_raw(
                bytes((platform.NRF_HEADER, platform.NRF_MARKER, cmd)) + platform.device_address(self.index), address
            )
            return
        if cmd == platform.NRF_GET_VBAT:
            self._send_raw(
                bytes((platform.NRF_HEADER, platform.NRF_MARKER, cmd)) + struct.pack("<f", self.battery_voltage),
                address,
            )
            return
        self._send_raw(platform.BARE_ACK, address)
        if cmd == platform.NRF_ALL_OFF:
            self._power_down(platform.Power.ALL_OFF)
        elif cmd == platform.NRF_SYS_OFF:
            self._power_down(platform.Power.SYSTEM_OFF)
        elif cmd == platform.NRF_SYS_ON:
            if self.power is not platform.Power.ON:
                self._boot(now)
        elif cmd == platform.NRF_RESET and self._reset_armed and len(data) == 4:
            self._reset_armed = False
            if data[3]:
                self._boot(now)
            else:
                self._power_down(platform.Power.BOOTLOADER)

    def _power_down(self, power: platform.Power) -> None:
        """The STM32 stops: its log blocks, planner and setpoints are gone, the motors stop."""
        if self.power is platform.Power.ON:
            logger.info("%s: %s", self.name, power.value)
        self.power = power
        for session in self.sessions.values():
            session.log.reset()
        self.sessions.clear()
        self.commander.reset()
        self.high_level.reset()
        self.supervisor.reset()

    def _legacy_setpoint(self, payload: bytes, now: float) -> None:
        setpoint = decode_legacy(payload)
        if setpoint is None:
            raise ValueError("legacy setpoint shorter than 14 bytes")
        if self.commander.offer_legacy(setpoint, now):
            self.high_level.stop()

    def _generic_setpoint(self, channel: int, payload: bytes, now: float) -> None:
        if channel == 1:  # meta
            if payload[0] == META_NOTIFY_SETPOINT_STOP:
                self.commander.relax()
            return
        setpoint = decode_generic(payload)
        if setpoint is None:
            raise ValueError(f"generic setpoint type {payload[0]} unknown or short")
        if self.commander.offer(setpoint, PRIORITY_CRTP, now):
            self.high_level.stop()

    def _high_level(self, payload: bytes, now: float) -> bytes:
        blocked = not self.supervisor.can_fly
        est_yaw = math.radians(self.est_yaw_deg)
        ret, mask = self.high_level.handle(
            payload,
            int(self.params.get("hlCommander.groupmask")),
            self.est_position.copy(),
            est_yaw,
            now,
            bytes(self.memory.trajectory),
            blocked,
        )
        if mask is not None:
            self.params.set(self.params.toc.ident("hlCommander.groupmask"), mask)
        head = (payload + bytes(3))[:3]
        return head + bytes((ret,))

    def _localization(self, channel: int, payload: bytes, now: float) -> None:
        entries = localization.packed_entries(channel, payload)
        if entries is not None:
            self._own_entries(entries, now)
        else:
            self._apply_localization(localization.decode(channel, payload), now)

    def _own_entries(self, entries: dict[int, tuple[localization.ExternalPosition, ...]], now: float) -> None:
        """A packed packet: the entries with this Crazyflie's id, in order; the others are its neighbours'."""
        for pose in entries.get(self.radio_id, ()):
            self._apply_localization(pose, now)

    def _apply_localization(self, message, now: float) -> None:
        if isinstance(message, localization.LegacyEmergency):
            if message.watchdog:
                self.supervisor.feed_emergency_watchdog(now)
            else:
                self.supervisor.lock("emergency stop (legacy)")
                self.commander.disable()
        elif isinstance(message, localization.ExternalPosition):
            self._ext_position = np.array(message.position)
            self.estimator.measure_position(self.index, self._ext_position, self.params.get("locSrv.extPosStdDev"))
            if message.quaternion is not None:
                self._ext_quaternion = np.array(message.quaternion)
                self.estimator.measure_yaw(
                    self.index, quaternion_yaw_deg(*message.quaternion), float(self.physics.yaw_deg[self.index])
                )

    def _bad(self, kind: str, detail: str) -> None:
        setattr(self.stats, kind, getattr(self.stats, kind) + 1)
        # The first of each kind at warning level, the rest at debug, so a flood cannot flood the log.
        level = logging.DEBUG if kind in self._warned else logging.WARNING
        self._warned.add(kind)
        logger.log(level, "%s: %s: %s", self.name, kind, detail)

    # datagrams out ----------------------------------------------------------------------
    def _send(self, pk: Packet, address: tuple[str, int]) -> None:
        faults = self._faults
        if faults.outage:
            self.stats.dropped += 1
            return
        if faults.downlink_loss and pk.is_fire_and_forget and self._rng.random() < faults.downlink_loss:
            self.stats.dropped += 1
            return
        data = pk.encode()
        if faults.downlink_latency_ms or faults.downlink_jitter_ms or len(self._downlink):
            self._downlink.push(
                (data, address), time.monotonic(), faults.downlink_latency_ms, faults.downlink_jitter_ms
            )
        else:
            self._transmit(data, address, time.monotonic())

    def _over_the_air(self, data: bytes, address: tuple[str, int], now: float) -> None:
        """An uplink datagram past the link faults: through the shared radio's queue when there is one."""
        if self.radio is None:
            self._dispatch(data, address, now)
        else:
            self.radio.uplink(self, data, address, now)

    def _transmit(self, data: bytes, address: tuple[str, int], now: float) -> None:
        """A downlink packet past the link faults: waits for an acknowledgement of the shared radio to ride on."""
        if self.radio is None:
            self._send_raw(data, address)
        else:
            self.radio.downlink(self, data, address, now)

    # the radio's hooks (deploy/virtual/radio.py) ----------------------------------------------
    def receive_over_radio(self, data: bytes, address: tuple[str, int], now: float) -> None:
        self._dispatch(data, address, now)
        self.deadline = min(self.deadline, now)  # what it received may have started timers

    def transmit_over_radio(self, data: bytes, address: tuple[str, int]) -> None:
        self._send_raw(data, address)

    def on_broadcast(self, broadcast: Broadcast, now: float) -> None:
        """A broadcast of its radio: never acknowledged, no session (F radiolink.c RAW_BROADCAST puts it in the
        same CRTP queue as a unicast packet, docs/radio-model.md §11). Served: localization (every vehicle reads
        the packed entries and keeps its own; the legacy emergency stop), the setpoint ports, the high-level
        commander (its group mask decides) and the supervisor's commands. A reply the firmware queues (the
        high-level status) rides on the next acknowledgement of its link: here, to each session it has."""
        self.stats.broadcasts += 1
        if broadcast.packet is None or self.power is not platform.Power.ON:
            return
        if broadcast.entries is not None:  # packed poses, the bulk of a swarm's broadcasts: decoded once per radio
            self._own_entries(broadcast.entries, now)
            return
        pk = broadcast.packet
        if pk.port not in BROADCAST_PORTS or not pk.payload:
            self._bad("unknown_port", f"broadcast on port {pk.port} channel {pk.channel}")
            return
        try:
            reply = self._port_handlers[pk.port](pk.channel, pk.payload, None, now)
        except (struct.error, IndexError, ValueError) as exc:
            self._bad("garbled", f"malformed broadcast {pk.payload.hex()}: {exc}")
            return
        if reply is False:
            self._bad("unknown_channel", f"broadcast on port {pk.port} channel {pk.channel}")
        elif reply is not None:
            for session in self.sessions.values():
                self._send(Packet(pk.port, pk.channel, reply), session.address)
        self.deadline = min(self.deadline, now)  # a takeoff or a stop may have started timers

    def _send_raw(self, data: bytes, address: tuple[str, int]) -> None:
        if self._faults.outage:
            self.stats.dropped += 1
            return
        try:
            self.sock.sendto(data, address)
            self.stats.tx += 1
        except OSError as exc:
            self.stats.send_errors += 1
            logger.debug("%s: sendto %s: %s", self.name, address, exc)

    # the loop's hooks -----------------------------------------------------------------------
    def service(self, now: float, horizon: float | None = None) -> None:
        """Delay lines due now, log timers due by `horizon` (default now), session expiry; refresh `deadline`.

        The loop passes a horizon slightly ahead so that log timers falling due within a millisecond of
        each other are served in one turn instead of one wake-up each.
        """
        horizon = now if horizon is None else horizon
        while self._pending_calls:
            self._pending_calls.popleft()(now)
        # Delay lines release on time, never early: a latency fault is a lower bound.
        for data, address in self._uplink.pop_due(now):
            self._over_the_air(data, address, now)
        for data, address in self._downlink.pop_due(now):
            self._transmit(data, address, now)
        uptime_ms = int((now - self.boot_time) * 1000)
        deadline = math.inf
        for address, session in list(self.sessions.items()):
            if now - session.last_rx > SESSION_TIMEOUT_S:
                # F logRunBlock: not connected -> logReset(); crtpReset().
                session.log.reset()
                del self.sessions[address]
                self.stats.sessions_expired += 1
                continue
            if session.log.blocks:
                for pk in session.log.due_packets(horizon, uptime_ms):
                    self._send(pk, address)
                deadline = min(deadline, session.log.next_due())
            deadline = min(deadline, session.last_rx + SESSION_TIMEOUT_S)
        for line in (self._uplink, self._downlink):
            due = line.next_due()
            if due is not None:
                deadline = min(deadline, due)
        self.deadline = deadline

    def call_soon(self, function) -> None:
        """Run function(now) on the loop thread at its next turn (the caller wakes the loop)."""
        self._pending_calls.append(function)
        self.deadline = 0.0

    def control_step(self, now: float) -> None:
        """Before a physics step: arbitrate setpoints, run the watchdogs, write this vehicle's targets."""
        sup, arb, i = self.supervisor, self.commander, self.index
        arb.expire(now, SETPOINT_LEVEL_OUT_S)
        # The planner runs every tick; its setpoint wins only while nothing of higher priority streams. An idle
        # planner offers the null setpoint (motors off, F crtp_commander_high_level.c), taken only while the
        # high-level commander holds the priority: after a landing or a high-level stop it keeps the commander
        # watchdog fed, so a plan that ends in the air drops the vehicle rather than locking it 2 s later, while
        # an old stream (whose priority has lapsed, see SetpointArbiter.expire) still levels out, then stops
        # (docs/lab-path.md §6.2).
        if self.high_level.active or arb.priority == PRIORITY_HIGHLEVEL:
            arb.offer(self.high_level.setpoint(now), PRIORITY_HIGHLEVEL, now)
        stage = sup.commander_watchdog(arb.age(now))
        if sup.locked or sup.crashed:
            arb.disable()
            self.high_level.stop()
        setpoint = arb.setpoint
        motors_on = self.power is platform.Power.ON and sup.can_fly and not setpoint.motors_off
        level_out = stage == WatchdogStage.LEVEL_OUT
        written = self._targets_of
        # A stream's setpoint holds for many steps (10 Hz against 250 Hz): its targets stand as written, save one in the
        # body frame, which turns with the estimated yaw. Rewriting them every step had been a third of the step's cost
        # at 49 Crazyflies (BENCHMARKS.md, swarm scale).
        if (
            written is not None
            and written[0] is setpoint
            and written[1] == level_out
            and written[2] == motors_on
            and not setpoint.body_velocity
        ):
            return
        self._targets_of = (setpoint, level_out, motors_on)
        tg = self.physics.targets
        tg.motors_on[i] = motors_on
        for axis in range(3):
            value = setpoint.position[axis]
            held = value is not None and not (level_out and axis < 2)
            tg.position[i, axis] = value if held else 0.0
            tg.position_mask[i, axis] = 1.0 if held else 0.0
        velocity = np.array(setpoint.velocity)
        if setpoint.body_velocity:
            yaw = math.radians(self.est_yaw_deg)
            c, s = math.cos(yaw), math.sin(yaw)
            velocity[:2] = (c * velocity[0] - s * velocity[1], s * velocity[0] + c * velocity[1])
        if level_out:
            velocity[:2] = 0.0
        tg.velocity[i] = velocity
        tg.acceleration[i] = 0.0 if level_out else setpoint.acceleration
        tilt = setpoint.tilt_deg
        tg.tilt_mode[i] = level_out or tilt is not None
        tg.tilt_rad[i] = (0.0, 0.0) if level_out or tilt is None else (math.radians(tilt[0]), math.radians(tilt[1]))
        tg.thrust_mode[i] = setpoint.thrust is not None
        tg.thrust_fraction[i] = (setpoint.thrust or 0.0) / 65535.0
        tg.yaw_absolute[i] = setpoint.yaw_deg is not None and not level_out
        tg.yaw_deg[i] = setpoint.yaw_deg or 0.0
        tg.yaw_rate_dps[i] = 0.0 if level_out else setpoint.yaw_rate_dps

    def after_step(
        self, now: float, thrust_over_idle: bool, on_ground: bool, impact_speed: float, out_of_bounds: bool
    ) -> None:
        """After a physics step, with this vehicle's row of it (the swarm reads the arrays once for all): flying state,
        crashes, the e-stop watchdog, the estimator's state bounds."""
        if self.power is not platform.Power.ON:
            return
        was_locked = self.supervisor.locked
        self.supervisor.update(
            now,
            thrust_over_idle,
            on_ground,
            impact_speed,
            self.physics.limits.crash_speed_mps,
            self._preflight_timeout_s,
            self._landing_timeout_s,
        )
        if self.supervisor.locked and not was_locked:
            logger.warning("%s locked: %s", self.name, self.supervisor.lock_reason)
        if out_of_bounds:
            logger.warning("%s: state out of bounds, resetting", self.name)  # F's DEBUG_PRINT
            self.estimator.reset(self.index, self._initial_position(), rng_bias=False)
