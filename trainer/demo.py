"""``ppmc-demo`` (``make demo``): the closed loop, as a user would fly it.

It starts ``ppmc-sitl`` (the simulated CLOVER on a map plus the onboard runtime with the shipped
policy, in lockstep, in the ``field`` profile unless ``--sim-profile`` says otherwise: the
runtime flies on its sensors through the onboard estimator), then uses the ``ppmc-gcs`` ground
station exactly as a user would: upload a paper test case, arm, switch to AUTO and watch to
completion. Then it stops the stack, draws the ground-truth path the simulator logged over the
terrain and prints the outcome.

``--scripted`` instead drives the in-process env with the hand-written follower of
``trainer.scripted`` (no policy, no MAVLink): the physics on its own.
"""

from __future__ import annotations

import argparse
import csv
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from sim_vehicle.profiles import add_world_arguments, get_profile, parse_perturbations
from trainer.evaluation.plots import plot_paths
from trainer.evaluation.protocol import PAPER_CASES, run_trial

BIN = Path(sys.executable).parent


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _tool(name: str) -> str:
    return str(BIN / name) if (BIN / name).exists() else (shutil.which(name) or name)


def closed_loop(
    model: Path,
    map_name: str,
    case: str,
    out: Path,
    timeout_s: float,
    world: list[str] | None = None,
) -> int:
    """``world``: ppmc-sitl's ``--sim-profile`` / ``--perturb`` options."""
    if not model.is_file():
        hint = "train and export one: ppmc-train, then ppmc-export"
        print(f"error: no policy at {model} ({hint})", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    port = _free_udp_port()
    log = out / f"path_case{case}_map{map_name.replace(':', '_')}.csv"
    sitl = subprocess.Popen(
        [
            _tool("ppmc-sitl"),
            "--map",
            map_name,
            "--model",
            str(model),
            "--log",
            str(log),
            "--gcs",
            f"udpout:127.0.0.1:{port}",
            *(world or []),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    gcs = [_tool("ppmc-gcs"), "--connect", f"udpin:127.0.0.1:{port}", "--timeout", "30"]
    points = " ".join(f"{x:g},{y:g}" for x, y in PAPER_CASES[case])
    steps = [
        ("upload", [f"--local={points}"]),
        ("arm", []),
        ("mode", ["AUTO"]),
        ("watch", ["--timeout", str(timeout_s)]),
    ]
    started = time.monotonic()
    rc = 0
    try:
        flies = " ".join(world or []) or "the default profile"
        print(
            f"SITL: map {map_name}, {flies}, policy {model} (lockstep); mission: case {case} "
            f"{points}"
        )
        for name, args in steps:
            print(f"$ ppmc-gcs {name} {' '.join(args)}", flush=True)
            rc = subprocess.run([*gcs, name, *args], timeout=timeout_s + 60).returncode
            if rc != 0:
                print(f"error: ppmc-gcs {name} failed (exit {rc})", file=sys.stderr)
                break
    finally:
        sitl.send_signal(signal.SIGTERM)
        try:
            sitl.wait(timeout=20)
        except subprocess.TimeoutExpired:
            sitl.kill()
    wall = time.monotonic() - started
    path = _read_path(log)
    if len(path) == 0:
        print("error: the simulator logged no path", file=sys.stderr)
        return rc or 1
    from sim_vehicle.terrain import load_terrain

    waypoints = PAPER_CASES[case]
    png = plot_paths(
        out / f"demo_case{case}_map{map_name.replace(':', '_')}.png",
        load_terrain(map_name),
        [path.tolist()],
        waypoints,
        5.0,
        f"Closed loop over MAVLink: case {case}, map {map_name}",
    )
    length = float(np.sum(np.hypot(*np.diff(path[:, :2], axis=0).T)))
    outcome = "mission complete" if rc == 0 else "mission FAILED"
    print(f"{outcome}: {length:.1f} m driven, {wall:.0f} s wall time; picture: {png}")
    return rc


def _read_path(log: Path) -> npt.NDArray[np.float64]:
    """(x, y, z) rows of the simulator's ground-truth log, while the wheels were commanded."""
    if not log.is_file():
        return np.zeros((0, 3))
    with log.open() as fh:
        rows = list(csv.DictReader(fh))
    moving = [r for r in rows if float(r["left_rad_s"]) or float(r["right_rad_s"])]
    if not moving:
        return np.zeros((0, 3))
    first = rows.index(moving[0])
    last = rows.index(moving[-1])
    return np.array(
        [
            [float(r["x_m"]), float(r["y_m"]), float(r["z_m"])]
            for r in rows[max(0, first - 1) : last + 2]
        ]
    )


def scripted(
    map_name: str, case: str, seed: int, out: Path, sim_profile: str, perturb: dict[str, Any]
) -> int:
    from trainer.env import CloverPpmcEnv
    from trainer.scripted import ego20_policy

    env = CloverPpmcEnv(map=map_name, layout="ego-20", sim_profile=sim_profile, perturb=perturb)
    waypoints = PAPER_CASES[case]
    print(f"driving case {case} {waypoints} on map {map_name} (scripted follower) ...", flush=True)
    trial = run_trial(env, ego20_policy, case, waypoints, seed)
    png = plot_paths(
        out / f"scripted_case{case}_map{map_name.replace(':', '_')}.png",
        env.terrain,
        [trial.path_xyz_m],
        waypoints,
        env.settings.perimeter_half_m,
        f"Scripted follower, case {case}, map {map_name}",
    )
    env.close()
    outcome = "reached every waypoint" if trial.success else f"failed ({trial.failure})"
    print(
        f"{outcome} in {trial.time_s:.1f} s, path {trial.path_length_m:.1f} m "
        f"(SPL {trial.spl:.2f}); picture: {png}"
    )
    return 0 if trial.success else 1


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="ppmc-demo",
        description="Fly a paper test case through the whole stack (ppmc-sitl + ppmc-gcs over "
        "MAVLink) and draw the driven path over the terrain.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument(
        "--model", type=Path, default=Path("models/clover_ppmc.onnx"), help="exported ONNX policy"
    )
    parser.add_argument("--map", default="1", help="1, 2, 3 or random:SEED")
    parser.add_argument("--case", default="1", choices=sorted(PAPER_CASES), help="test case")
    parser.add_argument("--out", type=Path, default=Path("runs/demo"), help="output folder")
    parser.add_argument("--timeout", type=float, default=600.0, help="watch timeout (s)")
    parser.add_argument(
        "--scripted", action="store_true", help="in-process env with the scripted follower instead"
    )
    parser.add_argument("--seed", type=int, default=0, help="--scripted: trial seed")
    add_world_arguments(parser)
    args = parser.parse_args(argv)
    from sim_vehicle.terrain import map_params

    try:
        map_params(args.map)
        perturb = parse_perturbations(args.perturb)
        get_profile(args.sim_profile).apply(perturb)
    except ValueError as exc:
        parser.error(str(exc))
    os.environ.setdefault("MAVLINK20", "1")
    if args.scripted:
        return scripted(args.map, args.case, args.seed, args.out, args.sim_profile, perturb)
    world = ["--sim-profile", args.sim_profile]
    if args.perturb:
        world += ["--perturb", *args.perturb]
    return closed_loop(args.model, args.map, args.case, args.out, args.timeout, world)
