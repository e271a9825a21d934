"""How far a goal residual moves the classical controller's goals, and how much of that depends on the goal it sees
(docs/policy.md §5.2, §5.3).

Flies an exported goal residual (its sidecar's `base.acts_on` is "goal") on episodes of one configuration, shielded,
and prints per step and agent the offset it adds to the controller's goal (0.3 x the model's output, workspace
units): mean, p95 and max of its length, split by whether the controller tracks a target or explores. For an actor
that reads the controller's plan (`network.goal_input`) it also runs the model on the same images and velocities
with the plan replaced by "the goal is where the agent is, exploring" and prints how far that moves the offset: the
part of the offset that depends on the goal input. A map pixel is 0.0625 units.

    python bench/bench_goal_offsets.py --policy STEM.json [--scenario A3T3O2 --episodes 16 --seed 123 --sigma-n 0.1]
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from cfswarm.policy.env import BatchedTargetSearchEnv, EnvConfig, observed
from cfswarm.policy.runtime import load_policy
from cfswarm.policy.scenario import Scenario


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--policy", required=True, help="an exported goal residual (STEM.json)")
    parser.add_argument("--scenario", default="A3T3O2")
    parser.add_argument("--episodes", type=int, default=16)
    parser.add_argument("--seed", type=int, default=123)
    parser.add_argument("--sigma-n", type=float, default=0.1)
    args = parser.parse_args()

    config = replace(EnvConfig(), shield=True).with_scenario(Scenario.parse(args.scenario))
    config = replace(config, gp=replace(config.gp, sigma_n=args.sigma_n))
    policy = load_policy(args.policy, expected=config.observation_spec, sensor_sigma_n=args.sigma_n)
    if policy.residual is None or policy.residual.spec.acts_on != "goal":
        raise SystemExit(f"{args.policy} is not a goal residual (its sidecar's base.acts_on is not 'goal')")
    scale = policy.residual.spec.scale
    env = BatchedTargetSearchEnv(config, batch_size=args.episodes, seed=args.seed)
    observation = env.reset()
    lengths, tracking, moved = [], [], []
    for _ in range(config.episode_length):
        seen = observed(observation)
        plan = policy.residual.plan(seen)
        output = policy.model_output(seen, plan)
        lengths.append(np.linalg.norm(scale * output, axis=-1).ravel())
        tracking.append(plan.tracking.ravel())
        if policy.goal_input:
            blind = replace(plan, goals=plan.positions, tracking=np.zeros_like(plan.tracking))
            moved.append(np.linalg.norm(scale * (output - policy.model_output(seen, blind)), axis=-1).ravel())
        observation = env.step(policy.residual(seen, output, plan)).observation
    length, track = np.concatenate(lengths), np.concatenate(tracking)
    print(f"{args.policy}: {args.scenario}, {args.episodes} episodes of seed {args.seed}, sigma_n {args.sigma_n}")
    print(
        f"  offset length (units): mean {length.mean():.4f}  p95 {np.quantile(length, 0.95):.4f}  max {length.max():.4f}"
    )
    for name, rows in (("tracking", track), ("exploring", ~track)):
        if rows.any():
            print(f"    {name:9s} ({rows.mean():.0%} of agent-steps): mean {length[rows].mean():.4f}")
    if moved:
        change = np.concatenate(moved)
        print(
            f"  offset change when the goal input is blanked: mean {change.mean():.4f}  p95 "
            f"{np.quantile(change, 0.95):.4f}  (fraction of the offset: {change.mean() / max(length.mean(), 1e-12):.2f})"
        )


if __name__ == "__main__":
    main()
