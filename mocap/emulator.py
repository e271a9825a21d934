"""A NatNet 3.0 server (an emulated OptiTrack Motive) streaming the true poses of a virtual swarm.

The poses come from a `TruthBoard` that the simulator writes. The emulator must run in another process
than any libmotioncapture client: the client's `connect` holds the GIL while it waits for our answer
(docs/ecosystem.md §1.2), so `EmulatorProcess` starts it with the `spawn` method and talks to it over a pipe.

Serving rules that keep both real clients decoding (docs/ecosystem.md §1.3):
- frames go to 127.0.0.1:<DataPort>, where libmotioncapture listens;
- a client's command socket receives frames only once it sends keep-alives (the `natnet` client does),
  because libmotioncapture takes the next datagram on that socket after its model request as the
  model definition.
"""

from __future__ import annotations

import collections
import contextlib
import math
import multiprocessing as mp
import select
import socket
import threading
import time
from dataclasses import dataclass, field, replace
from multiprocessing.connection import Connection

import numpy as np
from scipy.spatial.transform import Rotation

from cfswarm.mocap import natnet
from cfswarm.mocap.frame import BodyPose
from cfswarm.worker_process import ignore_stop_signals
from cfswarm.mocap.truth import TruthBoard

MIN_RATE_HZ = 100.0
MAX_RATE_HZ = 360.0
# A frame later than this is not served at all (the machine stalled; clients see a gap).
MAX_LATE_S = 0.05
# A command socket that has not sent a keep-alive for this long stops receiving frames.
KEEPALIVE_EXPIRY_S = 2.0


@dataclass(frozen=True)
class Occlusion:
    """`body` is reported untracked from `start_s` (after streaming starts) for `duration_s`."""

    body: str
    start_s: float
    duration_s: float


@dataclass(frozen=True)
class ExtraBody:
    """A body that is in the capture volume but not in the swarm (a wand, a forgotten rigid body)."""

    name: str
    position: tuple[float, float, float]
    quaternion: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)


@dataclass(frozen=True)
class EmulatorConfig:
    """What the emulated Motive streams and how badly. Ports are per test so tests run side by side."""

    command_port: int
    data_port: int
    rate_hz: float = 100.0
    position_noise_m: float = 0.0
    orientation_noise_rad: float = 0.0
    latency_ms: float = 0.0
    drop_probability: float = 0.0
    occlusions: tuple[Occlusion, ...] = ()
    extra_bodies: tuple[ExtraBody, ...] = ()
    # true name -> the name Motive reports (a rigid body renamed in Motive)
    renames: dict[str, str] = field(default_factory=dict)
    # true name -> a second name under which the same body is reported as well
    aliases: dict[str, str] = field(default_factory=dict)
    # true name -> degrees by which the reported body frame is turned in yaw from the vehicle's own
    # (a rigid body defined in Motive with its x axis off the Crazyflie's front)
    yaw_offsets_deg: dict[str, float] = field(default_factory=dict)
    seed: int = 0

    def __post_init__(self) -> None:
        if not MIN_RATE_HZ <= self.rate_hz <= MAX_RATE_HZ:
            raise ValueError(f"rate_hz={self.rate_hz}: Motive streams {MIN_RATE_HZ:.0f} to {MAX_RATE_HZ:.0f} Hz")
        if not 0.0 <= self.drop_probability < 1.0:
            raise ValueError(f"drop_probability={self.drop_probability} must be in [0, 1)")
        for name, value in (
            ("position_noise_m", self.position_noise_m),
            ("orientation_noise_rad", self.orientation_noise_rad),
            ("latency_ms", self.latency_ms),
        ):
            if value < 0:
                raise ValueError(f"{name}={value} must not be negative")
        for port in (self.command_port, self.data_port):
            if not 0 < port < 65536:
                raise ValueError(f"port {port} is not a UDP port; give 1..65535")
        if self.command_port == self.data_port:
            raise ValueError(f"command and data port are both {self.data_port}; give two ports")

    @classmethod
    def on_free_ports(cls, **options) -> "EmulatorConfig":
        """A configuration on two fresh loopback ports, so that emulators can run side by side."""
        command_port = free_udp_port()
        data_port = free_udp_port()
        while data_port == command_port:
            data_port = free_udp_port()
        return cls(command_port=command_port, data_port=data_port, **options)


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nothing is bound to right now (the kernel picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def free_udp_port_range(count: int) -> int:
    """A base port such that base .. base + count - 1 on 127.0.0.1 are all free right now: for servers
    that take consecutive ports (a virtual swarm, a MAVLink emulator) started as separate processes."""
    for _ in range(50):
        base = free_udp_port()
        if base + count > 65536:
            continue
        with contextlib.ExitStack() as probes:
            try:
                for port in range(base, base + count):
                    probes.enter_context(socket.socket(socket.AF_INET, socket.SOCK_DGRAM)).bind(("127.0.0.1", port))
            except OSError:
                continue
            return base
    raise RuntimeError(f"no {count} consecutive free UDP ports on 127.0.0.1")


@dataclass
class _Body:
    truth_name: str | None  # None for an extra body
    reported_name: str
    body_id: int
    static_pose: BodyPose | None = None


def _served_bodies(truth_names: tuple[str, ...], config: EmulatorConfig) -> list[_Body]:
    unknown = (
        set(config.renames) | set(config.aliases) | set(config.yaw_offsets_deg) | {o.body for o in config.occlusions}
    ) - set(truth_names)
    if unknown:
        raise ValueError(f"emulator options name bodies {sorted(unknown)} that the truth board lacks {truth_names}")
    bodies = [_Body(name, config.renames.get(name, name), i + 1) for i, name in enumerate(truth_names)]
    for name, alias in config.aliases.items():
        bodies.append(_Body(name, alias, len(bodies) + 1))
    for extra in config.extra_bodies:
        bodies.append(_Body(None, extra.name, len(bodies) + 1, BodyPose(extra.position, extra.quaternion)))
    names = [b.reported_name for b in bodies]
    if len(set(names)) != len(names):
        raise ValueError(f"emulator would report duplicate body names {names}; rename or alias to new names")
    return bodies


class NatNetEmulator:
    """The server loop. Runs in the emulator process; `run()` returns when told to stop."""

    def __init__(self, config: EmulatorConfig, truth: TruthBoard, control: Connection | None = None):
        self.config = config
        self.truth = truth
        self.control = control
        self.bodies = _served_bodies(truth.names, config)
        self.rng = np.random.default_rng(config.seed)
        self.command_socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.command_socket.bind(("127.0.0.1", config.command_port))
        except OSError as error:
            self.command_socket.close()
            raise OSError(
                error.errno,
                f"cannot serve NatNet on udp://127.0.0.1:{config.command_port} (the command "
                f"port): {error.strerror}; is Motive or another mocap emulator running? Pass "
                f"another --command-port",
            ) from error
        self.data_socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.data_socket.bind(("127.0.0.1", 0))  # a first sendto would bind an unbound socket to 0.0.0.0
        self.keepalive_clients: dict[tuple[str, int], float] = {}
        self.outbox: collections.deque[tuple[float, bytes]] = collections.deque()
        self.start_s = time.monotonic()
        self.paused_until_s = 0.0
        self.live_occlusions: list[tuple[str, float, float]] = [
            (o.body, self.start_s + o.start_s, self.start_s + o.start_s + o.duration_s) for o in config.occlusions
        ]
        self.frame_number = 0
        self.frames_sent = 0
        self.running = True

    def close(self) -> None:
        self.command_socket.close()
        self.data_socket.close()

    def run(self, duration_s: float | None = None, stop: threading.Event | None = None) -> None:
        """Serve until `duration_s` has passed, `stop` is set (checked at least once a frame period), the control
        connection says stop, or it closes."""
        period = 1.0 / self.config.rate_hz
        next_frame = time.monotonic()
        end = math.inf if duration_s is None else next_frame + duration_s
        readers: list = [self.command_socket] + ([self.control] if self.control is not None else [])
        while self.running and time.monotonic() < end and not (stop is not None and stop.is_set()):
            now = time.monotonic()
            wake = min(next_frame, self.outbox[0][0]) if self.outbox else next_frame
            readable, _, _ = select.select(readers, [], [], max(0.0, wake - now))
            for reader in readable:
                if reader is self.command_socket:
                    self._serve_command()
                else:
                    try:
                        self._obey(self.control.recv())
                    except EOFError:  # whoever started us is gone: stop serving
                        self.running = False
            now = time.monotonic()
            # Cameras expose on a fixed clock: frames this process was too busy to serve on time go
            # out late (up to MAX_LATE_S), so that the stream keeps its rate on a loaded machine.
            if now - next_frame > MAX_LATE_S:
                next_frame = now
            while now >= next_frame:
                self._sample(now)
                next_frame += period
            while self.outbox and self.outbox[0][0] <= now:
                self._send_frame(self.outbox.popleft()[1])

    def _serve_command(self) -> None:
        try:
            datagram, address = self.command_socket.recvfrom(65535)
        except OSError:  # e.g. ICMP port unreachable from a client that went away
            return
        message = natnet.request_id(datagram)
        if message == natnet.MessageId.CONNECT:
            self.command_socket.sendto(natnet.server_info(self.config.data_port), address)
        elif message == natnet.MessageId.REQUEST_MODELDEF:
            descriptions = [natnet.RigidBodyDescription(b.reported_name, b.body_id) for b in self.bodies]
            self.command_socket.sendto(natnet.model_definition(descriptions), address)
        elif message == natnet.MessageId.KEEPALIVE:
            self.keepalive_clients[address] = time.monotonic()
        elif message == natnet.MessageId.DISCONNECT:
            self.keepalive_clients.pop(address, None)

    def _obey(self, command: tuple) -> None:
        """Commands from `EmulatorProcess`: what a test does to a running mocap."""
        verb, *args = command
        now = time.monotonic()
        if verb == "stop":
            self.running = False
        elif verb == "pause":
            self.paused_until_s = now + args[0]
        elif verb == "occlude":
            body, duration_s = args
            self.live_occlusions.append((body, now, now + duration_s))
        elif verb == "garble":
            for datagram in args[0]:
                self._broadcast(datagram)
        elif verb == "swap":
            # each of the two bodies goes on being reported under its name and id, with the other's pose
            first, second = (next(b for b in self.bodies if b.truth_name == name) for name in args)
            first.truth_name, second.truth_name = second.truth_name, first.truth_name
        elif verb == "stats":
            self.control.send(
                {
                    "frames_sent": self.frames_sent,
                    "frame_number": self.frame_number,
                    "keepalive_clients": len(self.keepalive_clients),
                }
            )

    def _occluded(self, name: str, now: float) -> bool:
        return any(body == name and start <= now < end for body, start, end in self.live_occlusions)

    def _sample(self, now: float) -> None:
        self.frame_number += 1
        if now < self.paused_until_s:
            return
        # Draw noise for every frame, dropped or not, so that a seed gives the same noise sequence
        # whatever the drop pattern.
        dropped = self.rng.random() < self.config.drop_probability
        try:
            truth = self.truth.read()
        except TimeoutError:
            return  # the simulator stalled mid-write: this frame is lost, as a camera frame can be
        served = []
        for body in self.bodies:
            pose = body.static_pose if body.truth_name is None else truth[body.truth_name]
            offset_deg = self.config.yaw_offsets_deg.get(body.truth_name)
            if offset_deg:
                turned = Rotation.from_quat(pose.quaternion) * Rotation.from_euler("z", offset_deg, degrees=True)
                pose = replace(pose, quaternion=tuple(float(v) for v in turned.as_quat()))
            pose = self._noisy(pose)
            if body.truth_name is not None and self._occluded(body.truth_name, now):
                pose = replace(pose, tracked=False)
            served.append((body.body_id, pose))
        if dropped:
            return
        packet = natnet.frame_of_data(self.frame_number, served, now - self.start_s, time.monotonic_ns())
        self.outbox.append((now + self.config.latency_ms / 1000.0, packet))

    def _noisy(self, pose: BodyPose) -> BodyPose:
        position = np.asarray(pose.position) + self.rng.normal(0.0, 1.0, 3) * self.config.position_noise_m
        rotvec = self.rng.normal(0.0, 1.0, 3) * self.config.orientation_noise_rad
        quaternion = pose.quaternion
        if self.config.orientation_noise_rad > 0:
            quaternion = tuple((Rotation.from_rotvec(rotvec) * Rotation.from_quat(pose.quaternion)).as_quat())
        return BodyPose(tuple(float(v) for v in position), tuple(float(v) for v in quaternion), pose.tracked)

    def _send_frame(self, packet: bytes) -> None:
        self.frames_sent += 1
        self._broadcast(packet)

    def _broadcast(self, packet: bytes) -> None:
        """To the data port, and to every command socket that keeps itself alive."""
        self.data_socket.sendto(packet, ("127.0.0.1", self.config.data_port))
        now = time.monotonic()
        for address, last_seen in list(self.keepalive_clients.items()):
            if now - last_seen > KEEPALIVE_EXPIRY_S:
                del self.keepalive_clients[address]
            else:
                self.command_socket.sendto(packet, address)


def _emulator_main(config: EmulatorConfig, truth_block: str, control: Connection) -> None:
    # Its parent stops it through the control pipe: a Ctrl-C, closed terminal or service manager (which
    # signal the whole process group) must not kill the mocap while the parent is still landing its vehicles.
    ignore_stop_signals()
    truth = TruthBoard.attach(truth_block)
    try:
        emulator = NatNetEmulator(config, truth, control)
    except Exception as error:  # noqa: BLE001 - reported to the parent, which raises it
        control.send(("error", f"{type(error).__name__}: {error}"))
        truth.close()
        return
    control.send(("ready", None))
    try:
        emulator.run()
    finally:
        emulator.close()
        truth.close()


class EmulatorProcess:
    """Starts a `NatNetEmulator` in a separate (spawned) process and controls it.

    Usage: `with EmulatorProcess(config, board) as emulator: ...`; `pause`, `occlude` and
    `send_garbage` act on the running stream. `truth` is the board, or the block name of a board
    owned by another process.
    """

    def __init__(self, config: EmulatorConfig, truth: TruthBoard | str):
        self.config = config
        self.truth_block = truth if isinstance(truth, str) else truth.block_name
        self._process: mp.process.BaseProcess | None = None
        self._control: Connection | None = None

    def start(self, timeout_s: float = 30.0) -> "EmulatorProcess":
        context = mp.get_context("spawn")
        parent_end, child_end = context.Pipe()
        self._process = context.Process(
            target=_emulator_main,
            args=(self.config, self.truth_block, child_end),
            name=f"natnet-emulator:{self.config.command_port}",
            daemon=True,
        )
        self._process.start()
        child_end.close()
        self._control = parent_end
        if not parent_end.poll(timeout_s):
            self.stop()
            raise RuntimeError(f"NatNet emulator did not start within {timeout_s} s")
        status, detail = parent_end.recv()
        if status != "ready":
            self.stop()
            raise RuntimeError(f"NatNet emulator failed to start: {detail}")
        return self

    def pause(self, duration_s: float) -> None:
        """Stop streaming frames for `duration_s` (commands are still answered): a mocap that stops."""
        self._command("pause", duration_s)

    def occlude(self, body: str, duration_s: float) -> None:
        self._command("occlude", body, duration_s)

    def swap(self, first: str, second: str) -> None:
        """From now on report true body `first`'s pose under `second`'s name and the other way round (two
        rigid bodies named the wrong way round in Motive); the same call swaps them back."""
        self._command("swap", first, second)

    def send_garbage(self, datagrams: list[bytes]) -> None:
        """Send these raw datagrams to the data port (and keep-alive clients) between frames."""
        self._command("garble", datagrams)

    def stats(self, timeout_s: float = 5.0) -> dict:
        self._command("stats")
        if not self._control.poll(timeout_s):
            raise RuntimeError("NatNet emulator did not answer; is it still running?")
        return self._control.recv()

    def _command(self, *command) -> None:
        if self._control is None:
            raise RuntimeError("NatNet emulator is not running; call start() first")
        self._control.send(command)

    @property
    def alive(self) -> bool:
        return self._process is not None and self._process.is_alive()

    def stop(self) -> None:
        if self._process is None:
            return
        if self._process.is_alive() and self._control is not None:
            try:
                self._control.send(("stop",))
            except (BrokenPipeError, OSError):
                pass
            self._process.join(timeout=5)
        if self._process.is_alive():
            self._process.kill()
            self._process.join(timeout=5)
        if self._control is not None:
            self._control.close()
        self._process = self._control = None

    def __enter__(self) -> "EmulatorProcess":
        return self.start() if self._process is None else self

    def __exit__(self, *exc) -> None:
        self.stop()
