"""Does the onboard estimate see a stuck rover stop, and stay stopped? Per estimator variant.

    python -m benchmarks.stuck_on_estimate [--seeds 5] [--rims 0.04 0.084 0.15 0.2]
                                           [--stuck-trigger-s 0] [--stuck-window-s 0]

(as a module, from the repository root: it builds its streams with the test's helpers)

The synthetic 10 Hz RTK streams of ``tests/protocols/test_estimator.py``: a rover drives, is
stuck from 10 s to 20 s with its wheels spinning at each ``--rims`` rim speed (m/s), then
drives on; no heading sensor. For each variant of ``EstimatorSettings`` (``VARIANTS``: the
slip's fade while fixes come, the stop detector on or off; the rest at the defaults) it prints,
over seeds and rim speeds: when the estimated speed first falls under the stall clock's 2 cm/s
after the stop; its mean while stuck (12-20 s); the share of 0.1 s control steps there at
2 cm/s or more (each resets the stall clock); when the stuck failsafe (``StallClock`` reaching
2 s) and the stall recovery's trigger fire (10 s: not in the stall); and, in normal driving (40 s
of each of the test's four paths, with and without the heading sensor; the RMSE after 5 s), the
speed's RMSE and the stop detector's releases (each a false alarm).
"""

from __future__ import annotations

import argparse

import numpy as np

from protocols.estimator import Estimator, EstimatorSettings
from protocols.recovery import RecoverySettings, StallRecovery
from protocols.state import STALL_SPEED_M_S
from tests.protocols.test_estimator import (
    Profile,
    bog_down,
    circle,
    make_readings,
    make_truth,
    rmse,
    run,
    s_curve,
    spinning,
    stop_and_go,
    straight,
    stuck_timeline,
)

STOP_S, END_S, FAILSAFE_S = 10.0, 20.0, 2.0
OFF = 1e9
"""A stop detector threshold no sum reaches."""
VARIANTS = {  # the last two: the detector's sensitivity
    "10 s fade, no stop detector": EstimatorSettings(
        wheel_slip_time_constant_s=10.0, slip_release_threshold_sigmas=OFF
    ),
    "100 s fade, no stop detector": EstimatorSettings(slip_release_threshold_sigmas=OFF),
    "100 s fade and the stop detector (the defaults)": EstimatorSettings(),
    "the stop detector at a drift of 0.5": EstimatorSettings(slip_release_drift_sigmas=0.5),
    "the stop detector at a threshold of 3": EstimatorSettings(slip_release_threshold_sigmas=3.0),
}
PATHS = (s_curve, circle, stop_and_go, straight)


def stuck_figures(
    settings: EstimatorSettings, seed: int, rim_m_s: float, recovery_settings: RecoverySettings
) -> dict[str, float]:
    truth = make_truth(bog_down, 30.0)
    readings = spinning(make_readings(truth, seed=seed, profile=Profile(heading=False)), rim_m_s)
    _, states = run(readings, Estimator(settings))
    t = truth.t
    v = np.array([s.velocity_body_m_s[0] for s in states])
    below = np.flatnonzero((t >= STOP_S) & (np.abs(v) < STALL_SPEED_M_S))
    stuck = (t >= 12.0) & (t < END_S) & (np.arange(len(t)) % 10 == 0)
    recovered, fired = stuck_timeline(
        states, t, StallRecovery(recovery_settings), STOP_S, END_S, FAILSAFE_S
    )
    return {
        "first_below_s": float(t[below[0]]) - STOP_S if below.size else END_S - STOP_S,
        "stuck_speed_m_s": float(np.mean(np.abs(v[stuck]))),
        "clock_resets": float(np.mean(np.abs(v[stuck]) >= STALL_SPEED_M_S)),
        "failsafe_s": END_S - STOP_S if fired is None else fired,
        "recovery_s": END_S - STOP_S if recovered is None else recovered,
    }


def driving(settings: EstimatorSettings, seed: int) -> list[tuple[float, int]]:
    """The speed's RMSE (after 5 s) and the stop detector's releases in normal driving: 40 s
    of each of the test's four paths, with and without the heading sensor."""
    out = []
    for path in PATHS:
        truth = make_truth(path, 40.0)
        for heading in (True, False):
            readings = make_readings(truth, seed=seed, profile=Profile(heading=heading))
            est, states = run(readings, Estimator(settings))
            err = np.array([s.velocity_body_m_s[0] - truth.v[k] for k, s in enumerate(states)])
            out.append((rmse(err[truth.t >= 5.0]), est.health.counts.get("slip_release", 0)))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--rims", type=float, nargs="+", default=[0.04, 0.084, 0.15, 0.2])
    parser.add_argument(
        "--stuck-trigger-s",
        type=float,
        default=0.0,
        help="the stall recovery's trigger on the observed stall clock (RecoverySettings."
        "stuck_trigger_s; 0, the default: off, as the shipped policy's recovery)",
    )
    parser.add_argument(
        "--stuck-window-s",
        type=float,
        default=0.0,
        help="with --stuck-trigger-s, also less than 2 cm of travel over this window "
        "(RecoverySettings.stuck_window_s; 0, the default: the stall clock alone)",
    )
    args = parser.parse_args()
    recovery = RecoverySettings(
        stuck_trigger_s=args.stuck_trigger_s, stuck_window_s=args.stuck_window_s
    )
    print(f"seeds 0-{args.seeds - 1}, rim speeds {args.rims} m/s; mean (max) over them")
    for name, settings in VARIANTS.items():
        rows = [
            stuck_figures(settings, s, r, recovery) for s in range(args.seeds) for r in args.rims
        ]
        drives = [d for s in range(args.seeds) for d in driving(settings, s)]
        print(name)
        for key, unit in (
            ("first_below_s", "s"),
            ("stuck_speed_m_s", "m/s"),
            ("clock_resets", "of steps"),
            ("failsafe_s", "s"),
            ("recovery_s", "s"),
        ):
            values = [row[key] for row in rows]
            print(f"  {key:18s} {np.mean(values):8.4f} ({np.max(values):.4f}) {unit}")
        per_rim = [
            np.mean([row["failsafe_s"] for row in rows[i :: len(args.rims)]])
            for i in range(len(args.rims))
        ]
        print(f"  failsafe_s per rim {' '.join(f'{x:.2f}' for x in per_rim)}")
        print(f"  driving speed RMSE {np.mean([d[0] for d in drives]):8.4f} m/s")
        print(f"  driving releases   {sum(d[1] for d in drives):5d} in {40 * len(drives)} s")


if __name__ == "__main__":
    main()
