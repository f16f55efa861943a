"""Accuracy of the onboard estimator against the truth, per profile, on the paper's test cases.

    python benchmarks/estimator.py [--model models/clover_ppmc.onnx] [--map 1] [--seed 0]
                                   [--outage-s 30] [--json figures.json]

The policy drives each of the paper's four test cases from the origin in the trainer's env
(``trainer.env.CloverPpmcEnv``, the protocol's settings for the model, trial seed ``--seed``),
observing the estimate the env makes from the simulated sensors as the runtime would
(``protocols.onboard``); every control step compares the estimate with the simulator's truth.

1. ``field`` (RTK fix, MEMS IMU, encoders): horizontal position error RMSE and max, heading
   error RMSE, over all steps of the four cases. Targets: RMSE <= 5 cm, heading <= 1 deg.
2. ``field`` with a ``--outage-s`` fix outage starting 20 s into each case
   (``--perturb fix_outage_s=20,50``): the dead-reckoning drift over the outage (below). No
   target (the lunar figure is the one the rover lives on).
3. ``lunar`` (no GNSS: odometry + IMU, a sun-sensor heading, a map-matched fix every 30 s):
   position and heading errors as in 1, and the drift between fixes. Target: every interval's
   drift <= 2 % of its distance.

Drift. For an interval between two accepted fixes, how far the position error (estimate minus
truth, horizontal) moved between the step the first fix came in and the step before the
second, as a share of the distance driven: what dead reckoning added. The error at the
interval's end, as a share of the distance, is printed too: it also holds what the fixes left
(a 0.25 m map fix leaves tens of centimetres for the first few intervals, whatever the
odometry).

An episode that ends early (a policy failure: the shipped policy was trained on exact state) is
still measured over the steps it drove, and the table says how many cases succeeded. The
``field`` rows also count the stop detector's releases (``protocols.estimator``): each is a run of
fixes behind or ahead of the wheels, a hard stop or a false alarm. About 1.5 minutes on one core.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from protocols.state import wrap_angle  # noqa: E402
from sim_vehicle.stack import Figure, print_figures  # noqa: E402


@dataclass
class Track:
    """Per-step errors of one profile over the cases, and the drift intervals."""

    position_errors_m: list[float] = field(default_factory=list)
    heading_errors_rad: list[float] = field(default_factory=list)
    drifts: list[tuple[float, float, float, float]] = field(default_factory=list)
    """Per interval between accepted fixes: the error at its end, the error vector's change over
    it (the dead reckoning's own drift), the distance driven and the time, in m, m, m, s."""
    successes: int = 0
    cases: int = 0
    releases: int = 0
    """The stop detector's releases (``slip_release``) over the cases, in ``seconds`` driven."""
    seconds: float = 0.0


def drive(
    model: str, map_name: str, profile: str, perturb: dict[str, Any], seed: int, track: Track
) -> None:
    """The four cases under ``profile``; fills ``track``, with one interval per pair of
    successive accepted fixes (see ``Track.drifts``)."""
    from trainer.env import CloverPpmcEnv
    from trainer.evaluation.protocol import PAPER_CASES, evaluation_settings, trial_start
    from trainer.evaluation.trials import load_policy

    policy, base, _ = load_policy(model)
    settings = evaluation_settings(
        base, map_name, sim_profile=profile, perturb=tuple(perturb.items())
    )
    env = CloverPpmcEnv(settings)
    onboard = env._onboard
    assert onboard is not None
    try:
        for waypoints in PAPER_CASES.values():
            yaw, start = trial_start(seed)
            options = {"waypoints": list(waypoints), "yaw_rad": yaw, "start_xy_m": start}
            obs, info = env.reset(seed=seed, options=options)
            fixes, since_s, driven = 0, 0.0, 0.0
            start_error = error = (0.0, 0.0)
            previous = info["truth"].position_m
            while True:
                obs, _, terminated, truncated, info = env.step(policy(obs))
                truth, estimate = info["truth"], info["estimate"]
                accepted = onboard.health.counts.get("fix_accepted", 0)
                new_error = (estimate.position_m[0] - truth.position_m[0],
                             estimate.position_m[1] - truth.position_m[1])  # fmt: skip
                if accepted > fixes:  # a fix came in this step: the interval before it ends
                    if fixes:
                        grown = math.dist(error, start_error)
                        track.drifts.append((math.hypot(*error), grown, driven, since_s))
                    fixes, since_s, driven, start_error = accepted, 0.0, 0.0, new_error
                error = new_error
                track.position_errors_m.append(math.hypot(*error))
                track.heading_errors_rad.append(abs(wrap_angle(truth.yaw_rad - estimate.yaw_rad)))
                driven += math.dist(previous[:2], truth.position_m[:2])
                since_s += env.dt_s
                track.seconds += env.dt_s
                previous = truth.position_m
                if terminated or truncated:
                    break
            track.cases += 1
            track.successes += bool(info["is_success"])
        track.releases = onboard.health.counts.get("slip_release", 0)
    finally:
        env.close()


def _rms(values: list[float]) -> float:
    return float(np.sqrt(np.mean(np.square(values)))) if values else math.nan


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", default="models/clover_ppmc.onnx")
    parser.add_argument("--map", default="1")
    parser.add_argument("--seed", type=int, default=0, help="trial seed of every case")
    parser.add_argument("--outage-s", type=float, default=30.0, help="field outage length (s)")
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args(argv)

    field_track, outage_track, lunar_track = Track(), Track(), Track()
    drive(args.model, args.map, "field", {}, args.seed, field_track)
    window = (20.0, 20.0 + args.outage_s)
    drive(args.model, args.map, "field", {"fix_outage_s": window}, args.seed, outage_track)
    drive(args.model, args.map, "lunar", {}, args.seed, lunar_track)

    rows: list[Figure] = []
    figures: dict[str, Any] = {}
    for name, track in (("field", field_track), ("lunar", lunar_track)):
        rmse, peak = _rms(track.position_errors_m), max(track.position_errors_m)
        heading = math.degrees(_rms(track.heading_errors_rad))
        ok = {"field": (rmse <= 0.05, heading <= 1.0), "lunar": (None, None)}[name]
        rows += [
            (f"{name}: position RMSE", f"{100 * rmse:.2f} cm", "<= 5 cm" if ok[0] is not None
             else "-", ok[0]),
            (f"{name}: position max", f"{100 * peak:.2f} cm", "-", None),
            (f"{name}: heading RMSE", f"{heading:.2f} deg", "<= 1 deg" if ok[1] is not None
             else "-", ok[1]),
            (f"{name}: cases successful", f"{track.successes}/{track.cases}", "-", None),
        ]  # fmt: skip
        if name == "field":
            rows.append((f"field: stop detector releases (in {track.seconds:.0f} s)",
                         str(track.releases), "-", None))  # fmt: skip
        figures[name] = {"position_rmse_m": rmse, "position_max_m": peak,
                         "heading_rmse_deg": heading, "steps": len(track.position_errors_m),
                         "successes": track.successes, "cases": track.cases,
                         "slip_releases": track.releases}  # fmt: skip
    shares = [g / d for _, g, d, t in outage_track.drifts if t >= args.outage_s and d > 0]
    rows.append(
        (f"field: {args.outage_s:g} s outage drift (max of {len(shares)})",
         f"{100 * max(shares):.2f} %" if shares else "-", "-", None)
    )  # fmt: skip
    figures["field_outage"] = {"outage_s": args.outage_s, "drift_shares": shares}
    long = [x for x in lunar_track.drifts if x[2] > 1.0]  # intervals of at least 1 m driven
    lunar = [g / d for _, g, d, _ in long]
    ends = [e / d for e, _, d, _ in long]
    worst = max(lunar) if lunar else math.nan
    rows += [
        (f"lunar: drift between fixes (max of {len(lunar)})",
         f"{100 * worst:.2f} %", "<= 2 %", bool(lunar) and worst <= 0.02),
        ("lunar: drift between fixes (median)", f"{100 * float(np.median(lunar)):.2f} %",
         "-", None),
        ("lunar: error before a fix / distance (median)", f"{100 * float(np.median(ends)):.2f} %",
         "-", None),
    ]  # fmt: skip
    figures["lunar"]["drift_shares"] = lunar
    figures["lunar"]["end_error_shares"] = ends
    print(f"model {args.model}, map {args.map}, seed {args.seed}, the paper's 4 test cases")
    print_figures(rows)
    if args.json:
        args.json.write_text(json.dumps(figures, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
