"""The safety shield: an approach-speed bound to neighbours and obstacles, applied to any policy's
action (docs/policy.md §3).

The classical controller plans its velocities through `keep_margins`; the shield applies the same
bound to a learned actor's output: it predicts the velocity the action produces (MPE's update,
contacts left out), projects it with `keep_margins`, and, only where that changed it, replaces the
action with the one that produces the projected velocity. Training (`EnvConfig.shield`), evaluation
(`cfswarm evaluate --shield`) and every flight (the station) run this one function.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from cfswarm.policy.physics import PhysicsParams, action_force, integrate_velocity


@dataclass(frozen=True)
class ShieldParams:
    agent_margin: float = 0.13  # keep centres this far apart (collision below 0.10)
    obstacle_margin: float = 0.18  # keep this far from obstacle centres (collision below 0.15)
    approach_gain: float = 0.5  # fraction of the remaining margin that may be closed in one step
    reach: float = 0.15  # constraints act within margin + reach; farther away nothing is bounded


def keep_margin(
    desired: np.ndarray,
    positions: np.ndarray,
    others: np.ndarray,
    mask: np.ndarray,
    margin: float,
    params: ShieldParams,
    dt: float,
) -> np.ndarray:
    """Bound the approach speed to each masked `other` (T, K, 2) by the margin left:
    n . v >= -g (d - margin) / dt, turning part of the removed approach into a sideways slide."""
    delta = positions[:, :, None, :] - others[:, None, :, :]  # (T, N, K, 2)
    dist = np.linalg.norm(delta, axis=-1)
    normal = delta / np.maximum(dist, 1e-9)[..., None]
    limit = -params.approach_gain * (dist - margin) / dt  # allowed n.v (negative: may approach)
    active = mask & (dist < margin + params.reach)
    push = normal + 0.5 * np.stack([-normal[..., 1], normal[..., 0]], axis=-1)  # along the normal and sideways
    # The constraints are applied one `other` after another (each sees the velocity the previous ones left), so
    # the loop stays; an `other` in no agent's reach adds a zero deficit and is skipped.
    # The ufuncs themselves, not np.sum and np.clip (the same ufuncs behind a Python wrapper that cost more than
    # the arithmetic here, 4 x N times a step at N agents): the same bits.
    # An agent out of reach of `other` keeps its velocity as it is (not + 0 * push, which turns -0.0 into 0.0): an
    # agent's bits do not depend on which others are in some other agent's reach (docs/distribution.md §5).
    for k in np.flatnonzero(active.any(axis=(0, 1))):
        along = np.add.reduce(desired * normal[:, :, k], axis=-1)
        deficit = np.maximum(limit[:, :, k] - along, 0.0)
        desired = np.where(active[:, :, k, None], desired + deficit[..., None] * push[:, :, k], desired)
    return desired


def keep_margins(
    desired: np.ndarray,
    positions: np.ndarray,
    neighbours: np.ndarray,
    obstacles: np.ndarray,
    params: ShieldParams,
    physics: PhysicsParams,
    team: np.ndarray | None = None,
) -> np.ndarray:
    """(T, R, 2) velocities projected to keep both margins, then capped at max_speed. `team` (T, N, 2): every
    agent's position, which `neighbours` (T, R, N) indexes; by default the R agents are the whole team."""
    others = positions if team is None else team
    for _ in range(2):  # two passes settle the interplay of several constraints
        desired = keep_margin(desired, positions, others, neighbours, params.agent_margin, params, physics.dt)
        if obstacles.shape[-2]:
            every = np.ones(positions.shape[:-1] + obstacles.shape[-2:-1], dtype=bool)
            desired = keep_margin(desired, positions, obstacles, every, params.obstacle_margin, params, physics.dt)
    speed = np.linalg.norm(desired, axis=-1, keepdims=True)
    result: np.ndarray = desired * np.minimum(1.0, physics.max_speed / np.maximum(speed, 1e-12))
    return result


def action_for(desired: np.ndarray, velocities: np.ndarray, physics: PhysicsParams) -> np.ndarray:
    """Invert v' = (1 - damping) v + accel a dt / mass for a, then clip |a| <= 1 keeping direction."""
    action = (desired - (1.0 - physics.damping) * velocities) * physics.mass / (physics.accel * physics.dt)
    norm = np.linalg.norm(action, axis=-1, keepdims=True)
    result: np.ndarray = action / np.maximum(norm, 1.0)
    return result


def shield_actions(
    actions: np.ndarray,
    positions: np.ndarray,
    velocities: np.ndarray,
    neighbours: np.ndarray,
    obstacles: np.ndarray,
    physics: PhysicsParams,
    params: ShieldParams = ShieldParams(),
) -> np.ndarray:
    """actions, positions, velocities (..., N, 2), neighbours (..., N, N), obstacles (..., O, 2) -> the
    shielded actions. An action whose predicted velocity keeps the margins is returned unchanged; a
    non-finite action stays as it is (the command mapping makes that agent hover)."""
    lead, n = positions.shape[:-2], positions.shape[-2]
    teams = int(np.prod(lead))
    a = np.asarray(actions, dtype=np.float64).reshape(teams, n, 2)
    finite = np.all(np.isfinite(a), axis=-1, keepdims=True)
    clean = np.where(finite, a, 0.0)
    v = np.asarray(velocities, dtype=np.float64).reshape(teams, n, 2)
    pos = np.asarray(positions, dtype=np.float64).reshape(teams, n, 2)
    predicted = integrate_velocity(v, action_force(clean, physics), physics)
    safe = keep_margins(
        predicted,
        pos,
        np.asarray(neighbours, bool).reshape(teams, n, n),
        np.asarray(obstacles, dtype=np.float64).reshape((teams,) + obstacles.shape[-2:]),
        params,
        physics,
    )
    changed = np.any(safe != predicted, axis=-1, keepdims=True) & finite
    return np.where(changed, action_for(safe, v, physics), a).reshape(lead + (n, 2))
