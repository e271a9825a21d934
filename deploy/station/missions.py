"""Mission kinds beside the paper's search (docs/lab-config.md §4, §6): a hover in place, each vehicle's
waypoints, or its uploaded trajectory. Each is a Policy, so it flies through the same pipeline as the search
(sensor, consensus and belief maps are still computed and logged, the safety layer filters every command, replay
reproduces it); a trajectory is flown onboard and its policy only hovers."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from cfswarm.deploy.config import FlightConfig
from cfswarm.policy.baselines import ClassicalSearchTrackPolicy, HoverPolicy
from cfswarm.policy.interface import Policy
from cfswarm.policy.observation import Observation
from cfswarm.policy.physics import PhysicsParams

WAYPOINT_REACHED_M = 0.1  # a waypoint counts as reached this close (lab metres); the next one is then flown


class WaypointPolicy:
    """Each agent flies its waypoints (policy frame) in order and holds at its last, steering and keeping
    its distances as the classical controller does. Its state is how far each agent got, so it is reset
    per flight and a replay, calling `act` on the same observations, makes the same decisions."""

    name = "waypoints"

    def __init__(self, routes: Sequence[np.ndarray], reached: float, controller: ClassicalSearchTrackPolicy):
        self.routes = [np.asarray(route, dtype=np.float64).reshape(-1, 2) for route in routes]
        self.reached = reached
        self.controller = controller
        self.next = [0] * len(self.routes)

    def reset(self, seed: int | None = None) -> None:
        self.next = [0] * len(self.routes)

    def act(self, observation: Observation) -> np.ndarray:
        """The observed agents' actions (a distributed agent observes, and advances, its own route only)."""
        positions, rows = observation.positions, observation.row_indices
        goals = np.empty((len(rows), 2))
        for r, i in enumerate(rows):
            route = self.routes[i]
            while self.next[i] < len(route) - 1 and np.linalg.norm(positions[i] - route[self.next[i]]) < self.reached:
                self.next[i] += 1
            goals[r] = route[self.next[i]]
        return self.controller.steer(
            positions[rows][None],
            observation.velocities[None],
            goals[None],
            observation.neighbours[None],
            observation.obstacles[None],
            positions[None],
        )[0]


def mission_policy(cfg: FlightConfig, physics: PhysicsParams) -> Policy:
    """The policy that flies `cfg.mission.kind` when it is not the search (`physics`: the MPE dynamics the
    station's command mapping integrates)."""
    if cfg.mission.kind in ("hover", "trajectory"):
        # a trajectory is flown onboard (the station streams no velocity to it): its policy only hovers
        return HoverPolicy()
    if cfg.mission.kind == "waypoints":
        routes = [np.array([cfg.workspace.to_policy(p) for p in v.waypoints_m]) for v in cfg.vehicles]
        controller = ClassicalSearchTrackPolicy.for_environment(cfg.mission.sigma_n, physics)
        return WaypointPolicy(routes, WAYPOINT_REACHED_M / cfg.workspace.half_size_m, controller)
    raise ValueError(f"mission.kind {cfg.mission.kind!r} is flown by mission.policy, not here")
