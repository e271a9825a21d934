"""The map grid: pixel centres over the workspace [-1, 1]^2, rows <-> y and columns <-> x."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class MapGrid:
    """H x W pixel centres: x_c = -1 + (c + 0.5) * 2 / W for column c, y_r likewise for row r.

    Flattened maps are row-major: pixel g = r * W + c sits at (xs[c], ys[r]).
    """

    height: int = 64
    width: int = 64

    def __post_init__(self) -> None:
        if self.height < 1 or self.width < 1:
            raise ValueError(f"MapGrid needs a positive height and width, got {self.height} x {self.width}")

    @property
    def xs(self) -> np.ndarray:
        return -1.0 + (np.arange(self.width) + 0.5) * 2.0 / self.width

    @property
    def ys(self) -> np.ndarray:
        return -1.0 + (np.arange(self.height) + 0.5) * 2.0 / self.height

    @property
    def size(self) -> int:
        return self.height * self.width

    @property
    def points(self) -> np.ndarray:
        """All pixel centres as (H * W, 2) in (x, y), row-major."""
        x, y = np.meshgrid(self.xs, self.ys)
        return np.stack([x.ravel(), y.ravel()], axis=-1)

    def image(self, values: np.ndarray) -> np.ndarray:
        """Flattened maps (..., H * W) -> images (..., H, W)."""
        return np.reshape(values, values.shape[:-1] + (self.height, self.width))
