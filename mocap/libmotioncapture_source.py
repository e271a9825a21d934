"""A mocap source backed by libmotioncapture (`motioncapture` on PyPI): Vicon, OptiTrack, Qualisys, VRPN.

libmotioncapture's `connect` blocks with no timeout while holding the GIL, `waitForNextFrame` blocks
with no timeout, its C++ code prints to stdout, and its NatNet parser trusts every length it reads
(docs/ecosystem.md §1.2). So the client runs in a worker *process*: a hang there is ended by killing it, a
crash there is a `CLIENT_DIED` event and a reconnect, and this process never waits longer than asked.

The worker stamps each frame with time.monotonic_ns() the moment `waitForNextFrame` returns. On Linux
CLOCK_MONOTONIC is one system-wide clock, so that stamp is the host's receipt time in this process too.

A thread of this process reads the worker's pipe as messages arrive (`_PipeReader`): each frame goes at once to
the listener given to `listen` (the flight's pose forwarder: poses leave at the mocap's pace, whatever the tick
is doing, docs/radio-model.md §10), and every message waits for the caller's next `poll`/`wait`, which runs the
state machine and the watchdog on the caller's thread as before.
"""

from __future__ import annotations

import collections
import enum
import ipaddress
import logging
import multiprocessing as mp
import os
import resource
import signal
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from types import MappingProxyType

from cfswarm.mocap.frame import BodyPose, MocapFrame
from cfswarm.mocap.source import BodyCheck, EventKind, MocapError, MocapEvent
from cfswarm.worker_process import die_with_parent, ignore_stop_signals

logger = logging.getLogger(__name__)

# What `listen` takes: called on the pipe reader's thread with each frame as delivered (tracked bodies only).
FrameListener = Callable[[MocapFrame], None]

# The configuration keys each compiled-in backend reads (libmotioncapture src/motioncapture.cpp);
# `hostname` comes from MocapConfig.host. Vicon's point-cloud key really is spelled "pointclout".
CLIENT_OPTIONS: Mapping[str, frozenset[str]] = MappingProxyType(
    {
        "optitrack": frozenset({"interface_ip", "port_command"}),
        "vicon": frozenset({"enable_objects", "enable_pointclout"}),
        "qualisys": frozenset({"port", "enable_objects", "enable_pointcloud"}),
        "vrpn": frozenset(),
        "mock": frozenset({"rigid_bodies", "pointcloud", "frequency"}),
    }
)
CLIENT_MEMORY_LIMIT_BYTES = 2 << 30
# Spawning the worker and importing motioncapture; not part of the mocap's connect timeout.
WORKER_START_TIMEOUT_S = 30.0
# Backends libmotioncapture has but the PyPI wheel was built without.
NOT_IN_WHEEL = frozenset({"nokov", "fzmotion", "motionanalysis", "optitrack_closed_source"})


@dataclass(frozen=True)
class MocapConfig:
    """Which mocap, where, and how long to wait before calling it lost."""

    type: str
    host: str = "127.0.0.1"
    options: dict[str, str] = field(default_factory=dict)
    bodies: tuple[str, ...] = ()  # the bodies the swarm expects; empty means "do not check"
    connect_timeout_s: float = 5.0
    no_frames_after_ms: float = 100.0
    reconnect_after_s: float = 1.0
    missing_body_grace_s: float = 1.0

    def __post_init__(self) -> None:
        if self.type in NOT_IN_WHEEL:
            raise MocapError(
                f"mocap type {self.type!r} is not compiled into the PyPI motioncapture wheel; build "
                f"libmotioncapture with -DLIBMOTIONCAPTURE_ENABLE_{self.type.upper()}=ON and its SDK"
            )
        if self.type not in CLIENT_OPTIONS:
            raise MocapError(f"unknown mocap type {self.type!r}; use one of {sorted(CLIENT_OPTIONS)}")
        unknown = set(self.options) - CLIENT_OPTIONS[self.type]
        if unknown:
            raise MocapError(
                f"mocap type {self.type!r} has no option(s) {sorted(unknown)}; "
                f"it reads {sorted(CLIENT_OPTIONS[self.type]) or 'none'}"
            )
        if self.type == "optitrack":
            try:
                ipaddress.ip_address(self.host)
            except ValueError:
                raise MocapError(
                    f"optitrack host {self.host!r} must be an IP address such as 127.0.0.1 "
                    f"(libmotioncapture does not resolve names)"
                ) from None
        for key, value in self.options.items():
            if not isinstance(value, str):
                raise MocapError(f"mocap option {key}={value!r} must be a string (libmotioncapture reads strings)")
        if self.connect_timeout_s <= 0 or self.no_frames_after_ms <= 0:
            raise MocapError("connect_timeout_s and no_frames_after_ms must be positive")

    def client_config(self) -> dict[str, str]:
        return {"hostname": self.host, **self.options}

    @property
    def address(self) -> str:
        port = self.options.get("port_command") or self.options.get("port")
        return f"{self.type} at {self.host}" + (f":{port}" if port else "")


def _client_main(kind: str, client_config: dict[str, str], conn: Connection, parent_pid: int) -> None:
    """The worker process: connect, then forward every frame with its receipt time."""
    die_with_parent(parent_pid)
    ignore_stop_signals()
    # A garbled count in a datagram sends the C++ parser allocating without bound; fail fast instead.
    resource.setrlimit(resource.RLIMIT_AS, (CLIENT_MEMORY_LIMIT_BYTES, CLIENT_MEMORY_LIMIT_BYTES))
    # libmotioncapture writes progress to the C++ stdout; keep it off the parent's stdout.
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    import motioncapture

    conn.send(("connecting", time.monotonic_ns()))  # the connect timeout starts now, not at spawn
    try:
        client = motioncapture.connect(kind, client_config)
    except RuntimeError as error:
        conn.send(("failed", str(error)))
        return
    conn.send(("connected", time.monotonic_ns()))
    frame_number = 0
    while True:
        client.waitForNextFrame()
        t_ns = time.monotonic_ns()
        frame_number += 1
        bodies = []
        for name, body in client.rigidBodies.items():
            q = body.rotation
            bodies.append((name, tuple(body.position.tolist()), (q.x, q.y, q.z, q.w)))
        conn.send(("frame", t_ns, frame_number, bodies))


class _PipeReader:
    """Reads one client worker's pipe on a thread of its own until its end of file: a frame goes to the source's
    listener the moment it arrives; every message (a frame's as its reported bodies) then waits in `messages`,
    ending with ("ended",), for the caller's thread."""

    def __init__(self, conn: Connection, tap: Callable[[int, int, dict[str, BodyPose]], None], name: str):
        self.conn = conn
        self.messages: collections.deque[tuple] = collections.deque()
        self.arrived = threading.Condition()
        self._tap = tap
        self.thread = threading.Thread(target=self._run, name=f"{name}-reader", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while True:
            try:
                message = self.conn.recv()
            except (EOFError, OSError):  # the worker ended (or was killed): the caller restarts it
                message = ("ended",)
            if message[0] == "frame":
                _, t_ns, frame_number, reported = message
                bodies = {name: BodyPose(position, quaternion, True) for name, position, quaternion in reported}
                self._tap(t_ns, frame_number, bodies)
                message = ("frame", t_ns, frame_number, bodies)
            with self.arrived:
                self.messages.append(message)
                self.arrived.notify()
            if message[0] == "ended":
                return

    def wait(self, timeout_s: float) -> None:
        with self.arrived:
            if not self.messages:
                self.arrived.wait(timeout_s)


class ClientState(enum.Enum):
    IDLE = "idle"
    STARTING = "starting"  # worker process spawned, importing
    CONNECTING = "connecting"
    STREAMING = "streaming"
    WAITING_TO_RECONNECT = "waiting_to_reconnect"
    CLOSED = "closed"


class LibMotionCaptureSource:
    """A `MocapSource` running a libmotioncapture client in a watched worker process.

    libmotioncapture reports only tracked bodies; a configured body absent from a frame appears in
    the `MocapFrame` as untracked (at its last reported position), so that every frame names every
    configured body. The watchdog runs whenever `poll()`/`wait()` is called.
    """

    def __init__(self, config: MocapConfig):
        self.config = config
        self.state = ClientState.IDLE
        self.body_check = BodyCheck(config.bodies, config.missing_body_grace_s)
        self._configured = frozenset(config.bodies)
        self.skipped_frames = 0  # frames overtaken by a newer one before the caller polled
        self.connects = 0
        self._process: mp.process.BaseProcess | None = None
        self._conn: Connection | None = None
        self._reader: _PipeReader | None = None
        self._listener: FrameListener | None = None
        self._listener_lock = threading.Lock()  # held while the listener runs: `listen` waits for it
        self.listener_errors = 0
        self._since_ns = 0  # when the current state began
        self._last_frame_ns: int | None = None
        self._silent = False
        self._pending: MocapFrame | None = None
        self._last_positions: dict[str, tuple[float, float, float]] = {}
        self._events: collections.deque[MocapEvent] = collections.deque()
        self._failure: str | None = None

    @property
    def worker_pid(self) -> int | None:
        """The client worker's process id while one runs (what a fault campaign kills to test the watcher)."""
        process = self._process  # read once: the loop thread may replace it meanwhile
        return process.pid if process is not None and process.is_alive() else None

    # -- lifecycle -----------------------------------------------------------------------------
    def start(self) -> None:
        if self.state in (ClientState.IDLE, ClientState.WAITING_TO_RECONNECT):
            self._spawn()

    def close(self) -> None:
        self._kill()
        self.state = ClientState.CLOSED

    def listen(self, listener: FrameListener | None) -> None:
        """Hand each frame to `listener` as it arrives, on the pipe reader's thread, before any poll or wait
        returns it: the frame as the mocap delivered it, its tracked bodies only. None stops; once this returns,
        the previous listener is not running and will not be called again."""
        with self._listener_lock:
            self._listener = listener

    def _tap(self, t_ns: int, frame_number: int, bodies: dict[str, BodyPose]) -> None:
        with self._listener_lock:
            if self._listener is None:
                return
            try:
                self._listener(MocapFrame(t_ns, bodies, frame_number))
            except Exception as error:  # noqa: BLE001 - a listener's bug must not stop the frames reaching the loop
                self.listener_errors += 1
                if self.listener_errors == 1:
                    logger.warning("mocap frame listener failed: %s: %s", type(error).__name__, error)

    def __enter__(self) -> "LibMotionCaptureSource":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _spawn(self) -> None:
        context = mp.get_context("spawn")
        parent_end, child_end = context.Pipe(duplex=False)
        self._process = context.Process(
            target=_client_main,
            daemon=True,
            name=f"mocap-{self.config.type}",
            args=(self.config.type, self.config.client_config(), child_end, os.getpid()),
        )
        self._process.start()
        child_end.close()
        self._conn = parent_end
        self._reader = _PipeReader(parent_end, self._tap, self._process.name)
        self._enter(ClientState.STARTING)

    def _kill(self) -> None:
        if self._process is not None:
            if self._process.is_alive():
                self._process.kill()
            self._process.join(timeout=5)
        if self._reader is not None:
            self._reader.thread.join(timeout=5)  # the dead worker's end of file ends it: then the pipe can close
        if self._conn is not None:
            self._conn.close()
        self._process = self._conn = self._reader = None

    def _enter(self, state: ClientState) -> None:
        self.state = state
        self._since_ns = time.monotonic_ns()

    def _restart(self, kind: EventKind, message: str) -> None:
        """Back off before retrying a mocap that did not answer; respawn at once a client that broke."""
        self._kill()
        self._failure = message
        if kind in (EventKind.CONNECT_TIMEOUT, EventKind.CONNECT_FAILED):
            self._event(kind, f"{message}; retrying in {self.config.reconnect_after_s:g} s")
            self._enter(ClientState.WAITING_TO_RECONNECT)
        else:
            self._event(kind, f"{message}; reconnecting")
            self._spawn()

    # -- reading -------------------------------------------------------------------------------
    def poll(self) -> MocapFrame | None:
        return self.wait(0.0)

    def wait(self, timeout_s: float) -> MocapFrame | None:
        deadline = time.monotonic_ns() + int(timeout_s * 1e9)
        while True:
            self._receive()
            self._watch()
            if self._pending is not None:
                frame, self._pending = self._pending, None
                return frame
            now = time.monotonic_ns()
            if now >= deadline:
                return None
            step_s = min(deadline - now, self._next_watch_ns() - now) / 1e9
            if self._reader is not None:
                self._reader.wait(max(step_s, 0.0))
            else:
                time.sleep(max(step_s, 0.0))

    def events(self) -> list[MocapEvent]:
        drained = list(self._events)
        self._events.clear()
        return drained

    def wait_ready(self, timeout_s: float) -> None:
        """Preflight: connected and every configured body reported, or MocapError saying why not."""
        self.start()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            frame = self.wait(min(0.05, max(deadline - time.monotonic(), 0.0)))
            if frame is not None and not self.body_check.missing:
                return
        if self.state is not ClientState.STREAMING:
            raise MocapError(self._failure or f"could not connect to {self.config.address} within {timeout_s:g} s")
        if self._last_frame_ns is None:
            raise MocapError(
                f"connected to {self.config.address} but no frame arrived within {timeout_s:g} s; "
                f"is the mocap streaming (not paused) to this host?"
            )
        raise MocapError(
            f"configured bodies {self.body_check.missing} were never reported by "
            f"{self.config.address} (it reports {sorted(self._last_positions)}); "
            f"check the rigid-body names in the mocap software"
        )

    def _receive(self) -> None:
        while self._reader is not None and self._reader.messages:
            message = self._reader.messages.popleft()
            if message[0] == "ended":
                self._lost_worker()
                return
            if message[0] == "frame":
                self._on_frame(*message[1:])
            elif message[0] == "connecting":
                self._enter(ClientState.CONNECTING)
            elif message[0] == "connected":
                self.connects += 1
                self.body_check.reset()
                self._last_frame_ns = None
                self._silent = False
                self._enter(ClientState.STREAMING)
                self._event(EventKind.CONNECTED, f"connected to {self.config.address}")
            elif message[0] == "failed":
                self._restart(
                    EventKind.CONNECT_FAILED, f"libmotioncapture could not open {self.config.address}: {message[1]}"
                )

    def _lost_worker(self) -> None:
        code = None
        if self._process is not None:
            self._process.join(timeout=1)
            code = self._process.exitcode
        how = f"signal {signal.Signals(-code).name}" if code is not None and code < 0 else f"exit code {code}"
        self._restart(
            EventKind.CLIENT_DIED, f"the {self.config.type} client process ended ({how}), e.g. on a garbled datagram"
        )

    def _on_frame(self, t_ns: int, frame_number: int, reported: dict[str, BodyPose]) -> None:
        bodies = dict(reported)
        if "" in bodies:
            # libmotioncapture learns names only at connect; '' means it never got or lost the model.
            self._restart(
                EventKind.NAMES_LOST,
                f"{self.config.address} reported a body without a name (the client has no model definition for it)",
            )
            return
        absent = self._configured - bodies.keys()
        for name in absent:
            bodies[name] = BodyPose(self._last_positions.get(name, (0.0, 0.0, 0.0)), tracked=False)
        for name, pose in reported.items():
            self._last_positions[name] = pose.position
        frame = MocapFrame(t_ns, bodies, frame_number)
        if self._silent:
            gap_ms = (t_ns - self._last_frame_ns) / 1e6 if self._last_frame_ns else (t_ns - self._since_ns) / 1e6
            self._event(EventKind.FRAMES_RESUMED, f"frames resumed from {self.config.address} after {gap_ms:.0f} ms")
            self._silent = False
        self._last_frame_ns = t_ns
        for event in self.body_check.check(frame):
            self._events.append(event)
        if self._pending is not None:
            self.skipped_frames += 1
        self._pending = frame

    # -- watchdog ------------------------------------------------------------------------------
    def _deadline_ns(self) -> int | None:
        """When the current state times out (the worker's start, its connect, the back-off, the frame
        stream), or None when nothing is being timed."""
        if self.state is ClientState.STARTING:
            return self._since_ns + int(WORKER_START_TIMEOUT_S * 1e9)
        if self.state is ClientState.CONNECTING:
            return self._since_ns + int(self.config.connect_timeout_s * 1e9)
        if self.state is ClientState.WAITING_TO_RECONNECT:
            return self._since_ns + int(self.config.reconnect_after_s * 1e9)
        if self.state is ClientState.STREAMING and not self._silent:
            return (self._last_frame_ns or self._since_ns) + int(self.config.no_frames_after_ms * 1e6)
        return None

    def _next_watch_ns(self) -> int:
        deadline = self._deadline_ns()
        return time.monotonic_ns() + 50_000_000 if deadline is None else deadline

    def _watch(self) -> None:
        deadline = self._deadline_ns()
        now = time.monotonic_ns()
        if deadline is None or now <= deadline:
            return
        if self.state is ClientState.STARTING:
            self._restart(
                EventKind.CONNECT_TIMEOUT,
                f"the {self.config.type} client process did not start within "
                f"{WORKER_START_TIMEOUT_S:g} s; is this machine overloaded?",
            )
        elif self.state is ClientState.CONNECTING:
            self._restart(
                EventKind.CONNECT_TIMEOUT,
                f"could not connect to {self.config.address} within {self.config.connect_timeout_s:g} s"
                f"; is the mocap running and streaming to this host on that port?",
            )
        elif self.state is ClientState.WAITING_TO_RECONNECT:
            self._spawn()
        else:  # streaming, and the frames stopped
            silent_ms = (now - (self._last_frame_ns or self._since_ns)) / 1e6
            self._silent = True
            self._event(EventKind.NO_FRAMES, f"no frames from {self.config.address} for {silent_ms:.0f} ms")

    def _event(self, kind: EventKind, message: str, body: str | None = None) -> None:
        self._events.append(MocapEvent(time.monotonic_ns(), kind, message, body))
