"""Speed of the whole SITL stack (ppmc-sim + ppmc-runtime + a GCS) against the in-process env.

    python benchmarks/sitl_speed.py [--model models/clover_ppmc.onnx] [--map 1] [--seconds 20]
                                    [--repeats 3] [--busy-poll-ms 5] [--json figures.json]

Everything is measured in one run, on the same machine, so the ratios mean something even when
other work shares the cores (the absolute figures then drop). Figures 1 and 2 are run in turn
``--repeats`` times and their medians reported (a shared machine's speed drifts by tens of percent
from minute to minute, and alternating the two keeps the drift out of their ratio). About 2
minutes.

1. Lockstep real-time factor of the whole stack: ppmc-sim (lockstep, ``--log``) and
   ppmc-runtime on free ports, a plain pymavlink GCS uploads a mission (MISSION_COUNT /
   MISSION_ITEM_INT), arms and sets AUTO. Simulated seconds driven = the log rows whose wheel
   command is non-zero; wall seconds = from the AUTO COMMAND_ACK to the first of the last
   MISSION_ITEM_REACHED / MISSION_CURRENT COMPLETE. Target >= 20x real time. Both run the
   ``field`` profile (sensors and the onboard estimator), as a rover would. The onboard step
   (the runtime's own cost per driving period: the estimate from the period's readings, the
   GCS messages, the vehicle's checks and telemetry, the observation, the policy, the recovery;
   not the wait for the simulator) p50/p99, as the runtime prints them when it stops. Target
   p99 <= 1 ms.
2. The in-process ``trainer.env.CloverPpmcEnv`` flying the same mission with the same policy
   (``runtime.policy.Policy``) on the same map, replaying what the wire does (the idle frames
   before AUTO, actions through 1 us PWM, waypoints through degE7), so that it drives the
   stack's own path: Bullet's cost per step depends on the contacts along the path and on how
   many solver iterations it takes to reach its residual threshold (a plain env run of this
   mission, parting from the stack's path by centimetres, runs 1.5x faster than the stack's
   path replayed), so only the same path makes the ratio a measure of the stack's
   overhead. Control steps/s of the driving steps, real-time
   factor = steps/s * control period, and the distance between the two end points (0 when the
   replay is exact). Target: stack / in-process >= 70 %.
3. ``Policy.act`` latency on single observations, 10 000 calls after 1 000 warm-up calls.
   Target p99 <= 100 us.
4. ``--realtime`` on both sim and runtime: a UDP relay in a child process sits between them and
   timestamps every new servo frame (``time.perf_counter_ns``) on its way to the sim; jitter =
   |inter-arrival - control period| over ``--seconds`` of driving. Target p99 <= 2 ms. The
   runtime process's CPU time (/proc) over the same window, as a share of one core. Target
   <= 5 %.

Prints a table (figure, value, target, pass); ``--json`` also writes the figures.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import multiprocessing as mp
import os
import re
import select
import socket
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from protocols.mavlink import RoverMode, mavlink2  # noqa: E402
from protocols.sitl_json import ServoPacket  # noqa: E402
from sim_vehicle.stack import Gcs, as_commanded, as_flown, start_runtime, start_sim, stop  # noqa: E402

DEFAULT_MODEL = Path("models/clover_ppmc.onnx")
WAYPOINTS = [(12.0, 7.0), (-12.0, 7.0)]
"""The paper's test case 1, which the shipped policy flies to the end on map 1 through the stack
(``make demo``); about 200 s of simulated time."""


TARGET_STACK_RTF = 20.0
TARGET_STACK_RATIO = 0.70
TARGET_P99_US = 100.0
TARGET_JITTER_P99_MS = 2.0
TARGET_STEP_P99_US = 1000.0
TARGET_CPU_SHARE = 0.05


def _start_mission(gcs: Gcs, waypoints: list[tuple[float, float]]) -> float:
    """Upload, arm, AUTO; returns the perf_counter time the AUTO ack arrived."""
    if gcs.upload(waypoints) != mavlink2.MAV_RESULT_ACCEPTED:
        raise RuntimeError("mission upload refused")
    if gcs.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1) != mavlink2.MAV_RESULT_ACCEPTED:
        raise RuntimeError("arming refused")
    if gcs.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, RoverMode.AUTO) != mavlink2.MAV_RESULT_ACCEPTED:
        raise RuntimeError("AUTO refused")
    return time.perf_counter()


def _is_done(msg: Any, last_seq: int) -> bool:
    kind = msg.get_type()
    if kind == "MISSION_ITEM_REACHED":
        return bool(msg.seq == last_seq)
    return bool(kind == "MISSION_CURRENT" and msg.mission_state == mavlink2.MISSION_STATE_COMPLETE)


def _wait_heartbeat(gcs: Gcs, procs: list[Any], timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for msg in gcs.pump():
            if msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == 1:
                return
        for proc in procs:
            if proc.poll() is not None:
                raise RuntimeError(f"a process exited early: {proc.communicate()[1][-2000:]}")
    raise RuntimeError("no vehicle heartbeat")


# -- 1. the stack in lockstep --------------------------------------------------------------------


def stack_lockstep(
    model: Path, map_name: str, waypoints: list[tuple[float, float]], busy_poll_ms: float
) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "path.csv"
        gcs = Gcs()
        sim, port = start_sim(
            "--map", map_name, "--log", str(log), "--busy-poll-ms", str(busy_poll_ms)
        )
        runtime = start_runtime(model, port, gcs.port)
        end = None
        try:
            _wait_heartbeat(gcs, [sim, runtime])
            start = _start_mission(gcs, waypoints)
            deadline = time.monotonic() + 300
            while end is None and time.monotonic() < deadline:
                for msg in gcs.pump():
                    if _is_done(msg, len(waypoints) - 1):
                        end = time.perf_counter()
                        break
        finally:
            runtime_result = stop(runtime)
            sim_result = stop(sim)
            gcs.close()
        if end is None:
            raise RuntimeError(f"mission did not complete; runtime: {runtime_result[2][-2000:]}")
        with log.open() as f:
            log_rows = list(csv.DictReader(f))
    rows = [(float(r["time_s"]), float(r["left_rad_s"]), float(r["right_rad_s"]))
            for r in log_rows]  # fmt: skip
    idle_frames = next(i for i, (_, left, right) in enumerate(rows) if (left, right) != (0, 0)) - 1
    driven_s = sum(
        t - rows[i - 1][0] for i, (t, left, right) in enumerate(rows)
        if i > 0 and (left, right) != (0.0, 0.0) and t > rows[i - 1][0]
    )  # fmt: skip
    wall_s = end - start
    step = re.search(r"onboard step p50 (\d+) us, p99 (\d+) us, max (\d+) us", runtime_result[2])
    if step is None:
        raise RuntimeError(
            f"the runtime reported no onboard step times: {runtime_result[2][-500:]}"
        )
    return {
        "step_p50_us": float(step[1]),
        "step_p99_us": float(step[2]),
        "step_max_us": float(step[3]),
        "sim_s": driven_s,
        "wall_s": wall_s,
        "rtf": driven_s / wall_s,
        "frames": len(rows) - 1,
        "idle_frames": idle_frames,
        "end_xy_m": (float(log_rows[-1]["x_m"]), float(log_rows[-1]["y_m"])),
        "sim_stderr_tail": sim_result[2].strip().splitlines()[-1:],
    }


# -- 2. the in-process env -----------------------------------------------------------------------


def in_process(
    model: Path, map_name: str, waypoints: list[tuple[float, float]], idle_steps: int
) -> dict[str, Any]:
    from runtime.policy import Policy
    from trainer.env import CloverPpmcEnv

    policy = Policy(model)
    env = CloverPpmcEnv(map=map_name, layout=policy.contract.layout_name)
    period_s = env.dt_s
    flown = [as_flown(x, y) for x, y in waypoints]
    try:
        options = {"waypoints": flown, "yaw_rad": 0.0, "start_xy_m": (0, 0), "sensor_seed": 0}
        obs, _ = env.reset(options=options)  # ppmc-sim's default sensor seed
        for _ in range(idle_steps):
            obs, *_ = env.step(np.zeros(2, dtype=np.float32))
        steps, start = 0, time.perf_counter()
        while True:
            action = as_commanded(policy.act(obs))  # float64 on purpose: see as_commanded
            obs, _, terminated, truncated, info = env.step(action)  # type: ignore[arg-type]
            steps += 1
            if terminated or truncated:
                break
        wall_s = time.perf_counter() - start
    finally:
        env.close()
    return {
        "steps": steps,
        "wall_s": wall_s,
        "steps_per_s": steps / wall_s,
        "rtf": steps / wall_s * period_s,
        "success": bool(info["is_success"]),
        "end_xy_m": tuple(info["position_m"][:2]),
    }


# -- 3. policy latency ---------------------------------------------------------------------------


def policy_latency(model: Path, calls: int = 10_000, warmup: int = 1_000) -> dict[str, Any]:
    from runtime.policy import Policy

    policy = Policy(model)
    rng = np.random.default_rng(0)
    observations = rng.uniform(-1, 1, (calls + warmup, policy.contract.layout.size))
    observations = observations.astype(np.float32)
    for obs in observations[:warmup]:
        policy.act(obs)
    times = np.empty(calls, dtype=np.int64)
    clock = time.perf_counter_ns
    for i, obs in enumerate(observations[warmup:]):
        t0 = clock()
        policy.act(obs)
        times[i] = clock() - t0
    us = times / 1e3
    return {
        "p50_us": float(np.percentile(us, 50)),
        "p99_us": float(np.percentile(us, 99)),
        "max_us": float(us.max()),
    }


# -- 4. real-time jitter through a timestamping relay --------------------------------------------


def _relay(sim_port: int, conn: Any) -> None:
    """Forward runtime -> sim and back; timestamp each datagram from the runtime on arrival."""
    front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    front.bind(("127.0.0.1", 0))
    back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    back.bind(("127.0.0.1", 0))
    conn.send(front.getsockname()[1])
    sim_address = ("127.0.0.1", sim_port)
    runtime_address = None
    records: list[tuple[int, bytes]] = []
    clock = time.perf_counter_ns
    while not conn.poll():
        ready, _, _ = select.select([front, back], [], [], 0.05)
        for sock in ready:
            try:
                data, sender = sock.recvfrom(65536)
                if sock is front:
                    records.append((clock(), data))
                    runtime_address = sender
                    back.sendto(data, sim_address)
                elif runtime_address is not None:
                    front.sendto(data, runtime_address)
            except OSError:
                pass  # e.g. ECONNREFUSED while the sim is not up; the runtime resends
    conn.send(records)
    front.close()
    back.close()


def realtime_jitter(
    model: Path, map_name: str, waypoints: list[tuple[float, float]], seconds: float
) -> dict[str, Any]:
    period_s = 0.1
    ctx = mp.get_context("fork")
    parent, child = ctx.Pipe()
    gcs = Gcs()
    sim, sim_port = start_sim("--map", map_name, "--realtime")
    relay = ctx.Process(target=_relay, args=(sim_port, child), daemon=True)
    relay.start()
    relay_port = parent.recv()
    runtime = start_runtime(model, relay_port, gcs.port, "--realtime")
    completed = False
    try:
        _wait_heartbeat(gcs, [sim, runtime])
        start = _start_mission(gcs, waypoints)
        window0 = start + 1.0  # skip the switch from idle pacing to driving
        window1 = window0 + seconds
        cpu0 = None
        while time.perf_counter() < window1 and not completed:
            if cpu0 is None and time.perf_counter() >= window0:
                cpu0 = (_cpu_s(runtime.pid), time.perf_counter())
            completed = any(_is_done(m, len(waypoints) - 1) for m in gcs.pump())
        window1 = min(window1, time.perf_counter())
        if cpu0 is None:
            raise RuntimeError("the mission ended before the real-time window began")
        cpu_share = (_cpu_s(runtime.pid) - cpu0[0]) / (time.perf_counter() - cpu0[1])
    finally:
        parent.send("stop")
        records = parent.recv()
        relay.join(5)
        stop(runtime)
        stop(sim)
        gcs.close()
    frames: list[tuple[float, bool]] = []
    last_count = None
    for ts_ns, data in records:
        packet = ServoPacket.decode(data)
        if packet.frame_count == last_count:
            continue  # a resend, not a new control period
        last_count = packet.frame_count
        driving = (packet.left_command, packet.right_command) != (0.0, 0.0)
        frames.append((ts_ns / 1e9, driving))
    stamps = np.array([t for t, driving in frames if window0 <= t <= window1 and driving])
    if len(stamps) < 3:
        raise RuntimeError(f"only {len(stamps)} driving frames seen in the real-time window")
    jitter_ms = np.abs(np.diff(stamps) - period_s) * 1e3
    return {
        "window_s": window1 - window0,
        "periods": len(jitter_ms),
        "mean_period_ms": float(np.diff(stamps).mean() * 1e3),
        "p50_ms": float(np.percentile(jitter_ms, 50)),
        "p99_ms": float(np.percentile(jitter_ms, 99)),
        "max_ms": float(jitter_ms.max()),
        "mission_completed_early": completed,
        "runtime_cpu_share": cpu_share,
    }


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds a process has used (/proc/PID/stat, fields 14 and 15)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


# -- report --------------------------------------------------------------------------------------


def _median_run(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The run of median real-time factor (a whole run, so its other figures go with it)."""
    return sorted(runs, key=lambda r: r["rtf"])[len(runs) // 2]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL, help="exported ONNX policy")
    parser.add_argument("--map", default="1", help="terrain map")
    parser.add_argument("--seconds", type=float, default=20.0, help="real-time window (s)")
    parser.add_argument(
        "--busy-poll-ms", type=float, default=5.0, help="ppmc-sim's --busy-poll-ms (0: block)"
    )
    parser.add_argument(
        "--repeats", type=int, default=3, help="stack and in-process runs, in turn (medians)"
    )
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args(argv)
    if not args.model.is_file():
        parser.error(f"model {args.model} does not exist")
    if args.repeats < 1:
        parser.error("--repeats must be at least 1")
    waypoints = WAYPOINTS

    print(f"model {args.model}, map {args.map}, mission {waypoints}", flush=True)
    stacks, envs = [], []
    for i in range(args.repeats):
        print(f"1/4 stack, lockstep ({i + 1}/{args.repeats}) ...", flush=True)
        stacks.append(stack_lockstep(args.model, args.map, waypoints, args.busy_poll_ms))
        print(f"2/4 in-process env ({i + 1}/{args.repeats}) ...", flush=True)
        envs.append(in_process(args.model, args.map, waypoints, stacks[-1]["idle_frames"]))
    stack, env = _median_run(stacks), _median_run(envs)
    print("3/4 policy latency ...", flush=True)
    latency = policy_latency(args.model)
    print(f"4/4 real time, {args.seconds:g} s ...", flush=True)
    jitter = realtime_jitter(args.model, args.map, waypoints, args.seconds)
    ratio = stack["rtf"] / env["rtf"]

    rows = [
        ("stack lockstep real-time factor", f"{stack['rtf']:.1f}x", f">= {TARGET_STACK_RTF:g}x",
         stack["rtf"] >= TARGET_STACK_RTF),
        ("in-process env real-time factor", f"{env['rtf']:.1f}x", "-", None),
        ("stack / in-process", f"{ratio:.0%}", f">= {TARGET_STACK_RATIO:.0%}",
         ratio >= TARGET_STACK_RATIO),
        ("policy latency p50", f"{latency['p50_us']:.1f} us", "-", None),
        ("policy latency p99", f"{latency['p99_us']:.1f} us", f"<= {TARGET_P99_US:g} us",
         latency["p99_us"] <= TARGET_P99_US),
        ("onboard step p50 (lockstep)", f"{stack['step_p50_us']:.0f} us", "-", None),
        ("onboard step p99 (lockstep)", f"{stack['step_p99_us']:.0f} us",
         f"<= {TARGET_STEP_P99_US:g} us", stack["step_p99_us"] <= TARGET_STEP_P99_US),
        ("runtime CPU at 10 Hz real time", f"{jitter['runtime_cpu_share']:.1%}",
         f"<= {TARGET_CPU_SHARE:.0%}", jitter["runtime_cpu_share"] <= TARGET_CPU_SHARE),
        ("real-time period jitter p50", f"{jitter['p50_ms']:.3f} ms", "-", None),
        ("real-time period jitter p99", f"{jitter['p99_ms']:.3f} ms",
         f"<= {TARGET_JITTER_P99_MS:g} ms", jitter["p99_ms"] <= TARGET_JITTER_P99_MS),
    ]  # fmt: skip
    print()
    print(
        f"stack: {stack['sim_s']:.1f} s simulated in {stack['wall_s']:.2f} s wall "
        f"({stack['frames']} frames); env: {env['steps']} steps in {env['wall_s']:.2f} s "
        f"({env['steps_per_s']:.0f} steps/s, success {env['success']}); end points "
        f"{math.dist(stack['end_xy_m'], env['end_xy_m']):.3g} m apart"
    )
    print(
        "real-time factors of the runs: stack "
        + ", ".join(f"{r['rtf']:.1f}" for r in stacks)
        + "; in-process "
        + ", ".join(f"{r['rtf']:.1f}" for r in envs)
    )
    print(
        f"policy: max {latency['max_us']:.0f} us; real time: {jitter['periods']} periods over "
        f"{jitter['window_s']:.1f} s, mean period {jitter['mean_period_ms']:.2f} ms, "
        f"max jitter {jitter['max_ms']:.2f} ms"
    )
    print()
    width = max(len(r[0]) for r in rows)
    print(f"{'figure':<{width}}  {'value':>12}  {'target':>10}  pass")
    for name, value, target, ok in rows:
        verdict = "-" if ok is None else ("yes" if ok else "NO")
        print(f"{name:<{width}}  {value:>12}  {target:>10}  {verdict}")
    if args.json is not None:
        figures = {
            "model": str(args.model),
            "map": args.map,
            "waypoints": waypoints,
            "stack": stack,
            "in_process": env,
            "stack_rtf_runs": [r["rtf"] for r in stacks],
            "in_process_rtf_runs": [r["rtf"] for r in envs],
            "stack_over_in_process": ratio,
            "policy_latency": latency,
            "realtime_jitter": jitter,
            "pass": {name: ok for name, _, _, ok in rows if ok is not None},
        }
        args.json.write_text(json.dumps(figures, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
