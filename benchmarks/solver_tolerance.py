"""Bullet's solver tolerance: physics cost against what it changes in a policy's trials.

    python benchmarks/solver_tolerance.py [--model models/clover_ppmc.onnx] [--seeds 0 1]
                                          [--thresholds 0 1e-7 1e-5 1e-4 1e-3]

Bullet stops its 100 solver iterations early once the least-squares residual is below
``solverResidualThreshold`` (``SimSettings.solver_residual_threshold``). The paper's Bullet 2.78
had no such exit (threshold 0); PyBullet's default is 1e-7. For each threshold this flies the
paper's 4 test cases on Maps 1-3 with the policy, one trial per seed (the protocol's start
poses), and reports the wall time per control step, successes, mean time to finish, and how far
each trial's path strays from the same trial at the first threshold (max distance between the
positions at the same step). The trials of one threshold run one after another in this process,
so the per-step costs compare within the run.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

DEFAULT_MODEL = Path(__file__).resolve().parents[1] / "models" / "clover_ppmc.onnx"


def fly(policy: Any, base: Any, threshold: float, seeds: list[int]) -> tuple[list[Any], float]:
    """Every (map, case, seed) trial at ``threshold``: their results and the wall s per step."""
    from sim_vehicle.settings import SimSettings
    from trainer.env import CloverPpmcEnv
    from trainer.evaluation.protocol import PAPER_CASES, evaluation_settings, run_trial

    trials, steps, wall_s = [], 0, 0.0
    for map_name in ("1", "2", "3"):
        settings = evaluation_settings(base, map_name)
        physics = replace(SimSettings(), solver_residual_threshold=threshold)
        env = CloverPpmcEnv(replace(settings, physics=physics))
        try:
            for case, waypoints in PAPER_CASES.items():
                for seed in seeds:
                    start = time.perf_counter()
                    trial = run_trial(env, policy, case, waypoints, seed)
                    wall_s += time.perf_counter() - start
                    steps += len(trial.path_xyz_m) - 1
                    trials.append(trial)
        finally:
            env.close()
    return trials, wall_s / steps


def deviation_m(path: list[Any], reference: list[Any]) -> float:
    """Max distance between two paths' positions at the same step, over their common steps."""
    a, b = np.asarray(path)[:, :2], np.asarray(reference)[:, :2]
    n = min(len(a), len(b))
    return float(np.max(np.hypot(*(a[:n] - b[:n]).T)))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", default=str(DEFAULT_MODEL), help="policy (ONNX, run, zip)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="trial seeds")
    parser.add_argument(
        "--thresholds",
        type=float,
        nargs="+",
        default=[0.0, 1e-7, 1e-5, 1e-4, 1e-3],
        help="solver residual thresholds; paths are compared with the first one's",
    )
    args = parser.parse_args(argv)
    if not Path(args.model).exists():
        parser.error(f"model {args.model} does not exist")

    from trainer.evaluation.trials import load_policy

    policy, base, _ = load_policy(args.model)
    reference: list[Any] | None = None
    rows = []
    for threshold in args.thresholds:
        print(f"threshold {threshold:g} ...", flush=True)
        trials, per_step_s = fly(policy, base, threshold, args.seeds)
        reference = reference or trials
        pairs = zip(trials, reference, strict=True)
        devs = sorted(deviation_m(t.path_xyz_m, r.path_xyz_m) for t, r in pairs)
        ok = [t for t in trials if t.success]
        failed = [f"{t.map}/{t.case}/{t.seed}" for t in trials if not t.success]
        rows.append((threshold, per_step_s, len(ok), len(trials), ok, devs, failed))

    first = args.thresholds[0]
    print(f"\n{len(args.seeds)} trials per case and map; path deviation from threshold {first:g}")
    print(
        "| threshold | ms / control step | successes | mean time (s) | deviation median / "
        "max (m) | failed (map/case/seed) |"
    )
    print("|---:|---:|---:|---:|---:|---|")
    for threshold, per_step_s, n_ok, n, ok, devs, failed in rows:
        mean_t = np.mean([t.time_s for t in ok]) if ok else float("nan")
        print(
            f"| {threshold:g} | {1000 * per_step_s:.2f} | {n_ok}/{n} | {mean_t:.1f} | "
            f"{devs[len(devs) // 2]:.3f} / {devs[-1]:.2f} | {', '.join(failed) or '-'} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
