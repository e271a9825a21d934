"""Residual policies: a learned correction on top of the classical controller (docs/policy.md §5).

A residual acts on one of two things the controller computes (`ResidualSpec.acts_on`):

    "action": action = clip(base(obs) + scale * residual(obs), -1, 1)          the force of one step
    "goal":   action = base.steer(goal(obs) + scale * residual(obs))           where the agent flies (§5.2)

`base` is the classical search-and-track controller tuned to the sensor's noise, `residual` the actor's
tanh output in [-1, 1]^2 and `scale` the residual range (a force, or a goal offset in workspace units).
The actor's last layer starts at zero, so an untrained residual policy acts exactly as its base. A goal-seeing
actor (docs/policy.md §5.3) also reads the base's plan of the step, which the forces then fly. `compose`
(the force sum) and `ResidualSpec.decision` (what the critic learns the value of) are the one implementation,
used by the trainer's update (on torch tensors), its experience collection and evaluation, and the exported
policy's runtime in evaluation and flight (`ResidualActions`, on numpy arrays); the shield (policy/shield.py)
acts on the resulting force.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
from cfswarm.policy.baselines import ClassicalSearchTrackPolicy, GoalPlan
from cfswarm.policy.observation import Observation
from cfswarm.policy.physics import PhysicsParams

BASE_CONTROLLERS = ("classical",)
RESIDUAL_TARGETS = ("action", "goal")  # what the residual changes: the controller's force, or its goal

Actions = TypeVar("Actions")  # numpy arrays or torch tensors: both have + and .clip(low, high)


def compose(base: Actions, residual: Actions, scale: float) -> Actions:
    """base + scale * residual, clipped to the action box [-1, 1] per component."""
    result: Actions = (base + scale * residual).clip(-1.0, 1.0)  # type: ignore[operator, attr-defined]
    return result


@dataclass(frozen=True)
class ResidualSpec:
    """What the exported sidecar's `base` table says (docs/policy.md §5): the controller, what the residual acts
    on and its range. A table without `acts_on` (format 3) is a force residual."""

    controller: str
    scale: float
    acts_on: str = "action"

    def __post_init__(self) -> None:
        if self.controller not in BASE_CONTROLLERS:
            raise ValueError(f"base controller {self.controller!r} is not one of {BASE_CONTROLLERS}")
        if isinstance(self.scale, bool) or not isinstance(self.scale, (int, float)) or not 0 < self.scale <= 2:
            raise ValueError(f"residual scale {self.scale!r} must be a number in (0, 2]")
        if self.acts_on not in RESIDUAL_TARGETS:
            raise ValueError(f"residual acts_on {self.acts_on!r} is not one of {RESIDUAL_TARGETS}")

    def to_dict(self) -> dict[str, Any]:
        meaning = {
            "action": f"action = clip({self.controller}(obs) + scale * model(obs), -1, 1)",
            "goal": f"action = {self.controller}.steer(goal(obs) + scale * model(obs)), scale in workspace units",
        }
        return {
            "controller": self.controller,
            "scale": self.scale,
            "acts_on": self.acts_on,
            "meaning": meaning[self.acts_on],
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ResidualSpec:
        # any values: __post_init__ checks them (a sidecar is untrusted input); format 3 had no acts_on
        values: dict[str, Any] = {key: data.get(key) for key in ("controller", "scale")}
        return cls(**values, acts_on=data.get("acts_on", "action"))

    @classmethod
    def of_training(cls, trainer: dict[str, Any]) -> ResidualSpec | None:
        """From a checkpoint's trainer settings (TrainConfig as a dict; read without importing the trainer)."""
        scale = trainer.get("residual_scale", 0.0)
        return cls(trainer["demonstrator"], scale, trainer.get("residual_on", "action")) if scale else None

    def decision(self, label: Actions, output: Actions) -> Actions:
        """What the critic learns the value of, from the controller's label and the actor's output: the total
        force (action residual; `label` is the controller's force), or the goal offset in [-1, 1]^2 itself (goal
        residual; the controller's steering towards the moved goal is then part of the environment)."""
        return compose(label, output, self.scale) if self.acts_on == "action" else output

    def base_policy(self, sigma_n: float, physics: PhysicsParams) -> ClassicalSearchTrackPolicy:
        """The base controller, its matched filter tuned to a sensor of noise `sigma_n`."""
        return ClassicalSearchTrackPolicy.for_environment(sigma_n, physics)


class ResidualActions:
    """A residual on a base controller's force or goal, on one observation (the runtime's and the trainer's). The
    base plans once a step (`plan`): a goal-seeing actor reads that plan (GoalPlan.features) and the forces fly it."""

    def __init__(self, spec: ResidualSpec, sigma_n: float, physics: PhysicsParams):
        self.spec = spec
        self.base = spec.base_policy(sigma_n, physics)

    def plan(self, observation: Observation) -> GoalPlan:
        return self.base.plan(observation)

    def __call__(self, observation: Observation, residual: np.ndarray, plan: GoalPlan) -> np.ndarray:
        """The forces of the policy whose actor output is `residual` (..., N, 2) in [-1, 1], on the base's plan."""
        if self.spec.acts_on == "goal":
            return self.forces(observation, residual, plan)
        result: np.ndarray = compose(self.base.fly(observation, plan), residual, self.spec.scale)
        return result

    def forces(self, observation: Observation, decision: np.ndarray, plan: GoalPlan) -> np.ndarray:
        """The forces that carry out a decision (`ResidualSpec.decision`): an action residual's decision is the
        force itself; a goal residual's is the goal offset in units of `scale`, flown by the base's steering."""
        if self.spec.acts_on == "action":
            return decision
        return self.base.fly(observation, plan, goal_offset=self.spec.scale * decision)
