"""The policies that ship in policy/models/ load, fit the paper's environment and act."""

from pathlib import Path

import numpy as np

from cfswarm.policy.baselines import ClassicalSearchTrackPolicy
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


RESIDUAL = SHIPPED.with_name("residual_a3t3o2.json")


def test_shipped_residual_policy_is_the_classical_controller_plus_at_most_its_range():
    config = EnvConfig()
    policy = load_policy(RESIDUAL, expected=config.observation_spec, action_scale=config.physics.accel)
    assert policy.metadata["base"]["controller"] == "classical" and policy.metadata["training"]["steps"] == 67_200
    assert policy.metadata["format_version"] == 3 and policy.residual.spec.acts_on == "action"  # read as it was
    env = BatchedTargetSearchEnv(config, batch_size=2, seed=3)
    env.reset()
    observation = env.step(np.zeros((2, 3, 2))).observation
    classical = ClassicalSearchTrackPolicy.for_environment(config.gp.sigma_n, config.physics).act(observation)
    actions = {backend: load_policy(RESIDUAL, backend=backend).act(observation) for backend in ("torchscript", "onnx")}
    assert np.abs(actions["torchscript"] - actions["onnx"]).max() < 1e-5
    difference = np.abs(actions["torchscript"] - classical).max()
    assert 0.0 < difference <= policy.metadata["base"]["scale"] + 1e-9


def test_a_flight_tunes_a_residual_policys_base_to_its_own_sensor_noise():
    """The station flies a residual policy on the controller tuned to mission.sigma_n, as it flies the classical
    baseline (docs/policy.md §5), not to the noise the policy was trained under."""
    import dataclasses

    from cfswarm.deploy.config import default_dry_run_config_path, load_config
    from cfswarm.deploy.station.runner import make_policy

    cfg = load_config(default_dry_run_config_path())
    mission = dataclasses.replace(cfg.mission, policy=str(RESIDUAL), sigma_n=0.01)
    policy, environment = make_policy(dataclasses.replace(cfg, mission=mission), 0)
    assert environment.gp.sigma_n == 0.1  # trained under 0.1 ...
    assert policy.residual.base.params.noise_std == 0.01  # ... flown on a 0.01 sensor
