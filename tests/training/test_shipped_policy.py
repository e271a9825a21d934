"""The policy that ships in policy/models/ loads, fits the paper's environment and acts."""

from pathlib import Path

import numpy as np

from cfswarm.policy.env import BatchedTargetSearchEnv, EnvConfig
from cfswarm.policy.runtime import load_policy

SHIPPED = Path(__file__).resolve().parents[2] / "policy/models/maddpg_a3t3o2.json"


def test_shipped_policy_fits_the_training_environment_and_acts_in_range():
    config = EnvConfig()
    policy = load_policy(SHIPPED, expected=config.observation_spec, action_scale=config.physics.accel)
    training = policy.metadata["training"]
    assert training["steps"] == 144_000 and training["trainer"]["demonstrator"] == "classical"
    env = BatchedTargetSearchEnv(config, batch_size=2, seed=3)
    observation = env.reset()
    torchscript = policy.act(observation)
    onnx = load_policy(SHIPPED, expected=config.observation_spec, backend="onnx").act(observation)
    assert torchscript.shape == (2, 3, 2) and np.all(np.abs(torchscript) <= 1.0)
    assert np.abs(torchscript - onnx).max() < 1e-5
    result = env.step(torchscript)
    assert np.all(np.isfinite(result.reward))
