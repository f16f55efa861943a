"""Command-line entry points of the trainer: ``ppmc-train``, ``ppmc-eval``, ``ppmc-export``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

DEFAULT_MODEL = Path("models/clover_ppmc.onnx")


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

    from trainer.config import TrainConfig
    from trainer.train import train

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


def eval_main(argv: list[str] | None = None) -> int:
    from trainer.evaluation.cli import main

    return main(argv)


def export_main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="ppmc-export",
        description="Export a trained policy to ONNX (opset 17): contract observations in, motor "
        "commands in [-1, 1] out, with the contract in the model's metadata. Checks the graph "
        "with onnx.checker and its parity with the torch policy. Given an exported .onnx "
        "instead, writes a copy with the stall recovery named by --recovery and nothing else "
        "changed (checked to act as the source does).",
    )
    parser.add_argument(
        "run",
        type=Path,
        help="run folder (best model) or SB3 .zip in one; or an exported .onnx to re-name the "
        "recovery of (needs --recovery and another --out)",
    )
    parser.add_argument(
        "--out",
        type=Path,
        help="ONNX file to write (for a run, default models/clover_ppmc.onnx; for an exported "
        ".onnx, required)",
    )
    parser.add_argument(
        "--parity-samples",
        type=int,
        default=10_000,
        help="observations for the parity check (half random, half rollout)",
    )
    parser.add_argument(
        "--recovery",
        nargs="?",
        const="{}",
        metavar="JSON",
        help="name a stall recovery (protocols.recovery) in the contract instead of the run's "
        "(a run whose config has `env: recovery:` names its own): alone, the default one, for a "
        "run that trained without one; with a JSON mapping of RecoverySettings fields, that one, "
        """e.g. '{"progress_window_s": 15}' (fields left out take their defaults)""",
    )
    args = parser.parse_args(argv)

    from protocols.recovery import RecoverySettings
    from trainer.export import export_onnx, parity, parity_observations

    if args.run.suffix == ".onnx":
        return _rewrite_recovery(args.run, args.out, args.recovery, args.parity_samples)
    try:
        recovery = None if args.recovery is None else RecoverySettings.from_json(args.recovery)
        out, contract = export_onnx(args.run, args.out or DEFAULT_MODEL, recovery)
        n = args.parity_samples
        obs = parity_observations(args.run, n - n // 2, n // 2)
        err = parity(args.run, out, obs)
    except ValueError as exc:
        return _fail(str(exc))
    print(
        f"wrote {out} ({out.stat().st_size} bytes), layout {contract.layout_name} "
        f"v{contract.layout_version}{', stall recovery' if contract.recovery else ''}; "
        f"max |ONNX - torch| over {len(obs)} observations: {err:.2e}"
    )
    if err > 1e-5:
        return _fail(f"ONNX and torch disagree by {err:.2e} (> 1e-5)")
    return 0


def _rewrite_recovery(
    source: Path, out: Path | None, recovery_json: str | None, samples: int
) -> int:
    """``ppmc-export MODEL.onnx --recovery JSON --out NEW.onnx`` (``trainer.export``'s
    ``rewrite_recovery``, checked on ``samples`` random observations)."""
    from protocols.recovery import RecoverySettings
    from trainer.export import rewrite_recovery

    if recovery_json is None or out is None:
        return _fail(f"{source} is an exported model: give --recovery [JSON] and --out NEW.onnx")
    try:
        recovery = RecoverySettings.from_json(recovery_json)
        written, _, err = rewrite_recovery(source, out, recovery, samples)
    except ValueError as exc:
        return _fail(str(exc))
    print(
        f"wrote {written} ({written.stat().st_size} bytes): {source.name} with the stall "
        f"recovery {recovery.to_json()}; max |new - old| over {samples} observations: {err:.2e}"
    )
    return 0
