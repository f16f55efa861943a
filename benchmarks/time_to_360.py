"""Wall time from the start of training to the first checkpoint that scores 360/360.

    python benchmarks/time_to_360.py RUN [--from-steps 1050000] [--out RUN/time_to_360]
                                         [--maps 3 1 2] [--trials 30] [--cases FILE] [--all]
                                         [--recovery JSON]

How long a training recipe takes to a policy that passes the whole test: ``ppmc-train`` writes a
checkpoint every ``checkpoint_every_steps`` and records in ``RUN/checkpoints.jsonl`` the
training wall time at which it wrote each. This takes the checkpoints in step order from
``--from-steps`` on, exports each to ONNX (as ``ppmc-export`` does) and evaluates it with
``ppmc-eval``'s protocol on the paper's test (4 cases x 3 maps x 30 trials by default;
``--cases``, ``--maps``, ``--trials`` for others). An evaluation ends at its first failed trial,
since one failure decides, so a failing checkpoint costs minutes rather than the hour of a full
test. Trials run cell by cell, case 4 on Map 3 first by default: where the from-scratch runs of
the model card failed most. It stops at the first checkpoint that passes every trial
(``--all``: screens them all) and prints, per checkpoint, its wall time and how many trials
passed before the first failure, and which failed.

``OUT`` keeps the ONNX files and one ``ppmc-eval`` journal per checkpoint, so a screen that was
stopped goes on where it was (the trials kept; a checkpoint already failed is not run again),
and ``OUT/time_to_360.json`` holds the table.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from protocols.recovery import RecoverySettings
    from trainer.evaluation.protocol import EvalSpec


def screen(
    checkpoint: Path,
    onnx: Path,
    spec: EvalSpec,
    journal: Path,
    recovery: RecoverySettings | None = None,
) -> dict[str, Any]:
    """Export ``checkpoint`` (with ``recovery`` instead of its run's, where given) and evaluate
    it until its first failure. The export is the same file each time, so the journal's trials
    are kept; were it another (the run trained anew, another recovery), the journal's model hash
    would refuse them."""
    from trainer.evaluation.trials import evaluate
    from trainer.export import export_onnx

    export_onnx(checkpoint, onnx, recovery)
    results = evaluate(
        replace(spec, model=str(onnx)),
        progress=False,
        journal=journal,
        resume=True,
        stop_at_failure=True,
    )
    failed = [r for r in results if not r.success]
    total = len(spec.cases) * len(spec.maps) * spec.trials
    return {
        "trials": total,
        "passed": sum(r.success for r in results),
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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("run", type=Path, help="a ppmc-train run folder")
    parser.add_argument(
        "--from-steps", type=int, default=0, help="skip the checkpoints before this step"
    )
    parser.add_argument("--out", type=Path, help="output folder (default: RUN/time_to_360)")
    parser.add_argument(
        "--maps", nargs="+", default=["3", "1", "2"], help="maps, in the order run (default: 3 1 2)"
    )
    parser.add_argument("--trials", type=int, default=30, help="trials per case and map")
    parser.add_argument(
        "--cases",
        type=Path,
        help="JSON cases file, in the order run (default: the paper's, 4 1 2 3)",
    )
    parser.add_argument(
        "--all", action="store_true", help="screen every checkpoint, not only up to the first pass"
    )
    parser.add_argument(
        "--recovery",
        metavar="JSON",
        help="export with this stall recovery instead of the run's, as `ppmc-export --recovery "
        "JSON` does (a JSON mapping of RecoverySettings fields)",
    )
    args = parser.parse_args(argv)

    from protocols.recovery import RecoverySettings
    from trainer.evaluation.protocol import PAPER_CASES, EvalSpec, load_cases
    from trainer.train import checkpoint_wall_times, checkpoints

    try:
        cases = load_cases(args.cases) if args.cases else {c: PAPER_CASES[c] for c in "4123"}
        recovery = RecoverySettings.from_json(args.recovery) if args.recovery else None
        spec = EvalSpec(model="", maps=tuple(args.maps), trials=args.trials)
        spec = replace(spec, cases=tuple(cases.items()))
        found = [(n, path) for n, path in checkpoints(args.run) if n >= args.from_steps]
        if not found:
            raise ValueError(
                f"no checkpoints in {args.run / 'checkpoints'} from step {args.from_steps} on"
            )
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out = args.out or args.run / "time_to_360"
    out.mkdir(parents=True, exist_ok=True)
    times = checkpoint_wall_times(args.run)
    if not times:
        print(
            f"note: {args.run} has no checkpoints.jsonl (trained before it was written): "
            "no wall times"
        )
    print("| checkpoint (steps) | training wall time | trials passed before a failure | failure |")
    print("|---:|---:|---:|---|")
    rows: list[dict[str, Any]] = []
    first: dict[str, Any] | None = None
    for steps, path in found:
        row: dict[str, Any] = {"steps": steps, "wall_s": times.get(steps)}
        journal = out / str(steps) / "trials.jsonl"
        row |= screen(path, out / f"model_{steps}.onnx", spec, journal, recovery)
        rows.append(row)
        wall = "?" if row["wall_s"] is None else f"{row['wall_s'] / 60:.1f} min"
        fail = row["first_failure"]
        where = (
            "none"
            if fail is None
            else f"map {fail['map']} case {fail['case']} seed {fail['seed']} ({fail['failure']})"
        )
        passed = f"{row['passed']}" if fail else f"**{row['passed']}/{row['trials']}**"
        print(f"| {steps} | {wall} | {passed} | {where} |", flush=True)
        if fail is None and first is None:
            first = row
            if not args.all:
                break
    (out / "time_to_360.json").write_text(json.dumps({"rows": rows, "first": first}, indent=1))
    if first is None:
        print(f"no checkpoint of {len(rows)} passed every trial")
    else:
        wall = "?" if first["wall_s"] is None else f"{first['wall_s'] / 60:.1f} min"
        print(
            f"first checkpoint with {first['trials']}/{first['trials']}: {first['steps']} "
            f"steps, {wall} into training"
        )
    print(f"results: {out / 'time_to_360.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
