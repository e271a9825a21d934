"""The classical controller's faster explore value and the shield's skipped out-of-reach constraints plan what
the earlier code planned, on the observations of a 49-agent station step (bench/bench_policy_step.py).

The references below are the earlier implementations, kept here as the oracle: scipy's fftconvolve over the
full padded size for the explore value, and a margin loop over every `other`, in reach or not. The earlier code
broke exact ties of the explore value (symmetric cells: 5 of these 294 agent steps) by its FFT's rounding; both
sides here take the first pixel of a tie (first_maximum), which is the one change of behaviour."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from cfswarm.deploy.config import VehicleConfig, default_dry_run_config_path, load_config
from cfswarm.deploy.station.planner import PolicyPipeline, StepInputs
from cfswarm.deploy.station.runner import make_policy
from cfswarm.policy import shield
from cfswarm.policy.baselines import ClassicalSearchTrackPolicy, expected_reward, first_maximum
from cfswarm.policy.shield import shield_actions
from scipy.fft import irfft2, rfft2
from scipy.optimize import linear_sum_assignment
from scipy.signal import fftconvolve

AGENTS = 49


def reference_expected_reward(mass: np.ndarray, pixel: float, length: float) -> np.ndarray:
    size = mass.shape[-1]
    offsets = np.arange(-(size - 1), size) * pixel
    kernel = np.exp(-np.hypot(offsets[:, None], offsets[None, :]) / length)
    result: np.ndarray = fftconvolve(mass, kernel[None, None], mode="same", axes=(-2, -1))
    return result


def reference_keep_margin(desired, positions, others, mask, margin, params, dt):
    delta = positions[:, :, None, :] - others[:, None, :, :]
    dist = np.linalg.norm(delta, axis=-1)
    normal = delta / np.maximum(dist, 1e-9)[..., None]
    limit = -params.approach_gain * (dist - margin) / dt
    active = mask & (dist < margin + params.reach)
    for k in range(others.shape[1]):
        n_k = normal[:, :, k]
        along = np.sum(desired * n_k, axis=-1)
        deficit = np.where(active[:, :, k], np.clip(limit[:, :, k] - along, 0.0, None), 0.0)
        tangent = np.stack([-n_k[..., 1], n_k[..., 0]], axis=-1)
        desired = desired + deficit[..., None] * (n_k + 0.5 * tangent)
    return desired


@pytest.fixture(scope="module")
def station_steps():
    """(policy, [(observation, velocities)]) of six steps of the dry-run mission scaled to 49 agents."""
    vehicles = tuple(VehicleConfig(f"cf{i + 1}", f"udp://127.0.0.1:{19850 + i}", f"cf{i + 1}") for i in range(AGENTS))
    cfg = dataclasses.replace(load_config(default_dry_run_config_path()), vehicles=vehicles)
    policy, environment = make_policy(cfg, 0)
    pipeline = PolicyPipeline(cfg, policy, environment, 1)
    rng = np.random.default_rng(3)
    positions = rng.uniform(-0.9, 0.9, (AGENTS, 2))
    velocities = np.zeros((AGENTS, 2))
    steps = []
    for step in range(6):
        plan = pipeline.plan(StepInputs(step, step * 200_000_000, positions.copy(), np.ones(AGENTS, bool), velocities))
        steps.append((plan.observation, velocities))
        velocities = 0.05 * np.nan_to_num(plan.actions)
        positions = np.clip(positions + velocities, -0.95, 0.95)
    return policy, steps


def test_the_explore_value_is_scipys_linear_convolution():
    rng = np.random.default_rng(0)
    for size in (8, 32, 64):
        mass = rng.uniform(0.0, 3.0, (2, 3, size, size))
        reference = reference_expected_reward(mass, 2.0 / size, 0.7)
        np.testing.assert_allclose(
            expected_reward(mass, 2.0 / size, 0.7), reference, rtol=0, atol=1e-12 * np.abs(reference).max()
        )


def test_the_explore_value_one_axis_at_a_time_is_the_2d_transforms_bit_for_bit():
    """expected_reward skips the padding rows' forward and the dropped rows' inverse transforms: the same bits."""
    rng = np.random.default_rng(5)
    for size in (8, 32):
        mass = rng.uniform(0.0, 3.0, (2, 49, size, size)) * (rng.random((2, 49, size, size)) < 0.2)
        period, pixel = 2 * size, 2.0 / size
        index = np.arange(period)
        offsets = np.where(index < size, index, index - period) * pixel
        kernel = np.exp(-np.hypot(offsets[:, None], offsets[None, :]) / 0.7)
        whole = irfft2(rfft2(mass, s=(period, period)) * rfft2(kernel), s=(period, period))[..., :size, :size]
        assert expected_reward(mass, pixel, 0.7).tobytes() == whole.tobytes()


def reference_team_goals(policy, axis, llr_peaks, mean_peaks, explore, positions, neighbours):
    """The earlier controller's goals: each agent's candidates found on its own maps, one agent at a time."""
    goals = np.empty_like(positions)
    for i in range(len(positions)):
        rows, cols = np.nonzero(mean_peaks[i])
        strong = np.stack([axis[cols], axis[rows]], axis=-1)
        rows, cols = np.nonzero(llr_peaks[i])
        weak = np.stack([axis[cols], axis[rows]], axis=-1)
        if len(strong) and len(weak):
            weak = weak[np.linalg.norm(weak[:, None] - strong[None], axis=-1).min(axis=1) > policy.params.merge_radius]
        candidates = np.concatenate([strong, weak])
        goals[i] = explore[i]
        if len(candidates):
            team = np.concatenate([[i], np.flatnonzero(neighbours[i])])
            agent_rows, candidate_cols = linear_sum_assignment(
                np.linalg.norm(positions[team][:, None] - candidates[None], axis=-1)
            )
            mine = candidate_cols[agent_rows == 0]
            if len(mine):
                goals[i] = candidates[mine[0]]
    return goals


def test_every_agents_candidates_at_once_give_the_per_agent_goals_bit_for_bit(station_steps, monkeypatch):
    policy, steps = station_steps
    actions = [policy.act(observation) for observation, _ in steps]
    goals_found = []
    team_goals = policy._team_goals

    def checked(axis, llr_peaks, mean_peaks, explore, positions, neighbours, rows):
        assert rows.tolist() == list(range(len(positions)))  # the station observes every agent
        goals = team_goals(axis, llr_peaks, mean_peaks, explore, positions, neighbours, rows)
        reference = reference_team_goals(policy, axis, llr_peaks, mean_peaks, explore, positions, neighbours)
        assert goals.tobytes() == reference.tobytes()
        goals_found.append(int(np.sum(np.any(goals != explore, axis=-1))))
        return reference

    monkeypatch.setattr(policy, "_team_goals", checked)
    again = [policy.act(observation) for observation, _ in steps]
    assert all(a.tobytes() == b.tobytes() for a, b in zip(actions, again, strict=True))
    assert sum(goals_found) > 0  # some agents tracked a candidate: the assignment was exercised


def test_ties_go_to_the_first_maximum_whatever_the_rounding():
    values = np.array([[1.0, 3.0, 3.0 * (1 + 3e-16), 2.0], [5.0, 1.0, 5.0 - 1e-6, 4.0], [-2.0, -1.0, -1.0, -3.0]])
    assert first_maximum(values).tolist() == [1, 0, 1]
    assert first_maximum(values[:, ::-1]).tolist() == [1, 3, 1]


def test_the_controller_acts_as_before_on_a_49_agent_station_step(station_steps, monkeypatch):
    policy, steps = station_steps
    assert isinstance(policy, ClassicalSearchTrackPolicy)
    actions = [policy.act(observation) for observation, _ in steps]
    monkeypatch.setattr("cfswarm.policy.baselines.expected_reward", reference_expected_reward)
    monkeypatch.setattr(shield, "keep_margin", reference_keep_margin)
    before = [policy.act(observation) for observation, _ in steps]
    assert any(np.abs(b).max() > 0.1 for b in before)  # the agents fly: the comparison is not of zeros
    for new, old in zip(actions, before, strict=True):
        np.testing.assert_allclose(new, old, rtol=0, atol=1e-12)


def test_the_shield_is_bit_identical_with_out_of_reach_constraints_skipped(station_steps, monkeypatch):
    _, steps = station_steps
    rng = np.random.default_rng(1)
    obstacles = np.array([[0.2, 0.1], [-0.5, 0.4]])
    cases = [
        (rng.uniform(-1, 1, (AGENTS, 2)), observation.positions, velocities, observation.neighbours)
        for observation, velocities in steps
    ]
    shielded = [shield_actions(a, p, v, n, obstacles, ClassicalSearchTrackPolicy().physics) for a, p, v, n in cases]
    monkeypatch.setattr(shield, "keep_margin", reference_keep_margin)
    before = [shield_actions(a, p, v, n, obstacles, ClassicalSearchTrackPolicy().physics) for a, p, v, n in cases]
    assert any(not np.array_equal(s, a) for s, (a, *_) in zip(before, cases, strict=True))  # the shield acted
    for new, old in zip(shielded, before, strict=True):
        assert np.array_equal(new, old)
