"""Command-line entry points of the trainer: ``ppmc-train``, ``ppmc-eval``, ``ppmc-export``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _fail(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 2


def train_main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="ppmc-train",
        description="Train a CLOVER PPMC policy with Stable-Baselines3 from a YAML config. "
        "The run folder gets the resolved config, the git revision, checkpoints, TensorBoard "
        "logs, periodic evaluations on the paper's test cases and the best model.",
    )
    parser.add_argument("--config", required=True, type=Path, help="YAML config (see configs/)")
    parser.add_argument("--out", required=True, type=Path, help="run folder, e.g. runs/NAME")
    parser.add_argument("--resume", action="store_true", help="continue from the last checkpoint")
    parser.add_argument("--steps", type=int, help="override total_timesteps")
    parser.add_argument("--seed", type=int, help="override the seed")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)

    from dataclasses import replace

    from trainer.train import TrainConfig, train

    try:
        config = TrainConfig.load(args.config)
        if args.steps is not None:
            config = replace(config, total_timesteps=args.steps)
        if args.seed is not None:
            config = replace(config, seed=args.seed)
        final = train(config, args.out, resume=args.resume, progress=not args.no_progress)
    except ValueError as exc:
        return _fail(str(exc))
    print(f"trained: {final}")
    return 0
