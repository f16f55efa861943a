"""``ppmc-eval``: the evaluation protocol over test cases x maps x trials, on all cores.

MODEL is a run folder, an SB3 zip, an exported ONNX file or ``scripted`` (see
``trainer.evaluation.trials``). Writes ``results.json``, ``table.md`` and figures into
``--out`` (``trainer.evaluation.report``), with every trial journalled in ``trials.jsonl`` as it
ends, so that ``--resume`` continues an interrupted evaluation (``trainer.evaluation.journal``).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

from sim_vehicle.profiles import add_world_arguments, parse_perturbations
from trainer.evaluation.protocol import STUCK_TIME_S, EvalSpec, load_cases
from trainer.evaluation.report import write_outputs
from trainer.evaluation.trials import evaluate, load_policy


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="ppmc-eval",
        description="Evaluate a policy with the paper's protocol (Table II): each test case on "
        "each map, N trials (start heading and jitter from the trial seed), deterministic actions.",
    )
    parser.add_argument("model", help="run folder, SB3 .zip, exported .onnx, or 'scripted'")
    parser.add_argument(
        "--maps",
        nargs="+",
        default=["1", "2", "3"],
        help="maps: 1, 2, 3 or random:SEED (default: 1 2 3)",
    )
    parser.add_argument("--trials", type=int, default=30, help="trials per case and map")
    parser.add_argument(
        "--cases", type=Path, help="JSON file of cases (default: the paper's four test cases)"
    )
    parser.add_argument("--seed", type=int, default=0, help="base seed of the trials")
    parser.add_argument(
        "--stuck-time",
        type=float,
        default=STUCK_TIME_S,
        metavar="S",
        help="a trial stalled for S seconds fails, as the runtime's stuck failsafe would stop "
        f"the vehicle (default: {STUCK_TIME_S:g}; 0: off, the paper's protocol exactly)",
    )
    parser.add_argument(
        "--no-recovery",
        action="store_true",
        help="evaluate the policy alone, without the stall recovery (protocols.recovery) that "
        "its contract or run names",
    )
    add_world_arguments(parser)
    parser.add_argument("--workers", type=int, default=0, help="processes (default: all cores)")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument(
        "--resume",
        action="store_true",
        help="keep the trials an interrupted run of the same evaluation left in "
        "OUT/trials.jsonl and run only the others",
    )
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    try:
        spec = EvalSpec(
            model=args.model,
            maps=tuple(args.maps),
            trials=args.trials,
            seed=args.seed,
            stuck_time_s=args.stuck_time,
            recovery=not args.no_recovery,
            sim_profile=args.sim_profile,
            perturb=tuple(parse_perturbations(args.perturb).items()),
        )
        if args.cases:
            spec = replace(spec, cases=tuple(load_cases(args.cases).items()))
        _, settings, description = load_policy(spec.model, spec.recovery)
        results = evaluate(
            spec,
            args.workers,
            progress=not args.no_progress,
            journal=args.out / "trials.jsonl",
            resume=args.resume,
        )
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    write_outputs(spec, results, args.out, description, settings)
    print((args.out / "table.md").read_text())
    print(f"results: {args.out / 'results.json'}")
    return 0
