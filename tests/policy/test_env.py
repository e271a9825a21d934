import numpy as np
import pytest
from cfswarm.policy.env import (
    BatchedTargetSearchEnv,
    EnvConfig,
    SpawnParams,
    sample_layout,
)
from cfswarm.policy.pettingzoo_env import TargetSearchParallelEnv
from cfswarm.policy.scenario import PAPER_TABLE1, Scenario, resolve_scenarios
from pettingzoo.test import parallel_api_test


def test_scenario_names_parse_and_refuse():
    assert Scenario.parse("A3T5O2") == Scenario(3, 5, 2)
    assert Scenario.parse("a1t1o0").name == "A1T1O0"
    assert [s.name for s in resolve_scenarios("paper")] == list(PAPER_TABLE1)
    assert len(PAPER_TABLE1) == 11
    for bad in ("A3T3", "3 agents", "A0T1O2"):
        with pytest.raises(ValueError):
            Scenario.parse(bad)


def test_reset_layouts_are_collision_free_with_the_spawn_margins():
    rng = np.random.default_rng(0)
    spawn = SpawnParams()
    for _ in range(200):
        agents, targets, obstacles = sample_layout(rng, Scenario(5, 5, 3), spawn, 1.0)
        aa = np.linalg.norm(agents[:, None] - agents[None], axis=-1) + 9 * np.eye(5)
        assert aa.min() >= 0.12
        assert np.linalg.norm(agents[:, None] - obstacles[None], axis=-1).min() >= 0.17
        assert np.linalg.norm(targets[:, None] - obstacles[None], axis=-1).min() >= 0.15
        assert np.abs(np.concatenate([agents, targets, obstacles])).max() <= 1.0


def test_episode_does_not_depend_on_batch_size_or_batch_cut():
    config = EnvConfig(episode_length=5)
    big = BatchedTargetSearchEnv(config, 4, seed=7)
    small = BatchedTargetSearchEnv(config, 2, seed=7, first_episode=2)
    big.reset()
    small.reset()
    np.testing.assert_array_equal(big.state.target_pos[2:], small.state.target_pos)
    actions = np.full((4, 3, 2), 0.3)
    for _ in range(5):
        ra, rb = big.step(actions), small.step(actions[2:])
    np.testing.assert_allclose(ra.observation.gp_mean[2:], rb.observation.gp_mean, atol=1e-12)
    np.testing.assert_allclose(ra.reward[2:], rb.reward)
    assert ra.truncated
    with pytest.raises(RuntimeError, match="reset"):
        big.step(actions)


def test_observation_channels_and_complete_graph_consensus():
    env = BatchedTargetSearchEnv(EnvConfig(), 1, seed=3)
    obs = env.reset()
    assert obs.images.shape == (1, 3, 3, 32, 32) and obs.images.dtype == np.float32
    spec = obs.spec
    # on a complete graph one max-degree round is the exact average: every agent has the same map
    if obs.neighbours[0].sum() == 6:
        np.testing.assert_allclose(obs.gp_mean[0, 0], obs.gp_mean[0, 1], atol=1e-9)
    for i in range(3):
        x, y = env.state.agent_pos[0, i]
        c, r = int((x + 1) / spec.pixel), int((y + 1) / spec.pixel)
        assert obs.images[0, i, 2, min(r, 31), min(c, 31)] > 0.5  # self is drawn at +1 (soft edge)
    ox, oy = env.state.obstacle_pos[0, 0]
    c, r = min(int((ox + 1) / spec.pixel), 31), min(int((oy + 1) / spec.pixel), 31)
    assert (obs.images[0, :, 2, r, c] < 0).all()  # every agent sees the obstacles at -1
    assert obs.images[0, :, 1].max() <= 1.0 and obs.images[0, :, 0].max() <= 1.5


def test_ground_truth_mode_shows_the_field_and_zero_std():
    env = BatchedTargetSearchEnv(EnvConfig(map_mode="ground_truth"), 2, seed=1)
    obs = env.reset()
    assert obs.spec.channels[0] == "signal_field"
    assert (obs.gp_std == 0).all()
    target = env.state.target_pos[0, 0]
    c, r = (np.clip((target + 1) / obs.spec.pixel, 0, 31)).astype(int)
    assert obs.gp_mean[0, 0, r, c] > 0.8


def test_physics_only_mode_has_no_observation():
    env = BatchedTargetSearchEnv(EnvConfig(map_mode="none"), 8, seed=0)
    assert env.reset() is None
    result = env.step(np.zeros((8, 3, 2)))
    assert result.observation is None and result.reward.shape == (8,)


def test_pettingzoo_parallel_api():
    parallel_api_test(TargetSearchParallelEnv(EnvConfig(episode_length=10)), num_cycles=12)


def test_config_digest_is_stable_and_sensitive():
    assert EnvConfig().digest() == EnvConfig().digest()
    assert EnvConfig().digest() != EnvConfig(image_size=64).digest()
