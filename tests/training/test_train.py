"""MADDPG training smoke tests: finite losses, exact resume, export round trip, clear refusals."""

import json
import math
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from cfswarm.policy.baselines import ClassicalSearchTrackPolicy
from cfswarm.policy.env import BatchedTargetSearchEnv
from cfswarm.policy.observation import Observation
from cfswarm.policy.runtime import load_policy
from cfswarm.policy.checkpoint import BEST_NAME, CHECKPOINT_NAME, load_checkpoint
from cfswarm.policy.export import export_checkpoint
from cfswarm.policy.train import (
    ActorPolicy,
    Learner,
    ReplayBuffer,
    TrainConfig,
    collect_step,
    make_demonstrator,
    train,
    update,
)
from tests.training.tiny_config import TINY

GUIDED = replace(TINY, demonstrator="classical", demo_weight_start=2.0, demo_weight_end=0.5, demo_envs=1)


def test_smoke_run_updates_with_finite_losses(tmp_path):
    run = train(TINY, tmp_path, progress=False)
    assert run.step == TINY.total_steps and run.episodes == 12
    # one update at every multiple of update_every from the end of warm-up on, both ends included
    assert run.updates == (TINY.total_steps - TINY.warmup_steps) // TINY.update_every + 1
    last = run.history[-1]
    for key in ("critic_loss", "actor_loss", "q_mean", "eval_r_avg", "eval_d_final"):
        assert math.isfinite(last[key]), key
    assert 0.0 <= last["eval_r_avg"] <= 1.0
    for name in ("metrics.csv", "learning_curve.png", CHECKPOINT_NAME, "config.json"):
        assert (tmp_path / name).stat().st_size > 0


def test_interrupted_run_resumes_to_the_same_state(tmp_path):
    straight, split = tmp_path / "straight", tmp_path / "split"
    train(TINY, straight, progress=False)
    first = train(TINY, split, progress=False, stop_at=80)
    assert first.step == 80
    train(TINY, split, resume=True, progress=False)
    a = load_checkpoint(straight / CHECKPOINT_NAME, torch.device("cpu"))
    b = load_checkpoint(split / CHECKPOINT_NAME, torch.device("cpu"))

    def without_timing(run):  # steps per second is wall-clock, everything else must match
        return {**run, "history": [{k: v for k, v in row.items() if k != "steps_per_s"} for row in run["history"]]}

    assert without_timing(a["run"]) == without_timing(b["run"])
    for net in ("actor", "critic", "actor_target", "critic_target"):
        for key, value in a["networks"][net].items():
            assert torch.equal(value, b["networks"][net][key]), f"{net}.{key} differs after resume"
    assert torch.equal(a["buffer"]["images"], b["buffer"]["images"])


def test_the_same_seed_trains_the_same_networks_twice_in_one_process(tmp_path):
    train(TINY, tmp_path / "a", progress=False, stop_at=80)
    train(TINY, tmp_path / "b", progress=False, stop_at=80)
    a = load_checkpoint(tmp_path / "a" / CHECKPOINT_NAME, torch.device("cpu"))["networks"]["actor"]
    b = load_checkpoint(tmp_path / "b" / CHECKPOINT_NAME, torch.device("cpu"))["networks"]["actor"]
    assert all(torch.equal(a[key], b[key]) for key in a)


def test_resume_refuses_another_configuration(tmp_path):
    train(TINY, tmp_path, progress=False, stop_at=40)
    with pytest.raises(ValueError, match="another configuration"):
        train(replace(TINY, seed=2), tmp_path, resume=True, progress=False)


def test_corrupt_checkpoint_is_refused_clearly(tmp_path):
    path = tmp_path / CHECKPOINT_NAME
    path.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a readable cfswarm training checkpoint"):
        load_checkpoint(path, torch.device("cpu"))


class _CreatesAFile:
    """A pickle payload: unpickling it calls pathlib.Path.touch on the marker path."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        import pathlib

        return pathlib.Path.touch, (pathlib.Path(self.marker),)


def test_crafted_pickle_checkpoint_is_refused_without_running_its_payload(tmp_path):
    import subprocess
    import sys

    marker = tmp_path / "payload_ran"
    crafted = tmp_path / "crafted.pt"
    torch.save({"format": 2, "config": _CreatesAFile(str(marker))}, crafted)
    assert not marker.exists()
    done = subprocess.run(
        [sys.executable, "-m", "cfswarm", "export", str(crafted), "--out", str(tmp_path / "policy")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2, done.stdout + done.stderr
    assert "never runs code from a checkpoint" in done.stdout and str(crafted) in done.stdout
    assert "Traceback" not in done.stdout + done.stderr
    assert not marker.exists(), "the checkpoint's pickle payload ran"
    assert not (tmp_path / "policy.pt").exists()


def test_checkpoint_of_the_old_layout_is_refused_naming_the_fix(tmp_path):
    old = tmp_path / "old.pt"
    torch.save({"config": {}, "buffer": {"maps": np.zeros(3)}}, old)  # pickled numpy arrays, no format key
    with pytest.raises(ValueError, match="older cfswarm"):
        load_checkpoint(old, torch.device("cpu"))
    torch.save({"config": {}}, old)
    with pytest.raises(ValueError, match="format 2"):
        load_checkpoint(old, torch.device("cpu"))


def test_export_round_trip_matches_the_trained_actor(tmp_path):
    train(TINY, tmp_path / "run", progress=False, stop_at=40)
    files = export_checkpoint(tmp_path / "run" / CHECKPOINT_NAME, tmp_path / "policy")
    env_spec = TINY.env_config().observation_spec
    rng = np.random.default_rng(0)
    n, size = 3, TINY.image_size
    observation = Observation(
        images=rng.uniform(-1, 1, (n, 3, size, size)).astype(np.float32),
        velocities=rng.uniform(-0.1, 0.1, (n, 2)),
        gp_mean=np.zeros((n, size, size)),
        gp_std=np.zeros((n, size, size)),
        positions=np.zeros((n, 2)),
        neighbours=np.zeros((n, n), bool),
        obstacles=np.zeros((2, 2)),
        spec=env_spec,
    )
    from cfswarm.policy.networks import Actor

    actor = Actor(TINY.network_config())
    actor.load_state_dict(load_checkpoint(tmp_path / "run" / CHECKPOINT_NAME, torch.device("cpu"))["networks"]["actor"])
    eager = ActorPolicy(actor.eval(), torch.device("cpu")).act(observation)
    for backend in ("torchscript", "onnx"):
        loaded = load_policy(files.metadata, expected=env_spec, backend=backend)
        assert np.abs(loaded.act(observation) - eager).max() < 1e-5, backend


def test_replay_buffer_never_samples_a_row_without_its_successor():
    buffer = ReplayBuffer(capacity=12, n_streams=2, n_agents=1, image_size=8)
    spec = replace(TINY.env_config().observation_spec, image_size=8)
    for step in range(9):  # rows 0..5 (ring of 6), the newest row has no successor yet
        observation = Observation(
            images=np.full((2, 1, 3, 8, 8), step / 10, np.float32),
            velocities=np.zeros((2, 1, 2)),
            gp_mean=np.zeros((2, 1, 8, 8)),
            gp_std=np.zeros((2, 1, 8, 8)),
            positions=np.zeros((2, 1, 2)),
            neighbours=np.zeros((2, 1, 1), bool),
            obstacles=np.zeros((2, 0, 2)),
            spec=spec,
        )
        row = buffer.add_observation(observation)
        buffer.add_action(row, np.full((2, 1, 2), step / 10), np.zeros(2))
    batch = buffer.sample(200, np.random.default_rng(1), 0.95, 1)
    now, after = batch["images"][:, 0, 0, 0, 0] * 10, batch["next_images"][:, 0, 0, 0, 0] * 10  # the step numbers
    assert np.allclose(after, now + 1, atol=0.01), "a sampled transition's next observation is not the following step"
    assert now.max() < 7.5 and now.min() > 2.5, "sampled a row that was overwritten or has no successor"
    assert np.allclose(batch["actions"][:, 0, 0] * 10, now, atol=0.01), "an action was paired with another step"


def test_n_step_returns_sum_the_rewards_of_one_episode_and_bootstrap_where_they_stop():
    """Two episodes of 4 steps in a ring of 12 rows, the second episode's last row not yet written: a 3-step
    return stops at an episode's final row and before the newest row, whose successor is missing."""
    spec = replace(TINY.env_config().observation_spec, image_size=8)
    buffer = ReplayBuffer(capacity=24, n_streams=2, n_agents=1, image_size=8)

    def observe(step: int) -> int:
        images = np.full((2, 1, 3, 8, 8), step, np.float32)
        zeros = np.zeros((2, 1, 8, 8))
        observation = Observation(images, np.zeros((2, 1, 2)), zeros, zeros, np.zeros((2, 1, 2)),
                                  np.zeros((2, 1, 1), bool), np.zeros((2, 0, 2)), spec)  # fmt: skip
        return buffer.add_observation(observation)

    for first, steps in ((0, 4), (10, 3)):  # steps 0..3 then the final row 4; steps 10..12, the newest 12
        for step in range(first, first + steps):
            buffer.add_action(observe(step), np.zeros((2, 1, 2)), np.array([step, 100 + step], np.float64))
        if first == 0:
            observe(4)
    gamma = 0.5
    batch = buffer.sample(400, np.random.default_rng(3), gamma, 3)
    starts, stream = batch["images"][:, 0, 0, 0, 0].round(), (batch["rewards"] >= 100).astype(int)
    for start, s, reward, discount, after in zip(
        starts, stream, batch["rewards"], batch["discounts"], batch["next_images"][:, 0, 0, 0, 0]
    ):
        stop = min(start + 3, 4 if start < 4 else 12)  # the episode's final row, or the newest row
        expected = sum(gamma**k * (100 * s + start + k) for k in range(int(stop - start)))
        assert reward == pytest.approx(expected) and discount == pytest.approx(gamma ** (stop - start))
        assert after == stop, f"the return from step {start} bootstraps at {after}, not {stop}"
    assert set(starts) == {0, 1, 2, 3, 10, 11}, "a row with an action and a successor was never sampled"
    one_step = buffer.sample(200, np.random.default_rng(3), gamma, 1)  # the plain TD step
    now = one_step["images"][:, 0, 0, 0, 0].round()
    assert np.array_equal(one_step["next_images"][:, 0, 0, 0, 0].round(), now + 1)
    assert np.array_equal(one_step["rewards"] % 100, now) and np.allclose(one_step["discounts"], gamma)
    with pytest.raises(ValueError, match="n_step 0 must lie in"):
        replace(TINY, n_step=0)


def test_every_training_config_in_the_repository_is_valid():
    configs = sorted((Path(__file__).parents[2] / "policy" / "configs").glob("*.toml"))
    loaded = {path.stem: TrainConfig.from_dict(tomllib.loads(path.read_text())) for path in configs}
    assert len(loaded) >= 6 and loaded["train_a3t3o2_residual"].n_step == 1
    nstep = loaded["train_a3t3o2_residual_nstep"]  # the one-step residual run with one change: the return
    assert (nstep.n_step, nstep.gamma) == (8, 0.99)
    assert replace(nstep, n_step=1, gamma=0.95) == loaded["train_a3t3o2_residual"]


def test_guided_run_stores_the_demonstrators_labels_and_exports_its_best_actor(tmp_path):
    run = train(GUIDED, tmp_path, progress=False)
    last = run.history[-1]
    assert math.isfinite(last["imitation_loss"]) and last["imitation_loss"] > 0.0
    assert last["demo_weight"] == pytest.approx(GUIDED.demo_weight_end)
    assert load_checkpoint(tmp_path / CHECKPOINT_NAME, torch.device("cpu"))["buffer"]["demo_actions"].abs().max() > 0.1
    # the label stored with a state is what the classical controller does there
    env_config = GUIDED.env_config()
    env = BatchedTargetSearchEnv(env_config, batch_size=GUIDED.n_envs, seed=5)
    buffer = ReplayBuffer(GUIDED.buffer_size, GUIDED.n_envs, env.n_agents, GUIDED.image_size)
    observation = env.reset()
    actor = ActorPolicy(Learner.create(GUIDED, env.n_agents, torch.device("cpu")).actor, torch.device("cpu"))
    collect_step(
        GUIDED,
        GUIDED.warmup_steps,
        env,
        buffer,
        observation,
        actor,
        make_demonstrator(GUIDED),
        np.random.default_rng(0),
    )
    expert = ClassicalSearchTrackPolicy.for_environment(GUIDED.sigma_n, env_config.physics).act(observation)
    assert np.abs(expert - buffer.demo_actions[0]).max() < 1e-6 and np.abs(expert).max() > 0.1
    assert np.array_equal(buffer.images[0], observation.images.astype(np.float16))
    best = load_checkpoint(tmp_path / BEST_NAME, torch.device("cpu"))
    assert best["run"]["best_eval_r_avg"] == max(row["eval_r_avg"] for row in run.history if "eval_r_avg" in row)
    files = export_checkpoint(tmp_path / BEST_NAME, tmp_path / "best_policy")
    assert load_policy(files.metadata, expected=env_config.observation_spec).metadata["training"]["steps"] <= run.step


def test_guided_actor_update_moves_the_actor_towards_the_demonstrator():
    torch.manual_seed(0)
    config = replace(GUIDED, image_size=16)
    env_config = config.env_config()
    env = BatchedTargetSearchEnv(env_config, batch_size=8, seed=0)
    env.reset()
    observation = env.step(np.zeros((8, 3, 2))).observation
    expert = ClassicalSearchTrackPolicy.for_environment(config.sigma_n, env_config.physics).act(observation)
    batch = {
        "images": observation.images,
        "velocities": observation.velocities,
        "actions": expert,
        "rewards": np.zeros(8),
        "discounts": np.full(8, config.gamma),
        "demo_actions": expert,
        "next_images": observation.images,
        "next_velocities": observation.velocities,
    }
    batch = {k: torch.as_tensor(np.asarray(v), dtype=torch.float32) for k, v in batch.items()}
    learner = Learner.create(config, 3, torch.device("cpu"))
    losses = [update(learner, batch, config, imitation_weight=5.0)["imitation_loss"] for _ in range(60)]
    assert losses[-1] < 0.5 * losses[0], f"imitation loss {losses[0]:.3f} -> {losses[-1]:.3f}"


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"demonstrator": "oracle"}, "neither 'none' nor 'classical'"),
        ({"demonstrator": "classical", "map_mode": "ground_truth"}, "plans on GP maps"),
        ({"demo_envs": 2}, "need demonstrator = 'classical'"),
        ({"demonstrator": "classical", "demo_envs": 5}, "must lie in"),
    ],
)
def test_guided_configuration_mistakes_are_refused(changes, message):
    with pytest.raises(ValueError, match=message):
        replace(TINY, **changes)


def test_train_and_export_commands_run_a_guided_configuration_end_to_end(tmp_path):
    import subprocess
    import sys

    config = tmp_path / "tiny.toml"
    config.write_text(
        "\n".join(
            f"{key} = {value!r}"
            for key, value in {
                "total_steps": 80,
                "n_envs": 4,
                "episode_length": 10,
                "image_size": 16,
                "buffer_size": 400,
                "batch_size": 16,
                "warmup_steps": 40,
                "update_every": 8,
                "eval_every": 40,
                "eval_episodes": 2,
                "checkpoint_every": 40,
                "demonstrator": "classical",
                "demo_weight_start": 1.0,
                "demo_weight_end": 0.5,
                "demo_envs": 1,
            }.items()
        ).replace("'", '"')
        + "\n"
    )

    def cfswarm(*args):
        return subprocess.run(
            [sys.executable, "-m", "cfswarm", *map(str, args)], capture_output=True, text=True, timeout=300
        )

    trained = cfswarm("train", config, "--out", tmp_path / "run", "--no-progress", "--seed", 3)
    assert trained.returncode == 0, trained.stdout + trained.stderr
    assert json.loads((tmp_path / "run" / "config.json").read_text())["seed"] == 3  # --seed, not the default 1
    assert "trained 80 steps" in trained.stdout and f"cfswarm export {tmp_path / 'run' / BEST_NAME}" in trained.stdout
    exported = cfswarm("export", tmp_path / "run" / BEST_NAME, "--out", tmp_path / "policy")
    assert exported.returncode == 0, exported.stdout + exported.stderr
    assert (tmp_path / "policy.onnx").stat().st_size > 0
    config.write_text(config.read_text().replace('demonstrator = "classical"', 'demonstrator = "expert"'))
    refused = cfswarm("train", config, "--out", tmp_path / "bad")
    assert refused.returncode == 2 and "neither 'none' nor 'classical'" in refused.stdout


def test_export_and_learning_curves_run_without_importing_the_trainer(tmp_path):
    import subprocess
    import sys

    train(TINY, tmp_path / "run", progress=False, stop_at=40)
    script = (
        "import sys\n"
        "from cfswarm.deploy.cli import main\n"
        f"assert main(['export', {str(tmp_path / 'run' / CHECKPOINT_NAME)!r}, '--out', {str(tmp_path / 'p')!r}]) == 0\n"
        f"assert main(['learning-curves', {str(tmp_path / 'run')!r}, '--out', {str(tmp_path / 'c.png')!r}]) == 0\n"
        "assert 'cfswarm.policy.train' not in sys.modules, 'export or learning-curves imported the trainer'\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    assert (tmp_path / "c.png").stat().st_size > 0 and (tmp_path / "p.json").is_file()


def test_replace_each_agent_puts_the_actors_action_in_agent_is_slot_only():
    from cfswarm.policy.train import replace_each_agent

    actions, own = torch.arange(12.0).reshape(2, 3, 2), -torch.arange(12.0).reshape(2, 3, 2) - 1
    joint = replace_each_agent(actions, own)
    for i in range(3):
        expected = torch.cat([actions[:, :i], own[:, i : i + 1], actions[:, i + 1 :]], dim=1)
        assert torch.equal(joint[i], expected)


def test_the_bfloat16_relu_zeroes_and_back_propagates_exactly_as_torchs():
    """The encoder's integer-clamp ReLU for bfloat16 (networks.ReLU): bit-identical values and gradients to
    torch's ReLU, zeros and -0.0 included, in channels-last layout as training runs it."""
    from cfswarm.policy.networks import ReLU

    values = torch.randn(6, 4, 5, 5).to(dtype=torch.bfloat16, memory_format=torch.channels_last)
    values[0, 0, 0, :3] = torch.tensor([0.0, -0.0, -1e-30])
    outputs, grads = {}, {}
    for name, relu in (("ours", ReLU()), ("torch", torch.nn.ReLU())):
        leaf = values.clone().requires_grad_()
        out = relu(leaf * 1)  # in place on a non-leaf, as after a convolution
        (out.float() * torch.arange(out.numel()).reshape(out.shape)).sum().backward()
        outputs[name], grads[name] = out.detach().float(), leaf.grad
    assert torch.equal(outputs["ours"], outputs["torch"]) and (outputs["ours"] >= 0).all()
    assert torch.equal(grads["ours"], grads["torch"]) and grads["ours"].abs().sum() > 0


def test_the_bfloat16_update_learns_what_the_float32_update_learns_per_update():
    """The fast path (bfloat16 autocast, channels-last) against float32 from the same seed on the same
    batches: after 40 updates the actors act alike and the critics' losses followed the same course."""
    config = replace(GUIDED, image_size=32, batch_size=32)
    env = BatchedTargetSearchEnv(config.env_config(), batch_size=4, seed=2)
    buffer = ReplayBuffer(400, 4, env.n_agents, config.image_size)
    rng = np.random.default_rng(0)
    observation = env.reset()
    for _ in range(10):
        actions = rng.uniform(-1, 1, (4, env.n_agents, 2))
        row = buffer.add_observation(observation, np.clip(actions * 0.5, -1, 1))
        result = env.step(actions)
        buffer.add_action(row, actions, result.reward)
        observation = result.observation
    buffer.add_observation(observation)
    batches = [
        {k: torch.as_tensor(v) for k, v in buffer.sample(config.batch_size, rng, config.gamma, config.n_step).items()}
        for _ in range(40)
    ]
    learners, losses = {}, {}
    for precision in ("float32", "bfloat16"):
        torch.manual_seed(0)
        learners[precision] = Learner.create(replace(config, precision=precision), env.n_agents, torch.device("cpu"))
        losses[precision] = [update(learners[precision], batch, config, imitation_weight=1.0) for batch in batches]
    torch.manual_seed(0)
    learners["initial"] = Learner.create(replace(config, precision="float32"), env.n_agents, torch.device("cpu"))
    probe = batches[0]
    with torch.no_grad():
        acted = {
            p: learner.actor(probe["images"].flatten(0, 1).float(), probe["velocities"].flatten(0, 1))
            for p, learner in learners.items()
        }
    moved = (acted["float32"] - acted["initial"]).abs().max()
    assert (acted["float32"] - acted["bfloat16"]).abs().max() < 0.2 * moved, "the actors diverged"
    for key in ("critic_loss", "imitation_loss"):
        a = np.array([row[key] for row in losses["float32"]])
        b = np.array([row[key] for row in losses["bfloat16"]])
        assert np.abs(a - b).max() < 0.1 * np.abs(a).max() + 1e-3, key
    assert moved > 0.05, "40 updates did not move the actor: the comparison would prove nothing"


def test_the_environment_table_reaches_the_environment_the_checkpoint_and_the_export(tmp_path):
    config = replace(
        TINY,
        environment={"gp": {"consensus_weights": "metropolis", "consensus_rounds": 2}, "physics": {"damping": 0.3}},
    )
    environment = config.env_config()
    assert environment.gp.consensus_weights == "metropolis" and environment.gp.consensus_rounds == 2
    assert environment.physics.damping == 0.3 and environment.gp.sigma_n == TINY.sigma_n
    train(config, tmp_path / "run", progress=False, stop_at=40)
    files = export_checkpoint(tmp_path / "run" / CHECKPOINT_NAME, tmp_path / "policy")
    assert load_policy(files.metadata).environment == environment


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"gp": {"consensus_weights": "gossip"}}, "consensus_weights 'gossip'"),
        ({"gp": {"sigma_n": 0.2}}, "set the top-level sigma_n"),
        ({"scenario": "A2T2O2"}, "takes the sections"),
        ({"physics": {"warp": 9}}, "unknown keys"),
    ],
)
def test_environment_table_mistakes_are_refused(table, message):
    with pytest.raises(ValueError, match=message):
        replace(TINY, environment=table)
