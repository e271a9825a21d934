"""Training throughput at the shipped configuration (policy/configs/train_a3t3o2_guided.toml; pass
another training TOML to measure it instead, e.g. the unguided policy/configs/train_a3t3o2.toml).

Prints updates per second (sampling a batch from the replay buffer, then one critic + actor step) for
the trainer's hot path and, in the same process on the same buffer contents, for the hot path it
replaced (kept below as `baseline_sample` and `baseline_update`: channel 2 re-rendered from positions for
every sampled transition, float32, the critic's head called once per agent), with their ratio; then
environment transitions per second (16 batched A3T3O2 environments with GP maps at 32x32, collected as
after the warm-up, in guided mode with the demonstrator flying its environments and labelling every state).
One torch thread, as training runs. The machine is shared and noisy: compare the figures of one run,
and on a loaded machine the ratio per CPU second.

`--against REV` measures the trainer's update at git revision REV (its policy/train.py and
policy/networks.py, read with `git show`) against today's instead, in the same alternating rounds:
the speed-up of one change to the hot path.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
import tomllib
import types
from dataclasses import asdict, fields, replace
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from cfswarm.policy.env import BatchedTargetSearchEnv
from cfswarm.policy.observation import Observation, build_observation
from cfswarm.policy.train import (
    ActorPolicy,
    Learner,
    ReplayBuffer,
    TrainConfig,
    collect_step,
    configure_torch,
    demo_weight,
    descend,
    make_demonstrator,
    resolve_precision,
    update,
)

CONFIG = Path(__file__).resolve().parents[1] / "policy/configs/train_a3t3o2_guided.toml"
SECONDS = 5.0
ROUNDS = 3  # baseline and trainer measured alternately, so that a change of load hits both


# -- the hot path before the rebuild (policy/train.py at f39f5ff), the same-run baseline -------------
class BaselineBuffer:
    """The old rows: GP maps as float16 plus positions, neighbours and obstacles; channel 2 re-rendered."""

    def __init__(self, capacity: int, n_streams: int, n_agents: int, n_obstacles: int, image_size: int):
        self.rows = max(capacity // n_streams, 2)
        shape = (self.rows, n_streams)
        self.maps = np.zeros(shape + (n_agents, 2, image_size, image_size), dtype=np.float16)
        self.positions = np.zeros(shape + (n_agents, 2), dtype=np.float32)
        self.velocities = np.zeros(shape + (n_agents, 2), dtype=np.float32)
        self.neighbours = np.zeros(shape + (n_agents, n_agents), dtype=bool)
        self.obstacles = np.zeros(shape + (n_obstacles, 2), dtype=np.float32)
        self.actions = np.zeros(shape + (n_agents, 2), dtype=np.float32)
        self.demo_actions = np.zeros(shape + (n_agents, 2), dtype=np.float32)
        self.rewards = np.zeros(shape, dtype=np.float32)

    def add(self, row: int, observation: Observation, buffer: ReplayBuffer) -> None:
        self.maps[row, :, :, 0], self.maps[row, :, :, 1] = observation.gp_mean, observation.gp_std
        self.positions[row], self.velocities[row] = observation.positions, observation.velocities
        self.neighbours[row], self.obstacles[row] = observation.neighbours, observation.obstacles
        self.actions[row], self.demo_actions[row] = buffer.actions[row], buffer.demo_actions[row]
        self.rewards[row] = buffer.rewards[row]


def baseline_sample(old: BaselineBuffer, rows: np.ndarray, streams: np.ndarray, spec) -> dict[str, np.ndarray]:
    following = (rows + 1) % old.rows

    def observation(r: np.ndarray) -> Observation:
        maps = old.maps[r, streams].astype(np.float32)
        return build_observation(
            maps[:, :, 0],
            maps[:, :, 1],
            old.positions[r, streams],
            old.velocities[r, streams],
            old.neighbours[r, streams],
            old.obstacles[r, streams],
            spec,
        )

    now, after = observation(rows), observation(following)
    return {
        "images": now.images,
        "velocities": now.velocities.astype(np.float32),
        "actions": old.actions[rows, streams],
        "rewards": old.rewards[rows, streams],
        "demo_actions": old.demo_actions[rows, streams],
        "next_images": after.images,
        "next_velocities": after.velocities.astype(np.float32),
    }


def baseline_update(
    learner: Learner, batch: dict[str, torch.Tensor], config: TrainConfig, imitation_weight: float
) -> None:
    images, velocities, actions = batch["images"], batch["velocities"], batch["actions"]
    next_images, next_velocities = batch["next_images"], batch["next_velocities"]
    b, n = actions.shape[:2]

    def act(actor, imgs, vels):
        return actor(imgs.flatten(0, 1), vels.flatten(0, 1)).reshape(b, n, 2)

    with torch.no_grad():
        next_actions = act(learner.actor_target, next_images, next_velocities)
        next_q = learner.critic_target(next_images.flatten(1, 2), next_velocities.flatten(1), next_actions.flatten(1))
        target = batch["rewards"][:, None] + config.gamma * next_q
    q = learner.critic(images.flatten(1, 2), velocities.flatten(1), actions.flatten(1))
    critic_loss = F.mse_loss(q, target)
    descend(learner.critic_optimizer, critic_loss, learner.critic, config.grad_clip)
    with torch.no_grad():
        critic_features = learner.critic.encode(images.flatten(1, 2))
    pre = learner.actor.preactivation(images.flatten(0, 1), velocities.flatten(0, 1)).reshape(b, n, 2)
    own = torch.tanh(pre)
    q_values = []
    for i in range(n):
        joint = torch.cat([actions[:, :i], own[:, i : i + 1], actions[:, i + 1 :]], dim=1)
        q_values.append(learner.critic.head(critic_features, velocities.flatten(1), joint.flatten(1)))
    q_own = torch.stack(q_values)
    regulariser = config.actor_regulariser * (pre**2).mean()
    imitation = ((own - batch["demo_actions"]) ** 2).sum(-1).mean()
    q_term = q_own.mean() / q_own.abs().mean().detach().clamp_min(1e-6)
    actor_loss = (
        -q_term + imitation_weight * imitation + regulariser if imitation_weight > 0 else -q_own.mean() + regulariser
    )
    descend(learner.actor_optimizer, actor_loss, learner.actor, config.grad_clip)
    with torch.no_grad():
        for net, target_net in ((learner.actor, learner.actor_target), (learner.critic, learner.critic_target)):
            for p, p_target in zip(net.parameters(), target_net.parameters()):
                p_target.lerp_(p, config.tau)


def rate(step) -> tuple[float, float]:
    """(updates per wall second, updates per CPU second of this process). On a loaded machine the wall
    figure swings with the share of a core the process gets; the CPU figure measures the work itself."""
    step()  # warm-up (oneDNN picks its kernels on the first call)
    wall, cpu, count = time.perf_counter(), time.process_time(), 0
    while time.perf_counter() - wall < SECONDS:
        step()
        count += 1
    return count / (time.perf_counter() - wall), count / (time.process_time() - cpu)


def trainer_at(revision: str) -> types.ModuleType:
    """policy/train.py as it was at `revision`, built on that revision's policy/networks.py."""
    root = Path(__file__).resolve().parents[1]

    def module(name: str, path: str) -> types.ModuleType:
        source = subprocess.run(
            ["git", "show", f"{revision}:{path}"], cwd=root, check=True, capture_output=True, text=True
        ).stdout
        result = sys.modules[name] = types.ModuleType(name)  # dataclasses look their module up
        exec(compile(source, f"{revision}:{path}", "exec"), result.__dict__)  # noqa: S102 (this repository's own code)
        return result

    today = sys.modules["cfswarm.policy.networks"]
    sys.modules["cfswarm.policy.networks"] = module("networks_then", "policy/networks.py")
    try:
        return module("train_then", "policy/train.py")
    finally:
        sys.modules["cfswarm.policy.networks"] = today


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("config", nargs="?", type=Path, default=CONFIG, help="training TOML")
    parser.add_argument(
        "--against", metavar="REV", help="time the trainer at this git revision instead of the pre-rebuild baseline"
    )
    arguments = parser.parse_args()
    path = arguments.config
    config = replace(TrainConfig.from_dict(tomllib.loads(path.read_text())), torch_threads=1)
    configure_torch(config)
    env_config = config.env_config()
    env = BatchedTargetSearchEnv(env_config, batch_size=config.n_envs, seed=0)
    buffer = ReplayBuffer(4_000, config.n_envs, env.n_agents, config.image_size)
    old = BaselineBuffer(4_000, config.n_envs, env.n_agents, env_config.scenario.n_obstacles, config.image_size)
    rng = np.random.default_rng(0)
    demonstrator = make_demonstrator(config)
    step = config.warmup_steps  # collect as right after the warm-up
    torch.manual_seed(0)
    learner = Learner.create(config, env.n_agents, torch.device("cpu"))
    observation, steps, start = env.reset(), 0, time.perf_counter()
    for _ in range(config.episode_length):
        row = buffer.written % buffer.rows
        result = collect_step(
            config, step, env, buffer, observation, ActorPolicy(learner.actor, torch.device("cpu")), demonstrator, rng
        )
        old.add(row, observation, buffer)
        observation, steps = result.observation, steps + config.n_envs
    env_rate = steps / (time.perf_counter() - start)
    old.add(buffer.add_observation(observation), observation, buffer)
    weight = demo_weight(config, step)

    def new_step() -> None:
        batch = buffer.sample(config.batch_size, rng, config.gamma, config.n_step)
        update(learner, {k: torch.as_tensor(v) for k, v in batch.items()}, config, weight)

    torch.manual_seed(0)
    baseline_learner = Learner.create(replace(config, precision="float32"), env.n_agents, torch.device("cpu"))
    for module in baseline_learner.modules().values():  # the old networks' ReLUs were not in place
        for layer in module.modules() if isinstance(module, torch.nn.Module) else ():
            if isinstance(layer, torch.nn.ReLU):
                layer.inplace = False

    def baseline_step() -> None:
        rows, streams = (
            rng.integers(0, config.episode_length, config.batch_size),
            rng.integers(0, config.n_envs, config.batch_size),
        )
        batch = baseline_sample(old, rows, streams, env_config.observation_spec)
        baseline_update(baseline_learner, {k: torch.as_tensor(v) for k, v in batch.items()}, config, weight)

    precision = str(resolve_precision(config.precision, torch.device("cpu"))).removeprefix("torch.")
    baseline_name = "baseline (re-rendered, float32, per-agent critic head)"
    if arguments.against:
        then = trainer_at(arguments.against)
        torch.manual_seed(0)
        known_then = {f.name for f in fields(then.TrainConfig)}  # an older trainer lacks later keys (n_step)
        config_then = then.TrainConfig(**{k: v for k, v in asdict(config).items() if k in known_then})
        learner_then = then.Learner.create(config_then, env.n_agents, torch.device("cpu"))
        baseline_name = f"trainer at {arguments.against} ({precision})"

        def baseline_step() -> None:
            batch = buffer.sample(config.batch_size, rng, config.gamma, config.n_step)
            then.update(learner_then, {k: torch.as_tensor(v) for k, v in batch.items()}, config, weight)

    rounds = [(rate(baseline_step), rate(new_step)) for _ in range(ROUNDS)]
    print(
        f"{path.name}, batch {config.batch_size}, {config.image_size}px, 1 torch thread, {ROUNDS} alternating rounds "
        f"of {SECONDS:.0f} s; updates per wall second / per CPU second:"
    )
    for name, index in ((baseline_name, 0), (f"trainer  (stored images, {precision}, batched head)", 1)):
        print(f"  {name}: " + ", ".join(f"{r[index][0]:.2f} / {r[index][1]:.2f}" for r in rounds))
    for kind, k in (("wall", 0), ("CPU", 1)):
        ratios = sorted(r[1][k] / r[0][k] for r in rounds)
        print(
            f"  ratio per {kind} second: median {ratios[ROUNDS // 2]:.1f}x (rounds {', '.join(f'{x:.1f}' for x in ratios)})"
        )
    new_rate = float(np.median([r[1][0] for r in rounds]))
    print(f"  {env_rate:.0f} env transitions/s ({config.n_envs} envs, GP maps, collecting as after the warm-up)")
    minutes = (config.total_steps / env_rate + config.total_steps / config.update_every / new_rate) / 60
    print(f"  {path.name} ({config.total_steps} steps, an update per {config.update_every}) needs {minutes:.0f} min")


if __name__ == "__main__":
    main()
