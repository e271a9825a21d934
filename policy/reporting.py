"""Training reports: metrics.csv (and TensorBoard when installed), a rich progress bar, and the
learning-curve PNG of one or several runs. `cfswarm learning-curves` uses it without the trainer."""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from torch.utils.tensorboard import SummaryWriter

METRICS_NAME = "metrics.csv"


class MetricsLogger:
    """Appends one row per round to metrics.csv and, when tensorboard is installed, to TensorBoard."""

    def __init__(self, out: Path, resume: bool):
        self.path = out / METRICS_NAME
        self.rows: list[dict[str, Any]] = []
        if resume and self.path.exists():
            with self.path.open() as handle:
                self.rows = list(csv.DictReader(handle))
        self.tensorboard: SummaryWriter | None
        try:
            from torch.utils.tensorboard import SummaryWriter

            self.tensorboard = SummaryWriter(str(out / "tensorboard"))
        except ImportError:
            self.tensorboard = None

    def write(self, record: dict[str, Any]) -> None:
        self.rows.append(record)
        columns = list(dict.fromkeys(key for row in self.rows for key in row))
        with self.path.open("w", newline="") as handle:
            writer = csv.DictWriter(handle, columns)
            writer.writeheader()
            writer.writerows(self.rows)
        if self.tensorboard is not None:
            for key, value in record.items():
                if key != "step":
                    self.tensorboard.add_scalar(key, float(value), record["step"])

    def close(self) -> None:
        if self.tensorboard is not None:
            self.tensorboard.close()


class ProgressBar:
    def __init__(self, total: int, done: int, enabled: bool):
        self.progress = None
        if enabled:
            from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

            self.progress = Progress(
                TextColumn("[bold]train"),
                BarColumn(),
                TextColumn("{task.completed}/{task.total}"),
                TimeRemainingColumn(),
                TextColumn("{task.description}"),
            )
            self.task = self.progress.add_task("", total=total, completed=done)
            self.progress.start()

    def advance(self, step: int) -> None:
        if self.progress is not None:
            self.progress.update(self.task, completed=step)

    def describe(self, record: dict[str, Any]) -> None:
        if self.progress is not None:
            text = f"r_avg {record['train_r_avg']:.3f}"
            if "eval_r_avg" in record:
                text += f"  eval {record['eval_r_avg']:.3f} d_final {record['eval_d_final']:.2f}"
            self.progress.update(self.task, description=text)

    def close(self) -> None:
        if self.progress is not None:
            self.progress.stop()


def load_history(run_dir: Path) -> list[dict[str, Any]]:
    """A run's metrics.csv as rows of floats (empty cells become NaN)."""
    with (run_dir / METRICS_NAME).open() as handle:
        return [
            {k: float(v) if v not in ("", None) else float("nan") for k, v in row.items()}
            for row in csv.DictReader(handle)
        ]


History = list[dict[str, float]]

# The paper's Fig. 6 panels, and the figures a run's evaluations are summarised by.
PANELS = (
    ("return", "episodic return (sum of step rewards)"),
    ("d_final", "distance to the target at the final step"),
    ("collisions", "collision rate (agent-agent + agent-obstacle)"),
)
FIGURES = ("return", "r_avg", "d_final", "collisions")
LATE_FRACTION = 0.25  # the last quarter of a run's evaluated steps: the mean there is less noisy than the last one


def metric(row: dict[str, float], prefix: str, key: str) -> float:
    """One logged figure of a metrics.csv row (prefix "train_" or "eval_"); `collisions` sums both rates."""
    if key == "collisions":
        return row.get(f"{prefix}cr_aa", np.nan) + row.get(f"{prefix}cr_ao", np.nan)
    return row.get(f"{prefix}{key}", np.nan)


def aligned(runs: list[History], prefix: str, key: str) -> tuple[np.ndarray, np.ndarray]:
    """The steps at which every run logged the figure, and its values there (one row per run). Seeds of one
    configuration log at the same steps; a run stopped early limits its arm to the steps it reached."""
    tables = [
        {row["step"]: value for row in history if not np.isnan(value := metric(row, prefix, key))} for history in runs
    ]
    steps = sorted(set(tables[0]).intersection(*tables[1:]))
    return np.array(steps, dtype=float), np.array([[table[step] for step in steps] for table in tables])


def plot_learning_curves(arms: dict[str, list[History]], path: Path) -> None:
    """The paper's Fig. 6 panels against environment steps, one colour per arm (a configuration trained over one
    or several seeds): the evaluations' mean over the seeds as a line with markers and their range (lowest to
    highest seed) as a band; faint, the mean of the training episodes (which carry exploration noise)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter

    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    for index, (label, runs) in enumerate(arms.items()):
        seeds = f", {len(runs)} seeds" if len(runs) > 1 else ""
        for ax, (key, title) in zip(axes, PANELS):
            steps, values = aligned(runs, "train_", key)
            ax.plot(steps, values.mean(axis=0), "-", color=f"C{index}", alpha=0.35, label=f"{label} (train{seeds})")
            steps, values = aligned(runs, "eval_", key)
            ax.plot(steps, values.mean(axis=0), "o-", color=f"C{index}", markersize=3, label=f"{label} (eval{seeds})")
            if len(runs) > 1:
                ax.fill_between(steps, values.min(axis=0), values.max(axis=0), color=f"C{index}", alpha=0.2)
            ax.set_title(title)
            ax.set_xlabel("environment steps")
            ax.xaxis.set_major_formatter(FuncFormatter(lambda steps, _: f"{steps / 1000:g}k"))  # 80000s overlap
            ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


@dataclass(frozen=True)
class RunFigures:
    """One run's evaluations: the last one, and the mean of those in the last quarter of the steps it evaluated."""

    name: str
    seed: int  # its evaluation episodes are seed 10,000 + seed's: runs of one seed are compared on the same ones
    steps: int
    updates: int
    wall_s: float  # from the run's own rate (steps_per_s counts from its last start: a resumed run reads short)
    final: dict[str, float]
    late: dict[str, float]

    @property
    def updates_per_s(self) -> float:
        return self.updates / self.wall_s

    @classmethod
    def of(cls, name: str, seed: int, history: History) -> RunFigures:
        evaluated = [row for row in history if not np.isnan(metric(row, "eval_", "r_avg"))]
        if not evaluated:
            raise ValueError(f"{name} has no evaluation yet (metrics.csv has no eval_ figures)")
        last = history[-1]
        late = [row for row in evaluated if row["step"] >= (1 - LATE_FRACTION) * evaluated[-1]["step"]]
        return cls(
            name=name,
            seed=seed,
            steps=int(last["step"]),
            updates=int(last["updates"]),
            wall_s=last["step"] / last["steps_per_s"],
            final={key: metric(evaluated[-1], "eval_", key) for key in FIGURES},
            late={key: float(np.mean([metric(row, "eval_", key) for row in late])) for key in FIGURES},
        )


def comparison(arms: dict[str, list[RunFigures]]) -> list[str]:
    """One line per figure: each arm's late mean over its seeds with their range, and whether the arms' ranges
    are disjoint (every seed of one arm beyond every seed of another), the test of a separation at this budget.
    Two arms are also compared seed by seed: each difference is on the same evaluation episodes."""
    lines = []
    for key in FIGURES:
        ranges = {label: [run.late[key] for run in runs] for label, runs in arms.items()}
        spans = sorted((min(values), max(values)) for values in ranges.values())
        disjoint = all(high < low for (_, high), (low, _) in zip(spans, spans[1:]))
        cells = "; ".join(
            f"{label} {np.mean(values):.3f} [{min(values):.3f}, {max(values):.3f}]" for label, values in ranges.items()
        )
        line = f"{key:>10}: {cells}: {'separate' if disjoint else 'overlap'}"
        if len(arms) == 2:
            (first, runs), (second, others) = arms.items()
            other = {run.seed: run for run in others}
            paired = [f"{run.late[key] - other[run.seed].late[key]:+.3f}" for run in runs if run.seed in other]
            if paired:
                line += f"; {first} minus {second}, seed by seed: {', '.join(paired)}"
        lines.append(line)
    return lines


def group_by_arm(configs: dict[str, dict[str, Any]]) -> dict[str, list[str]]:
    """Runs whose configurations differ only in `seed` are seeds of one arm. Each arm is named by the keys in
    which the arms differ (e.g. "encoder = flatten"), a lone arm by its encoder."""
    arms: dict[str, list[str]] = {}
    settings: dict[str, dict[str, Any]] = {}
    for name, config in configs.items():
        rest = {key: value for key, value in config.items() if key != "seed"}
        key = json.dumps(rest, sort_keys=True)
        arms.setdefault(key, []).append(name)
        settings[key] = rest
    differing = sorted(
        {
            field
            for rest in settings.values()
            for field in rest
            if len({repr(s.get(field)) for s in settings.values()}) > 1
        }
    )
    names = {}
    for key, rest in settings.items():
        shown = differing or ["encoder"]
        names[key] = ", ".join(f"{field} = {rest.get(field)}" for field in shown)
    return {names[key]: runs for key, runs in arms.items()}
