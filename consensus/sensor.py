"""The virtual signal sensor: y = phi(x) + n with n ~ N(0, sigma_n^2), one noise stream per agent."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .field import SignalField


class VirtualSensor:
    """Measures `field` for the agents `agent_ids`; agent i's noise comes from its own generator,
    seeded by (seed, agent_id), so its draws do not depend on how many other agents there are, and a
    replay with the same seed reproduces them."""

    def __init__(self, field: SignalField, agent_ids: Sequence[int], noise_std: float = 0.1, seed: int = 0) -> None:
        if not noise_std >= 0:
            raise ValueError(f"noise_std (sigma_n) must be >= 0, got {noise_std}")
        self.field = field
        self.agent_ids = tuple(int(i) for i in agent_ids)
        self.noise_std = float(noise_std)
        self._generators = [np.random.default_rng([seed, agent_id]) for agent_id in self.agent_ids]

    def measure(self, positions: np.ndarray) -> np.ndarray:
        """One measurement per agent at positions (..., N, 2) -> y (..., N)."""
        positions = np.asarray(positions, dtype=np.float64)
        if positions.shape[-2] != len(self.agent_ids):
            raise ValueError(f"positions must have shape (..., {len(self.agent_ids)}, 2), got {positions.shape}")
        clean = self.field.value(positions)
        batch = positions.shape[:-2]
        # one draw of the whole batch per agent stream: N small calls, not one per environment
        noise = np.stack([g.standard_normal(batch) for g in self._generators], axis=-1)
        return clean + self.noise_std * noise
