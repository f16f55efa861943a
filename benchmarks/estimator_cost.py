"""The onboard state estimator's CPU cost per reading and per control period.

    python benchmarks/estimator_cost.py [--seconds 120] [--repeats 3] [--cases rtk heading lunar]
                                        [--fix-latency 0.1] [--warmup 5] [--no-gc]
                                        [--compare /tmp/estimator_before.py]

A rover drives alternating arcs (2 m radius, 0.2 m/s) for ``--seconds``; its drivers deliver,
from seeded numpy noise, one :class:`~protocols.sensors.SensorReading` every 10 ms with an IMU
sample and the four wheel speeds, and every 100 ms a 1.5 cm position fix valid
``--fix-latency`` s before it arrives (each fix makes the filter replay ~10 history steps).
Cases: ``rtk`` (fixes only, unknown start: the heading comes from the course over ground),
``heading`` (plus a 10 Hz heading 0.05 s late), ``lunar`` (a surveyed start, a sun-sensor heading
at 1 Hz, and fixes only in the first 10 s of every minute: long stretches of dead reckoning).

Printed per case (and per module with ``--compare``): the wall time of one ``update()`` (median,
p99, max, in microseconds) and of one 0.1 s control period (its ten updates plus one
``estimate(now)`` at the tick: median, p99, max), after ``--warmup`` s of the run; each figure
is the median over ``--repeats`` runs, the modules interleaved run by run so they share the
machine's load. Targets: update median <= 25 us, control period p99 <= 0.5 ms.

``--compare PATH`` times a second estimator module (e.g. a copy of the old
``protocols/estimator.py``) in the same run and reports the largest difference between the two
modules' states over the whole stream (0 is identical to the bit). The readings are built on the
fly outside the timed calls, so the heap the garbage collector walks is the estimator's own;
``--no-gc`` switches the collector off during the timed runs.
"""

from __future__ import annotations

import argparse
import gc
import importlib.util
import math
import statistics
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from protocols.sensors import (
    EncoderReading,
    HeadingFix,
    ImuReading,
    PositionFix,
    SensorReading,
)

DT_S = 0.01  # IMU and encoders at 100 Hz
PERIOD_READINGS = 10  # readings per 0.1 s control period
G = 9.81
RADIUS_M = 0.1
TRACK_M = 0.42
SPEED_M_S = 0.2
ARC_RATE_RAD_S = 0.1  # 2 m radius at 0.2 m/s
ARC_S = 15.0  # left arc, right arc, ... each this long
GYRO_BIAS = (0.003, -0.002, 0.004)
GYRO_NOISE = 0.005  # rad/s per sample
ACCEL_NOISE = 0.02  # m/s^2 per sample
WHEEL_NOISE = 0.05  # rad/s per sample
FIX_STD_M = 0.015
HEADING_STD_RAD = math.radians(0.5)
CASES = ("rtk", "heading", "lunar")


@dataclass
class Stream:
    """One run's sensor data as plain lists (built into readings on the fly)."""

    case: str
    yaw0: float
    t: list[float]
    gyro: list[tuple[float, float, float]]
    accel: list[tuple[float, float, float]]
    wheels: list[tuple[float, float, float, float]]
    fix: list[tuple[float, tuple[float, float, float]] | None]  # (valid time, position)
    heading: list[tuple[float, float] | None]  # (valid time, yaw)


def make_stream(case: str, seconds: float, fix_latency_s: float, seed: int = 0) -> Stream:
    """Integrate the arcs at 100 Hz and draw the sensors' noise from a seeded generator."""
    rng = np.random.default_rng(seed)
    n = round(seconds / DT_S) + 1
    yaw0 = 0.7
    xs, ys, yaws, vs, ws = [], [], [], [], []
    x = y = 0.0
    yaw = yaw0
    for k in range(n):
        t = k * DT_S
        v = SPEED_M_S * min(1.0, t / 0.5)
        w = ARC_RATE_RAD_S if int(t // ARC_S) % 2 == 0 else -ARC_RATE_RAD_S
        xs.append(x)
        ys.append(y)
        yaws.append(yaw)
        vs.append(v)
        ws.append(w)
        mid = yaw + 0.5 * w * DT_S
        x += v * DT_S * math.cos(mid)
        y += v * DT_S * math.sin(mid)
        yaw += w * DT_S
    gyro_noise = rng.normal(0.0, GYRO_NOISE, (n, 3)).tolist()
    accel_noise = rng.normal(0.0, ACCEL_NOISE, (n, 3)).tolist()
    wheel_noise = rng.normal(0.0, WHEEL_NOISE, (n, 4)).tolist()
    fix_noise = rng.normal(0.0, FIX_STD_M, (n, 3)).tolist()
    heading_noise = rng.normal(0.0, HEADING_STD_RAD, n).tolist()
    half = 0.5 * TRACK_M
    fix_delay = round(fix_latency_s / DT_S)
    heading_delay = 5
    s = Stream(case, yaw0, [], [], [], [], [], [])
    for k in range(n):
        v, w = vs[k], ws[k]
        dv = (vs[min(k + 1, n - 1)] - vs[max(k - 1, 0)]) / (2 * DT_S)
        gn, an, wn = gyro_noise[k], accel_noise[k], wheel_noise[k]
        s.t.append(k * DT_S)
        s.gyro.append((GYRO_BIAS[0] + gn[0], GYRO_BIAS[1] + gn[1], w + GYRO_BIAS[2] + gn[2]))
        s.accel.append((dv + an[0], w * v + an[1], G + an[2]))
        left, right = (v - w * half) / RADIUS_M, (v + w * half) / RADIUS_M
        s.wheels.append((left + wn[0], left + wn[1], right + wn[2], right + wn[3]))
        kf = k - fix_delay
        fix = None
        if kf >= 0 and kf % 10 == 0 and (case != "lunar" or (kf * DT_S) % 60.0 < 10.0):
            fn = fix_noise[k]
            fix = (kf * DT_S, (xs[kf] + fn[0], ys[kf] + fn[1], fn[2]))
        s.fix.append(fix)
        kh = k - heading_delay
        heading = None
        every = {"heading": 10, "lunar": 100}.get(case)
        if every is not None and kh >= 0 and kh % every == 0:
            yaw = (yaws[kh] + heading_noise[k] + math.pi) % (2 * math.pi) - math.pi
            heading = (kh * DT_S, yaw)
        s.heading.append(heading)
    return s


def readings(stream: Stream) -> Iterator[SensorReading]:
    """The stream's readings, one per 10 ms tick, each built when it is asked for."""
    for k, t in enumerate(stream.t):
        fix, heading = stream.fix[k], stream.heading[k]
        yield SensorReading(
            time_s=t,
            imu=ImuReading(t, stream.gyro[k], stream.accel[k]),
            encoders=EncoderReading(t, stream.wheels[k]),
            fix=PositionFix(fix[0], fix[1], FIX_STD_M) if fix is not None else None,
            heading=HeadingFix(heading[0], heading[1], HEADING_STD_RAD) if heading else None,
            wheel_torques_nm=(1.0, 1.0, 1.0, 1.0),
        )


def new_estimator(module: ModuleType, stream: Stream) -> Any:
    est = module.Estimator()
    if stream.case == "lunar":
        est.reset(module.Pose(0.0, (0.0, 0.0, 0.0), yaw_rad=stream.yaw0))
    return est


def tick_time(t: float) -> float:
    """The control tick after the reading at ``t`` (before the next reading arrives)."""
    return t + 0.5 * DT_S


def time_run(module: ModuleType, stream: Stream, warmup_s: float) -> tuple[list[int], list[int]]:
    """Nanoseconds of each update and of each control period (after the warm-up)."""
    est = new_estimator(module, stream)
    clock = time.perf_counter_ns
    updates: list[int] = []
    periods: list[int] = []
    period = 0
    for k, reading in enumerate(readings(stream)):
        now = reading.time_s
        t0 = clock()
        est.update(reading, now)
        cost = clock() - t0
        period += cost
        if now >= warmup_s:
            updates.append(cost)
        if (k + 1) % PERIOD_READINGS == 0:
            tick = tick_time(now)
            t0 = clock()
            est.estimate(tick)
            period += clock() - t0
            if now >= warmup_s:
                periods.append(period)
            period = 0
    return updates, periods


def states(module: ModuleType, stream: Stream) -> list[tuple[float, ...]]:
    """Every returned state (updates and ticks) as a flat tuple, for the comparison."""
    est = new_estimator(module, stream)
    out = []
    for k, reading in enumerate(readings(stream)):
        results = [est.update(reading, reading.time_s)]
        if (k + 1) % PERIOD_READINGS == 0:
            results.append(est.estimate(tick_time(reading.time_s)))
        for s in results:
            out.append(
                (
                    *s.position_m,
                    *s.velocity_world_m_s,
                    *s.angular_velocity_body_rad_s,
                    s.roll_rad,
                    s.pitch_rad,
                    s.yaw_rad,
                )
            )
    h = est.health
    out.append((h.position_std_m, h.heading_std_rad, h.speed_std_m_s, h.gyro_bias_rad_s))
    return out


def max_difference(a: list[tuple[float, ...]], b: list[tuple[float, ...]]) -> float:
    """The largest absolute difference between matching numbers (yaw differences wrapped)."""
    worst = 0.0
    for ra, rb in zip(a, b, strict=True):
        for j, (va, vb) in enumerate(zip(ra, rb, strict=True)):
            d = va - vb
            if j == 11 and len(ra) > 4:
                d = (d + math.pi) % (2 * math.pi) - math.pi
            worst = max(worst, abs(d))
    return worst


def percentile(values: list[int], q: float) -> float:
    ordered = sorted(values)
    return float(ordered[min(len(ordered) - 1, math.ceil(q * len(ordered)) - 1)])


def load_module(path: str, name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise SystemExit(f"cannot load {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses look their module up by name
    spec.loader.exec_module(module)
    return module


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=120.0, help="simulated drive")
    parser.add_argument("--repeats", type=int, default=3, help="runs per case and module")
    parser.add_argument("--cases", nargs="+", choices=CASES, default=list(CASES))
    parser.add_argument("--fix-latency", type=float, default=0.1, help="fix age on arrival, s")
    parser.add_argument("--warmup", type=float, default=5.0, help="simulated s left out")
    parser.add_argument("--no-gc", action="store_true", help="garbage collector off in runs")
    parser.add_argument("--compare", metavar="PATH", help="another estimator module to time")
    args = parser.parse_args(argv)

    from protocols import estimator

    modules = {"current": estimator}
    if args.compare:
        modules = {"compare": load_module(args.compare, "_estimator_compare"), **modules}

    print(
        f"{args.seconds:g} s of arcs at {SPEED_M_S} m/s, readings every {1000 * DT_S:g} ms, "
        f"fixes every 100 ms {args.fix_latency:g} s late; {args.repeats} repeats, medians; "
        f"gc {'off' if args.no_gc else 'on'}"
    )
    header = (
        f"{'case':8} {'module':8} {'upd med':>8} {'p99':>7} {'max':>7} "
        f"{'period med':>10} {'p99':>7} {'max':>7}"
    )
    print(f"{'':17} {'update() us':^24} {'control period us':^26}")
    print(header)
    for case in args.cases:
        stream = make_stream(case, args.seconds, args.fix_latency)
        figures: dict[str, list[tuple[float, ...]]] = {name: [] for name in modules}
        for _ in range(args.repeats):
            for name, module in modules.items():
                if args.no_gc:
                    gc.collect()
                    gc.disable()
                try:
                    updates, periods = time_run(module, stream, args.warmup)
                finally:
                    gc.enable()
                figures[name].append(
                    (
                        statistics.median(updates) / 1e3,
                        percentile(updates, 0.99) / 1e3,
                        max(updates) / 1e3,
                        statistics.median(periods) / 1e3,
                        percentile(periods, 0.99) / 1e3,
                        max(periods) / 1e3,
                    )
                )
        for name, runs in figures.items():
            med = [statistics.median(column) for column in zip(*runs, strict=True)]
            print(
                f"{case:8} {name:8} {med[0]:8.1f} {med[1]:7.1f} {med[2]:7.0f} "
                f"{med[3]:10.1f} {med[4]:7.1f} {med[5]:7.0f}"
            )
        if args.compare:
            diff = max_difference(states(modules["compare"], stream), states(estimator, stream))
            print(f"{case:8} max |current - compare| over all states: {diff:.3g}")
    print("targets: update median <= 25 us, control period p99 <= 500 us")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
