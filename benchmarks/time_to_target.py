"""Wall time from the start of training to the first checkpoint that meets a protocol target,
and, separately, the robustness suite's targets.

    python benchmarks/time_to_target.py RUN [--sim-profile field] [--max-failures 2]
                                           [--min-spl 0.95] [--from-steps 0] [--out DIR]
                                           [--maps 3 1 2] [--trials 30] [--cases FILE] [--all]
                                           [--recovery JSON]
                                           [--suite robustness] [--suite-trials 10]
                                           [--suite-min 0.97] [--suite-min-cell combined=0.95 ...]

How long a training recipe takes to a policy that meets a target: ``ppmc-train`` writes a
checkpoint every ``checkpoint_every_steps`` and records in ``RUN/checkpoints.jsonl`` the
training wall time at which it wrote each. This takes the checkpoints in step order from
``--from-steps`` on, exports each to ONNX (as ``ppmc-export`` does) and evaluates it with
``ppmc-eval``'s protocol under ``--sim-profile`` (the paper's 4 cases x 3 maps x 30 trials by
default; ``--cases``, ``--maps``, ``--trials`` for others). The default target is the robust
policy's on ``field``: at most 2 failures in 360 trials (358/360) and a mean SPL of at least
0.95. An evaluation ends once more than ``--max-failures`` trials failed, since that decides,
so a failing checkpoint costs minutes rather than the quarter hour of a full test; trials run
cell by cell, case 4 on Map 3 first (where policies fail most). It stops at the first
checkpoint that meets the target (``--all``: screens them all) and prints, per checkpoint, its
wall time, its successes and failures, its SPL when it ran to the end, and where it first
failed.

``--suite NAME|FILE``: each checkpoint that met the protocol target also runs the suite
(``ppmc-eval --suite``) at ``--suite-trials`` per case and map; it meets the suite's targets if
every cell's success rate is at least ``--suite-min`` (0.97), or a cell's own bound from
``--suite-min-cell NAME=RATE`` (default: ``combined=0.95 lunar=0.95``). The first checkpoint
meeting both is reported separately.

``OUT`` (default ``RUN/time_to_target``) keeps the ONNX files and one journal per checkpoint
(and suite cell), so a screen that was stopped goes on where it was, and
``OUT/time_to_target.json`` holds the table. ``benchmarks/time_to_360.py`` is this with the
paper's target (``--sim-profile paper --max-failures 0 --min-spl 0``).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from protocols.recovery import RecoverySettings
    from trainer.evaluation.protocol import EvalSpec


@dataclass(frozen=True)
class Target:
    """What a checkpoint must score: at most ``max_failures`` failed trials and a mean SPL of
    ``min_spl`` over the protocol; with a suite, each cell's success rate at least its bound."""

    max_failures: int = 2
    min_spl: float = 0.95
    suite: str | None = None
    suite_trials: int = 10
    suite_min: float = 0.97
    suite_min_cell: dict[str, float] = field(
        default_factory=lambda: {"combined": 0.95, "lunar": 0.95}
    )

    def __post_init__(self) -> None:
        if self.max_failures < 0:
            raise ValueError(f"--max-failures must be >= 0, got {self.max_failures}")
        rates = [self.min_spl, self.suite_min, *self.suite_min_cell.values()]
        if not all(0.0 <= r <= 1.0 for r in rates):
            raise ValueError(f"SPL and success bounds must lie in [0, 1], got {rates}")
        if self.suite_trials < 1:
            raise ValueError(f"--suite-trials must be >= 1, got {self.suite_trials}")


def screen(
    checkpoint: Path,
    onnx: Path,
    spec: EvalSpec,
    journal: Path,
    target: Target,
    recovery: RecoverySettings | None = None,
) -> dict[str, Any]:
    """Export ``checkpoint`` (with ``recovery`` instead of its run's, where given) and evaluate
    it until the target's failures are exceeded. The export is the same file each time, so the
    journal's trials are kept; were it another (the run trained anew, another recovery), the
    journal's model hash would refuse them."""
    from trainer.evaluation.trials import evaluate
    from trainer.export import export_onnx

    export_onnx(checkpoint, onnx, recovery)
    results = evaluate(
        replace(spec, model=str(onnx)),
        progress=False,
        journal=journal,
        resume=True,
        max_failures=target.max_failures,
    )
    failed = [r for r in results if not r.success]
    total = len(spec.cases) * len(spec.maps) * spec.trials
    complete = len(results) == total
    spl = sum(r.spl for r in results) / total if complete else None
    return {
        "trials": total,
        "run": len(results),
        "passed": len(results) - len(failed),
        "spl": spl,
        "met": spl is not None and len(failed) <= target.max_failures and spl >= target.min_spl,
        "first_failure": (
            {
                "case": failed[0].case,
                "map": failed[0].map,
                "seed": failed[0].seed,
                "failure": failed[0].failure,
            }
            if failed
            else None
        ),
    }


def screen_suite(onnx: Path, spec: EvalSpec, out: Path, target: Target) -> dict[str, Any]:
    """The suite's cells for an exported checkpoint, and whether each meets its bound."""
    from trainer.evaluation.suite import cell_specs, load_suite, run_suite, suite_path

    assert target.suite is not None
    cells, maps = load_suite(suite_path(target.suite))
    base = replace(spec, model=str(onnx), trials=target.suite_trials)
    if maps:
        base = replace(base, maps=maps)
    results = run_suite(cell_specs(base, cells), out, progress=False, resume=True)
    rates = {name: sum(t.success for t in ts) / len(ts) for name, ts in results.items()}
    short = {
        name: rate
        for name, rate in rates.items()
        if rate < target.suite_min_cell.get(name, target.suite_min)
    }
    return {"success_rates": rates, "short": short, "met": not short}


def _minutes(wall_s: float | None) -> str:
    return "?" if wall_s is None else f"{wall_s / 60:.1f} min"


def run(
    args: argparse.Namespace, target: Target, out_name: str = "time_to_target"
) -> dict[str, Any]:
    """Screen ``args.run``'s checkpoints; print the table and return what the JSON holds."""
    from protocols.recovery import RecoverySettings
    from trainer.evaluation.protocol import PAPER_CASES, EvalSpec, load_cases
    from trainer.train import checkpoint_wall_times, checkpoints

    cases = load_cases(args.cases) if args.cases else {c: PAPER_CASES[c] for c in "4123"}
    recovery = RecoverySettings.from_json(args.recovery) if args.recovery else None
    spec = EvalSpec(
        model="", maps=tuple(args.maps), trials=args.trials, sim_profile=args.sim_profile
    )
    spec = replace(spec, cases=tuple(cases.items()))
    found = [(n, path) for n, path in checkpoints(args.run) if n >= args.from_steps]
    if not found:
        raise ValueError(
            f"no checkpoints in {args.run / 'checkpoints'} from step {args.from_steps} on"
        )
    out = args.out or args.run / out_name
    out.mkdir(parents=True, exist_ok=True)
    times = checkpoint_wall_times(args.run)
    if not times:
        print(
            f"note: {args.run} has no checkpoints.jsonl (trained before it was written): "
            "no wall times"
        )
    print(
        f"target on {args.sim_profile}: <= {target.max_failures} failures of "
        f"{len(spec.cases) * len(spec.maps) * spec.trials}, mean SPL >= {target.min_spl}"
        + (f"; suite {target.suite} at {target.suite_trials} trials" if target.suite else "")
    )
    print(
        "| checkpoint (steps) | training wall time | successes / trials run | SPL "
        "| first failure | suite |"
    )
    print("|---:|---:|---:|---:|---|---|")
    rows: list[dict[str, Any]] = []
    first: dict[str, Any] | None = None
    first_suite: dict[str, Any] | None = None
    for steps, path in found:
        row: dict[str, Any] = {"steps": steps, "wall_s": times.get(steps)}
        onnx = out / f"model_{steps}.onnx"
        row |= screen(path, onnx, spec, out / str(steps) / "trials.jsonl", target, recovery)
        if row["met"] and target.suite:
            row["suite"] = screen_suite(onnx, spec, out / str(steps) / "suite", target)
        rows.append(row)
        fail = row["first_failure"]
        where = "none" if fail is None else (
            f"map {fail['map']} case {fail['case']} seed {fail['seed']} ({fail['failure']})"
        )  # fmt: skip
        spl = "-" if row["spl"] is None else f"{row['spl']:.3f}"
        suite = "-"
        if "suite" in row:
            short = row["suite"]["short"]
            suite = "met" if not short else "short: " + ", ".join(
                f"{k} {v:.0%}" for k, v in short.items()
            )  # fmt: skip
        passed = f"{row['passed']}/{row['run']}" + (" (met)" if row["met"] else "")
        print(
            f"| {steps} | {_minutes(row['wall_s'])} | {passed} | {spl} | {where} | {suite} |",
            flush=True,
        )
        if row["met"] and first is None:
            first = row
        if "suite" in row and row["suite"]["met"] and first_suite is None:
            first_suite = row
        if not args.all and first is not None and (not target.suite or first_suite is not None):
            break
    doc = {"target": target.__dict__, "rows": rows, "first": first, "first_suite": first_suite}
    (out / f"{out_name}.json").write_text(json.dumps(doc, indent=1))
    if first is None:
        print(f"no checkpoint of {len(rows)} met the protocol target")
    else:
        print(
            f"first checkpoint meeting the protocol target: {first['steps']} steps, "
            f"{_minutes(first['wall_s'])} into training"
        )
    if target.suite:
        if first_suite is None:
            print("no checkpoint met the suite's targets")
        else:
            print(
                f"first checkpoint meeting the suite's targets too: {first_suite['steps']} steps, "
                f"{_minutes(first_suite['wall_s'])} into training"
            )
    print(f"results: {out / (out_name + '.json')}")
    return doc


def parser(description: str = __doc__ or "") -> argparse.ArgumentParser:
    """The screen's options (``time_to_360.py`` shares them, with the paper's target)."""
    p = argparse.ArgumentParser(
        description=description, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("run", type=Path, help="a ppmc-train run folder")
    p.add_argument(
        "--from-steps", type=int, default=0, help="skip the checkpoints before this step"
    )
    p.add_argument("--out", type=Path, help="output folder (default: under RUN)")
    p.add_argument(
        "--maps", nargs="+", default=["3", "1", "2"], help="maps, in the order run (default: 3 1 2)"
    )
    p.add_argument("--trials", type=int, default=30, help="trials per case and map")
    p.add_argument(
        "--cases",
        type=Path,
        help="JSON cases file, in the order run (default: the paper's, 4 1 2 3)",
    )
    p.add_argument(
        "--all", action="store_true", help="screen every checkpoint, not only up to the first pass"
    )
    p.add_argument(
        "--recovery",
        metavar="JSON",
        help="export with this stall recovery instead of the run's, as `ppmc-export --recovery "
        "JSON` does (a JSON mapping of RecoverySettings fields)",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    p = parser()
    p.add_argument("--sim-profile", default="field", help="the protocol's world (default: field)")
    p.add_argument("--max-failures", type=int, default=2, help="failed trials allowed (default 2)")
    p.add_argument("--min-spl", type=float, default=0.95, help="mean SPL needed (default 0.95)")
    p.add_argument(
        "--suite", help="also screen this suite (NAME or FILE) where the protocol passed"
    )
    p.add_argument("--suite-trials", type=int, default=10, help="suite trials per case and map")
    p.add_argument("--suite-min", type=float, default=0.97, help="each cell's success rate bound")
    p.add_argument(
        "--suite-min-cell",
        nargs="*",
        metavar="NAME=RATE",
        default=["combined=0.95", "lunar=0.95"],
        help="cells with their own bound (default: combined=0.95 lunar=0.95)",
    )
    args = p.parse_args(argv)
    try:
        per_cell = {}
        for item in args.suite_min_cell:
            name, sep, rate = item.partition("=")
            if not sep:
                raise ValueError(f"--suite-min-cell takes NAME=RATE, got {item!r}")
            per_cell[name] = float(rate)
        target = Target(
            args.max_failures, args.min_spl, args.suite, args.suite_trials, args.suite_min, per_cell
        )
        run(args, target)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
