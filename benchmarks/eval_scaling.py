"""Evaluation throughput: the local pool against a local Ray at 1 and 2 workers, in one run.

    python benchmarks/eval_scaling.py [--model models/clover_ppmc.onnx] [--trials 40]
                                      [--map 1] [--case short|1|2|3|4] [--repeats 3] [--instant 400]

Runs the same trials (one case on one map, seeds 0..N-1, the protocol's settings) through
``trainer.evaluation.trials.evaluate`` on the local pool and as Ray tasks on a Ray started on
this machine (``ray.init(num_cpus=W)``, started before the clock runs, as a cluster would be),
each at W = 1 and 2 workers, and checks that every backend returned the same trials. Prints
trials/s for each (the best of ``--repeats``, alternating backends so that load from elsewhere
hits both), the ratio Ray / pool at each W (target >= 0.90), and Ray's overhead per trial: the
worker time Ray spends beyond the pool's per trial, (wall_ray - wall_pool) x W / N (target
<= 50 ms), beside the round trip of an empty Ray task and Ray's start-up. Throughput on a
shared machine swings by tens of percent, so the overhead is also measured where compute does
not hide it: ``--instant`` trials whose waypoint lies at the start (one control step each),
through both backends, Ray's workers once cold (started by the evaluation, as one ``ppmc-eval
--ray`` run starts them) and once warm (kept by a running Ray, as for a suite's next cell):
(wall_ray - wall_pool) x W / N again. The default case is short (2.2 m, about a second of
compute per trial) so that per-trial costs show; ``--case 4`` is the paper's shortest.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from typing import Any

from trainer.evaluation.protocol import PAPER_CASES, EvalSpec, TrialResult
from trainer.evaluation.trials import evaluate

SHORT_CASE = ((2.0, 1.0),)
INSTANT_CASE = ((0.1, 0.0),)  # inside the reach box at the start: done at the first step


def _timed(spec: EvalSpec, workers: int, ray: bool) -> tuple[float, list[TrialResult]]:
    start = time.perf_counter()
    results = evaluate(spec, workers, progress=False, ray=ray)
    return time.perf_counter() - start, results


def _empty_task_s(samples: int = 200) -> float:
    """The median round trip of an empty Ray task (submit, run, get) on a warm worker."""
    import ray

    @ray.remote(num_cpus=1)
    def nothing() -> None:
        return None

    ray.get(nothing.remote())
    times = []
    for _ in range(samples):
        start = time.perf_counter()
        ray.get(nothing.remote())
        times.append(time.perf_counter() - start)
    return sorted(times)[len(times) // 2]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="models/clover_ppmc.onnx")
    parser.add_argument("--trials", type=int, default=40)
    parser.add_argument("--map", default="1")
    parser.add_argument("--case", default="short", choices=["short", *PAPER_CASES])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--instant", type=int, default=400, help="instant trials (0: none)")
    args = parser.parse_args()
    import ray

    waypoints = SHORT_CASE if args.case == "short" else PAPER_CASES[args.case]
    spec = EvalSpec(args.model, maps=(args.map,), trials=args.trials)
    spec = replace(spec, cases=((args.case, waypoints),))
    print(f"{args.trials} trials of case {args.case} {waypoints} on map {args.map}, {args.model}")
    best: dict[tuple[str, int], float] = {}
    reference: list[TrialResult] | None = None
    extra: dict[int, dict[str, Any]] = {}
    for workers in (1, 2):
        started = time.perf_counter()
        ray.init("local", num_cpus=workers, include_dashboard=False, log_to_driver=False)
        extra[workers] = {"start_s": time.perf_counter() - started, "empty": _empty_task_s()}
        for _ in range(args.repeats):
            for backend in ("pool", "ray"):
                wall, results = _timed(spec, workers, backend == "ray")
                key = (backend, workers)
                best[key] = min(best.get(key, float("inf")), wall)
                reference = reference or results
                assert results == reference, f"{backend} at {workers} returned other trials"
                print(f"  {backend} x{workers}: {wall:6.2f} s ({args.trials / wall:5.2f} trials/s)")
        if args.instant:
            instant = replace(spec, trials=args.instant, cases=(("instant", INSTANT_CASE),))
            pool_s, pool_trials = _timed(instant, workers, False)
            cold_s, cold_trials = _timed(instant, workers, True)
            warm_s, warm_trials = _timed(instant, workers, True)
            assert pool_trials == cold_trials == warm_trials
            extra[workers] |= {"instant": (pool_s, cold_s, warm_s)}
        ray.shutdown()
    print(f"\nsame trials from every backend: yes ({len(reference or [])} trials compared)")
    print("| workers | pool trials/s | Ray trials/s | Ray / pool | Ray overhead per trial |")
    print("|---:|---:|---:|---:|---:|")
    for workers in (1, 2):
        pool, on_ray = best[("pool", workers)], best[("ray", workers)]
        overhead_ms = 1000 * (on_ray - pool) * workers / args.trials
        print(
            f"| {workers} | {args.trials / pool:.2f} | {args.trials / on_ray:.2f} | "
            f"{pool / on_ray:.3f} | {overhead_ms:+.0f} ms |"
        )
    for workers, e in extra.items():
        print(
            f"Ray with {workers} CPU(s): start {e['start_s']:.1f} s, empty task round trip "
            f"{1000 * e['empty']:.2f} ms"
        )
    if args.instant:
        n = args.instant
        print(f"\n{n} instant trials (one control step each):")
        print("| workers | pool s | Ray cold s | Ray warm s | overhead cold | overhead warm |")
        print("|---:|---:|---:|---:|---:|---:|")
        for workers, e in extra.items():
            pool_s, cold_s, warm_s = e["instant"]
            cold_ms, warm_ms = (1000 * (t - pool_s) * workers / n for t in (cold_s, warm_s))
            print(
                f"| {workers} | {pool_s:.2f} | {cold_s:.2f} | {warm_s:.2f} | "
                f"{cold_ms:+.1f} ms | {warm_ms:+.1f} ms |"
            )
    print("targets: Ray / pool >= 0.90; overhead per trial <= 50 ms")


if __name__ == "__main__":
    main()
