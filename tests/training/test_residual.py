"""Residual learning on the classical controller (policy/residual.py, docs/policy.md §5): an untrained residual
on the force or on the goal is the classical controller exactly, in training and through the exported files; the
critic-only updates leave the actor alone; a residual run exports a sidecar naming its base and what it acts on; a
format-3 sidecar still reads as a force residual; mistakes are refused clearly."""

import json
import math
from dataclasses import replace

import numpy as np
import onnx
import pytest
import torch

from cfswarm.policy.baselines import GOAL_FEATURES, ClassicalSearchTrackPolicy
from cfswarm.policy.checkpoint import CHECKPOINT_NAME
from cfswarm.policy.env import BatchedTargetSearchEnv
from cfswarm.policy.export import PolicyMetadata, export_actor, export_checkpoint
from cfswarm.policy.networks import Actor
from cfswarm.policy.residual import ResidualSpec, compose
from cfswarm.policy.runtime import PolicyFileError, load_policy
from cfswarm.policy.train import Learner, actor_policy, train, update
from tests.distributed.test_rows import observe, row_selections, team_inputs
from tests.training.tiny_config import TINY

RESIDUAL = replace(
    TINY,
    total_steps=2 * 4 * 10,
    demonstrator="classical",
    demo_weight_start=0.5,
    demo_weight_end=0.5,
    residual_scale=0.3,
    critic_only_updates=2,
)
GOAL = replace(RESIDUAL, residual_on="goal")  # the same run with the residual on the controller's goal
SEEING = replace(GOAL, goal_input=True)  # and with the actor reading that goal (docs/policy.md §5.3)
CPU = torch.device("cpu")


def observation_after_a_step(config, seed=3):
    env = BatchedTargetSearchEnv(config.env_config(), batch_size=4, seed=seed)
    env.reset()
    rng = np.random.default_rng(seed)
    return env.step(rng.uniform(-1, 1, (4, env.n_agents, 2))).observation


def test_compose_adds_the_scaled_residual_and_clips_on_numpy_and_torch():
    base, residual = np.array([[0.9, -0.2], [-0.95, 0.0]]), np.array([[1.0, -1.0], [-0.5, 0.5]])
    expected = np.array([[1.0, -0.5], [-1.0, 0.15]])
    assert np.allclose(compose(base, residual, 0.3), expected)
    assert torch.allclose(compose(torch.tensor(base), torch.tensor(residual), 0.3), torch.tensor(expected))


def test_a_goal_offset_moves_the_goal_the_controller_flies_and_stays_in_the_workspace():
    observation = observation_after_a_step(RESIDUAL)
    classical = ClassicalSearchTrackPolicy.for_environment(RESIDUAL.sigma_n, RESIDUAL.env_config().physics)
    plain = classical.act(observation)
    assert np.array_equal(classical.act(observation, goal_offset=np.zeros(plain.shape)), plain)
    assert not np.array_equal(classical.act(observation, goal_offset=np.full(plain.shape, 0.3)), plain)
    # beyond the workspace the goal is its edge: an offset of 5 and one of 50 fly the same corner
    assert np.array_equal(
        classical.act(observation, goal_offset=np.full(plain.shape, 5.0)),
        classical.act(observation, goal_offset=np.full(plain.shape, 50.0)),
    )


def test_the_critic_learns_the_total_force_of_an_action_residual_and_the_offset_of_a_goal_residual():
    label, output = torch.tensor([[0.9, -0.2]]), torch.tensor([[1.0, -1.0]])
    assert torch.allclose(RESIDUAL.residual_spec().decision(label, output), torch.tensor([[1.0, -0.5]]))
    assert GOAL.residual_spec().decision(label, output) is output


@pytest.mark.parametrize("config", [RESIDUAL, GOAL, SEEING], ids=["action", "goal", "goal-seeing"])
def test_a_zero_residual_acts_exactly_as_the_classical_controller_in_training_and_exported(tmp_path, config):
    torch.manual_seed(0)
    learner = Learner.create(config, 3, CPU)
    observation = observation_after_a_step(config)
    physics = config.env_config().physics
    classical = ClassicalSearchTrackPolicy.for_environment(config.sigma_n, physics).act(observation)
    assert np.abs(classical).max() > 0.1  # the controller does something here
    assert np.array_equal(actor_policy(config, learner.actor, CPU).act(observation), classical)
    metadata = PolicyMetadata(config.env_config(), network=learner.actor.config.to_dict(), base=config.residual_spec())
    files = export_actor(learner.actor, tmp_path / "residual", metadata)
    for backend in ("torchscript", "onnx"):
        assert np.array_equal(load_policy(files.metadata, backend=backend).act(observation), classical), backend
    # the base is tuned to the running sensor, as the classical baseline is
    tuned = ClassicalSearchTrackPolicy.for_environment(0.01, physics).act(observation)
    assert np.array_equal(load_policy(files.metadata, sensor_sigma_n=0.01).act(observation), tuned)


def test_critic_only_updates_leave_the_actor_and_its_target_alone():
    torch.manual_seed(0)
    learner = Learner.create(RESIDUAL, 3, CPU)
    observation = observation_after_a_step(RESIDUAL)
    labels = ClassicalSearchTrackPolicy.for_environment(RESIDUAL.sigma_n, RESIDUAL.env_config().physics).act(
        observation
    )
    arrays = {
        "images": observation.images,
        "velocities": observation.velocities,
        "actions": labels,
        "rewards": np.ones(4),
        "discounts": np.full(4, RESIDUAL.gamma),
        "demo_actions": labels,
        "next_images": observation.images,
        "next_velocities": observation.velocities,
        "next_demo_actions": labels,
    }
    batch = {k: torch.as_tensor(np.asarray(v), dtype=torch.float32) for k, v in arrays.items()}
    actor_before = [p.clone() for p in (*learner.actor.parameters(), *learner.actor_target.parameters())]
    critic_before = [p.clone() for p in learner.critic.parameters()]
    losses = update(learner, batch, RESIDUAL, imitation_weight=0.5, train_actor=False)
    assert set(losses) == {"critic_loss", "q_mean"} and math.isfinite(losses["critic_loss"])
    after = (*learner.actor.parameters(), *learner.actor_target.parameters())
    assert all(torch.equal(a, b) for a, b in zip(actor_before, after))
    assert any(not torch.equal(a, b) for a, b in zip(critic_before, learner.critic.parameters()))
    update(learner, batch, RESIDUAL, imitation_weight=0.5)  # then the actor moves: its output layer first
    assert any(not torch.equal(a, b) for a, b in zip(actor_before, learner.actor.parameters()))


def test_a_residual_run_exports_a_policy_naming_its_base_that_stays_within_its_range(tmp_path):
    run = train(RESIDUAL, tmp_path / "run", progress=False)
    assert run.updates > RESIDUAL.critic_only_updates and math.isfinite(run.history[-1]["actor_loss"])
    files = export_checkpoint(tmp_path / "run" / CHECKPOINT_NAME, tmp_path / "policy")
    sidecar = json.loads(files.metadata.read_text())
    assert sidecar["base"]["controller"] == "classical" and sidecar["base"]["scale"] == 0.3
    assert sidecar["base"]["acts_on"] == "action" and sidecar["format_version"] == 5
    policy = load_policy(files.metadata, expected=RESIDUAL.env_config().observation_spec)
    assert "residual on classical" in policy.name
    observation = observation_after_a_step(RESIDUAL, seed=4)
    classical = ClassicalSearchTrackPolicy.for_environment(RESIDUAL.sigma_n, RESIDUAL.env_config().physics)
    difference = np.abs(policy.act(observation) - classical.act(observation))
    assert 0.0 < difference.max() <= 0.3 + 1e-6  # trained: no longer zero, never beyond the residual's range
    # a format-3 sidecar (before acts_on) is the same force residual
    sidecar["format_version"] = 3
    del sidecar["base"]["acts_on"]
    files.metadata.write_text(json.dumps(sidecar))
    assert np.array_equal(load_policy(files.metadata).act(observation), policy.act(observation))


def test_a_goal_residual_run_stores_offsets_and_exports_a_policy_that_flies_its_moved_goal(tmp_path):
    run = train(GOAL, tmp_path / "run", progress=False)
    saved = torch.load(tmp_path / "run" / CHECKPOINT_NAME, weights_only=True)
    offsets, labels = saved["buffer"]["actions"].numpy(), saved["buffer"]["demo_actions"].numpy()
    assert np.all(labels == 0.0)  # the controller's own decision: its goal, no offset
    assert 0.0 < np.abs(offsets).max() <= 1.0  # explored offsets in units of the range
    assert run.updates > GOAL.critic_only_updates
    files = export_checkpoint(tmp_path / "run" / CHECKPOINT_NAME, tmp_path / "policy")
    assert json.loads(files.metadata.read_text())["base"]["acts_on"] == "goal"
    policy = load_policy(files.metadata, expected=GOAL.env_config().observation_spec)
    assert "residual on classical goal" in policy.name
    observation = observation_after_a_step(GOAL, seed=4)
    classical = ClassicalSearchTrackPolicy.for_environment(GOAL.sigma_n, GOAL.env_config().physics)
    offset = GOAL.residual_scale * policy.model_output(observation)
    assert 0.0 < np.abs(offset).max() <= GOAL.residual_scale
    assert np.array_equal(policy.act(observation), classical.act(observation, goal_offset=offset))


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"demonstrator": "none", "demo_weight_start": 0.0, "demo_weight_end": 0.0}, "needs demonstrator"),
        ({"residual_scale": 3.0}, r"must be a number in \(0, 2\]"),
        ({"critic_only_updates": -1}, "must be >= 0"),
        ({"residual_on": "heading"}, "acts_on 'heading' is not one of"),
        ({"residual_on": "goal", "residual_scale": 0.0}, "needs residual_scale > 0"),
    ],
)
def test_residual_configuration_mistakes_are_refused(changes, message):
    with pytest.raises(ValueError, match=message):
        replace(RESIDUAL, **changes)


@pytest.mark.parametrize(
    ("base", "message"),
    [({"controller": "pid", "scale": 0.3}, "'base' is unusable"), (5, "'base' is int, not a table")],
)
def test_a_sidecar_with_a_bad_base_is_refused(tmp_path, base, message):
    learner = Learner.create(RESIDUAL, 3, CPU)
    files = export_actor(
        learner.actor, tmp_path / "p", PolicyMetadata(RESIDUAL.env_config(), base=ResidualSpec("classical", 0.3))
    )
    data = json.loads(files.metadata.read_text())
    data["base"] = base
    files.metadata.write_text(json.dumps(data))
    with pytest.raises(PolicyFileError, match=message):
        load_policy(files.metadata)


def test_the_plan_a_goal_seeing_actor_reads_is_the_goal_the_controller_flies_relative_to_the_agent():
    observation = observation_after_a_step(SEEING)
    classical = ClassicalSearchTrackPolicy.for_environment(SEEING.sigma_n, SEEING.env_config().physics)
    plan = classical.plan(observation)
    features = plan.features()
    assert features.shape == (4, 3, GOAL_FEATURES) and features.dtype == np.float32
    assert np.allclose(features[..., :2], plan.goals.reshape(4, 3, 2) - observation.positions, atol=1e-6)
    assert set(np.unique(features[..., 2])) <= {0.0, 1.0}
    assert np.array_equal(classical.fly(observation, plan), classical.act(observation))


def test_a_goal_seeing_run_exports_a_third_input_that_its_model_reads_in_every_backend(tmp_path):
    run = train(SEEING, tmp_path / "run", progress=False)
    assert run.updates > SEEING.critic_only_updates
    saved = torch.load(tmp_path / "run" / CHECKPOINT_NAME, weights_only=True)
    stored = saved["buffer"]["goals"].numpy()
    assert np.abs(stored[..., :2]).max() > 0.0  # the plans were stored with the observations
    files = export_checkpoint(tmp_path / "run" / CHECKPOINT_NAME, tmp_path / "policy")
    sidecar = json.loads(files.metadata.read_text())
    assert sidecar["format_version"] == 5 and sidecar["network"]["goal_input"] is True
    assert sidecar["inputs"]["goal"] == ["agents", GOAL_FEATURES]
    assert [i.name for i in onnx.load(str(files.onnx)).graph.input] == ["image", "velocity", "goal"]
    observation = observation_after_a_step(SEEING, seed=4)
    classical = ClassicalSearchTrackPolicy.for_environment(SEEING.sigma_n, SEEING.env_config().physics)
    plan = classical.plan(observation)
    for backend in ("torchscript", "onnx"):
        policy = load_policy(files.metadata, expected=SEEING.env_config().observation_spec, backend=backend)
        offset = SEEING.residual_scale * policy.model_output(observation)
        assert np.array_equal(policy.act(observation), classical.act(observation, goal_offset=offset)), backend
        moved = replace(plan, goals=plan.goals + 0.5)  # another goal, the same images and velocities
        assert not np.array_equal(policy.model_output(observation, moved), policy.model_output(observation)), backend


def test_a_goal_seeing_actor_flown_row_by_row_gives_each_row_its_bits_alone(tmp_path):
    """A distributed agent plans and runs the model for its own row (docs/distribution.md §8): its plan input is
    its own plan's, so its action is the in-process batch's row, bit for bit."""
    torch.manual_seed(1)
    config = replace(SEEING, image_size=32)
    actor = Actor(config.network_config())  # random weights: the output and the plan input both matter
    metadata = PolicyMetadata(config.env_config(), network=actor.config.to_dict(), base=config.residual_spec())
    files = export_actor(actor, tmp_path / "seeing", metadata)
    policy = load_policy(files.metadata, row_by_row=True)
    n = 12
    inputs = team_inputs(n, seed=5)
    whole = policy.act(observe(inputs, None))
    assert np.all(np.isfinite(whole)) and np.any(whole != 0.0)
    for rows in row_selections(n, seed=6):
        assert policy.act(observe(inputs, rows)).tobytes() == whole[list(rows)].tobytes(), rows


def test_goal_input_sidecars_that_cannot_be_flown_are_refused_and_a_format_4_goal_residual_still_loads(tmp_path):
    learner = Learner.create(GOAL, 3, CPU)
    files = export_actor(learner.actor, tmp_path / "p", PolicyMetadata(GOAL.env_config(), base=GOAL.residual_spec()))
    data = json.loads(files.metadata.read_text())
    observation = observation_after_a_step(GOAL)
    expected = load_policy(files.metadata).act(observation)
    files.metadata.write_text(json.dumps(data | {"format_version": 4}))  # before the goal input: two inputs
    assert np.array_equal(load_policy(files.metadata).act(observation), expected)
    for network, message in [({"goal_input": "yes"}, "network.goal_input is 'yes'"), ({"goal_input": True}, "")]:
        files.metadata.write_text(json.dumps(data | {"network": network}))
        with pytest.raises(PolicyFileError, match=message or "does not accept the inputs"):
            load_policy(files.metadata)  # a two-input model behind a sidecar that promises three
    del data["base"]
    files.metadata.write_text(json.dumps(data | {"network": {"goal_input": True}}))
    with pytest.raises(PolicyFileError, match="true only for a residual actor"):
        load_policy(files.metadata)
    with pytest.raises(ValueError, match="needs residual_scale > 0"):
        replace(TINY, goal_input=True)
    with pytest.raises(ValueError, match="pass network=actor.config.to_dict"):
        export_actor(Actor(SEEING.network_config()), tmp_path / "q", PolicyMetadata(SEEING.env_config()))
