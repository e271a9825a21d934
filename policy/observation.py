"""What a policy sees, and the one builder that makes it, in training, evaluation and flight.

An `Observation` carries everything that either kind of policy needs, for N agents with optional
leading batch dimensions (..., N, ...):
- the learned actor reads `images` (3 channels, docs/algorithm.md §5) and `velocities`;
- the classical controller reads the raw GP maps, the positions, the neighbour mask and obstacles.
All positions and maps are in the policy frame: the workspace [-half_size, half_size]^2, world axes.
Image pixel [r, c] is centred at x = -h + (c + 0.5) 2h/W, y = -h + (r + 0.5) 2h/H (row <-> y).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

ENCODING_VERSION = 1  # bump when the meaning of any channel changes; exported policies record it
GP_CHANNELS = ("gp_mean", "gp_std", "agent_centric")
GROUND_TRUTH_CHANNELS = ("signal_field", "zero", "agent_centric")  # the paper's Fig. 6 ablation
MEAN_CLIP = (-0.5, 1.5)  # peaks are ~1, up to ~2 where targets overlap
STD_CLIP = (0.0, 1.0)
SELF_VALUE, NEIGHBOUR_VALUE, OBSTACLE_VALUE = 1.0, 0.5, -1.0


@dataclass(frozen=True)
class ObservationSpec:
    """The observation contract between an environment (or the ground station) and a policy."""

    image_size: int = 32
    channels: tuple[str, ...] = GP_CHANNELS
    half_size: float = 1.0
    agent_radius: float = 0.05
    obstacle_radius: float = 0.1
    velocity_dim: int = 2
    frame: str = "world"
    encoding_version: int = ENCODING_VERSION

    def __post_init__(self) -> None:
        if self.image_size < 8:
            raise ValueError(f"image_size {self.image_size} is too small: use 32 or 64")
        if self.channels not in (GP_CHANNELS, GROUND_TRUTH_CHANNELS):
            raise ValueError(f"channels {self.channels} are neither {GP_CHANNELS} nor {GROUND_TRUTH_CHANNELS}")

    @property
    def pixel(self) -> float:
        return 2 * self.half_size / self.image_size

    def pixel_centres(self) -> np.ndarray:
        """1-D pixel-centre coordinates (shared by x over columns and y over rows)."""
        return -self.half_size + (np.arange(self.image_size) + 0.5) * self.pixel

    def to_dict(self) -> dict[str, Any]:
        return {
            "image_size": self.image_size,
            "channels": list(self.channels),
            "half_size": self.half_size,
            "agent_radius": self.agent_radius,
            "obstacle_radius": self.obstacle_radius,
            "velocity_dim": self.velocity_dim,
            "frame": self.frame,
            "encoding_version": self.encoding_version,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ObservationSpec:
        return cls(**{**data, "channels": tuple(data["channels"])})


@dataclass(frozen=True)
class Observation:
    """Observations of R agents of a team of N, leading batch dims optional. The R agents are the team's `rows`:
    all N in order by default (training, evaluation, the station); a distributed agent observes its own row only
    (docs/distribution.md §5). A row's fields are (..., R, ...); `positions` are the whole team's (..., N, 2)."""

    images: np.ndarray  # (..., R, 3, H, W) float32
    velocities: np.ndarray  # (..., R, 2)
    gp_mean: np.ndarray  # (..., R, H, W), unclipped
    gp_std: np.ndarray  # (..., R, H, W), unclipped
    positions: np.ndarray  # (..., N, 2) every agent's own position
    neighbours: np.ndarray  # (..., R, N) bool: [r, j] = row r's agent hears agent j (j != it)
    obstacles: np.ndarray  # (..., O, 2)
    spec: ObservationSpec
    rows: tuple[int, ...] | None = None  # the team indices of the R agents; None: all N in order

    @property
    def n_agents(self) -> int:
        """R, the agents observed (N unless `rows` names fewer)."""
        return int(self.velocities.shape[-2])

    @property
    def team_size(self) -> int:
        return int(self.positions.shape[-2])

    @property
    def row_indices(self) -> np.ndarray:
        """(R,) the observed agents' indices in the team."""
        return np.arange(self.team_size) if self.rows is None else np.array(self.rows, dtype=np.intp)

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return self.positions.shape[:-2]


def soft_discs(centres: np.ndarray, radius: float, spec: ObservationSpec) -> np.ndarray:
    """Anti-aliased discs: (..., K, 2) -> (..., K, H, W), value clip((r - d)/pixel + 0.5, 0, 1).

    A disc is drawn at least one pixel in radius so that a 0.05 agent still shows at 32x32.
    """
    r = max(radius, spec.pixel)
    axis = spec.pixel_centres()
    dx = axis[None, :] - centres[..., 0, None, None]  # (..., K, 1, W)
    dy = axis[:, None] - centres[..., 1, None, None]  # (..., K, H, 1)
    dist = np.sqrt(dx * dx + dy * dy)
    result: np.ndarray = np.clip((r - dist) / spec.pixel + 0.5, 0.0, 1.0)
    return result


def agent_centric_channel(
    positions: np.ndarray,
    neighbours: np.ndarray,
    obstacles: np.ndarray,
    spec: ObservationSpec,
    rows: np.ndarray | None = None,
) -> np.ndarray:
    """Channel 2 for every agent of `rows` (all by default): self +1, heard neighbours +0.5, obstacles -1, summed
    and clipped. A row's sum runs over the team's discs whatever the rows, so its bits do not depend on them."""
    agent_discs = soft_discs(positions, spec.agent_radius, spec)  # (..., N, H, W)
    own = np.eye(positions.shape[-2]) if rows is None else np.eye(positions.shape[-2])[rows]
    weights = SELF_VALUE * own + NEIGHBOUR_VALUE * neighbours
    channel = np.einsum("...ij,...jhw->...ihw", weights, agent_discs)
    if obstacles.shape[-2]:
        obstacle_sum = OBSTACLE_VALUE * soft_discs(obstacles, spec.obstacle_radius, spec).sum(axis=-3)
        channel = channel + obstacle_sum[..., None, :, :]
    result: np.ndarray = np.clip(channel, -1.0, 1.0)
    return result


def build_observation(
    gp_mean: np.ndarray,
    gp_std: np.ndarray,
    positions: np.ndarray,
    velocities: np.ndarray,
    neighbours: np.ndarray,
    obstacles: np.ndarray,
    spec: ObservationSpec,
    rows: tuple[int, ...] | None = None,
) -> Observation:
    """Assemble the observation from maps and states (the ground station calls this with live data).

    gp_mean, gp_std (..., R, H, W); velocities (..., R, 2); positions (..., N, 2) the team's; neighbours
    (..., R, N) bool; obstacles (..., O, 2); `rows` the team indices of the R agents (None: all N). A row comes
    out with the same bits whatever the other rows (docs/distribution.md §5). In the ground-truth mode pass the
    true signal field as gp_mean and zeros as gp_std.
    """
    size = spec.image_size
    if gp_mean.shape[-2:] != (size, size) or gp_std.shape != gp_mean.shape:
        raise ValueError(
            f"GP maps of shape {gp_mean.shape} / {gp_std.shape} do not match the {size}x{size} observation grid"
        )
    n = positions.shape[-2]
    r = n if rows is None else len(rows)
    if positions.shape[-1] != 2 or velocities.shape != positions.shape[:-2] + (r, 2):
        raise ValueError(
            f"positions {positions.shape} and velocities {velocities.shape} must be (..., N, 2), (..., R, 2)"
        )
    if rows is not None and not all(0 <= i < n for i in rows):
        raise ValueError(f"rows {rows} are not agents of a team of {n}")
    if neighbours.shape[-2:] != (r, n) or gp_mean.shape[-3] != r:
        raise ValueError(f"neighbour mask {neighbours.shape} or maps {gp_mean.shape} do not fit {r} of {n} agents")
    own = np.eye(n, dtype=bool) if rows is None else np.eye(n, dtype=bool)[list(rows)]
    neighbours = neighbours.astype(bool) & ~own
    images = np.empty(gp_mean.shape[:-2] + (3, size, size), dtype=np.float32)
    images[..., 0, :, :] = np.clip(gp_mean, *MEAN_CLIP)
    images[..., 1, :, :] = np.clip(gp_std, *STD_CLIP)
    images[..., 2, :, :] = agent_centric_channel(
        positions, neighbours, obstacles, spec, None if rows is None else np.array(rows, dtype=np.intp)
    )
    return Observation(images, velocities, gp_mean, gp_std, positions, neighbours, obstacles, spec, rows)
