"""Table 1's r_avg of a policy against the classical controller, paired episode by episode (issue 14's goal).

`cfswarm evaluate` gives each policy's mean and standard error over its episodes; those errors (~0.01) are mostly
the episodes' own spread, which both policies share, since episode k of a seed is the same scene for every policy.
This runs both on the same episodes (policy/evaluate.py's `run_episodes` and `make_policy`, shielded as `cfswarm
evaluate --shield` flies them) and prints, per configuration, the paired difference of r_avg with its standard error
(of the per-episode differences), then how many configurations are above the controller at all, and how many by more
than one and two paired standard errors.

    python bench/bench_paired_table1.py --policy STEM.json [--sigma-n 0.1 --episodes 100 --seed 0 --configs paper]
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from cfswarm.policy.env import EnvConfig
from cfswarm.policy.evaluate import make_policy, run_episodes
from cfswarm.policy.scenario import PAPER_TABLE1, Scenario


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--policy", required=True, help="an exported policy (STEM.json) or a baseline's name")
    parser.add_argument("--sigma-n", type=float, default=0.1)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--configs", default="paper", help="'paper' (Table 1's 11) or names like A3T3O2,A5T5O2")
    args = parser.parse_args()

    names = list(PAPER_TABLE1) if args.configs == "paper" else args.configs.split(",")
    base = replace(EnvConfig(), shield=True)
    base = replace(base, gp=replace(base.gp, sigma_n=args.sigma_n))
    print(f"{args.policy} against classical, sigma_n {args.sigma_n}, {args.episodes} episodes of seed {args.seed}")
    print(f"{'config':8s} {'policy':>7s} {'classical':>9s} {'paired diff':>12s} {'± se':>7s}")
    above, beyond_one, beyond_two = 0, 0, 0
    for name in names:
        config = base.with_scenario(Scenario.parse(name))
        mine = run_episodes(make_policy(args.policy, config), config, args.episodes, args.seed).r_avg
        theirs = run_episodes(make_policy("classical", config), config, args.episodes, args.seed).r_avg
        difference = mine - theirs
        se = float(np.std(difference, ddof=1) / np.sqrt(len(difference)))
        mean = float(difference.mean())
        above += mean > 0
        beyond_one += mean > se
        beyond_two += mean > 2 * se
        print(f"{name:8s} {mine.mean():7.4f} {theirs.mean():9.4f} {mean:+12.4f} {se:7.4f}")
    n = len(names)
    print(f"above classical: {above}/{n}; by more than 1 paired se: {beyond_one}/{n}; by more than 2: {beyond_two}/{n}")


if __name__ == "__main__":
    main()
