"""`cfswarm learning-curves RUN... --out PNG`: training runs' curves in one figure, the runs that differ only in
seed as one arm (its mean and range: the paper's Fig. 6), and the evaluation figures the arms compare by."""

from __future__ import annotations

from cfswarm.deploy.commands._arguments import integer

NAME = "learning-curves"
HELP = (
    "plot the learning curves of training runs in one PNG, runs that differ only in seed as one arm (mean and "
    "range), and print each run's and arm's evaluation figures (e.g. the paper's Fig. 6 ablation)"
)


def add_arguments(parser) -> None:
    parser.add_argument("runs", nargs="+", help="run folders written by `cfswarm train` (each has metrics.csv)")
    parser.add_argument("--out", required=True, help="PNG to write")
    parser.add_argument(
        "--until",
        type=integer(1),
        help="only each run's rows up to this many environment steps (compare runs stopped at different points "
        "at one budget; `cfswarm train --stop-at` gives the same rows)",
    )


def run(args) -> int:
    import json
    import math
    from pathlib import Path

    from cfswarm.policy.reporting import RunFigures, comparison, group_by_arm, load_history, plot_learning_curves

    configs, histories, figures = {}, {}, {}
    for folder in map(Path, args.runs):
        if folder.name in configs:
            print(f"cfswarm learning-curves: two runs are named {folder.name}; give each run's folder its own name")
            return 2
        try:
            configs[folder.name] = json.loads((folder / "config.json").read_text())
            histories[folder.name] = [row for row in load_history(folder) if row["step"] <= (args.until or math.inf)]
            figures[folder.name] = RunFigures.of(folder.name, configs[folder.name]["seed"], histories[folder.name])
        except (OSError, ValueError, KeyError, TypeError, ZeroDivisionError) as error:
            print(f"cfswarm learning-curves: {folder} is not a training run folder with evaluations ({error})")
            return 2
    arms = group_by_arm(configs)
    plot_learning_curves({arm: [histories[name] for name in names] for arm, names in arms.items()}, Path(args.out))
    for arm, names in arms.items():
        print(f"{arm}: {len(names)} run(s)")
        for name in names:
            run = figures[name]
            print(
                f"  {name}: {run.steps} steps, {run.updates} updates, {run.wall_s / 60:.1f} min since its last start "
                f"({run.updates_per_s:.2f} updates/s); last evaluation "
                + ", ".join(f"{key} {value:.3f}" for key, value in run.final.items())
            )
    print(
        "mean of each run's evaluations in the last quarter of its evaluated steps; over an arm's runs: mean [lowest, highest]"
    )
    for line in comparison({arm: [figures[name] for name in names] for arm, names in arms.items()}):
        print(line)
    print(f"wrote {args.out}")
    return 0
