"""A synthetic flight through every topic of the log, with a real flight's rates and message sizes.

It lets this package be tested and benchmarked apart from the loop: agents take off, fly towards the
targets past two obstacles, their belief maps sharpen where they have been, batteries drain, the link
jitters, and they land. Nothing here is physics or the paper's method; the loop writes the real thing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from cfswarm.deploy.radio.base import Telemetry
from cfswarm.deploy.recording import topics
from cfswarm.deploy.recording.recorder import Recorder, RecorderStats, RunInfo
from cfswarm.mocap.frame import BodyPose, MocapFrame, frame_to_dict

Record = tuple[str, int, Any]  # (topic, t_ns, message), the arguments of Recorder.write


@dataclass(frozen=True)
class SyntheticMission:
    agents: int = 3
    ticks: int = 400
    mocap_hz: float = 100.0
    policy_every: int = 10  # mocap ticks per policy step (the paper's dt = 0.1 s at 100 Hz)
    map_size: int = 32
    basis_terms: int = 40  # GP state size per agent: alpha (E) + the upper triangle of beta (E(E+1)/2)
    start_ns: int = 10_000_000_000
    seed: int = 0

    @property
    def tick_ns(self) -> int:
        return round(1e9 / self.mocap_hz)

    def agent_names(self) -> list[str]:
        return [f"cf{i + 1}" for i in range(self.agents)]


PLACEMENT = topics.MapPlacement(centre=(0.0, 0.0), half_size=2.0, altitude=0.0)
FENCE = ((-2.0, -2.0, 0.0), (2.0, 2.0, 2.0))
ALTITUDE = 1.0
OBSTACLES = (((-0.6, 0.2, 0.0), 0.25), ((0.7, -0.3, 0.0), 0.25))
D_COMM = 2.5
MAX_SPEED = 0.4


def run_info(mission: SyntheticMission) -> RunInfo:
    config = {
        "vehicles": [
            {"name": n, "uri": f"udp://127.0.0.1:{19850 + i}", "rigid_body": n}
            for i, n in enumerate(mission.agent_names())
        ],
        "workspace": {"centre": list(PLACEMENT.centre), "half_size": PLACEMENT.half_size, "altitude": ALTITUDE},
        "mission": {
            "targets": [list(p) for p in _target_anchors()],
            "obstacles": [list(c) + [r] for c, r in OBSTACLES],
            "d_comm": D_COMM,
        },
        "safety": {"geofence": [list(FENCE[0]), list(FENCE[1])], "max_speed": MAX_SPEED},
    }
    return RunInfo(
        config=config,
        seeds={"sensor": mission.seed, "targets": mission.seed + 1},
        mode="synthetic",
        started_clock_ns=mission.start_ns,
    )


def _target_anchors() -> list[tuple[float, float, float]]:
    return [(1.2, 1.1, 0.0), (-1.1, 1.3, 0.0), (1.3, -1.2, 0.0)]


class SyntheticFlight:
    """Yields each tick's records; deterministic for a given mission."""

    def __init__(self, mission: SyntheticMission) -> None:
        self.mission = mission
        self.names = mission.agent_names()
        self._rng = np.random.default_rng(mission.seed)
        n = mission.agents
        self._position = np.column_stack([np.linspace(-1.4, 1.4, n), np.full(n, -1.7), np.zeros(n)])
        self._velocity = np.zeros((n, 3))
        self._battery = 4.15 - 0.02 * np.arange(n)
        size = mission.map_size
        centres = -1 + (np.arange(size) + 0.5) * 2 / size
        self._cell_x, self._cell_y = np.meshgrid(centres, centres)  # rows along y, columns along x
        self._seen = np.zeros((size, size))
        self._action = np.zeros((n, 2))

    def _targets(self, t_s: float) -> list[tuple[float, float, float]]:
        # The first target drifts on a slow circle: the scene and the plots must follow moving targets.
        anchors = _target_anchors()
        x, y, z = anchors[0]
        anchors[0] = (x + 0.25 * math.cos(0.2 * t_s) - 0.25, y + 0.25 * math.sin(0.2 * t_s), z)
        return anchors

    def _phase_height(self, tick: int) -> float:
        ticks = self.mission.ticks
        up, down = ticks * 0.1, ticks * 0.85
        if tick < up:
            return ALTITUDE * tick / up
        if tick > down:
            return ALTITUDE * max(0.0, (ticks - tick) / (ticks - down))
        return ALTITUDE

    def records(self) -> Iterator[list[Record]]:
        for tick in range(self.mission.ticks):
            yield self.tick(tick)

    def tick(self, tick: int) -> list[Record]:
        m = self.mission
        t_ns = m.start_ns + tick * m.tick_ns
        t_s = tick * m.tick_ns / 1e9
        dt = m.tick_ns / 1e9
        targets = self._targets(t_s)
        self._fly(tick, targets, dt)
        records: list[Record] = []
        if tick == 0:
            records.append((topics.EVENTS, t_ns, topics.event_message(t_ns, topics.EventLevel.INFO, "takeoff")))
        if tick == int(m.ticks * 0.1):
            records.append((topics.EVENTS, t_ns, topics.event_message(t_ns, topics.EventLevel.INFO, "mission started")))
        if tick == int(m.ticks * 0.6):
            last = self.names[-1]
            warning = topics.event_message(t_ns, topics.EventLevel.WARNING, f"{last} battery below warning level", last)
            records.append((topics.EVENTS, t_ns, warning))
        if tick == int(m.ticks * 0.85):
            records.append((topics.EVENTS, t_ns, topics.event_message(t_ns, topics.EventLevel.INFO, "landing")))

        quaternion = (0.0, 0.0, 0.0, 1.0)
        receipt = t_ns - int(self._rng.integers(1_000_000, 4_000_000))
        bodies = {
            n: BodyPose(tuple(float(v) for v in self._position[i] + self._rng.normal(0, 5e-4, 3)), quaternion)
            for i, n in enumerate(self.names)
        }
        frame = MocapFrame(receipt, bodies, tick)
        poses = {n: (b.position, b.quaternion) for n, b in bodies.items()}
        records += [
            (topics.MOCAP_FRAME, t_ns, frame_to_dict(frame)),
            (topics.TF, t_ns, topics.transforms_message(t_ns, poses)),
            (topics.POSES, t_ns, topics.poses_message(t_ns, list(poses.values()))),
            (
                topics.TRACKER,
                t_ns,
                {
                    "t_ns": t_ns,
                    "agents": {
                        n: {
                            "valid": True,
                            "age_ms": (t_ns - receipt) / 1e6,
                            "position": list(b.position),
                            "velocity": self._velocity[i].tolist(),
                            "outliers": 0,
                        }
                        for i, (n, b) in enumerate(bodies.items())
                    },
                },
            ),
            (
                topics.SETPOINT,
                t_ns,
                {
                    "t_ns": t_ns,
                    "agents": {
                        n: {
                            "mode": "velocity",
                            "velocity": self._velocity[i].tolist(),
                            "yaw_deg": 0.0,
                            "limited_by": [],
                        }
                        for i, n in enumerate(self.names)
                    },
                },
            ),
        ]
        if tick % m.policy_every == 0:
            records += self._policy_step(tick // m.policy_every, t_ns, targets)
        return records

    def _fly(self, tick: int, targets: list[tuple[float, float, float]], dt: float) -> None:
        height = self._phase_height(tick)
        goal = np.array([t[:2] for t in targets[: self.mission.agents]])
        if len(goal) < self.mission.agents:  # more agents than targets: the rest hold position
            goal = np.vstack([goal, self._position[len(goal) :, :2]])
        mission_on = self.mission.ticks * 0.15 < tick < self.mission.ticks * 0.85
        horizontal = np.clip(goal - self._position[:, :2], -MAX_SPEED, MAX_SPEED) if mission_on else np.zeros_like(goal)
        new_velocity = np.column_stack([horizontal, (height - self._position[:, 2]) / max(dt, 1e-3) * 0.05])
        self._velocity = 0.9 * self._velocity + 0.1 * new_velocity
        self._position = self._position + self._velocity * dt
        self._battery -= dt * 0.004 * (1 + 0.3 * np.arange(self.mission.agents))

    def _policy_step(self, step: int, t_ns: int, targets: list[tuple[float, float, float]]) -> list[Record]:
        m = self.mission
        policy_xy = self._position[:, :2] / PLACEMENT.half_size
        for x, y in policy_xy:
            self._seen += np.exp(-((self._cell_x - x) ** 2 + (self._cell_y - y) ** 2) / (2 * 0.15**2))
        std = np.exp(-0.05 * self._seen)
        truth = sum(
            np.exp(-((self._cell_x - tx / 2) ** 2 + (self._cell_y - ty / 2) ** 2) / (2 * 0.1**2))
            for tx, ty, _ in targets
        )
        mean = truth * (1 - std)
        values = [
            float(truth[int((y + 1) / 2 * m.map_size) % m.map_size, int((x + 1) / 2 * m.map_size) % m.map_size])
            + float(self._rng.normal(0, 0.1))
            for x, y in policy_xy
        ]
        self._action = np.clip(self._velocity[:, :2] / MAX_SPEED, -1, 1)
        links = [
            (i, j)
            for i in range(m.agents)
            for j in range(i + 1, m.agents)
            if np.linalg.norm(self._position[i] - self._position[j]) < D_COMM
        ]
        neighbours = {
            n: [self.names[j] for i2, j in links if i2 == i] + [self.names[i2] for i2, j in links if j == i]
            for i, n in enumerate(self.names)
        }
        terms = m.basis_terms
        records: list[Record] = [
            (
                topics.SENSOR,
                t_ns,
                {
                    "t_ns": t_ns,
                    "step": step,
                    "agents": {
                        n: {"position": policy_xy[i].tolist(), "value": values[i]} for i, n in enumerate(self.names)
                    },
                },
            ),
            (
                topics.CONSENSUS_MESSAGES,
                t_ns,
                {
                    "t_ns": t_ns,
                    "step": step,
                    "messages": [
                        {"sender": s, "receiver": r, "state": {"weight": 1.0 / (1 + len(neighbours[r]))}}
                        for r in self.names
                        for s in neighbours[r]
                    ],
                },
            ),
            (
                topics.OBSERVATION_INPUTS,
                t_ns,
                {
                    "t_ns": t_ns,
                    "step": step,
                    "agents": {
                        n: {
                            "position": policy_xy[i].tolist(),
                            "velocity": (self._velocity[i, :2] / PLACEMENT.half_size).tolist(),
                            "neighbours": neighbours[n],
                        }
                        for i, n in enumerate(self.names)
                    },
                },
            ),
            (
                topics.ACTION,
                t_ns,
                {"t_ns": t_ns, "step": step, "agents": {n: self._action[i].tolist() for i, n in enumerate(self.names)}},
            ),
            (
                topics.SCRIPT_COMMANDS,
                t_ns,
                {
                    "t_ns": t_ns,
                    "step": step,
                    "agents": {  # as if a script streamed them
                        n: {"kind": "velocity", "position_m": None, "velocity_mps": self._velocity[i, :2].tolist()}
                        for i, n in enumerate(self.names)
                    },
                },
            ),
            (
                topics.GP_STATE,
                t_ns,
                {
                    "t_ns": t_ns,
                    "step": step,
                    "agents": {
                        n: {
                            "alpha": self._rng.normal(size=terms),
                            "beta": self._rng.normal(size=terms * (terms + 1) // 2),
                            "samples": step + 1,
                        }
                        for n in self.names
                    },
                },
            ),
            (
                topics.GP_LATE,
                t_ns,
                {  # as if the first agent's answer to the previous step came late (docs/distribution.md §5)
                    "t_ns": t_ns,
                    "step": max(step - 1, 0),
                    "agent": self.names[0],
                    "heard": [list(range(1, len(self.names)))],
                    "fresh": False,
                    "samples": step,
                    "matrix_upper": np.zeros(terms * (terms + 1) // 2),
                    "vector": np.zeros(terms),
                },
            ),
            (
                topics.SCENE,
                t_ns,
                topics.scene_message(
                    t_ns,
                    [(x, y, ALTITUDE) for x, y, _ in targets],
                    OBSTACLES,
                    FENCE,
                    [(tuple(self._position[i]), tuple(self._position[j])) for i, j in links],
                ),
            ),
        ]
        for i, n in enumerate(self.names):
            records.append((topics.gp_mean_topic(n), t_ns, topics.grid_message(t_ns, mean, PLACEMENT)))
            records.append((topics.gp_std_topic(n), t_ns, topics.grid_message(t_ns, std, PLACEMENT)))
            battery_v = float(self._battery[i])
            telemetry = Telemetry(
                t_ns=t_ns,
                connected=True,
                position=tuple(self._position[i].tolist()),
                battery_v=battery_v,
                battery_level=int(np.clip((battery_v - 3.0) / 1.2 * 100, 0, 100)),
                link_latency_ms=float(4.0 + abs(self._rng.normal(0, 1.5))),
            )
            records.append((topics.TELEMETRY, t_ns, topics.telemetry_message(t_ns, n, telemetry)))
        if step % 5 == 0:  # once a second, as the radio monitor samples: every agent on one virtual radio
            busy = 0.2 + 0.05 * (step % 3)
            records.append(
                (
                    topics.RADIO_STATS,
                    t_ns,
                    {
                        "t_ns": t_ns,
                        "radio": "radio://0/80/2M",
                        "dongle": "crazyradio-pa",
                        "crazyflies": m.agents,
                        "packets_per_s": 1000.0 * busy,
                        "budget_per_s": 1000.0,
                        "load": busy,
                        "broadcast_share": 0.4,
                        "uplink_per_s": 120.0 * m.agents,
                        "downlink_per_s": 30.0 * m.agents,
                        "dropped": 0,
                        "late": 0,
                        "requests_delayed": 0,
                        "delay_p50_ms": 0.0,
                        "delay_p99_ms": 1.0,
                        "queued": 0,
                    },
                )
            )
        return records


def write_synthetic_flight(
    path: str | Path, mission: SyntheticMission = SyntheticMission(), **recorder_options: Any
) -> RecorderStats:
    """Writes the whole synthetic flight through a Recorder and closes the file."""
    with Recorder(path, run_info(mission), **recorder_options) as recorder:
        for records in SyntheticFlight(mission).records():
            for topic, t_ns, message in records:
                recorder.write(topic, t_ns, message)
    return recorder.stats()
