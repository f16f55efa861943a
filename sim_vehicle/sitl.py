"""``ppmc-sitl``: ppmc-sim and ppmc-runtime as two child processes, wired together.

Usage::

    ppmc-sitl --map 1 --model policy.onnx [--sim-profile field|paper|lunar]
              [--perturb KEY=VALUE ...] [--sensor-seed N] [--gcs udpout:127.0.0.1:14550]
              [--realtime] [--log path.csv] [--home LAT,LON]
              [--start-x M --start-y M --start-yaw RAD] [--state-dir DIR]
              [--signing-key FILE] [--accept-signing-setup]

The simulator binds a free port (it prints it) and the runtime is pointed at it, so several
stacks can run side by side. Ctrl-C or SIGTERM stops both (SIGTERM, then SIGKILL after 10 s);
if either child exits, the other is stopped too and its exit code is returned. This module only
launches processes: the runtime is never imported into the simulator package.

The runtime is configured for the profile's rover (:func:`runtime_arguments`): it estimates its
state from the sensors with the profile's estimator settings and starts at the simulator's
start heading, as a rover set down at a surveyed heading would; on ``paper``, which has no
sensors, it reads the exact state.
"""

from __future__ import annotations

import argparse
import math
import signal
import subprocess
import sys
import time
from dataclasses import fields
from pathlib import Path

from protocols.estimator import EstimatorSettings
from sim_vehicle.profiles import Profile, add_world_arguments, profile_from_arguments


def runtime_arguments(profile: Profile, start_yaw_rad: float) -> list[str]:
    """The ``ppmc-runtime`` options for a rover in ``profile`` that starts at ``start_yaw_rad``:
    ``--state-source truth`` without sensors, else the start heading and the estimator
    settings that differ from its defaults."""
    settings = profile.estimator_settings()
    if settings is None:
        return ["--state-source", "truth"]
    defaults = EstimatorSettings()
    changed = [
        f"{f.name}={getattr(settings, f.name)!r}"
        for f in fields(settings)
        if getattr(settings, f.name) != getattr(defaults, f.name)
    ]
    return ["--start-yaw", repr(start_yaw_rad)] + (["--estimator", *changed] if changed else [])


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ppmc-sitl",
        description="Run ppmc-sim and ppmc-runtime together: a simulated rover a ground "
        "station can connect to.",
        epilog="Exit status: 2 bad arguments or files (one line on stderr); otherwise the "
        "exit code of the child that stopped first, 0 on Ctrl-C/SIGTERM.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--map", required=True, help="terrain: 1, 2, 3, flat or random:SEED")
    parser.add_argument("--model", required=True, type=Path, help="exported PPMC ONNX policy")
    add_world_arguments(parser)
    parser.add_argument(
        "--sensor-seed", type=int, default=0, help="noise seed of the simulated sensors"
    )
    parser.add_argument(
        "--gcs",
        default="udpout:127.0.0.1:14550",
        help="the runtime's ground-station link (pymavlink URL)",
    )
    parser.add_argument(
        "--home", default=None, help="LAT,LON[,ALT] of the local origin (default: the runtime's)"
    )
    parser.add_argument(
        "--realtime", action="store_true", help="pace both by the wall clock instead of lockstep"
    )
    parser.add_argument("--log", type=Path, help="write the simulator's ground-truth path CSV")
    parser.add_argument("--start-x", type=float, default=0.0, help="start x east (m)")
    parser.add_argument("--start-y", type=float, default=0.0, help="start y north (m)")
    parser.add_argument("--start-yaw", type=float, default=0.0, help="start yaw (rad, ENU)")
    parser.add_argument(
        "--state-dir",
        type=Path,
        default=None,
        help="the runtime's directory for the persisted mission, parameters and signing "
        "state (default: the runtime's, ~/.local/state/ppmc)",
    )
    parser.add_argument(
        "--signing-key",
        type=Path,
        default=None,
        metavar="FILE",
        help="MAVLink 2 signing key file for the runtime (see ppmc-runtime --help; default: off)",
    )
    parser.add_argument(
        "--accept-signing-setup",
        action="store_true",
        help="let the runtime take an unsigned SETUP_SIGNING while it has no key, to provision "
        "one (see ppmc-runtime --help)",
    )
    return parser


def _check(args: argparse.Namespace) -> str | None:
    """Why the arguments cannot work, before any child starts (its errors would be two
    processes deep and the other child already running)."""
    from sim_vehicle.terrain import map_params

    if not args.model.is_file():
        return f"model file {str(args.model)!r} does not exist"
    try:
        map_params(args.map)
    except ValueError as error:
        return str(error)
    if args.signing_key is not None and not args.signing_key.is_file():
        return f"signing key {args.signing_key} does not exist"
    for name in ("start_x", "start_y", "start_yaw"):
        if not math.isfinite(getattr(args, name)):
            return f"--{name.replace('_', '-')} must be finite"
    try:
        profile_from_arguments(args)
    except ValueError as error:
        return str(error)
    return None


def _stop(proc: subprocess.Popen[bytes] | None) -> None:
    if proc is None or proc.poll() is not None:
        return
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


class _Stop(Exception):
    pass


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    problem = _check(args)
    if problem is not None:
        print(f"ppmc-sitl: {problem}", file=sys.stderr)
        return 2
    sim_cmd = [
        sys.executable, "-m", "sim_vehicle.cli", "--map", args.map, "--port", "0",
        "--start-x", str(args.start_x), "--start-y", str(args.start_y),
        "--start-yaw", str(args.start_yaw), "--sim-profile", args.sim_profile,
        "--sensor-seed", str(args.sensor_seed),
    ]  # fmt: skip
    if args.perturb:
        sim_cmd += ["--perturb", *args.perturb]
    if args.realtime:
        sim_cmd.append("--realtime")
    if args.log is not None:
        sim_cmd += ["--log", str(args.log)]

    def stop(signum: int, frame: object) -> None:
        raise _Stop

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    sim: subprocess.Popen[bytes] | None = None
    runtime: subprocess.Popen[bytes] | None = None
    try:
        sim = subprocess.Popen(sim_cmd, stdout=subprocess.PIPE)
        assert sim.stdout is not None
        port = None
        for raw in sim.stdout:
            line = raw.decode("utf-8", "replace")
            if "listening on udp" in line:
                port = int(line.rsplit(":", 1)[1])
                print(line, end="", flush=True)
                break
        if port is None:
            print("ppmc-sitl: ppmc-sim did not start", file=sys.stderr)
            return sim.wait() or 1
        runtime_cmd = [
            sys.executable, "-m", "runtime.cli", "--model", str(args.model),
            "--vehicle", f"127.0.0.1:{port}", "--gcs", args.gcs,
            *runtime_arguments(profile_from_arguments(args), args.start_yaw),
        ]  # fmt: skip
        if args.realtime:
            runtime_cmd.append("--realtime")
        if args.home:
            runtime_cmd += ["--home", args.home]
        if args.state_dir is not None:
            runtime_cmd += ["--state-dir", str(args.state_dir)]
        if args.signing_key is not None:
            runtime_cmd += ["--signing-key", str(args.signing_key)]
        if args.accept_signing_setup:
            runtime_cmd.append("--accept-signing-setup")
        runtime = subprocess.Popen(runtime_cmd)
        while True:
            for proc, name in ((sim, "ppmc-sim"), (runtime, "ppmc-runtime")):
                code = proc.poll()
                if code is not None:
                    print(f"ppmc-sitl: {name} exited with {code}", file=sys.stderr)
                    return code
            time.sleep(0.2)
    except _Stop:
        return 0
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        _stop(runtime)
        _stop(sim)


if __name__ == "__main__":
    sys.exit(main())
