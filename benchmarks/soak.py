"""Soak: many missions back to back through the whole stack, or a long idle real-time link.

    python benchmarks/soak.py [--missions 100] [--seed 1] [--model models/clover_ppmc.onnx]
    python benchmarks/soak.py --idle-seconds 3600 [--window-seconds 60]

**Missions** (the default). One ``ppmc-runtime`` (lockstep) runs throughout, with a plain
pymavlink ground station (system 255) attached. Each mission gets a fresh ``ppmc-sim`` on map
``random:SEED+i``, bound to the same UDP port, because the simulator takes its map at start:
the runtime is never restarted, so 100 missions are also 100 simulator restarts, each of which
the runtime sees as a vehicle-link loss (HOLD, "Failsafe: vehicle link lost") and then a new
vehicle whose clock starts again at 0. ``--missions-per-map K`` flies K missions on one map
before the next restart instead (the rover then starts each mission where the last ended). Each
mission: one NAV_WAYPOINT 2-4 m from the rover in a random direction (kept 15 m inside the map),
upload, ARM, AUTO, wait for MISSION_ITEM_REACHED / MISSION_CURRENT COMPLETE, DISARM.

Outcomes, counted apart:

* **stack failure**: the upload refused or unanswered, a command unanswered or refused, no
  vehicle HEARTBEAT for ``--link-timeout`` s (lost link), the runtime or a simulator exiting.
* **policy failure**: the stack worked but the policy did not complete the mission: a failsafe
  it drove into (stuck, fence, tilt: a "Failsafe: ..." STATUSTEXT after AUTO) or no completion
  within ``--mission-timeout`` s of vehicle time. The vehicle is then set to HOLD and disarmed,
  which must succeed like any other command.

Figures: missions completed / policy failures / stack failures (target: 0 stack failures), the
runtime's VmRSS (``/proc/PID/status``) after start, after the first mission and at the end,
and its growth from the first mission to the end (target < 10 MB; the first mission is left out
because it warms caches and imports once) with the least-squares slope per mission.

**Idle** (``--idle-seconds S``). ``ppmc-sim --realtime`` and ``ppmc-runtime --realtime``,
disarmed, with the ground station attached (1 Hz heartbeat) for S seconds. Per window of
``--window-seconds``: the vehicle's HEARTBEAT rate (nominal 1/s) and telemetry rates by message
(SYS_STATUS 1, GLOBAL_POSITION_INT 4, LOCAL_POSITION_NED 4, ATTITUDE 4, NAV_CONTROLLER_OUTPUT 2,
MISSION_CURRENT 1, VFR_HUD 1 per second), then the worst gap between heartbeats (target
<= 1.5 s) and per stream (target <= 2x its interval + 0.5 s), and the runtime's RSS growth
(target < 10 MB).

Prints the figures with targets and pass/fail; ``--json`` also writes them. Exit status 0 when
it ran (whatever passed), 2 on bad arguments, 1 when the stack did not start.
"""

from __future__ import annotations

import argparse
import json
import math
import random
import subprocess
import sys
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from protocols.mavlink import RoverMode, mavlink2  # noqa: E402
from sim_vehicle.stack import (  # noqa: E402
    Figure,
    Gcs,
    free_udp_port,
    print_figures,
    rss_mb,
    start_runtime,
    start_sim,
    stop,
)

DEFAULT_MODEL = Path("models/clover_ppmc.onnx")
TARGET_RSS_GROWTH_MB = 10.0
TARGET_HEARTBEAT_GAP_S = 1.5
STREAM_INTERVALS_S = {
    "SYS_STATUS": 1.0,
    "GLOBAL_POSITION_INT": 0.25,
    "LOCAL_POSITION_NED": 0.25,
    "ATTITUDE": 0.25,
    "NAV_CONTROLLER_OUTPUT": 0.5,
    "MISSION_CURRENT": 1.0,
    "VFR_HUD": 1.0,
}
"""The runtime's default telemetry (runtime/vehicle.py DEFAULT_STREAM_INTERVALS_S)."""
MAP_HALF_INSIDE_M = 15.0


class Drained:
    """Reads a child's stdout and stderr in threads (a full pipe would block the child during a
    long soak) and keeps the last lines of each."""

    def __init__(self, proc: subprocess.Popen[str], keep: int = 200) -> None:
        self.proc = proc
        self.tails: dict[str, deque[str]] = {
            "stdout": deque(maxlen=keep),
            "stderr": deque(maxlen=keep),
        }
        self._threads = [
            threading.Thread(target=self._read, args=(stream, self.tails[name]), daemon=True)
            for name, stream in (("stdout", proc.stdout), ("stderr", proc.stderr))
        ]
        for thread in self._threads:
            thread.start()

    @staticmethod
    def _read(stream: Any, tail: deque[str]) -> None:
        for line in stream:
            tail.append(line.rstrip("\n"))

    def stop(self, timeout_s: float = 10.0) -> int:
        """SIGTERM, wait (SIGKILL after ``timeout_s``); returns the exit code."""
        if self.proc.poll() is None:
            self.proc.terminate()
        try:
            self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        for thread in self._threads:
            thread.join(2)
        return int(self.proc.returncode)


class Station(Gcs):
    """``sim_vehicle.stack.Gcs`` that beats at 1 Hz, records vehicle HEARTBEAT times, and keeps
    only recent messages (its ``seen`` would otherwise grow for the whole soak)."""

    def __init__(self) -> None:
        super().__init__()
        self.heartbeats: list[float] = []
        self.counts: dict[str, int] = {}
        self.stamps: dict[str, list[float]] = {}
        self.record_stamps = False
        self.texts: deque[str] = deque(maxlen=50)
        self._beat = 0.0

    def pump(self, timeout_s: float = 0.05) -> list[Any]:
        now = time.monotonic()
        if now - self._beat >= 1.0:
            self._beat = now
            self.mav.heartbeat_send(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        got = super().pump(timeout_s)
        self.seen.clear()
        t = time.monotonic()
        for msg in got:
            if msg.get_srcSystem() != 1:
                continue
            kind = msg.get_type()
            self.counts[kind] = self.counts.get(kind, 0) + 1
            if kind == "HEARTBEAT":
                self.heartbeats.append(t)
            elif kind == "STATUSTEXT":
                text = (
                    msg.text.decode("ascii", "replace") if isinstance(msg.text, bytes) else msg.text
                )
                self.texts.append(text.rstrip("\0"))
            if self.record_stamps and kind in STREAM_INTERVALS_S:
                self.stamps.setdefault(kind, []).append(t)
        return got

    def silent_for(self) -> float:
        return time.monotonic() - self.heartbeats[-1] if self.heartbeats else math.inf


class StackFailure(Exception):
    pass


def _position_enu(station: Station, timeout_s: float = 10.0) -> tuple[float, float]:
    msg = station.wait("LOCAL_POSITION_NED", timeout_s=timeout_s)
    return float(msg.y), float(msg.x)  # NED north, east -> ENU east, north


def _checked_command(station: Station, what: str, command: int, *params: float) -> None:
    try:
        result = station.command(command, *params)
    except AssertionError as error:
        raise StackFailure(f"{what}: {error}") from None
    if result != mavlink2.MAV_RESULT_ACCEPTED:
        raise StackFailure(f"{what} refused (MAV_RESULT {result})")


def fly_one(
    station: Station, rng: random.Random, timeout_s: float, link_timeout_s: float
) -> tuple[str, str]:
    """One mission; returns (outcome, detail) with outcome "ok" or "policy"; raises
    StackFailure for a stack failure."""
    x, y = _position_enu(station)
    distance, bearing = rng.uniform(2.0, 4.0), rng.uniform(-math.pi, math.pi)
    goal = (x + distance * math.cos(bearing), y + distance * math.sin(bearing))
    goal = tuple(max(-MAP_HALF_INSIDE_M, min(MAP_HALF_INSIDE_M, v)) for v in goal)  # type: ignore[assignment]
    try:
        ack = station.upload([goal])
    except AssertionError as error:
        raise StackFailure(f"upload: {error}") from None
    if ack != mavlink2.MAV_MISSION_ACCEPTED:
        raise StackFailure(f"upload refused (MAV_MISSION_RESULT {ack})")
    _checked_command(station, "arm", mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    _checked_command(station, "AUTO", mavlink2.MAV_CMD_DO_SET_MODE, 1, RoverMode.AUTO)
    start_boot_ms: int | None = None
    outcome, detail = "policy", "timeout"
    wall_deadline = time.monotonic() + max(60.0, timeout_s)
    done = False
    while not done:
        if station.silent_for() > link_timeout_s:
            raise StackFailure(f"no HEARTBEAT for {link_timeout_s:g} s (link lost)")
        if time.monotonic() > wall_deadline:
            detail = "timeout (wall clock)"
            break
        for msg in station.pump():
            kind = msg.get_type()
            if kind == "ATTITUDE":
                start_boot_ms = msg.time_boot_ms if start_boot_ms is None else start_boot_ms
                if (msg.time_boot_ms - start_boot_ms) / 1000 > timeout_s:
                    done = True
            elif (kind == "MISSION_ITEM_REACHED" and msg.seq == 0) or (
                kind == "MISSION_CURRENT" and msg.mission_state == mavlink2.MISSION_STATE_COMPLETE
            ):
                outcome, detail, done = "ok", "", True
            elif kind == "STATUSTEXT":
                text = (
                    msg.text.decode("ascii", "replace") if isinstance(msg.text, bytes) else msg.text
                )
                if text.startswith("Failsafe:") and "vehicle link" not in text:
                    outcome, detail, done = "policy", text.rstrip("\0"), True
            if done:
                break
    if outcome != "ok":
        _checked_command(station, "HOLD", mavlink2.MAV_CMD_DO_SET_MODE, 1, RoverMode.HOLD)
    _checked_command(station, "disarm", mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    return outcome, detail


def _wait_new_vehicle(station: Station, runtime: Drained, timeout_s: float = 30.0) -> None:
    """After a simulator (re)start: wait until the runtime has states from it again."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if runtime.proc.poll() is not None:
            raise StackFailure(f"runtime exited with {runtime.proc.returncode}")
        for msg in station.pump():
            if msg.get_type() == "STATUSTEXT":
                text = (
                    msg.text.decode("ascii", "replace") if isinstance(msg.text, bytes) else msg.text
                )
                if "Failsafe cleared: vehicle link" in text:
                    return
    raise StackFailure("the runtime did not see the new simulator")


def soak_missions(args: argparse.Namespace) -> dict[str, Any]:
    rng = random.Random(args.seed)
    sim_port = free_udp_port()
    station = Station()
    runtime = Drained(start_runtime(args.model, sim_port, station.port))
    sim: subprocess.Popen[str] | None = None
    rss: list[float | None] = []
    outcomes: list[dict[str, Any]] = []
    start = time.monotonic()
    rss_start: float | None = None
    try:
        for i in range(args.missions):
            t0 = time.monotonic()
            record: dict[str, Any] = {
                "mission": i + 1,
                "map": f"random:{args.seed + i // args.missions_per_map}",
            }
            try:
                if i % args.missions_per_map == 0:
                    if sim is not None:
                        stop(sim)
                    sim, _ = start_sim("--port", str(sim_port), "--map", record["map"])
                    if i == 0:
                        station.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 1, timeout_s=60)
                        rss_start = rss_mb(runtime.proc.pid)
                        station.wait("LOCAL_POSITION_NED", timeout_s=30)
                    else:
                        _wait_new_vehicle(station, runtime)
                if sim is not None and sim.poll() is not None:
                    raise StackFailure(f"simulator exited with {sim.returncode}")
                outcome, detail = fly_one(station, rng, args.mission_timeout, args.link_timeout)
            except (StackFailure, RuntimeError) as error:
                outcome, detail = "stack", str(error)
            record.update(outcome=outcome, detail=detail, wall_s=time.monotonic() - t0)
            rss.append(rss_mb(runtime.proc.pid))
            record["rss_mb"] = rss[-1]
            outcomes.append(record)
            mark = {"ok": ".", "policy": "p", "stack": "S"}[outcome]
            print(mark, end="" if (i + 1) % 50 else "\n", flush=True)
            if outcome == "stack" and runtime.proc.poll() is not None:
                print(f"\nruntime exited ({runtime.proc.returncode}): stopping", flush=True)
                break
    finally:
        if sim is not None:
            stop(sim)
        alive = runtime.proc.poll() is None
        code = runtime.stop()
        station.close()
    print()
    return {
        "missions": len(outcomes),
        "completed": sum(1 for o in outcomes if o["outcome"] == "ok"),
        "policy_failures": [o for o in outcomes if o["outcome"] == "policy"],
        "stack_failures": [o for o in outcomes if o["outcome"] == "stack"],
        "wall_s": time.monotonic() - start,
        "rss_start_mb": rss_start,
        "rss_mb": rss,
        "runtime_alive_at_end": alive,
        "runtime_exit": code,
        "runtime_stderr_tail": list(runtime.tails["stderr"])[-5:],
        "mission_wall_s": [o["wall_s"] for o in outcomes],
    }


def report_missions(f: dict[str, Any]) -> list[Figure]:
    rss = [r for r in f["rss_mb"] if r is not None]
    growth = rss[-1] - rss[0] if len(rss) >= 2 else None
    slope_kb = float(np.polyfit(np.arange(len(rss)), rss, 1)[0] * 1024) if len(rss) >= 3 else None
    walls = f["mission_wall_s"]
    rows: list[Figure] = [
        ("missions flown", f"{f['missions']} in {f['wall_s']:.0f} s", "-", None),
        ("mission wall time p50 / max",
         f"{np.median(walls):.1f} / {max(walls):.1f} s" if walls else "n/a", "-", None),
        ("completed", str(f["completed"]), "-", None),
        ("policy failures", str(len(f["policy_failures"])), "counted apart", None),
        ("stack failures", str(len(f["stack_failures"])), "0", not f["stack_failures"]),
        ("runtime RSS after start", f"{f['rss_start_mb']:.1f} MB" if f["rss_start_mb"] else "n/a",
         "-", None),
        ("runtime RSS mission 1 -> end",
         f"{rss[0]:.1f} -> {rss[-1]:.1f} MB" if rss else "n/a", "-", None),
        ("runtime RSS growth", "n/a" if growth is None else f"{growth:+.2f} MB",
         f"< {TARGET_RSS_GROWTH_MB:g} MB", growth is not None and growth < TARGET_RSS_GROWTH_MB),
        ("RSS slope", "n/a" if slope_kb is None else f"{slope_kb:+.1f} KB/mission", "-", None),
        ("runtime alive at the end", str(f["runtime_alive_at_end"]), "True",
         f["runtime_alive_at_end"]),
    ]  # fmt: skip
    return rows


def soak_idle(args: argparse.Namespace) -> dict[str, Any]:
    station = Station()
    sim, sim_port = start_sim("--map", "1", "--realtime")
    runtime = Drained(start_runtime(args.model, sim_port, station.port, "--realtime"))
    windows: list[dict[str, Any]] = []
    try:
        station.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 1, timeout_s=60)
        station.wait("LOCAL_POSITION_NED", timeout_s=30)
        station.heartbeats.clear()
        station.record_stamps = True
        t0 = time.monotonic()
        rss_start = rss_mb(runtime.proc.pid)
        end = t0 + args.idle_seconds
        w0 = t0
        while w0 < end - 1e-6:
            w1 = min(end, w0 + args.window_seconds)
            while time.monotonic() < w1:
                station.pump()
                if runtime.proc.poll() is not None or sim.poll() is not None:
                    raise RuntimeError("a process exited during the idle soak")
            beats = sum(1 for t in station.heartbeats if w0 <= t < w1)
            row = {"t_s": w1 - t0, "seconds": w1 - w0, "heartbeat_per_s": beats / (w1 - w0),
                   "rss_mb": rss_mb(runtime.proc.pid)}  # fmt: skip
            for kind in STREAM_INTERVALS_S:
                row[kind] = sum(1 for t in station.stamps.get(kind, []) if w0 <= t < w1) / (w1 - w0)
            windows.append(row)
            print(
                f"{row['t_s']:7.0f} s  heartbeat {row['heartbeat_per_s']:.2f}/s  "
                + "  ".join(f"{k} {row[k]:.2f}" for k in STREAM_INTERVALS_S)
                + f"  RSS {row['rss_mb']:.1f} MB",
                flush=True,
            )
            w0 = w1
        t1 = time.monotonic()
        rss_end = rss_mb(runtime.proc.pid)
    finally:
        code = runtime.stop()
        stop(sim)
        station.close()

    def worst_gap(stamps: list[float]) -> float:
        return float(np.diff([t0, *[t for t in stamps if t0 <= t <= t1], t1]).max())

    return {
        "seconds": t1 - t0,
        "windows": windows,
        "heartbeat_gap_max_s": worst_gap(station.heartbeats),
        "stream_gap_max_s": {k: worst_gap(station.stamps.get(k, [])) for k in STREAM_INTERVALS_S},
        "rss_start_mb": rss_start,
        "rss_end_mb": rss_end,
        "runtime_exit": code,
    }


def report_idle(f: dict[str, Any]) -> list[Figure]:
    growth = (
        None
        if None in (f["rss_start_mb"], f["rss_end_mb"])
        else f["rss_end_mb"] - f["rss_start_mb"]
    )
    rates = [w["heartbeat_per_s"] for w in f["windows"]]
    rows: list[Figure] = [
        ("idle seconds", f"{f['seconds']:.0f}", "-", None),
        ("heartbeat rate min / max of windows", f"{min(rates):.2f} / {max(rates):.2f} /s",
         "1 /s", None),
        ("heartbeat gap max", f"{f['heartbeat_gap_max_s']:.2f} s",
         f"<= {TARGET_HEARTBEAT_GAP_S:g} s", f["heartbeat_gap_max_s"] <= TARGET_HEARTBEAT_GAP_S),
    ]  # fmt: skip
    for kind, interval in STREAM_INTERVALS_S.items():
        gap = f["stream_gap_max_s"][kind]
        limit = 2 * interval + 0.5
        rows.append((f"{kind} gap max", f"{gap:.2f} s", f"<= {limit:g} s", gap <= limit))
    rows.append(
        (
            "runtime RSS start -> end",
            f"{f['rss_start_mb']:.1f} -> {f['rss_end_mb']:.1f} MB",
            "-",
            None,
        )
    )
    rows.append(
        ("runtime RSS growth", "n/a" if growth is None else f"{growth:+.2f} MB",
         f"< {TARGET_RSS_GROWTH_MB:g} MB", growth is not None and growth < TARGET_RSS_GROWTH_MB)
    )  # fmt: skip
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        epilog="What counts as a stack or a policy failure, and how each figure is measured: "
        "the module docstring (benchmarks/soak.py) and docs/reliability.md, 'Load and soak'.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL, help="exported ONNX policy")
    parser.add_argument("--missions", type=int, default=100, help="missions to fly, in lockstep")
    parser.add_argument(
        "--missions-per-map",
        type=int,
        default=1,
        help="missions per simulator (map random:SEED+k); 1: a fresh simulator and map each",
    )
    parser.add_argument("--seed", type=int, default=1, help="first map seed and waypoint seed")
    parser.add_argument(
        "--mission-timeout",
        type=float,
        default=120.0,
        help="vehicle seconds before a policy timeout",
    )
    parser.add_argument(
        "--link-timeout",
        type=float,
        default=5.0,
        help="HEARTBEAT silence that counts as a lost link (s)",
    )
    parser.add_argument(
        "--idle-seconds",
        type=float,
        default=None,
        help="instead of missions: --realtime idle with a GCS attached for this long (the "
        "issue's figure is 3600; 60 is a quick check)",
    )
    parser.add_argument(
        "--window-seconds", type=float, default=60.0, help="idle mode: rates are printed per window"
    )
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args(argv)
    if not args.model.is_file():
        parser.error(f"model {args.model} does not exist")
    if args.missions < 1 or args.missions_per_map < 1:
        parser.error("--missions and --missions-per-map must be at least 1")
    for name in ("mission_timeout", "link_timeout", "window_seconds"):
        if not getattr(args, name) > 0:
            parser.error(f"--{name.replace('_', '-')} must be > 0")
    if args.idle_seconds is not None and not args.idle_seconds >= 5:
        parser.error("--idle-seconds must be at least 5")

    try:
        if args.idle_seconds is not None:
            print(f"idle, real time, {args.idle_seconds:g} s, "
                  f"windows of {args.window_seconds:g} s ...", flush=True)  # fmt: skip
            figures = soak_idle(args)
            rows = report_idle(figures)
        else:
            print(f"{args.missions} missions, lockstep, maps random:{args.seed}.., "
                  f"{args.missions_per_map} per map "
                  "('.' ok, 'p' policy failure, 'S' stack failure)",
                  flush=True)  # fmt: skip
            figures = soak_missions(args)
            rows = report_missions(figures)
            for o in [*figures["policy_failures"], *figures["stack_failures"]][:20]:
                print(f"mission {o['mission']} ({o['map']}): {o['outcome']}: {o['detail']}")
            print("runtime stderr tail: " + " | ".join(figures["runtime_stderr_tail"][-3:]))
    except RuntimeError as error:
        print(f"soak.py: {error}", file=sys.stderr)
        return 1
    print()
    print_figures(rows)
    if args.json is not None:
        args.json.write_text(json.dumps(figures, indent=2, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
