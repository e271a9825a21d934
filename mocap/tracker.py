"""Per-agent tracking state and mocap health, from the frames of any mocap source.

For each agent the tracker keeps the last *valid* pose (tracked by the mocap and physically
plausible), a velocity estimate, and how old that pose is. A pose that would need a speed no
Crazyflie reaches is an outlier (a marker swap, a reflection): it is rejected and counted. Should
the rejected poses agree with each other for `reacquire_frames` frames, the body really is there
(the earlier reference was the wrong one) and tracking restarts from it.

Health is the frame rate and the jitter of receipt times, over a sliding window.
"""

from __future__ import annotations

import collections
import math
import threading
from dataclasses import dataclass, field

import numpy as np

from cfswarm.mocap.frame import MocapFrame


@dataclass(frozen=True)
class TrackerLimits:
    max_speed_m_s: float = 5.0  # faster than any Crazyflie flies (brushless: about 4 m/s)
    position_tolerance_m: float = 0.02  # noise and marker jitter allowed on top of max speed
    stale_after_ms: float = 50.0  # no valid pose for longer: not tracked
    reacquire_frames: int = 10
    velocity_time_constant_s: float = 0.03
    quaternion_norm_tolerance: float = 0.01
    health_window: int = 200  # frames


@dataclass(frozen=True)
class AgentTrack:
    """What the safety layer and the log get for one agent at one instant."""

    agent: str
    body: str
    tracked: bool  # a valid pose younger than stale_after_ms
    position: tuple[float, float, float] | None
    quaternion: tuple[float, float, float, float] | None  # None where orientation is not trusted
    velocity: tuple[float, float, float] | None
    t_ns: int | None  # receipt time of the last valid pose
    age_ms: float | None
    rejected: int  # outliers rejected so far
    untracked_frames: int  # frames in which the mocap reported the body untracked or not at all


@dataclass(frozen=True)
class MocapHealth:
    frames: int
    rate_hz: float
    interval_ms_mean: float
    jitter_ms_std: float  # standard deviation of receipt intervals
    jitter_ms_p99: float  # 99th percentile of |interval - mean interval|
    last_frame_age_ms: float | None


Vector = tuple[float, float, float]


@dataclass
class _Body:
    # Plain tuples, not numpy: a 3-vector costs numpy more in call overhead than the arithmetic,
    # and this runs for every body of every frame.
    position: Vector | None = None
    quaternion: tuple[float, float, float, float] | None = None
    velocity: Vector | None = None
    t_ns: int | None = None
    rejected: int = 0
    untracked_frames: int = 0
    candidates: list[tuple[Vector, int]] = field(default_factory=list)  # consecutive outliers


class Tracker:
    """Feed every frame to `update`; read `track`/`tracks`/`health` at any time."""

    def __init__(self, agents: dict[str, str], limits: TrackerLimits | None = None):
        """`agents` maps agent name -> mocap body name."""
        bodies = list(agents.values())
        duplicated = sorted({b for b in bodies if bodies.count(b) > 1})
        if duplicated:
            raise ValueError(f"bodies {duplicated} are assigned to more than one agent; give each agent its own body")
        self.agents = dict(agents)
        self.limits = limits or TrackerLimits()
        self._state = {agent: _Body() for agent in agents}
        self._receipts: collections.deque[int] = collections.deque(maxlen=self.limits.health_window)
        self.frames = 0
        # The mocap thread updates while the control loop reads.
        self._lock = threading.Lock()

    def twin(self) -> "Tracker":
        """A tracker of its own with this one's rule (agents, bodies, limits), for another reader of the frames:
        the pose forwarder, which sees every frame, where the tick sees the newest at each tick."""
        return Tracker(self.agents, self.limits)

    def update(self, frame: MocapFrame) -> list[str]:
        """Take one frame; returns the agents that got a valid pose from it."""
        with self._lock:
            return self._update(frame)

    def _update(self, frame: MocapFrame) -> list[str]:
        self.frames += 1
        self._receipts.append(frame.t_ns)
        updated = []
        for agent, body_name in self.agents.items():
            state = self._state[agent]
            pose = frame.bodies.get(body_name)
            if pose is None or not pose.tracked or not math.isfinite(sum(pose.position)):
                state.untracked_frames += 1
                continue
            if self._accept(state, pose.position, frame.t_ns):
                state.quaternion = self._trusted(pose.quaternion)
                updated.append(agent)
        return updated

    def _accept(self, state: _Body, position: Vector, t_ns: int) -> bool:
        if state.position is None:
            self._adopt(state, position, t_ns, velocity=None)
            return True
        if self._plausible(state.position, state.t_ns, position, t_ns):
            dt = (t_ns - state.t_ns) / 1e9
            velocity = state.velocity
            if dt > 0:
                (x, y, z), (x0, y0, z0) = position, state.position
                raw = ((x - x0) / dt, (y - y0) / dt, (z - z0) / dt)
                if velocity is None:
                    velocity = raw
                else:
                    a = dt / (self.limits.velocity_time_constant_s + dt)
                    vx, vy, vz = velocity
                    velocity = (vx + a * (raw[0] - vx), vy + a * (raw[1] - vy), vz + a * (raw[2] - vz))
            self._adopt(state, position, t_ns, velocity)
            return True
        if state.candidates and not self._plausible(*state.candidates[-1], position, t_ns):
            state.candidates.clear()
        state.candidates.append((position, t_ns))
        if len(state.candidates) >= self.limits.reacquire_frames:
            self._adopt(state, position, t_ns, velocity=None)
            return True
        state.rejected += 1
        return False

    def _plausible(self, p0: Vector, t0_ns: int, p1: Vector, t1_ns: int) -> bool:
        dt = max(t1_ns - t0_ns, 0) / 1e9
        return math.dist(p0, p1) <= self.limits.max_speed_m_s * dt + self.limits.position_tolerance_m

    @staticmethod
    def _adopt(state: _Body, position: Vector, t_ns: int, velocity: Vector | None) -> None:
        state.position, state.t_ns, state.velocity = position, t_ns, velocity
        if state.candidates:
            state.candidates.clear()

    def _trusted(self, q: tuple[float, float, float, float]) -> tuple[float, float, float, float] | None:
        x, y, z, w = q
        norm = math.sqrt(x * x + y * y + z * z + w * w)  # NaN or inf fails the test below
        if not abs(norm - 1.0) <= self.limits.quaternion_norm_tolerance:
            return None
        return (x / norm, y / norm, z / norm, w / norm)

    def latest_pose(self, agent: str) -> tuple[tuple[float, float, float], tuple[float, float, float, float] | None]:
        """The last valid position and trusted quaternion (or None) of an agent that has one."""
        with self._lock:
            state = self._state[agent]
            return state.position, state.quaternion

    def track(self, agent: str, now_ns: int) -> AgentTrack:
        with self._lock:
            return self._track(agent, now_ns)

    def _track(self, agent: str, now_ns: int) -> AgentTrack:
        state = self._state[agent]
        age_ms = None if state.t_ns is None else (now_ns - state.t_ns) / 1e6
        return AgentTrack(
            agent=agent,
            body=self.agents[agent],
            tracked=age_ms is not None and age_ms <= self.limits.stale_after_ms,
            position=state.position,
            quaternion=state.quaternion,
            velocity=state.velocity,
            t_ns=state.t_ns,
            age_ms=age_ms,
            rejected=state.rejected,
            untracked_frames=state.untracked_frames,
        )

    def tracks(self, now_ns: int) -> dict[str, AgentTrack]:
        with self._lock:
            return {agent: self._track(agent, now_ns) for agent in self.agents}

    def health(self, now_ns: int) -> MocapHealth:
        with self._lock:
            receipts = np.array(self._receipts, dtype=np.int64)
        last_age = None if not len(receipts) else (now_ns - int(receipts[-1])) / 1e6
        if len(receipts) < 3:
            return MocapHealth(self.frames, 0.0, math.nan, math.nan, math.nan, last_age)
        intervals_ms = np.diff(receipts) / 1e6
        mean = float(intervals_ms.mean())
        return MocapHealth(
            frames=self.frames,
            rate_hz=1000.0 / mean if mean > 0 else math.inf,
            interval_ms_mean=mean,
            jitter_ms_std=float(intervals_ms.std()),
            jitter_ms_p99=float(np.percentile(np.abs(intervals_ms - mean), 99)),
            last_frame_age_ms=last_age,
        )
