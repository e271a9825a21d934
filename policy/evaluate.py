"""Evaluate a policy on the paper's configurations (Table 1): r_avg, d_final, cr_aa, cr_ao.

All episodes of a configuration run as one batch of the batched environment. Episode k of seed s is
the same whatever the batch size, so the 10-episode parity figures are the first 10 episodes of the
full run. Output: a table beside the paper's numbers, a CSV and a bar plot.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cfswarm.policy.env import BatchedTargetSearchEnv, EnvConfig
from cfswarm.policy.interface import Policy
from cfswarm.policy.metrics import METRIC_NAMES, EpisodeMetrics, MetricsAccumulator
from cfswarm.policy.scenario import PAPER_EPISODES, PAPER_TABLE1, Scenario

MAX_BATCH = 200  # episodes stepped together; bounds memory (GP states are (B, N, 40, 40) float64)


def run_episodes(policy: Policy, config: EnvConfig, episodes: int, seed: int = 0) -> EpisodeMetrics:
    """Run `episodes` episodes of `config` (deterministic policy, no exploration noise)."""
    parts = []
    for start in range(0, episodes, MAX_BATCH):
        count = min(MAX_BATCH, episodes - start)
        env = BatchedTargetSearchEnv(config, batch_size=count, seed=seed, first_episode=start)
        observation = env.reset()
        policy.reset(seed + start)
        accumulator = MetricsAccumulator()
        for _ in range(config.episode_length):
            result = env.step(policy.act(observation))
            accumulator.add(result.outcome)
            observation = result.observation
        parts.append(accumulator.result())
    return EpisodeMetrics.concatenate(parts)
