"""Evaluate a policy on the paper's configurations (Table 1): r_avg, d_final, cr_aa, cr_ao.

All episodes of a configuration run as one batch of the batched environment. Episode k of seed s is
the same whatever the batch size, so the 10-episode parity figures are the first 10 episodes of the
full run. Output: a table beside the paper's numbers, a CSV and a bar plot.
"""

from __future__ import annotations

import csv
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from cfswarm.policy.baselines import BASELINES, ClassicalSearchTrackPolicy, RandomPolicy
from cfswarm.policy.env import BatchedTargetSearchEnv, EnvConfig, observed
from cfswarm.policy.interface import Policy
from cfswarm.policy.metrics import METRIC_NAMES, EpisodeMetrics, MetricsAccumulator
from cfswarm.policy.runtime import load_policy
from cfswarm.policy.scenario import PAPER_EPISODES, PAPER_TABLE1, Scenario

if TYPE_CHECKING:
    from rich.table import Table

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
            result = env.step(policy.act(observed(observation)))
            accumulator.add(result.outcome)
            observation = result.observation
        parts.append(accumulator.result())
    return EpisodeMetrics.concatenate(parts)


@dataclass(frozen=True)
class ConfigResult:
    scenario: Scenario
    metrics: EpisodeMetrics


def make_policy(spec: str, config: EnvConfig, backend: str = "torchscript", seed: int = 0) -> Policy:
    """A baseline by name (hover, random, classical) or an exported policy by path, checked against
    `config` (observation spec and action scale)."""
    if spec == "classical":
        return ClassicalSearchTrackPolicy.for_environment(config.gp.sigma_n, config.physics)
    if spec == "random":
        return RandomPolicy(seed)
    if spec in BASELINES:
        baseline: Policy = BASELINES[spec]()
        return baseline
    return load_policy(
        spec,
        expected=config.observation_spec,
        action_scale=config.physics.accel,
        backend=backend,
        sensor_sigma_n=config.gp.sigma_n,  # a residual actor's base is tuned like the classical baseline
    )


def evaluate(
    policy_for: Callable[[EnvConfig], Policy],
    scenarios: list[Scenario],
    base: EnvConfig,
    episodes: int,
    seed: int = 0,
    progress: Callable[[ConfigResult], None] | None = None,
) -> list[ConfigResult]:
    """Run every scenario with `episodes` episodes; `policy_for(config)` builds the policy for each."""
    results = []
    for scenario in scenarios:
        config = base.with_scenario(scenario)
        result = ConfigResult(scenario, run_episodes(policy_for(config), config, episodes, seed))
        results.append(result)
        if progress is not None:
            progress(result)
    return results


def results_table(results: list[ConfigResult], title: str) -> Table:
    """A rich Table: per metric, mean ± standard error over all episodes, the mean of the first 10
    (the paper's episode count) in brackets, and the paper's figure."""
    from rich.markup import escape
    from rich.table import Table

    table = Table(title=title)
    table.add_column("config")
    table.add_column("ep", justify="right")
    for name in METRIC_NAMES:
        table.add_column(escape(f"{name} [first {PAPER_EPISODES}]"), justify="right")
        table.add_column("paper", justify="right", style="dim")
    for result in results:
        m = result.metrics
        parity = m.first(PAPER_EPISODES)
        paper = PAPER_TABLE1.get(result.scenario.name)
        row = [result.scenario.name, str(m.episodes)]
        for name in METRIC_NAMES:
            row += [
                escape(f"{m.mean(name):.3f}±{m.standard_error(name):.3f} [{parity.mean(name):.3f}]"),
                f"{getattr(paper, name):.3f}" if paper else "-",
            ]
        table.add_row(*row)
    return table


def write_csv(results: list[ConfigResult], path: Path) -> None:
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        header = ["config", "episodes"]
        for name in METRIC_NAMES:
            header += [name, f"{name}_se", f"{name}_first{PAPER_EPISODES}", f"{name}_paper"]
        header += ["cr_aa_per_agent", "cr_ao_per_agent"]
        writer.writerow(header)
        for result in results:
            m = result.metrics
            parity = m.first(PAPER_EPISODES)
            paper = PAPER_TABLE1.get(result.scenario.name)
            row = [result.scenario.name, m.episodes]
            for name in METRIC_NAMES:
                row += [
                    f"{m.mean(name):.4f}",
                    f"{m.standard_error(name):.4f}",
                    f"{parity.mean(name):.4f}",
                    f"{getattr(paper, name):.4f}" if paper else "",
                ]
            row += [f"{m.mean('cr_aa_per_agent'):.4f}", f"{m.mean('cr_ao_per_agent'):.4f}"]
            writer.writerow(row)


def plot_results(results: list[ConfigResult], path: Path, label: str) -> None:
    """Four bar charts (one per metric): this policy with standard errors beside the paper."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    names = [r.scenario.name for r in results]
    x = np.arange(len(names))
    fig, axes = plt.subplots(2, 2, figsize=(13, 7), sharex=True)
    for ax, metric in zip(axes.flat, METRIC_NAMES):
        ours = [r.metrics.mean(metric) for r in results]
        errors = [r.metrics.standard_error(metric) for r in results]
        paper = [getattr(PAPER_TABLE1[n], metric) if n in PAPER_TABLE1 else np.nan for n in names]
        ax.bar(x - 0.2, ours, 0.4, yerr=errors, capsize=2, label=label)
        ax.bar(x + 0.2, paper, 0.4, label="paper (learned, 10 ep)")
        ax.set_title(metric)
        ax.set_xticks(x, names, rotation=45, ha="right")
    axes.flat[0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
