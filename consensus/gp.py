"""The E-dimensional GP on un-normalised sums: fusion, consensus mixing, posterior and maps.

One implementation serves the batched team (arrays with any leading batch dims, e.g. (B, N, E, E))
and the per-agent node (leading dims ()). The state of agent i is

    A^i  (E, E): mixed sums of Phi(x) Phi(x)^T,   b^i  (E,): mixed sums of Phi(x) y,

so that the network average of (A, b) is always (1/N) * (the centralised sums) (docs/algorithm.md §4.4).
With c = sigma_n^2 / N and s = sqrt(lambda):

    S = diag(s) A diag(s) + c I = L L^T              (SPD, eigenvalues >= c; float64 Cholesky)
    X = L^-1 diag(s)                                 (triangular solve on the E basis directions)
    coef = X^T X b = (A + c Lambda^-1)^-1 b          mean(x) = Phi(x)^T coef
    var(x) = resid(x) [paper mode] + c |X Phi(x)|^2  (docs/algorithm.md §4.1-4.2)

No matrix is ever inverted explicitly: S is only touched through its Cholesky factor.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from .basis import KLBasis
from .grid import MapGrid

VAR_MODES = ("paper", "model")


@dataclass(frozen=True)
class GPConfig:
    """noise_var: sigma_n^2 of the measurements; var_mode: `paper` adds the KL truncation residual
    kappa(x,x) - Phi^T Lambda Phi to the variance (eq. 13), `model` reports the E-model's own."""

    noise_var: float = 0.01
    var_mode: str = "paper"

    def __post_init__(self) -> None:
        if not (np.isfinite(self.noise_var) and self.noise_var > 0):
            raise ValueError(f"GPConfig.noise_var must be a positive finite sigma_n^2, got {self.noise_var}")
        if self.var_mode not in VAR_MODES:
            raise ValueError(f"GPConfig.var_mode must be one of {VAR_MODES}, got {self.var_mode!r}")


@dataclass
class GPSums:
    """Un-normalised GP states with leading dims `shape`: matrix (..., E, E), vector (..., E), and
    samples (...,), the number of own measurements each state has fused (not mixed)."""

    matrix: np.ndarray
    vector: np.ndarray
    samples: np.ndarray

    @classmethod
    def zeros(cls, shape: tuple[int, ...], dim: int) -> "GPSums":
        return cls(np.zeros(shape + (dim, dim)), np.zeros(shape + (dim,)), np.zeros(shape, dtype=np.int64))

    @property
    def shape(self) -> tuple[int, ...]:
        return self.samples.shape

    def clear(self, mask: np.ndarray | None = None) -> None:
        """Zero the states where mask (broadcastable to `shape`) is true, or all of them."""
        if mask is None:
            self.matrix[...] = 0.0
            self.vector[...] = 0.0
            self.samples[...] = 0
            return
        mask = np.broadcast_to(mask, self.shape)
        self.matrix[mask] = 0.0
        self.vector[mask] = 0.0
        self.samples[mask] = 0


def accumulate(sums: GPSums, features: np.ndarray, y: np.ndarray, mask: np.ndarray | None = None) -> None:
    """Fuse K measurements into each state (eq. 14 on sums): A += sum_k Phi_k Phi_k^T, b += sum_k Phi_k y_k.

    features (..., K, E), y (..., K), mask (..., K) bool (which of them to fuse), with the leading dims
    of `sums`; K = 1 for one measurement per agent and step.
    """
    features = np.asarray(features, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if mask is None:
        mask = np.ones(y.shape, dtype=bool)
    mask = np.broadcast_to(np.asarray(mask, dtype=bool), y.shape)
    weighted = features * mask[..., None]
    sums.samples += mask.sum(axis=-1)
    sums.matrix += np.swapaxes(weighted, -1, -2) @ features
    sums.vector += (np.swapaxes(weighted, -1, -2) @ y[..., None])[..., 0]


def mix(weights: np.ndarray, matrix: np.ndarray, vector: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One consensus round of the training team: out_i = sum_j W_ij state_j.

    weights (..., N_out, N_in), matrix (..., N_in, E, E), vector (..., N_in, E) -> the mixed states
    (..., N_out, E, E) and (..., N_out, E). One BLAS product for every environment: fast, but its rounding
    depends on the shapes; flight nodes merge with merge_states instead, whose bits do not.
    """
    *lead, n_in, dim, _ = matrix.shape
    flat = matrix.reshape(*lead, n_in, dim * dim)
    mixed = weights @ flat
    return mixed.reshape(mixed.shape[:-1] + (dim, dim)), weights @ vector


@functools.lru_cache(maxsize=8)
def _upper_triangle(dim: int) -> tuple[np.ndarray, np.ndarray]:
    rows, cols = np.triu_indices(dim)
    rows.flags.writeable = False
    cols.flags.writeable = False
    return rows, cols


def merge_states(
    matrix: np.ndarray,
    vector: np.ndarray,
    weights: np.ndarray,
    sources: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """One consensus round of B flight nodes: state_b <- (1 - sum_s W_bs) state_b + sum_s W_bs source_s.

    matrix (B, E, E), vector (B, E): the receivers' states; sources (matrix (S, E, E), vector (S, E)): the states
    they heard, in ascending sender order (default: the receivers' own, a whole team's round); weights (B, S):
    W_bs, 0 where b did not hear s (and on the diagonal of a whole team's round).

    A receiver's result is the same bits whatever the other receivers and whichever zero-weight sources pad its
    row, so an agent's node (B = 1, its accepted neighbours) computes what the station's batch of every agent
    computes when it replays the flight (docs/distribution.md §4). Hence no BLAS product, whose summation order
    depends on the shapes: the sums run source by source in a fixed order, elementwise. The self term gets
    + 0.0, which turns a -0.0 into +0.0 and changes nothing else; no partial sum can then be -0.0 (round to
    nearest), and adding a zero-weight source's term, +-0.0 for a finite source, leaves every bit as it was. The
    self weight adds up the same way.
    Only the upper triangle (and the vector) is mixed and mirrored back: the states are symmetric, and their
    upper triangle is what the wire and the log carry.
    """
    dim = matrix.shape[-1]
    rows, cols = _upper_triangle(dim)
    own = np.concatenate([matrix[:, rows, cols], vector], axis=-1)  # (B, E(E+1)/2 + E)
    heard = own if sources is None else np.concatenate([sources[0][:, rows, cols], sources[1]], axis=-1)
    weights = np.asarray(weights, dtype=np.float64)
    if weights.shape != (len(own), len(heard)):
        raise ValueError(f"merge weights must have shape ({len(own)}, {len(heard)}), got {weights.shape}")
    used = np.flatnonzero(np.any(weights != 0.0, axis=0))  # a source no receiver heard adds nothing to anyone
    total = np.zeros(len(own))
    for s in used:
        total += weights[:, s]
    merged = (1.0 - total)[:, None] * own + 0.0
    for s in used:
        merged += weights[:, s, None] * heard[s]
    out = np.empty(matrix.shape)
    out[:, rows, cols] = merged[:, : len(rows)]
    out[:, cols, rows] = merged[:, : len(rows)]
    return out, np.ascontiguousarray(merged[:, len(rows) :])


def _solve_lower_diagonal(lower: np.ndarray, diagonal: np.ndarray) -> np.ndarray:
    """X = L^-1 diag(d) for lower-triangular L (..., E, E) by forward substitution, vectorised over the
    leading dims (numpy has no batched triangular solve; the loop runs over the E rows, not agents)."""
    dim = lower.shape[-1]
    out = np.zeros(lower.shape)
    for k in range(dim):
        rhs = np.zeros(lower.shape[:-2] + (dim,))
        rhs[..., k] = diagonal[k]
        if k:
            rhs -= (lower[..., k : k + 1, :k] @ out[..., :k, :])[..., 0, :]
        out[..., k, :] = rhs / lower[..., k, k, None]
    return out


@dataclass(frozen=True)
class Posterior:
    """The E-model posterior of each state: coef (..., E), whitening X (..., E, E) with model
    covariance P = c X^T X, and c = sigma_n^2 / N (...,)."""

    coef: np.ndarray
    whitening: np.ndarray
    c: np.ndarray


def posterior(
    basis: KLBasis, sums_matrix: np.ndarray, sums_vector: np.ndarray, team_size: int | np.ndarray, noise_var: float
) -> Posterior:
    """Posterior from un-normalised states; team_size (scalar or leading dims) is the N in c = sigma_n^2 / N."""
    root = np.sqrt(basis.eigenvalues)
    c = noise_var / np.broadcast_to(np.asarray(team_size, dtype=np.float64), sums_matrix.shape[:-2])
    scaled = root[:, None] * sums_matrix * root[None, :] + c[..., None, None] * np.eye(basis.dim)
    lower = np.linalg.cholesky(scaled)
    whitening = _solve_lower_diagonal(lower, root)
    projected = (whitening @ sums_vector[..., None])[..., 0]
    coef = (np.swapaxes(whitening, -1, -2) @ projected[..., None])[..., 0]
    return Posterior(coef, whitening, c)


def predict_points(
    basis: KLBasis, post: Posterior, points: np.ndarray, var_mode: str = "paper"
) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std at arbitrary points (..., P, 2) (leading dims broadcast with the posterior's)."""
    features = basis.features(points)
    mean = (features @ post.coef[..., None])[..., 0]
    z = post.whitening @ np.swapaxes(features, -1, -2)
    var = post.c[..., None] * np.sum(z * z, axis=-2)
    if var_mode == "paper":
        var = var + basis.truncation_residual(points)
    return mean, np.sqrt(np.maximum(var, 0.0))


class GridProjector:
    """Evaluates posteriors on a MapGrid through the separable structure of the basis.

    Basis function e is u_{a_e}(x_c) v_{b_e}(y_r) on the grid, so
        mean = V C U^T                       with C[b_e, a_e] = coef_e,
        |X Phi|^2 = V2 T U2^T                with T[(b_e, b_f), (a_e, a_f)] = (X^T X)_ef,
    where V2[r, (b, b')] = v_b(y_r) v_b'(y_r) and U2 likewise. That costs O(H K^4) per state (K = 1-D
    functions used, 7 for E = 40) instead of O(H W E^2) for solving against every pixel.
    """

    def __init__(self, basis: KLBasis, grid: MapGrid) -> None:
        self.basis = basis
        self.grid = grid
        k = basis.used_1d
        self._k = k
        self._u = basis.features_1d(grid.xs)[:, :k]  # (W, K)
        self._v = basis.features_1d(grid.ys)[:, :k]  # (H, K)
        self._u2 = (self._u[:, :, None] * self._u[:, None, :]).reshape(grid.width, k * k)
        self._v2 = (self._v[:, :, None] * self._v[:, None, :]).reshape(grid.height, k * k)
        self._cell = basis.index_y * k + basis.index_x  # where coef_e goes in C (K, K)
        self._rows = basis.index_y[:, None] * k + basis.index_y[None, :]
        self._cols = basis.index_x[:, None] * k + basis.index_x[None, :]
        self.residual = grid.image(basis.truncation_residual(grid.points))
        for array in (self._u, self._v, self._u2, self._v2, self._cell, self._rows, self._cols, self.residual):
            array.flags.writeable = False  # shared by every team and node through grid_projector()

    def mean(self, post: Posterior) -> np.ndarray:
        """(..., E) coefficients -> (..., H, W) mean maps."""
        lead = post.coef.shape[:-1]
        cells = np.zeros(lead + (self._k * self._k,))
        cells[..., self._cell] = post.coef
        maps: np.ndarray = self._v @ cells.reshape(lead + (self._k, self._k)) @ self._u.T
        return maps

    def model_variance(self, post: Posterior) -> np.ndarray:
        """c |X Phi(x)|^2 on the grid -> (..., H, W)."""
        gram = np.swapaxes(post.whitening, -1, -2) @ post.whitening
        lead = gram.shape[:-2]
        table = np.zeros(lead + (self._k * self._k, self._k * self._k))
        table[..., self._rows, self._cols] = gram
        var: np.ndarray = self._v2 @ table @ self._u2.T
        var *= post.c[..., None, None]
        return var

    def maps(self, post: Posterior, var_mode: str = "paper") -> tuple[np.ndarray, np.ndarray]:
        """Mean and std maps (..., H, W) of every state."""
        std = self.model_variance(post)
        if var_mode == "paper":
            std += self.residual
        # in place: these arrays are the largest of a step, and fresh ones cost page faults
        np.maximum(std, 0.0, out=std)
        np.sqrt(std, out=std)
        return self.mean(post), std


@functools.lru_cache(maxsize=16)
def grid_projector(basis: KLBasis, grid: MapGrid) -> GridProjector:
    """The projector of `basis` onto `grid`, built once per process (the basis is cached too)."""
    return GridProjector(basis, grid)
