"""`cfswarm train [CONFIG] --out DIR [--resume]`: map-based MADDPG (policy/train.py)."""

from __future__ import annotations

from pathlib import Path

from cfswarm.deploy.commands._arguments import integer

NAME = "train"
DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / "policy/configs/train_a3t3o2_guided.toml"
HELP = "train the shared MADDPG actor and critic on the paper's environment (CPU by default, a GPU when present)"


def add_arguments(parser) -> None:
    parser.add_argument(
        "config",
        nargs="?",
        help="training TOML (default: policy/configs/train_a3t3o2_guided.toml, "
        "the shipped run; train_a3t3o2.toml is the unguided MADDPG, train_a3t3o2_residual.toml a residual on the "
        "classical controller)",
    )
    parser.add_argument(
        "--out", required=True, help="run folder: checkpoint, metrics.csv, tensorboard/, learning_curve.png"
    )
    parser.add_argument("--resume", action="store_true", help="continue from DIR/checkpoint.pt")
    parser.add_argument(
        "--seed",
        type=integer(0),
        help="use this seed instead of the configuration's (one configuration over several seeds: Fig. 6's spread)",
    )
    parser.add_argument("--stop-at", type=integer(1), help="stop after this many environment steps (resume later)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (for logs)")


def run(args) -> int:
    import tomllib

    from cfswarm.deploy.user_files import read_text
    from cfswarm.policy.checkpoint import BEST_NAME
    from cfswarm.policy.train import TrainConfig, train

    path = Path(args.config) if args.config else DEFAULT_CONFIG
    try:
        settings = tomllib.loads(read_text(path, "training configuration (TOML)", 1 << 20))
        if args.seed is not None:
            settings["seed"] = args.seed
        config = TrainConfig.from_dict(settings)
    except (OSError, tomllib.TOMLDecodeError, ValueError, TypeError) as error:
        print(f"cfswarm train: cannot use {path}: {error}")
        return 2
    run_state = train(config, Path(args.out), resume=args.resume, progress=not args.no_progress, stop_at=args.stop_at)
    last = run_state.history[-1] if run_state.history else {}
    print(
        f"trained {run_state.step} steps, {run_state.updates} updates; last round: "
        + ", ".join(f"{k} {v:.3f}" for k, v in last.items() if k.startswith("eval_"))
    )
    if run_state.best_eval_r_avg > float("-inf"):
        print(
            f"best evaluation r_avg {run_state.best_eval_r_avg:.3f}: export it with "
            f"cfswarm export {Path(args.out) / BEST_NAME} --out STEM"
        )
    return 0
