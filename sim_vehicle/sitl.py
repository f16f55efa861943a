"""``ppmc-sitl``: ppmc-sim and ppmc-runtime as two child processes, wired together.

Usage::

    ppmc-sitl --map 1 --model policy.onnx [--gcs udpout:127.0.0.1:14550] [--realtime]
              [--log path.csv] [--home LAT,LON] [--start-x M --start-y M --start-yaw RAD]

The simulator binds a free port (it prints it) and the runtime is pointed at it, so several
stacks can run side by side. Ctrl-C or SIGTERM stops both (SIGTERM, then SIGKILL after 10 s);
if either child exits, the other is stopped too and its exit code is returned. This module only
launches processes: the runtime is never imported into the simulator package.
"""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import time
from pathlib import Path


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ppmc-sitl", description="ppmc-sim + ppmc-runtime.")
    parser.add_argument("--map", required=True, help="terrain: 1, 2, 3, flat or random:SEED")
    parser.add_argument("--model", required=True, type=Path, help="PPMC ONNX policy")
    parser.add_argument("--gcs", default="udpout:127.0.0.1:14550", help="ground-station link")
    parser.add_argument("--home", help="LAT,LON[,ALT] of the local origin")
    parser.add_argument("--realtime", action="store_true", help="pace by the wall clock")
    parser.add_argument("--log", type=Path, help="ground-truth path CSV")
    parser.add_argument("--start-x", type=float, default=0.0)
    parser.add_argument("--start-y", type=float, default=0.0)
    parser.add_argument("--start-yaw", type=float, default=0.0)
    return parser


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
    if not args.model.is_file():
        print(f"ppmc-sitl: model file {str(args.model)!r} does not exist", file=sys.stderr)
        return 2
    sim_cmd = [
        sys.executable, "-m", "sim_vehicle.cli", "--map", args.map, "--port", "0",
        "--start-x", str(args.start_x), "--start-y", str(args.start_y),
        "--start-yaw", str(args.start_yaw),
    ]  # fmt: skip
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
        ]  # fmt: skip
        if args.realtime:
            runtime_cmd.append("--realtime")
        if args.home:
            runtime_cmd += ["--home", args.home]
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
