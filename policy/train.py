"""Map-based MADDPG with one shared actor and one shared centralised critic (docs/algorithm.md §7).

Read top to bottom, like a CleanRL script: the hyper-parameters (one dataclass), the replay buffer
that stores per-step float16 images, the update (critic, then actor, then soft targets), and the loop
that collects experience from B environments at once, evaluates, checkpoints and resumes.

The critic's TD target, for a joint transition (o, v, a, r, o', v'):
    y = r + gamma * Q_target(o', v', pi_target(o', v'))          (a time limit never ends a value)
With `n_step = n` the buffer sums the next m = n rewards (fewer at an episode's end) and bootstraps m steps on:
    y = sum_{k<m} gamma^k r_{t+k} + gamma^m * Q_target(o_{t+m}, v_{t+m}, pi_target(o_{t+m}, v_{t+m}))
(uncorrected for the behaviour policy, as in Ape-X/D4PG: the noise is small and the actions near the actor's).
The actor loss replaces only agent i's action with the actor's (the paper), averaged over i:
    L_pi = -(1/N) sum_i Q(o, v, a^{-i}, pi(o^i, v^i)) + 1e-3 * mean(pre-tanh^2)
The critic's image features do not depend on actions, so they are computed once per batch.

Guided mode (`demonstrator = "classical"`), for a budget ~500x below the paper's: the classical
search-and-track controller flies the warm-up and `demo_envs` of the B environments, and labels
every visited state with its action a*, learner's states included (as DAgger does). The actor loss
becomes TD3+BC's, with the weight w decayed like the exploration noise:
    L_pi = -(1/N) sum_i Q_i / mean|Q_i| + w * mean ||pi(o^i, v^i) - a*^i||^2 + 1e-3 * mean(pre-tanh^2)
Dividing by mean|Q| (no gradient) makes w mean the same at any return scale.

Residual mode (`residual_scale > 0`, with the classical demonstrator; docs/policy.md §5): the actor learns a
correction to the classical controller, a = clip(a* + residual_scale * pi(o, v), -1, 1) (policy/residual.py),
its last layer starting at zero so that the untrained policy is the classical controller. The critic learns
the value of the total action; the target policy composes on the successor's label a*'; the guided loss's
w * ||a - a*||^2 now keeps the residual small. `critic_only_updates` lets the critic learn the controller's
value before the actor moves. With `residual_on = "goal"` the residual moves the controller's goal instead, by
residual_scale * pi(o, v) in workspace units, and the controller's steering flies the moved goal: the critic
then learns the value of the offset (the buffer's action; ResidualSpec.decision), its label is the zero offset
(the controller's own goal), and the imitation term is a penalty on the offset's size (docs/policy.md §5.2).
With `goal_input` the actor and the critic also read the base's plan of each state (its goal relative to the agent,
and whether it tracks), stored with the observation: pi(o, v, g) (docs/policy.md §5.3).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from cfswarm.policy.baselines import GOAL_FEATURES, ClassicalSearchTrackPolicy, GoalPlan
from cfswarm.policy.env import BatchedTargetSearchEnv, EnvConfig, GPParams, StepResult, observed
from cfswarm.policy.evaluate import run_episodes
from cfswarm.policy.checkpoint import BEST_NAME, CHECKPOINT_FORMAT, CHECKPOINT_NAME, load_checkpoint, save_atomically
from cfswarm.policy.metrics import EpisodeMetrics, MetricsAccumulator
from cfswarm.policy.networks import Actor, Critic, NetworkConfig
from cfswarm.policy.observation import Observation
from cfswarm.policy.reporting import MetricsLogger, ProgressBar, plot_learning_curves
from cfswarm.policy.residual import ResidualActions, ResidualSpec
from cfswarm.policy.scenario import Scenario


# ---------------------------------------------------------------------------------------------
# Hyper-parameters: everything a run depends on, in one place.
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TrainConfig:
    seed: int = 1
    scenario: str = "A3T3O2"
    image_size: int = 32
    map_mode: str = "gp"  # "gp" or "ground_truth" (the paper's Fig. 6 ablation)
    encoder: str = "softargmax"  # or "flatten" (the naive CNN of the ablation)
    episode_length: int = 100
    sigma_n: float = 0.1
    total_steps: int = 320_000  # joint environment transitions (200 rounds of 16 episodes)
    n_envs: int = 16  # environments stepped together
    buffer_size: int = 100_000  # joint transitions kept
    batch_size: int = 256
    warmup_steps: int = 10_000  # uniform random actions before the first update
    update_every: int = 100  # transitions between two updates (the paper: every 100 steps)
    updates_per_round: int = 1
    gamma: float = 0.95
    n_step: int = 1  # rewards summed before the TD target bootstraps (ReplayBuffer.sample)
    tau: float = 0.01
    actor_lr: float = 1e-3
    critic_lr: float = 1e-3
    grad_clip: float = 0.5
    actor_regulariser: float = 1e-3
    noise_start: float = 0.3  # Gaussian exploration std, decayed linearly ...
    noise_end: float = 0.05
    noise_decay_fraction: float = 0.6  # ... over this fraction of the run
    shield: bool = False  # train through the approach-speed shield the flight applies (docs/policy.md §3)
    environment: dict[str, Any] = field(
        default_factory=dict
    )  # [environment.gp], [environment.physics], ... (env_config)
    demonstrator: str = "none"  # "none": the paper's MADDPG; "classical": guided (module doc)
    demo_weight_start: float = 0.0  # w of the guided actor loss, decayed linearly like the noise
    demo_weight_end: float = 0.0
    demo_envs: int = 0  # environments the demonstrator keeps flying (with noise) after the warm-up
    residual_scale: float = 0.0  # > 0: the actor is a residual of this range on the demonstrator (module doc)
    residual_on: str = "action"  # what the residual changes: "action" (the force) or "goal" (policy/residual.py)
    critic_only_updates: int = 0  # the first updates train the critic alone (the actor waits for a usable Q)
    goal_input: bool = False  # the residual actor (and the critic) read the base's plan, GoalPlan.features (§5.3)
    eval_every: int = 20_000  # transitions between evaluations (deterministic policy)
    eval_episodes: int = 20
    checkpoint_every: int = 50_000
    device: str = "auto"  # "cpu", "cuda" or "auto" (a GPU when one is present)
    precision: str = "auto"  # "float32", "bfloat16" or "auto" (bfloat16 where the device has it natively)
    torch_threads: int = 1  # one thread is faster than two on a shared 2-core machine (measured)

    def __post_init__(self) -> None:
        if self.total_steps % (self.n_envs * self.episode_length):
            raise ValueError(
                f"total_steps {self.total_steps} must be a whole number of rounds of {self.n_envs} episodes "
                f"of {self.episode_length} steps (checkpoints fall on episode boundaries)"
            )
        if self.buffer_size < self.batch_size or self.warmup_steps < self.batch_size:
            raise ValueError("buffer_size and warmup_steps must both hold at least one batch")
        if self.demonstrator not in ("none", "classical"):
            raise ValueError(f"demonstrator {self.demonstrator!r} is neither 'none' nor 'classical'")
        if self.demonstrator == "classical" and self.map_mode != "gp":
            raise ValueError("the classical demonstrator plans on GP maps: use map_mode = 'gp' with it")
        if self.demonstrator == "none" and (self.demo_weight_start or self.demo_weight_end or self.demo_envs):
            raise ValueError("demo_weight_start, demo_weight_end and demo_envs need demonstrator = 'classical'")
        try:
            self.env_config()
        except (TypeError, ValueError) as error:
            raise ValueError(f"[environment]: {error}") from None
        if self.precision not in ("auto", "float32", "bfloat16"):
            raise ValueError(f"precision {self.precision!r} is not one of 'auto', 'float32', 'bfloat16'")
        if not 0 <= self.demo_envs <= self.n_envs:
            raise ValueError(f"demo_envs {self.demo_envs} must lie in [0, n_envs = {self.n_envs}]")
        if self.residual_scale:
            if self.demonstrator != "classical":
                raise ValueError("residual_scale needs demonstrator = 'classical': the residual is added to its action")
            self.residual_spec()  # a ValueError names a bad range or target
        elif self.residual_on != "action":
            raise ValueError(f"residual_on = {self.residual_on!r} needs residual_scale > 0 (the residual's range)")
        if self.goal_input and not self.residual_scale:
            raise ValueError("goal_input needs residual_scale > 0: the goal is the base controller's plan")
        if not 1 <= self.n_step < self.episode_length:
            raise ValueError(f"n_step {self.n_step} must lie in [1, episode_length = {self.episode_length})")
        if self.critic_only_updates < 0:
            raise ValueError(f"critic_only_updates {self.critic_only_updates} must be >= 0")

    def env_config(self) -> EnvConfig:
        """The one environment of the run, exported with the actor (docs/policy.md §2): the top-level keys,
        then the `[environment]` table's sections over EnvConfig's defaults (e.g. gp.consensus_weights)."""
        base = EnvConfig(
            scenario=Scenario.parse(self.scenario),
            episode_length=self.episode_length,
            image_size=self.image_size,
            map_mode=self.map_mode,
            gp=GPParams(sigma_n=self.sigma_n),
            shield=self.shield,
        ).to_dict()
        for section, values in self.environment.items():
            if not isinstance(values, dict) or section not in ENVIRONMENT_SECTIONS:
                raise ValueError(
                    f"environment.{section}: the [environment] table takes the sections "
                    f"{ENVIRONMENT_SECTIONS} (scenario, image size, map mode, episode length, sigma_n "
                    "and shield are top-level training keys)"
                )
            if section == "gp" and "sigma_n" in values:
                raise ValueError("environment.gp.sigma_n: set the top-level sigma_n instead")
            base[section] = {**base[section], **values}
        return EnvConfig.from_dict(base)

    def network_config(self) -> NetworkConfig:
        return NetworkConfig(image_size=self.image_size, encoder=self.encoder, goal_input=self.goal_input)

    def residual_spec(self) -> ResidualSpec | None:
        """The base controller and range of a residual actor (exported in its sidecar); None for a plain actor."""
        return ResidualSpec.of_training(asdict(self))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "TrainConfig":
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown training keys {unknown}; allowed: {sorted(known)}")
        return cls(**data)


ENVIRONMENT_SECTIONS = ("gp", "physics", "reward", "spawn")


def decayed(config: TrainConfig, step: int, start: float, end: float) -> float:
    """Linear from `start` to `end` over the first noise_decay_fraction of the run, then `end`."""
    progress = min(step / (config.noise_decay_fraction * config.total_steps), 1.0)
    return start + progress * (end - start)


def noise_std(config: TrainConfig, step: int) -> float:
    return decayed(config, step, config.noise_start, config.noise_end)


def demo_weight(config: TrainConfig, step: int) -> float:
    return decayed(config, step, config.demo_weight_start, config.demo_weight_end)


def configure_torch(config: TrainConfig) -> None:
    torch.set_num_threads(config.torch_threads)
    # The soft-argmax's softmax underflows as training sharpens it, and the actor's backward pass
    # through denormal numbers ran 2.9x slower on this x86 CPU (0.86 s against 0.30 s per update,
    # measured on a 16k-step ablation checkpoint); flushing them to zero only drops values below ~1e-38.
    torch.set_flush_denormal(True)


def resolve_precision(name: str, device: torch.device) -> torch.dtype:
    """ "auto": bfloat16 where the device computes it natively (CPUs with AVX-512 BF16 or AMX, CUDA GPUs
    from Ampere on), else float32."""
    if name == "float32":
        return torch.float32
    if name == "bfloat16":
        return torch.bfloat16
    if device.type == "cuda":
        native = torch.cuda.is_bf16_supported()
    else:
        # oneDNN also runs bfloat16 on plain AVX-512 by emulation, slower than float32: ask for the instructions
        avx512_bf16 = torch.cpu._is_avx512_bf16_supported()  # noqa: SLF001
        amx = torch.cpu._is_amx_tile_supported()  # noqa: SLF001
        native = torch.backends.mkldnn.is_available() and (avx512_bf16 or amx)
    return torch.bfloat16 if native else torch.float32


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


# ---------------------------------------------------------------------------------------------
# Replay buffer: one row per time step of each environment, images as float16.
# ---------------------------------------------------------------------------------------------
class ReplayBuffer:
    """Per-step rows in B parallel streams; row t+1 of a stream is the next observation of row t.

    A row stores every agent's 3-channel image as float16 (built once, at collection: sampling only
    indexes, docs/policy.md §4), the velocities, the action taken, the demonstrator's action for that
    state (guided mode) and the reward that followed; a 32x32 step of 3 agents costs about 18 KB. The
    last row of an episode holds the final observation, its label and no action: a successor, never a start.
    """

    def __init__(self, capacity: int, n_streams: int, n_agents: int, image_size: int):
        self.rows = max(capacity // n_streams, 2)
        shape = (self.rows, n_streams)
        self.images = np.zeros(shape + (n_agents, 3, image_size, image_size), dtype=np.float16)
        self.velocities = np.zeros(shape + (n_agents, 2), dtype=np.float32)
        self.actions = np.zeros(shape + (n_agents, 2), dtype=np.float32)
        self.demo_actions = np.zeros(shape + (n_agents, 2), dtype=np.float32)
        self.goals = np.zeros(shape + (n_agents, GOAL_FEATURES), dtype=np.float32)  # the base's plan (goal_input)
        self.rewards = np.zeros(shape, dtype=np.float32)
        self.has_action = np.zeros(self.rows, dtype=bool)
        self.written = 0  # rows written in total (the write pointer is written % rows)

    def add_observation(
        self, observation: Observation, demo_actions: np.ndarray | None = None, goals: np.ndarray | None = None
    ) -> int:
        row = self.written % self.rows
        self.images[row] = observation.images
        self.velocities[row] = observation.velocities
        if demo_actions is not None:
            self.demo_actions[row] = demo_actions
        if goals is not None:
            self.goals[row] = goals
        self.has_action[row] = False
        self.written += 1
        return row

    def add_action(self, row: int, actions: np.ndarray, rewards: np.ndarray) -> None:
        self.actions[row] = actions
        self.rewards[row] = rewards
        self.has_action[row] = True

    def __len__(self) -> int:
        return int(min(self.written, self.rows) * self.velocities.shape[1])

    def sample(self, count: int, rng: np.random.Generator, gamma: float, n_step: int) -> dict[str, np.ndarray]:
        """`count` transitions of up to `n_step` steps: `rewards` is the discounted sum of the m rewards that
        followed a row, `discounts` gamma^m, `next_*` the row m steps on. m = n_step unless the episode ends
        first (its final row has no action) or the newest row does (its successor is not written yet)."""
        newest = (self.written - 1) % self.rows
        valid = np.flatnonzero(self.has_action[: min(self.written, self.rows)])
        valid = valid[valid != newest]  # its successor is not written yet
        rows = rng.choice(valid, size=count)
        streams = rng.integers(0, self.velocities.shape[1], size=count)
        returns, discounts = np.zeros(count), np.ones(count)
        following, going = rows, np.ones(count, dtype=bool)
        for _ in range(n_step):  # every row still `going` has an action and a written successor
            returns += np.where(going, discounts * self.rewards[following, streams], 0.0)
            discounts = np.where(going, discounts * gamma, discounts)
            following = np.where(going, (following + 1) % self.rows, following)
            going &= self.has_action[following] & (following != newest)
        return {
            "images": self.images[rows, streams],
            "velocities": self.velocities[rows, streams],
            "actions": self.actions[rows, streams],
            "rewards": returns.astype(np.float32),
            "discounts": discounts.astype(np.float32),
            "demo_actions": self.demo_actions[rows, streams],
            "goals": self.goals[rows, streams],
            "next_images": self.images[following, streams],
            "next_velocities": self.velocities[following, streams],
            "next_demo_actions": self.demo_actions[following, streams],
            "next_goals": self.goals[following, streams],
        }

    ARRAYS = ("images", "velocities", "actions", "demo_actions", "goals", "rewards", "has_action")

    def state_dict(self) -> dict[str, Any]:
        """Tensors and an int: what `torch.load(weights_only=True)` reads back (docs/policy.md §1)."""
        return {**{name: torch.from_numpy(getattr(self, name)) for name in self.ARRAYS}, "written": self.written}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for name in self.ARRAYS:
            setattr(self, name, state[name].numpy())
        self.written = int(state["written"])


# ---------------------------------------------------------------------------------------------
# Networks and one update.
# ---------------------------------------------------------------------------------------------
@dataclass
class Learner:
    actor: Actor
    critic: Critic
    actor_target: Actor
    critic_target: Critic
    actor_optimizer: torch.optim.Optimizer
    critic_optimizer: torch.optim.Optimizer
    compute_dtype: torch.dtype = torch.float32  # bfloat16: convolutions and matmuls under autocast (§4)

    @classmethod
    def create(cls, config: TrainConfig, n_agents: int, device: torch.device) -> "Learner":
        net = config.network_config()
        compute_dtype = resolve_precision(config.precision, device)
        # bfloat16 convolutions run fastest on channels-last tensors (oneDNN); float32 ones on the default
        layout = torch.channels_last if compute_dtype == torch.bfloat16 else torch.contiguous_format
        actor, critic = Actor(net), Critic(n_agents, net)
        if config.residual_scale:  # the untrained residual is zero: the policy starts as its base controller
            output = actor.mlp[-1]
            assert isinstance(output, torch.nn.Linear)  # Actor's MLP ends with its output layer
            torch.nn.init.zeros_(output.weight)
            torch.nn.init.zeros_(output.bias)
        actor_target, critic_target = Actor(net), Critic(n_agents, net)
        actor_target.load_state_dict(actor.state_dict())
        critic_target.load_state_dict(critic.state_dict())
        # Module.to takes memory_format (torch.nn.Module.to's documented signature); torch's stubs omit it
        actor, critic, actor_target, critic_target = (
            net.to(device, memory_format=layout)  # type: ignore[call-overload]
            for net in (actor, critic, actor_target, critic_target)
        )
        return cls(
            actor,
            critic,
            actor_target,
            critic_target,
            # fused: one kernel over all parameters (the per-parameter loop cost ~1 ms a step on this CPU)
            torch.optim.Adam(actor.parameters(), lr=config.actor_lr, fused=True),
            torch.optim.Adam(critic.parameters(), lr=config.critic_lr, fused=True),
            compute_dtype,
        )

    def modules(self) -> dict[str, torch.nn.Module | torch.optim.Optimizer]:
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "compute_dtype"}


def descend(optimizer: torch.optim.Optimizer, loss: torch.Tensor, network: torch.nn.Module, grad_clip: float) -> None:
    """One gradient step of `network` on `loss`, its gradient norm clipped to `grad_clip`."""
    optimizer.zero_grad()
    loss.backward()
    torch.nn.utils.clip_grad_norm_(network.parameters(), grad_clip)
    optimizer.step()


def stack_agents(images: torch.Tensor) -> torch.Tensor:
    """(B, N, C, H, W) -> (B, N*C, H, W): the critic sees every agent's image on its channels."""
    return images.flatten(1, 2)


def replace_each_agent(actions: torch.Tensor, own: torch.Tensor) -> torch.Tensor:
    """(B, N, 2) buffer actions, (B, N, 2) the actor's -> (N, B, N, 2): in row i, agent i's action is
    the actor's and the others' are the buffer's (the paper's per-agent actor loss, batched)."""
    n = actions.shape[1]
    mine = torch.eye(n, dtype=torch.bool, device=actions.device)[:, None, :, None]  # (N, 1, N, 1)
    return torch.where(mine, own[None], actions[None])


def update(
    learner: Learner,
    batch: dict[str, torch.Tensor],
    config: TrainConfig,
    imitation_weight: float = 0.0,
    train_actor: bool = True,
) -> dict[str, float]:
    layout = torch.channels_last if learner.compute_dtype == torch.bfloat16 else torch.contiguous_format
    residual = config.residual_spec()
    velocities, actions, next_velocities = batch["velocities"], batch["actions"], batch["next_velocities"]
    b, n = actions.shape[:2]
    # the base's plan, per agent (B*N, GOAL_FEATURES), that a goal-seeing actor reads; None for the others
    goals, next_goals = (
        (batch["goals"].flatten(0, 1), batch["next_goals"].flatten(0, 1)) if config.goal_input else (None, None)
    )

    def states(velocities: torch.Tensor, goals: torch.Tensor | None) -> torch.Tensor:
        """(B, N * state_dim): every agent's velocity (and plan), agent by agent, as the critic reads them."""
        per_agent = velocities if goals is None else torch.cat([velocities, goals.reshape(b, n, -1)], dim=-1)
        return per_agent.flatten(1)

    # The buffer's float16 images, cast once to the compute dtype by way of float32 (torch's direct
    # float16 -> bfloat16 cast is not vectorised on the CPU, docs/policy.md §4), then each layout made from
    # that: the actor reads (B*N, 3, H, W), the critic (B, 3N, H, W).
    def agent_and_team(images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        images = images.float().to(learner.compute_dtype)
        return (
            images.flatten(0, 1).contiguous(memory_format=layout),
            stack_agents(images).contiguous(memory_format=layout),
        )

    agent_images, team_images = agent_and_team(batch["images"])
    next_agent_images, next_team_images = agent_and_team(batch["next_images"])
    autocast = torch.autocast(
        agent_images.device.type, dtype=learner.compute_dtype, enabled=learner.compute_dtype != torch.float32
    )

    # Critic: one TD step towards the target networks' bootstrapped value. (One autocast region per
    # phase: autocast casts each weight once per region.)
    with autocast:
        with torch.no_grad():
            next_actions = learner.actor_target(next_agent_images, next_velocities.flatten(0, 1), next_goals)
            next_actions = next_actions.reshape(b, n, 2)
            if residual is not None:
                next_actions = residual.decision(batch["next_demo_actions"], next_actions.float())
            next_q = learner.critic_target(
                next_team_images, states(next_velocities, next_goals), next_actions.flatten(1)
            )
            target = batch["rewards"][:, None] + batch["discounts"][:, None] * next_q.float()
        q = learner.critic(team_images, states(velocities, goals), actions.flatten(1)).float()
    critic_loss = F.mse_loss(q, target)
    descend(learner.critic_optimizer, critic_loss, learner.critic, config.grad_clip)
    losses = {"critic_loss": critic_loss.item(), "q_mean": q.mean().item()}
    if not train_actor:
        soft_update(learner.critic, learner.critic_target, config.tau)
        return losses

    # Actor: for each agent i, the buffer's joint action with a^i replaced by the actor's; the critic's
    # image features do not depend on actions, so they are computed once and its head runs on all N at once.
    with autocast:
        with torch.no_grad():
            critic_features = learner.critic.encode(team_images)
        pre = learner.actor.preactivation(agent_images, velocities.flatten(0, 1), goals).float().reshape(b, n, 2)
        own = torch.tanh(pre)
        if residual is not None:
            own = residual.decision(batch["demo_actions"], own)
        joint = replace_each_agent(actions, own).reshape(n * b, n * 2)
        q_own = learner.critic.head(critic_features.repeat(n, 1), states(velocities, goals).repeat(n, 1), joint)
        q_own = q_own.float().reshape(n, b, 1)
    regulariser = config.actor_regulariser * (pre**2).mean()
    if imitation_weight > 0.0:
        imitation = ((own - batch["demo_actions"]) ** 2).sum(-1).mean()
        q_term = q_own.mean() / q_own.abs().mean().detach().clamp_min(1e-6)
        actor_loss = -q_term + imitation_weight * imitation + regulariser
    else:
        imitation = torch.zeros(())
        actor_loss = -q_own.mean() + regulariser
    descend(learner.actor_optimizer, actor_loss, learner.actor, config.grad_clip)

    soft_update(learner.actor, learner.actor_target, config.tau)
    soft_update(learner.critic, learner.critic_target, config.tau)
    return losses | {"actor_loss": actor_loss.item(), "imitation_loss": imitation.item()}


@torch.no_grad()
def soft_update(net: torch.nn.Module, target_net: torch.nn.Module, tau: float) -> None:
    torch._foreach_lerp_(list(target_net.parameters()), list(net.parameters()), tau)


# ---------------------------------------------------------------------------------------------
# The deterministic actor as a Policy, for evaluation during training.
# ---------------------------------------------------------------------------------------------
@dataclass
class ActorPolicy:
    actor: Actor
    device: torch.device
    residual: ResidualActions | None = None  # residual mode: the actor's output is added to its base's action
    name: str = "maddpg-actor"

    def reset(self, seed: int | None = None) -> None:
        """Deterministic and stateless."""

    def act(self, observation: Observation) -> np.ndarray:
        if self.residual is None:
            return self.output(observation)
        plan = self.residual.plan(observation)
        return self.residual(observation, self.output(observation, self.goal_input(plan)), plan)

    def goal_input(self, plan: GoalPlan | None) -> np.ndarray | None:
        """What the actor reads of its base's plan (GoalPlan.features); None for an actor without the goal input."""
        return plan.features() if self.actor.config.goal_input and plan is not None else None

    @torch.no_grad()
    def output(self, observation: Observation, goals: np.ndarray | None = None) -> np.ndarray:
        """The actor network's own output in [-1, 1] (the action, or the residual in residual mode); `goals`
        (..., N, GOAL_FEATURES) is the goal_input of an actor that reads its base's plan."""
        images = torch.as_tensor(observation.images, device=self.device)
        velocities = torch.as_tensor(observation.velocities, dtype=torch.float32, device=self.device)
        lead = images.shape[:-3]
        plan = None if goals is None else torch.as_tensor(goals, device=self.device).reshape(-1, GOAL_FEATURES)
        out = self.actor(images.reshape((-1,) + images.shape[-3:]), velocities.reshape(-1, 2), plan)
        result: np.ndarray = out.reshape(lead + (2,)).cpu().numpy().astype(np.float64)
        return result


# ---------------------------------------------------------------------------------------------
# Run state, checkpoints and the training loop.
# ---------------------------------------------------------------------------------------------
@dataclass
class RunState:
    step: int = 0
    updates: int = 0
    episodes: int = 0
    best_eval_r_avg: float = float("-inf")
    history: list[dict[str, Any]] = field(default_factory=list)


def save_checkpoint(
    path: Path,
    config: TrainConfig,
    learner: Learner,
    buffer: ReplayBuffer,
    run: RunState,
    rng: np.random.Generator,
    env: BatchedTargetSearchEnv,
) -> None:
    save_atomically(
        {
            "format": CHECKPOINT_FORMAT,
            "config": asdict(config),
            "environment": config.env_config().to_dict(),
            "network": config.network_config().to_dict(),
            "networks": {name: module.state_dict() for name, module in learner.modules().items()},
            "buffer": buffer.state_dict(),
            "run": asdict(run),
            "rng": rng.bit_generator.state,
            "env_rngs": env.rng_states(),
            "torch_rng": torch.get_rng_state(),
        },
        path,
    )


def save_best_actor(path: Path, config: TrainConfig, actor: Actor, run: RunState) -> None:
    """The actor alone, in the checkpoint's layout so that `export_checkpoint` reads it too."""
    save_atomically(
        {
            "format": CHECKPOINT_FORMAT,
            "config": asdict(config),
            "environment": config.env_config().to_dict(),
            "network": config.network_config().to_dict(),
            "networks": {"actor": actor.state_dict()},
            "run": asdict(run),
        },
        path,
    )


def make_demonstrator(config: TrainConfig) -> ClassicalSearchTrackPolicy | None:
    """Guided mode's demonstrator, tuned to the run's sensor noise; None for the paper's MADDPG."""
    if config.demonstrator != "classical":
        return None
    return ClassicalSearchTrackPolicy.for_environment(config.sigma_n, config.env_config().physics)


def actor_policy(config: TrainConfig, actor: Actor, device: torch.device) -> ActorPolicy:
    """The actor as the policy it is trained to be: alone, or as a residual on its base controller."""
    spec = config.residual_spec()
    residual = None if spec is None else ResidualActions(spec, config.sigma_n, config.env_config().physics)
    return ActorPolicy(actor, device, residual)


def collect_step(
    config: TrainConfig,
    step: int,
    env: BatchedTargetSearchEnv,
    buffer: ReplayBuffer,
    observation: Observation,
    actor: ActorPolicy,
    demonstrator: ClassicalSearchTrackPolicy | None,
    rng: np.random.Generator,
) -> StepResult:
    """One batched step of experience: store the observation, its label (guided mode) and the base's plan (residual
    mode, planned once a step), decide, fly the decision (a residual's on that plan), store the decision and the
    reward that followed."""
    plan = None if demonstrator is None else demonstrator.plan(observation)  # the residual base's plan too
    demo = label(config, demonstrator, observation, plan)
    goals = actor.goal_input(plan)
    row = buffer.add_observation(observation, demo, goals)
    actions = behaviour_actions(config, step, observation, actor, demo, goals, rng)
    if actor.residual is not None:
        assert plan is not None  # a residual run has its base as demonstrator (TrainConfig)
        result = env.step(actor.residual.forces(observation, actions, plan))
    else:
        result = env.step(actions)
    buffer.add_action(row, actions, result.reward)
    return result


def label(
    config: TrainConfig,
    demonstrator: ClassicalSearchTrackPolicy | None,
    observation: Observation,
    plan: GoalPlan | None,
) -> np.ndarray | None:
    """The demonstrator's decision for a state (guided and residual modes) from its `plan` of it, None without one:
    its action, or for a goal residual the zero offset (its own goal; ResidualActions.forces flies it)."""
    if demonstrator is None or plan is None:
        return None
    if config.residual_on == "goal":
        return np.zeros(observation.positions.shape, dtype=np.float32)
    return demonstrator.fly(observation, plan).astype(np.float32)


def behaviour_actions(
    config: TrainConfig,
    step: int,
    observation: Observation,
    actor: ActorPolicy,
    demo: np.ndarray | None,
    goals: np.ndarray | None,
    rng: np.random.Generator,
) -> np.ndarray:
    """The actions (the decisions the critic learns, ResidualSpec.decision) that collect experience. Warm-up:
    uniform, or the demonstrator's plus noise. Then the actor's plus noise (in residual mode composed on the label,
    already computed), except in the first `demo_envs` environments: the demonstrator's."""
    shape = observation.positions.shape
    if step < config.warmup_steps:
        if demo is None:
            return rng.uniform(-1.0, 1.0, shape)
        actions = demo.copy()
    else:
        if actor.residual is not None and demo is not None:
            actions = actor.residual.spec.decision(demo.astype(np.float64), actor.output(observation, goals))
        else:
            actions = actor.act(observation)
        if demo is not None:
            actions[: config.demo_envs] = demo[: config.demo_envs]
    return np.clip(actions + rng.normal(0.0, noise_std(config, step), shape), -1, 1)


def train(
    config: TrainConfig, out: Path, resume: bool = False, progress: bool = True, stop_at: int | None = None
) -> RunState:
    """Train (or resume from out/checkpoint.pt) until config.total_steps, or until `stop_at` steps
    (the end of the round that reaches it) to split a long run over several sessions."""
    out.mkdir(parents=True, exist_ok=True)
    configure_torch(config)
    device = resolve_device(config.device)
    env_config = config.env_config()
    env = BatchedTargetSearchEnv(env_config, batch_size=config.n_envs, seed=config.seed)
    n_agents = env.n_agents
    torch.manual_seed(config.seed)  # before the networks are built: their initial weights are drawn
    learner = Learner.create(config, n_agents, device)
    buffer = ReplayBuffer(config.buffer_size, config.n_envs, n_agents, config.image_size)
    rng = np.random.default_rng([config.seed, 7])
    run = RunState()
    demonstrator = make_demonstrator(config)

    checkpoint_path = out / CHECKPOINT_NAME
    if resume and checkpoint_path.exists():
        saved = load_checkpoint(checkpoint_path, device)
        if saved["config"] != asdict(config):
            raise ValueError(f"{checkpoint_path} was written by another configuration; resume with the same one")
        for name, module in learner.modules().items():
            module.load_state_dict(saved["networks"][name])
        buffer.load_state_dict(saved["buffer"])
        run = RunState(**saved["run"])
        rng.bit_generator.state = saved["rng"]
        env.set_rng_states(saved["env_rngs"])
        torch.set_rng_state(saved["torch_rng"])
    (out / "config.json").write_text(json.dumps(asdict(config), indent=2) + "\n")

    logger = MetricsLogger(out, resume=run.step > 0)
    bar = ProgressBar(config.total_steps, run.step, enabled=progress)
    started, steps_at_start = time.perf_counter(), run.step
    losses: dict[str, float] = {}
    policy = actor_policy(config, learner.actor, device)
    try:
        end = config.total_steps if stop_at is None else min(stop_at, config.total_steps)
        while run.step < end:
            # One round: every environment plays one episode, so checkpoints fall between episodes.
            observation = observed(env.reset())
            episode = MetricsAccumulator()
            for _ in range(config.episode_length):
                result = collect_step(config, run.step, env, buffer, observation, policy, demonstrator, rng)
                episode.add(result.outcome)
                observation = observed(result.observation)
                before, run.step = run.step, run.step + config.n_envs
                if run.step >= config.warmup_steps:
                    for _ in range(
                        config.updates_per_round * (run.step // config.update_every - before // config.update_every)
                    ):
                        batch = {
                            k: torch.as_tensor(v, device=device)
                            for k, v in buffer.sample(config.batch_size, rng, config.gamma, config.n_step).items()
                        }
                        train_actor = run.updates >= config.critic_only_updates
                        losses = update(learner, batch, config, demo_weight(config, run.step), train_actor)
                        run.updates += 1
                bar.advance(run.step)
            plan = None if demonstrator is None else demonstrator.plan(observation)
            buffer.add_observation(  # a successor only
                observation, label(config, demonstrator, observation, plan), policy.goal_input(plan)
            )
            run.episodes += config.n_envs

            record = {
                "step": run.step,
                "updates": run.updates,
                "episodes": run.episodes,
                "noise": noise_std(config, run.step),
                "demo_weight": demo_weight(config, run.step),
                "steps_per_s": (run.step - steps_at_start) / (time.perf_counter() - started),
                **{f"train_{k}": v for k, v in summarise(episode.result(), config.episode_length).items()},
                **losses,
            }
            if run.step % config.eval_every < config.n_envs * config.episode_length or run.step >= config.total_steps:
                evaluation = run_episodes(policy, env_config, config.eval_episodes, seed=10_000 + config.seed)
                record.update({f"eval_{k}": v for k, v in summarise(evaluation, config.episode_length).items()})
                if record["eval_r_avg"] > run.best_eval_r_avg:
                    run.best_eval_r_avg = record["eval_r_avg"]
                    save_best_actor(out / BEST_NAME, config, learner.actor, run)
            run.history.append(record)
            logger.write(record)
            bar.describe(record)
            if run.step % config.checkpoint_every < config.n_envs * config.episode_length or run.step >= end:
                save_checkpoint(checkpoint_path, config, learner, buffer, run, rng, env)
    finally:
        bar.close()
        logger.close()
    plot_learning_curves({config.encoder: [run.history]}, out / "learning_curve.png")
    return run


def summarise(metrics: EpisodeMetrics, episode_length: int) -> dict[str, float]:
    """Means over episodes; the episodic return is the sum of the T step rewards."""
    means = {name: metrics.mean(name) for name in ("r_avg", "d_final", "cr_aa", "cr_ao")}
    return means | {"return": means["r_avg"] * episode_length}
