"""What a mission's DO_CHANGE_SPEED (the runtime's wheel-speed cap) does to the policy's success.

    python benchmarks/speed_cap.py [--model models/clover_ppmc.onnx] [--caps none,0.15,0.1,0.05]
                                   [--cases 3,4] [--maps 1] [--trials 2] [--json figures.json]

The runtime honours DO_CHANGE_SPEED by capping the wheels (``runtime.cli.capped``): when the
faster wheel would turn faster than cap / wheel radius, both slow by the same factor. The policy
was trained at full speed (0.2 m/s) and is not told of the cap, so a cap changes what it sees
(slower wheels and body speed than it asked for). This runs the evaluation protocol's trials
(``trainer.evaluation.protocol.run_trial``: the model's settings, the ``field`` profile, trial
seeds 0..trials-1) with the policy's actions through the same cap, and prints success, SPL and
the mean time per cap. Each leg's time limit is the protocol's rule at the capped speed,
max(100 s, 2 x leg length / cap), so a slower rover is not failed for being slow. The stall
recovery's maneuvers (in the env, after the policy) run uncapped here; on the rover they are
capped too. Minutes on two cores (slower caps mean longer episodes).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from runtime.cli import capped
from sim_vehicle.settings import SimSettings
from trainer.env import CloverPpmcEnv
from trainer.evaluation.protocol import PAPER_CASES, evaluation_settings, run_trial, summarize
from trainer.evaluation.trials import load_policy

REPO = Path(__file__).resolve().parents[1]


def _caps(text: str) -> list[float | None]:
    caps: list[float | None] = []
    for part in text.split(","):
        if part.strip().lower() == "none":
            caps.append(None)
            continue
        value = float(part)
        if not (math.isfinite(value) and value > 0):
            raise argparse.ArgumentTypeError(f"a cap must be > 0 m/s or none, got {part!r}")
        caps.append(value)
    return caps


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", default=str(REPO / "models" / "clover_ppmc.onnx"))
    parser.add_argument(
        "--caps",
        type=_caps,
        default=_caps("none,0.15,0.1,0.05"),
        help="wheel-speed caps in m/s, 'none' for no cap (default %(default)s)",
    )
    parser.add_argument("--cases", default="3,4", help="paper cases (default 3,4)")
    parser.add_argument("--maps", default="1", help="maps (default 1)")
    parser.add_argument("--trials", type=int, default=2, help="trials per case (default 2)")
    parser.add_argument("--json", type=Path, help="write the figures here")
    args = parser.parse_args(argv)

    policy, base, description = load_policy(args.model)
    physics = SimSettings()
    top_m_s = physics.top_speed_m_s
    radius_m = physics.wheel_radius_m
    max_rad_s = top_m_s / radius_m
    rows: list[dict[str, Any]] = []
    print(f"{description}; top speed {top_m_s:g} m/s; cases {args.cases}, maps {args.maps}, "
          f"{args.trials} trials each")  # fmt: skip
    for cap in args.caps:

        def act(obs: npt.NDArray[np.float32], cap: float | None = cap) -> npt.NDArray[np.float32]:
            action = np.asarray(policy(obs), dtype=np.float64).reshape(-1)
            left, right = capped(
                (float(action[0]) * max_rad_s, float(action[1]) * max_rad_s), cap, radius_m
            )
            return np.array([left / max_rad_s, right / max_rad_s], dtype=np.float32)

        trials = []
        for map_name in args.maps.split(","):
            env = CloverPpmcEnv(evaluation_settings(base, map_name))
            try:
                for case in args.cases.split(","):
                    waypoints = PAPER_CASES[case]
                    legs = zip([(0.0, 0.0), *waypoints[:-1]], waypoints, strict=True)
                    longest = max(math.dist(a, b) for a, b in legs)
                    speed = top_m_s if cap is None else min(cap, top_m_s)
                    env.settings = replace(
                        env.settings, time_limit_s=max(100.0, 2.0 * longest / speed)
                    )
                    for seed in range(args.trials):
                        trials.append(run_trial(env, act, case, waypoints, seed))
            finally:
                env.close()
        summary = summarize(trials)
        row = {
            "cap_m_s": cap,
            "trials": len(trials),
            "successes": summary["successes"],
            "spl": summary["spl"],
            "mean_time_s": summary["mean_time_s"],
            "failures": summary["failures"],
        }
        rows.append(row)
        label = "none" if cap is None else f"{cap:g}"
        mean = "-" if row["mean_time_s"] is None else f"{row['mean_time_s']:.0f} s"
        print(f"cap {label:>5} m/s: {row['successes']}/{row['trials']} succeeded, SPL "
              f"{row['spl']:.3f}, mean time {mean}, failures {', '.join(row['failures']) or '-'}",
              flush=True)  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
