"""Wall time from the start of training to the first checkpoint that scores 360/360.

    python benchmarks/time_to_360.py RUN [--from-steps 1050000] [--out RUN/time_to_360]
                                         [--maps 3 1 2] [--trials 30] [--cases FILE] [--all]
                                         [--recovery JSON]

``benchmarks/time_to_target.py`` with the paper's target: the ``paper`` profile (the exact
state, which the from-scratch runs of docs/experiments/from-scratch.md trained and were screened
on), no failure allowed, any SPL. Each checkpoint from ``--from-steps`` on is exported and
evaluated until its first failed trial (case 4 on Map 3 first by default: where those runs
failed most); it stops at the first checkpoint that passes every trial (``--all``: screens them
all) and prints, per checkpoint, its wall time and how many trials passed before the first
failure, and which failed. ``OUT`` keeps the ONNX files and one ``ppmc-eval`` journal per
checkpoint, so a screen that was stopped goes on where it was, and ``OUT/time_to_360.json``
holds the table.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from time_to_target import Target, parser, run


def main(argv: list[str] | None = None) -> int:
    args = parser(__doc__ or "").parse_args(argv)
    args.sim_profile = "paper"
    try:
        run(args, Target(max_failures=0, min_spl=0.0), out_name="time_to_360")
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
