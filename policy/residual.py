"""Residual policies: a learned correction on top of the classical controller (docs/policy.md §5).

    action = clip(base(obs) + scale * residual(obs), -1, 1)

`base` is the classical search-and-track controller tuned to the sensor's noise, `residual` the actor's
tanh output in [-1, 1]^2 and `scale` the residual range. The actor's last layer starts at zero, so an
untrained residual policy acts exactly as its base. `compose` is the one implementation of that sum, used
by the trainer's update (on torch tensors), its experience collection and evaluation, and the exported
policy's runtime in evaluation and flight (on numpy arrays); the shield (policy/shield.py) acts on its output.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
from cfswarm.policy.baselines import ClassicalSearchTrackPolicy
from cfswarm.policy.observation import Observation
from cfswarm.policy.physics import PhysicsParams

BASE_CONTROLLERS = ("classical",)

Actions = TypeVar("Actions")  # numpy arrays or torch tensors: both have + and .clip(low, high)


def compose(base: Actions, residual: Actions, scale: float) -> Actions:
    """base + scale * residual, clipped to the action box [-1, 1] per component."""
    result: Actions = (base + scale * residual).clip(-1.0, 1.0)  # type: ignore[operator, attr-defined]
    return result


@dataclass(frozen=True)
class ResidualSpec:
    """What the exported sidecar's `base` table says (docs/policy.md §5): the controller and the range."""

    controller: str
    scale: float

    def __post_init__(self) -> None:
        if self.controller not in BASE_CONTROLLERS:
            raise ValueError(f"base controller {self.controller!r} is not one of {BASE_CONTROLLERS}")
        if isinstance(self.scale, bool) or not isinstance(self.scale, (int, float)) or not 0 < self.scale <= 2:
            raise ValueError(f"residual scale {self.scale!r} must be a number in (0, 2]")

    def to_dict(self) -> dict[str, Any]:
        return {
            "controller": self.controller,
            "scale": self.scale,
            "meaning": f"action = clip({self.controller}(obs) + scale * model(obs), -1, 1)",
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ResidualSpec:
        return cls(controller=data.get("controller"), scale=data.get("scale"))  # type: ignore[arg-type]

    @classmethod
    def of_training(cls, trainer: dict[str, Any]) -> ResidualSpec | None:
        """From a checkpoint's trainer settings (TrainConfig as a dict; read without importing the trainer)."""
        scale = trainer.get("residual_scale", 0.0)
        return cls(trainer["demonstrator"], scale) if scale else None

    def base_policy(self, sigma_n: float, physics: PhysicsParams) -> ClassicalSearchTrackPolicy:
        """The base controller, its matched filter tuned to a sensor of noise `sigma_n`."""
        return ClassicalSearchTrackPolicy.for_environment(sigma_n, physics)


class ResidualActions:
    """Adds a residual to a base controller's actions on one observation (the runtime's and the trainer's)."""

    def __init__(self, spec: ResidualSpec, sigma_n: float, physics: PhysicsParams):
        self.spec = spec
        self.base = spec.base_policy(sigma_n, physics)

    def __call__(self, observation: Observation, residual: np.ndarray) -> np.ndarray:
        result: np.ndarray = compose(self.base.act(observation), residual, self.spec.scale)
        return result
