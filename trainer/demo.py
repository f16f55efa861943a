"""``ppmc-demo``: drive CLOVER through one of the paper's test cases and draw the path.

The scripted waypoint follower of ``trainer.scripted`` drives the in-process env, so this works
before any policy is trained; ``make demo`` runs it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from trainer.env import CloverPpmcEnv
from trainer.evaluate import PAPER_CASES, run_trial
from trainer.plots import plot_paths
from trainer.scripted import waypoint_action


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="ppmc-demo",
        description="Drive the simulated CLOVER through a paper test case with the scripted "
        "waypoint follower and write a picture of the path over the terrain.",
    )
    parser.add_argument("--map", default="1", help="1, 2, 3 or random:SEED (default 1)")
    parser.add_argument("--case", default="1", choices=sorted(PAPER_CASES), help="test case")
    parser.add_argument("--seed", type=int, default=0, help="trial seed (start heading)")
    parser.add_argument("--out", type=Path, default=Path("runs/demo"), help="output folder")
    args = parser.parse_args(argv)

    try:
        env = CloverPpmcEnv(map=args.map)
    except ValueError as exc:
        parser.error(str(exc))
    waypoints = PAPER_CASES[args.case]

    def policy(obs: object) -> object:
        info = env._info()  # the scripted follower steers on pose, like a classic controller
        goal = waypoints[min(info["goal_index"], len(waypoints) - 1)]
        return waypoint_action(info["position_m"], info["yaw_rad"], goal)

    print(f"driving case {args.case} {waypoints} on map {args.map} ...", flush=True)
    trial = run_trial(env, policy, args.case, waypoints, args.seed)
    png = plot_paths(
        args.out / f"demo_case{args.case}_map{args.map.replace(':', '_')}.png",
        env.terrain, [trial.path_xyz_m], waypoints, env.settings.perimeter_half_m,
        f"Scripted follower, case {args.case}, map {args.map}",
    )
    env.close()
    outcome = "reached every waypoint" if trial.success else f"failed ({trial.failure})"
    print(f"{outcome} in {trial.time_s:.1f} s, path {trial.path_length_m:.1f} m "
          f"(SPL {trial.spl:.2f}); picture: {png}")
    return 0 if trial.success else 1
