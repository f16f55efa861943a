"""``ppmc-eval``: the evaluation protocol over test cases x maps x trials, on all cores.

MODEL is a run folder, an SB3 zip, an exported ONNX file or ``scripted`` (see
``trainer.evaluation.trials``). Writes ``results.json``, ``table.md`` and figures into
``--out`` (``trainer.evaluation.report``), with every trial journalled in ``trials.jsonl`` as it
ends, so that ``--resume`` continues an interrupted evaluation (``trainer.evaluation.journal``).
``--suite`` runs the protocol under a matrix of worlds instead (``trainer.evaluation.suite``).
``--ray [ADDRESS]`` runs every trial as a Ray task, on a Ray started here or on a cluster
(``trainer.cluster``), with the same outputs.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

from sim_vehicle.profiles import DEFAULT_PROFILE, add_world_arguments, parse_perturbations
from trainer.evaluation.protocol import STUCK_TIME_S, EvalSpec, load_cases
from trainer.evaluation.report import write_outputs
from trainer.evaluation.suite import cell_specs, load_suite, run_suite, suite_path, write_suite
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
        default=None,
        help="maps: 1, 2, 3 or random:SEED (default: the suite's, else 1 2 3)",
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
    parser.add_argument(
        "--suite",
        metavar="FILE",
        help="run a matrix of worlds instead of one: a suite file, or the name of one in "
        "configs/suites (e.g. robustness); each cell is the protocol under its profile and "
        "perturbations (see trainer/evaluation/suite.py); not with --sim-profile/--perturb",
    )
    parser.add_argument("--workers", type=int, default=0, help="processes (default: all cores)")
    parser.add_argument(
        "--ray",
        nargs="?",
        const="",
        metavar="ADDRESS",
        help="run every trial as a Ray task (the cluster extra): alone, on a Ray started on this "
        "machine (--workers CPUs); with auto or HOST:PORT, on that running cluster (--workers: "
        "at most that many trials at once); see docs/cluster.md",
    )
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
        on_ray = args.ray is not None
        session: contextlib.AbstractContextManager[None] = contextlib.nullcontext()
        if on_ray:
            from trainer.cluster import RaySettings, ray_session, require_ray

            require_ray()
            session = ray_session(RaySettings(args.ray or None, args.workers))
        suite, maps = None, args.maps
        cells: dict[str, dict[str, Any]] = {}
        if args.suite:
            if args.perturb or args.sim_profile != DEFAULT_PROFILE:
                raise ValueError("--suite sets the world of each cell: leave out --sim-profile "
                                 "and --perturb")  # fmt: skip
            suite = suite_path(args.suite)
            cells, suite_maps = load_suite(suite)
            maps = maps or suite_maps
        spec = EvalSpec(
            model=args.model,
            maps=tuple(maps or ("1", "2", "3")),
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
        if suite is not None:
            specs = cell_specs(spec, cells)
            with session:
                progress = not args.no_progress
                by_cell = run_suite(specs, args.out, args.workers, progress, args.resume, on_ray)
            write_suite(suite, specs, by_cell, args.out, description)
            print((args.out / "table.md").read_text())
            print(f"results: {args.out / 'results.json'}")
            return 0
        with session:
            results = evaluate(
                spec,
                args.workers,
                progress=not args.no_progress,
                journal=args.out / "trials.jsonl",
                resume=args.resume,
                ray=on_ray,
            )
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    write_outputs(spec, results, args.out, description, settings)
    print((args.out / "table.md").read_text())
    print(f"results: {args.out / 'results.json'}")
    return 0
