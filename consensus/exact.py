"""Exact GP regression on all samples (the reference the E-dimensional GP is checked against)."""

from __future__ import annotations

import numpy as np
from scipy.linalg import cho_factor, cho_solve, solve_triangular

from .basis import SEKernel


class ExactGP:
    """Posterior of GP(0, kernel) given y = phi(x) + N(0, noise_var): Cholesky of K + sigma_n^2 I,
    O(n^3) to fit and O(n^2) per predicted point."""

    def __init__(self, kernel: SEKernel, noise_var: float, points: np.ndarray, y: np.ndarray) -> None:
        self.kernel = kernel
        self.points = np.asarray(points, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        if self.points.ndim != 2 or self.points.shape[1] != 2 or y.shape != (self.points.shape[0],):
            raise ValueError(f"ExactGP needs points (n, 2) and y (n,), got {self.points.shape} and {y.shape}")
        gram = kernel(self.points, self.points) + noise_var * np.eye(len(y))
        self._factor = cho_factor(gram, lower=True)
        self._weights = cho_solve(self._factor, y)

    def predict(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean and std at points (P, 2) (eq. 7)."""
        cross = self.kernel(self.points, np.asarray(points, dtype=np.float64))  # (n, P)
        mean = cross.T @ self._weights
        z = solve_triangular(self._factor[0], cross, lower=True)
        var = self.kernel.signal_var - np.sum(z * z, axis=0)
        return mean, np.sqrt(np.maximum(var, 0.0))
