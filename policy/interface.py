"""The one interface every policy (exported actor or baseline) offers to the evaluator and the ground station."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
from cfswarm.policy.observation import Observation


@runtime_checkable
class Policy(Protocol):
    """`act` maps an Observation of shape (..., N, ...) to policy-frame actions (..., N, 2) in [-1, 1].

    The action is MPE's: the force u = accel * a. `reset` is called at the start of every episode
    (or flight), so a stateful or random policy can clear its memory or reseed.
    """

    name: str

    def reset(self, seed: int | None = None) -> None: ...

    def act(self, observation: Observation) -> np.ndarray: ...
