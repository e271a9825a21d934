"""Many virtual Crazyflies in one process: one UDP socket each, one event-loop thread for all of them.

The loop waits on every socket at once (selectors), answers each datagram as it arrives, fires log
timers and delay lines on their exact deadlines, and steps the batched physics of the whole swarm at
a fixed rate in between. Datagrams are served before physics on every turn and the physics catches
up at most a few steps at a time, so connection traffic is answered even when physics lags behind.
"""

from __future__ import annotations

import ipaddress
import logging
import selectors
import socket
import threading
import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from cfswarm.deploy.virtual.crazyflie import VirtualCrazyflie, stamp_arrivals
from cfswarm.deploy.virtual.estimator import SwarmEstimator
from cfswarm.deploy.virtual.faults import FaultConfig
from cfswarm.deploy.virtual.physics import SwarmPhysics
from cfswarm.deploy.virtual.platform import PROTOCOL_VERSION
from cfswarm.deploy.radio.crazyradio import DONGLES, RadioProfile
from cfswarm.deploy.virtual.radio import VirtualRadio
from cfswarm.mocap.frame import BodyPose

logger = logging.getLogger(__name__)

# A turn runs at most this many physics steps, and no more once they took this long (the first always runs), then goes
# back to the sockets: a request waits at most a few steps however far behind physics is.
MAX_CATCH_UP_STEPS = 5
CATCH_UP_BUDGET_S = 0.002
# Behind the clock, a step integrates the time owed up to this much (5 steps at 250 Hz; the loops stay stable: the
# thrust lag is blended exactly, the velocity loop's gain x step is 0.1): a process short of CPU keeps the clock's
# pace at a coarser resolution instead of running the world in slow motion.
MAX_STEP_S = 0.02
# Physics behind the clock by more than this (a stall of the process, not a busy turn) gives the time up: the world
# resumes from now and the planners' plans jump ahead of their vehicles (counted in physics_overruns).
MAX_PHYSICS_LAG_S = 0.25
# Timers due within this much of a turn are served in that turn (epoll waits in whole milliseconds anyway).
TIMER_SLACK_S = 0.001
GRID_SPACING_M = 0.5


@dataclass
class PhysicsClock:
    """When the swarm's physics steps and by how much (docs/lab-path.md §6.2). A step falls due at `next_s`, the
    simulated time it starts from; on time it is one period long. Behind the clock by a period or more, it covers the
    time owed, up to MAX_STEP_S, and what is still owed is left for the next steps. A lag beyond MAX_PHYSICS_LAG_S is
    given up (`overruns`): the world resumes from now."""

    period_s: float
    next_s: float
    overruns: int = 0

    def due(self, now: float) -> tuple[float, float] | None:
        """The step due by `now` as (start, length), counted as taken; None when none is due."""
        if now < self.next_s:
            return None
        start, length = self.next_s, min(max(self.period_s, now - self.next_s), MAX_STEP_S)
        self.next_s += length
        return start, length

    def give_up_lag(self, now: float) -> None:
        if now - self.next_s > MAX_PHYSICS_LAG_S:
            self.overruns += 1
            self.next_s = now


def default_start_positions(count: int) -> list[tuple[float, float, float]]:
    """A grid of rows of five, half a metre apart, on the floor."""
    return [((i % 5) * GRID_SPACING_M, (i // 5) * GRID_SPACING_M, 0.0) for i in range(count)]


class VirtualSwarm:
    """`count` virtual Crazyflies on udp://host:base_port+i (base_port 0: free ports chosen by the OS)."""

    def __init__(
        self,
        count: int = 3,
        base_port: int = 19850,
        host: str = "127.0.0.1",
        body_names: Sequence[str] | None = None,
        truth_board=None,
        faults: FaultConfig | Sequence[FaultConfig] | None = None,
        start_positions: Sequence[tuple[float, float, float]] | None = None,
        physics_rate_hz: float = 250.0,
        seed: int = 0,
        require_arming: bool | Sequence[bool] = False,
        protocol_version: int = PROTOCOL_VERSION,
        radios: Sequence[str] | None = None,
        radio_profile: RadioProfile | None = None,
        radio_ids: Sequence[int] | None = None,
    ):
        """`radios`: the radio of each Crazyflie (a name such as radio://0/80/2M); those of one name share one
        VirtualRadio with `radio_profile`'s budget and a broadcast port. None: every Crazyflie on loopback of
        unlimited capacity. `radio_ids`: the last byte of each one's radio address (default: its index)."""
        if count < 1:
            raise ValueError(f"count must be at least 1, got {count}")
        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            raise ValueError(f"host {host!r} is not an IPv4 address (cflib's udp driver is AF_INET only)") from None
        self.count = count
        self.host = host
        self.base_port = base_port
        self.body_names = list(body_names) if body_names is not None else [f"cf{i + 1}" for i in range(count)]
        if len(self.body_names) != count:
            raise ValueError(f"{len(self.body_names)} body names given for {count} Crazyflies")
        if isinstance(faults, FaultConfig) or faults is None:
            faults = [faults or FaultConfig()] * count
        if len(faults) != count:
            raise ValueError(f"{len(faults)} fault configurations given for {count} Crazyflies")
        positions = list(start_positions) if start_positions is not None else default_start_positions(count)
        if len(positions) != count:
            raise ValueError(f"{len(positions)} start positions given for {count} Crazyflies")
        if truth_board is not None and not set(self.body_names) <= set(truth_board.names):
            missing = sorted(set(self.body_names) - set(truth_board.names))
            raise ValueError(f"truth board has no bodies named {missing}; create it with the swarm's body names")
        if not ipaddress.IPv4Address(host).is_loopback:
            logger.warning("virtual swarm serving on %s, not loopback: reachable from other machines", host)
        self._faults = list(faults)
        self._truth_board = truth_board
        self._physics_clock = PhysicsClock(1.0 / physics_rate_hz, next_s=0.0)
        self._seed = seed
        # one flag for all, or one per Crazyflie (a lab mixing auto-arming and arming-required firmware)
        self._require_arming = [require_arming] * count if isinstance(require_arming, bool) else list(require_arming)
        if len(self._require_arming) != count:
            raise ValueError(f"{len(self._require_arming)} require_arming flags given for {count} Crazyflies")
        self._protocol_version = protocol_version
        if radios is not None and len(radios) != count:
            raise ValueError(f"{len(radios)} radio names given for {count} Crazyflies")
        self._radio_names = list(radios) if radios is not None else None
        self._radio_profile = radio_profile or DONGLES["crazyradio-pa"]
        self._radio_ids = list(radio_ids) if radio_ids is not None else list(range(count))
        if len(self._radio_ids) != count or any(not 0 <= r <= 255 for r in self._radio_ids):
            raise ValueError(f"radio_ids must be {count} address bytes 0-255, got {self._radio_ids}")
        self.radios: list[VirtualRadio] = []
        self.physics = SwarmPhysics(np.array(positions, dtype=float))
        self.physics.set_rate(self._physics_clock.period_s)
        self.estimator = SwarmEstimator(count, np.random.default_rng(seed))
        self.crazyflies: list[VirtualCrazyflie] = []
        self.loop_errors = 0
        self._selector: selectors.BaseSelector | None = None
        self._thread: threading.Thread | None = None
        self._stopping = threading.Event()
        self._wake_r: socket.socket | None = None
        self._wake_w: socket.socket | None = None

    # lifecycle --------------------------------------------------------------------------
    def start(self) -> "VirtualSwarm":
        if self._thread is not None:
            raise RuntimeError("virtual swarm already started")
        self._selector = selectors.DefaultSelector()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._selector.register(self._wake_r, selectors.EVENT_READ, None)
        try:
            for i in range(self.count):
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                port = self.base_port + i if self.base_port else 0
                try:
                    sock.bind((self.host, port))
                except OSError as exc:
                    sock.close()
                    raise OSError(
                        exc.errno,
                        f"cannot bind udp://{self.host}:{port} for {self.body_names[i]}: "
                        f"{exc.strerror}; is another virtual swarm running? "
                        f"Choose another --base-port",
                    ) from exc
                sock.setblocking(False)
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
                cf = VirtualCrazyflie(
                    i,
                    self.body_names[i],
                    sock,
                    self.physics,
                    self.estimator,
                    self._faults[i],
                    seed=self._seed * 1000 + i,
                    protocol_version=self._protocol_version,
                    require_arming=self._require_arming[i],
                )
                cf.radio_id = self._radio_ids[i]
                self.crazyflies.append(cf)
                self._selector.register(sock, selectors.EVENT_READ, cf)
            if self._radio_names is not None:
                self._start_radios()
        except BaseException:
            self._close_sockets()
            raise
        self._thread = threading.Thread(target=self._run, name="virtual-swarm", daemon=True)
        self._thread.start()
        return self

    def _start_radios(self) -> None:
        by_name: dict[str, VirtualRadio] = {}
        for cf, name in zip(self.crazyflies, self._radio_names):
            radio = by_name.get(name)
            if radio is None:
                radio = by_name[name] = VirtualRadio(name, self._radio_profile, seed=self._seed * 1000 + len(by_name))
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                radio.sock = sock  # closed with the others even if bind fails
                self.radios.append(radio)
                sock.bind((self.host, 0))
                sock.setblocking(False)
                stamp_arrivals(sock)
                self._selector.register(sock, selectors.EVENT_READ, radio)
            radio.add(cf)
            cf.radio = radio
            stamp_arrivals(cf.sock)  # the radio queues by arrival, as the kernel saw it

    @property
    def broadcast_uris(self) -> dict[str, str]:
        """Radio name -> the udp:// address its broadcasts are sent to."""
        return {radio.name: radio.broadcast_uri for radio in self.radios}

    def radio_stats(self) -> list[dict]:
        """One snapshot per radio (safe from any thread)."""
        return [radio.snapshot() for radio in self.radios]

    def stop(self) -> None:
        if self._thread is None:
            return
        self._stopping.set()
        self._wake()
        self._thread.join(timeout=5.0)
        self._thread = None
        self._close_sockets()

    def __enter__(self) -> "VirtualSwarm":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _close_sockets(self) -> None:
        for part in (*self.crazyflies, *self.radios):
            if part.sock is not None:
                part.sock.close()
        for sock in (self._wake_r, self._wake_w):
            if sock is not None:
                sock.close()
        if self._selector is not None:
            self._selector.close()

    def _wake(self) -> None:
        try:
            self._wake_w.send(b"\0")
        except OSError:
            pass

    @property
    def uris(self) -> list[str]:
        return [cf.uri for cf in self.crazyflies]

    @property
    def physics_overruns(self) -> int:
        """Turns on which physics had fallen too far behind and skipped ahead."""
        return self._physics_clock.overruns

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def set_faults(self, faults: FaultConfig, index: int | None = None) -> None:
        """Faults for one Crazyflie, or for all when index is None."""
        for cf in self.crazyflies if index is None else [self.crazyflies[index]]:
            cf.set_faults(faults)

    # the loop -------------------------------------------------------------------------
    def _run(self) -> None:
        clock, physics = time.monotonic, self._physics_clock
        physics.next_s = clock()
        while not self._stopping.is_set():
            deadline = min(
                physics.next_s,
                min(cf.deadline for cf in self.crazyflies),
                min((radio.next_due() for radio in self.radios), default=physics.next_s),
            )
            events = self._selector.select(max(0.0, deadline - clock()))
            now = clock()
            # The radios' broadcasts first, read and delivered before the Crazyflies' own datagrams and timers: the
            # poses of a frame do not wait for the turn's unicast traffic, which their radio schedules after them
            # anyway (broadcasts go first, deploy/virtual/radio.py).
            readable = []
            for key, _ in events:
                if key.data is None:
                    self._drain_wake()
                elif isinstance(key.data, VirtualRadio):
                    self._guarded(key.data.on_readable, now)
                else:
                    readable.append(key.data)
            self._service_radios(now)
            for cf in readable:
                self._guarded(cf.on_readable, now)
                cf.deadline = now  # what it received may have started timers
            horizon = now + TIMER_SLACK_S
            for cf in self.crazyflies:
                if cf.deadline <= horizon:
                    self._guarded(cf.service, now, horizon)
            self._service_radios(now)
            # The first step due always runs, a few more while they are cheap: a busy loop (49 vehicles' datagrams
            # on a loaded machine) that skipped or dropped steps had run the world in slow motion, or not at all,
            # while the station's clock ran on (docs/lab-path.md §6.2).
            started = clock()
            for _ in range(MAX_CATCH_UP_STEPS):
                step = physics.due(now)
                if step is None:
                    break
                self._guarded(self._step, *step)
                if clock() - started >= CATCH_UP_BUDGET_S:
                    break
            physics.give_up_lag(now)

    def _service_radios(self, now: float) -> None:
        for radio in self.radios:
            if radio.next_due() <= now:
                self._guarded(radio.service, now)

    def _guarded(self, function, *args) -> None:
        """One vehicle's bug must not stop the loop that serves all of them."""
        try:
            function(*args)
        except Exception:  # noqa: BLE001 - logged, counted, and the loop goes on
            self.loop_errors += 1
            logger.exception("virtual swarm: error in %s", getattr(function, "__qualname__", function))

    def _drain_wake(self) -> None:
        try:
            while self._wake_r.recv(512):
                pass
        except (BlockingIOError, InterruptedError):
            pass

    def _step(self, t: float, dt: float) -> None:
        for cf in self.crazyflies:
            cf.control_step(t)
        est = self.estimator
        est_yaw = (self.physics.yaw_deg + est.yaw_bias_deg + 180.0) % 360.0 - 180.0
        self.physics.step(est.position, est.velocity, est_yaw, dt)
        est.predict(self.physics.acceleration, self.physics.on_ground & ~self.physics.targets.motors_on, dt)
        p = self.physics
        rows = zip(
            p.thrust_over_idle.tolist(), p.on_ground.tolist(), p.impact_speed.tolist(), est.out_of_bounds().tolist()
        )
        for cf, (thrust_over_idle, on_ground, impact_speed, out_of_bounds) in zip(self.crazyflies, rows):
            cf.after_step(t, thrust_over_idle, on_ground, impact_speed, out_of_bounds)
        if self._truth_board is not None:
            self._publish_truth()

    def _publish_truth(self) -> None:
        # Plain floats in one conversion per array: element by element, this had cost a tenth of the loop at 49.
        positions, quats = self.physics.position.tolist(), self.physics.quaternions().tolist()
        self._truth_board.write(
            {
                name: BodyPose(tuple(position), tuple(quat), True)
                for name, position, quat in zip(self.body_names, positions, quats)
            }
        )

    def wait_until(self, predicate, timeout_s: float) -> bool:
        """Poll `predicate()` until true or timeout (for tests and scripts)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate():
                return True
            time.sleep(0.01)
        return predicate()


__all__ = ["VirtualSwarm", "default_start_positions"]
