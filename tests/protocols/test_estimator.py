"""The onboard state estimator against synthetic truth: accuracy, latency, outages, bad input.

Each test drives a made-up rover along a known path (straight, circle, S-curve, stop-and-go),
turns the truth into the readings a small rover's drivers deliver (a biased, noisy 100 Hz IMU;
quantized 100 Hz encoders on wheels that slip and sink; a 10 Hz RTK-class fix 0.15 s late; a
10 Hz heading), all from a seeded generator, and compares the estimate with the truth.

Bounds were set from measured values with the margin stated next to each; the measured values
are in the comments (seed 0 unless the test says otherwise).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
import pytest

from protocols.estimator import Estimator, EstimatorSettings, Pose
from protocols.recovery import StallRecovery
from protocols.sensors import EncoderReading, HeadingFix, ImuReading, PositionFix, SensorReading
from protocols.state import STALL_SPEED_M_S, StallClock, VehicleState, wrap_angle

DT_S = 0.01  # IMU and encoders at 100 Hz
G = 9.81
RADIUS_M = 0.1
TRACK_M = 0.42
COUNTS_PER_REV = 4096
GYRO_BIAS = (0.003, -0.002, 0.004)  # rad/s: within a MEMS gyro's zero-rate offset
GYRO_NOISE = 0.005  # rad/s per sample
ACCEL_NOISE = 0.02  # m/s^2 per sample


@dataclass
class Truth:
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    yaw: np.ndarray
    v: np.ndarray
    rate: np.ndarray
    pitch: float
    roll: float

    def position(self, k: int) -> np.ndarray:
        return np.array([self.x[k], self.y[k], self.z[k]])


def ramp(speed: float, t: float) -> float:
    """``speed`` reached over the first 0.5 s (a start, not a step)."""
    return speed * min(1.0, t / 0.5)


def straight(t: float) -> tuple[float, float]:
    return ramp(0.2, t), 0.0


def circle(t: float) -> tuple[float, float]:
    return ramp(0.2, t), 0.2  # 1 m radius


def s_curve(t: float) -> tuple[float, float]:
    return ramp(0.2, t), 0.3 * math.sin(2 * math.pi * t / 20.0)


def stop_and_go(t: float) -> tuple[float, float]:
    if 10.0 <= t < 15.0:
        return 0.0, 0.0  # stopped
    if 15.0 <= t < 17.0:
        return 0.0, 0.5  # turning in place
    return ramp(0.2, t if t < 10.0 else t - 17.0), 0.05


def make_truth(
    motion: Callable[[float], tuple[float, float]],
    duration_s: float,
    yaw0: float = 0.7,
    pitch: float = 0.0,
    roll: float = 0.0,
) -> Truth:
    """Integrate (speed, yaw rate) at 10x the sensor rate; pitch and roll are a constant slope."""
    n = round(duration_s / DT_S) + 1
    out = {k: np.zeros(n) for k in ("x", "y", "z", "yaw", "v", "rate")}
    x = y = z = 0.0
    yaw = yaw0
    sub = 10
    h = DT_S / sub
    for k in range(n):
        t = k * DT_S
        v, w = motion(t)
        names = ("x", "y", "z", "yaw", "v", "rate")
        for name, value in zip(names, (x, y, z, yaw, v, w), strict=True):
            out[name][k] = value
        for j in range(sub):
            v, w = motion(t + (j + 0.5) * h)
            mid = yaw + 0.5 * w * h
            x += v * h * math.cos(mid) * math.cos(pitch)
            y += v * h * math.sin(mid) * math.cos(pitch)
            z -= v * h * math.sin(pitch)
            yaw += w * h
    return Truth(np.arange(n) * DT_S, *(out[k] for k in ("x", "y", "z", "yaw", "v", "rate")),
                 pitch=pitch, roll=roll)  # fmt: skip


@dataclass(frozen=True)
class Profile:
    """How the synthetic drivers behave."""

    fix_latency_s: float = 0.15
    fix_std_m: float = 0.015
    heading: bool = True
    heading_std_rad: float = math.radians(0.5)
    heading_latency_s: float = 0.05
    outage: tuple[float, float] | None = None  # no fixes valid in [start, end)
    radius_error: float = -0.005  # the wheels' rolling radius is 0.5 % short (sinkage)
    slip_noise: float = 0.02  # per-sample wheel slip, fraction of wheel speed
    skid_track_factor: float = 1.6  # skid-steer wheels turn 1.6x faster than rigid geometry
    fix_at_arrival: bool = False  # stamp fixes with their arrival time (no latency info)


def make_readings(
    truth: Truth, seed: int = 0, profile: Profile | None = None
) -> list[SensorReading]:
    """The readings of one run, one per 100 Hz tick; fixes and headings ride in the reading of
    the tick they arrive at."""
    p = profile if profile is not None else Profile()
    rng = np.random.default_rng(seed)
    n = len(truth.t)
    sp, cp = math.sin(truth.pitch), math.cos(truth.pitch)
    sr, cr = math.sin(truth.roll), math.cos(truth.roll)
    gravity_body = (-G * sp, G * cp * sr, G * cp * cr)
    q = 2 * math.pi / COUNTS_PER_REV
    angles = np.zeros(4)
    counts_prev = np.zeros(4)
    half = 0.5 * TRACK_M * p.skid_track_factor
    fix_every, head_every = 10, 10
    fix_delay = round(p.fix_latency_s / DT_S)
    head_delay = round(p.heading_latency_s / DT_S)
    readings = []
    for k in range(n):
        t = float(truth.t[k])
        v, w = float(truth.v[k]), float(truth.rate[k])
        dv = (float(truth.v[min(k + 1, n - 1)]) - float(truth.v[max(k - 1, 0)])) / (2 * DT_S)
        gyro = (
            GYRO_BIAS[0] + rng.normal(0, GYRO_NOISE),
            GYRO_BIAS[1] + rng.normal(0, GYRO_NOISE),
            w + GYRO_BIAS[2] + rng.normal(0, GYRO_NOISE),
        )
        accel = (
            gravity_body[0] + dv + rng.normal(0, ACCEL_NOISE),
            gravity_body[1] + w * v + rng.normal(0, ACCEL_NOISE),
            gravity_body[2] + rng.normal(0, ACCEL_NOISE),
        )
        side = np.array([v - w * half, v - w * half, v + w * half, v + w * half])
        wheel = side / (RADIUS_M * (1 + p.radius_error))
        angles += wheel * DT_S * (1 + rng.normal(0, p.slip_noise, 4))
        counts = np.floor(angles / q)
        speeds = (counts - counts_prev) * q / DT_S
        counts_prev = counts
        fix = None
        kf = k - fix_delay
        if kf >= 0 and kf % fix_every == 0:
            tv = float(truth.t[kf])
            if p.outage is None or not (p.outage[0] <= tv < p.outage[1]):
                pos = truth.position(kf) + rng.normal(0, p.fix_std_m, 3)
                stamp = t if p.fix_at_arrival else tv
                fix = PositionFix(stamp, (float(pos[0]), float(pos[1]), float(pos[2])), p.fix_std_m)
        heading = None
        kh = k - head_delay
        if p.heading and kh >= 0 and kh % head_every == 5:
            yaw = wrap_angle(float(truth.yaw[kh]) + rng.normal(0, p.heading_std_rad))
            heading = HeadingFix(float(truth.t[kh]), yaw, p.heading_std_rad)
        readings.append(
            SensorReading(
                time_s=t,
                imu=ImuReading(t, gyro, accel),
                encoders=EncoderReading(t, (speeds[0], speeds[1], speeds[2], speeds[3])),
                fix=fix,
                heading=heading,
                wheel_torques_nm=(1.0, 1.0, 1.0, 1.0),
            )
        )
    return readings


def run(
    readings: list[SensorReading],
    estimator: Estimator | None = None,
) -> tuple[Estimator, list[VehicleState]]:
    est = estimator if estimator is not None else Estimator()
    return est, [est.update(r, r.time_s) for r in readings]


def errors(truth: Truth, states: list[VehicleState], start_s: float, end_s: float = math.inf):
    """Horizontal position and heading errors over [start_s, end_s) of the ticks."""
    pos, yaw = [], []
    for k, s in enumerate(states):
        if start_s <= truth.t[k] < end_s:
            pos.append(math.hypot(s.position_m[0] - truth.x[k], s.position_m[1] - truth.y[k]))
            yaw.append(wrap_angle(s.yaw_rad - float(truth.yaw[k])))
    return np.array(pos), np.array(yaw)


def rmse(values: np.ndarray) -> float:
    return float(np.sqrt(np.mean(values**2)))


# --------------------------------------------------------------------------------- accuracy


@pytest.mark.parametrize(
    ("motion", "pos_bound_m", "yaw_bound_deg"),
    [
        # Measured (seed 0): straight 9.5 mm / 0.08 deg, circle 10.0 mm / 0.08 deg, S-curve
        # 10.0 mm / 0.08 deg, stop-and-go 9.4 mm / 0.09 deg (the fixes' 1.5 cm averaged down;
        # the slip state, free to follow them, leaves more of their noise than the encoders
        # alone: 7 mm). Bounds ~1.5x the measured: RTK-class 5 cm and 1 deg would pass a
        # filter 5x worse.
        (straight, 0.015, 0.2),
        (circle, 0.015, 0.2),
        (s_curve, 0.015, 0.2),
        (stop_and_go, 0.015, 0.2),
    ],
    ids=["straight", "circle", "s_curve", "stop_and_go"],
)
def test_rtk_class_accuracy_from_an_unknown_start(motion, pos_bound_m, yaw_bound_deg) -> None:
    truth = make_truth(motion, 40.0)
    est, states = run(make_readings(truth))
    pos, yaw = errors(truth, states, start_s=5.0)
    assert rmse(pos) <= pos_bound_m, rmse(pos)
    assert math.degrees(rmse(yaw)) <= yaw_bound_deg, math.degrees(rmse(yaw))
    health = est.health
    assert health.usable, health.reasons
    # Every fix valid up to t = 39.85 s arrived; the 0.1 % gate may drop one true fix (seed 0
    # draws a 3.6-sigma fix at t = 37 s, which it does), not more.
    rejected = health.counts.get("fix_rejected", 0)
    assert health.counts["fix_accepted"] + rejected == 399
    assert rejected <= 1
    # The z gyro's bias (0.004 rad/s) is learned: measured 0.0041 on every path; bound 0.001
    # (an unlearned bias, 0, fails it).
    assert abs(health.gyro_bias_rad_s - GYRO_BIAS[2]) < 0.001


def test_velocities_and_rates_follow_the_truth() -> None:
    truth = make_truth(s_curve, 30.0)
    _, states = run(make_readings(truth))
    k0 = 500
    v_err = [s.velocity_body_m_s[0] - truth.v[k] for k, s in enumerate(states) if k >= k0]
    w_err = [
        s.angular_velocity_body_rad_s[2] - truth.rate[k] for k, s in enumerate(states) if k >= k0
    ]
    world = [
        math.hypot(
            s.velocity_world_m_s[0] - truth.v[k] * math.cos(truth.yaw[k]),
            s.velocity_world_m_s[1] - truth.v[k] * math.sin(truth.yaw[k]),
        )
        for k, s in enumerate(states)
        if k >= k0
    ]
    # Measured: speed 8.2 mm/s (encoder quantization and slip, the 0.5 % radius error, and the
    # fixes' noise through the slip state; 3.8 mm/s without it), yaw rate 5.1 mrad/s (the
    # gyro's own per-sample noise, 5 mrad/s), world velocity 8.2 mm/s; bounds ~1.5-2x.
    assert rmse(np.array(v_err)) < 0.012
    assert rmse(np.array(w_err)) < 0.01
    assert rmse(np.array(world)) < 0.012
    last = states[-1]
    assert last.wheel_torques_nm == (1.0, 1.0, 1.0, 1.0)
    assert last.velocity_body_m_s[1:] == (0.0, 0.0)


def test_roll_pitch_and_height_on_a_slope() -> None:
    # Driving straight up a 6 deg slope, rolled 3 deg: the accelerometer's gravity direction.
    truth = make_truth(straight, 30.0, pitch=math.radians(-6.0), roll=math.radians(3.0))
    _, states = run(make_readings(truth))
    after = [(s, k) for k, s in enumerate(states) if truth.t[k] >= 5.0]
    roll = rmse(np.array([s.roll_rad - truth.roll for s, _ in after]))
    pitch = rmse(np.array([s.pitch_rad - truth.pitch for s, _ in after]))
    height = rmse(np.array([s.position_m[2] - truth.z[k] for s, k in after]))
    vz = rmse(np.array([s.velocity_world_m_s[2] - truth.v[k] * -math.sin(truth.pitch)
                        for s, k in after]))  # fmt: skip
    # Measured: roll 0.09 deg and pitch 0.03 deg (the x, y gyro biases still being learned;
    # unlearned they leave 0.17 and 0.11 deg), height 6.0 mm, vz 0.4 mm/s; bounds 2-5x.
    assert math.degrees(roll) < 0.2, math.degrees(roll)
    assert math.degrees(pitch) < 0.2, math.degrees(pitch)
    assert height < 0.02, height
    assert vz < 0.002, vz
    assert truth.z[-1] > 0.5  # the test climbed: height was worth estimating


# --------------------------------------------------------------------------------- latency


def test_a_late_fix_is_applied_at_its_time() -> None:
    truth = make_truth(s_curve, 30.0)
    late = make_readings(truth, profile=Profile(fix_latency_s=0.15))
    prompt = make_readings(truth, profile=Profile(fix_latency_s=0.0))
    naive = make_readings(truth, profile=Profile(fix_latency_s=0.15, fix_at_arrival=True))
    results = {}
    for name, readings in (("late", late), ("prompt", prompt), ("naive", naive)):
        _, states = run(readings)
        results[name] = errors(truth, states, start_s=5.0)[0]
    # Measured: late 6.8 mm, prompt 7.3 mm (the same noise, 0.15 s earlier), and the late fix
    # taken as if valid on arrival 30.8 mm (0.15 s at 0.2 m/s is 3 cm behind).
    assert rmse(results["late"]) < 1.3 * rmse(results["prompt"])
    assert rmse(results["naive"]) > 2.0 * rmse(results["late"])


@pytest.mark.parametrize("stop_s", [None, 2.0], ids=["driving", "stopped_at_2s"])
def test_a_late_fix_replayed_equals_the_same_fix_on_time_to_the_bit(stop_s: float | None) -> None:
    """The replay re-runs the steps after a late fix exactly as they ran had it come on time,
    and so does a stop detector's release (``stopped_at_2s``: the fixes stay where the rover
    was at 2 s while its wheels spin on).

    The tilt filter is kept out of it (no x, y rotation, an accelerometer the gate refuses), as
    it reads the filter's speed and bias when each sample comes: with it the inputs the steps
    store would depend on when the fix came. Half the fixes fall between IMU ticks, which
    splits a step; a constant turn rate makes a split's inputs those of a step made at its time.
    """
    rate, speed, latency = 0.2, 0.2, 0.15
    wheel_l = (speed - rate * 0.5 * TRACK_M) / RADIUS_M
    wheel_r = (speed + rate * 0.5 * TRACK_M) / RADIUS_M
    rng = np.random.default_rng(5)
    fixes = []
    for k in range(1, 41):  # valid at 0.1 ... 4.0 s, every other one between two ticks
        tv = round(0.1 * k + (0.004 if k % 2 else 0.0), 6)
        yaw = 0.3 + rate * (tv if stop_s is None else min(tv, stop_s))
        x = speed / rate * (math.sin(yaw) - math.sin(0.3)) + rng.normal(0, 0.015)
        y = -speed / rate * (math.cos(yaw) - math.cos(0.3)) + rng.normal(0, 0.015)
        fixes.append(PositionFix(tv, (x, y, 0.0), 0.015))

    def run_with(arrival: Callable[[PositionFix], float]) -> list[tuple[float, VehicleState]]:
        ticks = [round(k * DT_S, 6) for k in range(501)]
        arrive = {round(arrival(f), 6): f for f in fixes}
        est = Estimator()
        est.reset(Pose(0.0, (0.0, 0.0, 0.0), yaw_rad=0.3))
        out = []
        for t in sorted(set(ticks) | set(arrive)):
            fix = arrive.get(t)
            if t in ticks:
                reading = SensorReading(
                    t,
                    imu=ImuReading(t, (0.0, 0.0, rate), (0.0, 0.0, 0.0)),
                    encoders=EncoderReading(t, (wheel_l, wheel_l, wheel_r, wheel_r)),
                    fix=fix,
                )
            else:
                reading = SensorReading(t, fix=fix)
            out.append((t, est.update(reading, t)))
        counts = est.health.counts
        assert counts["fix_accepted"] == 40 and "imu_time_backwards" not in counts
        assert ("slip_release" in counts) == (stop_s is not None)
        return out

    on_time = run_with(lambda f: f.time_s)
    late = run_with(lambda f: f.time_s + latency)
    after = 4.004 + latency  # the last fix has arrived
    on_time_after = [s for t, s in on_time if t > after]
    late_after = [s for t, s in late if t > after]
    assert len(late_after) > 50
    assert late_after == on_time_after
    # Before it, the late run lags: the replay had something to change.
    assert [s for t, s in late if 1.0 < t < 1.1] != [s for t, s in on_time if 1.0 < t < 1.1]


def test_fixes_older_than_the_history_or_from_the_future_are_refused() -> None:
    truth = make_truth(straight, 10.0)
    readings = make_readings(truth)
    est, _ = run(readings[:500])  # to t = 4.99 s
    before = est.health.counts.get("fix_accepted", 0)
    now = 5.0
    pos = (float(truth.x[300]), float(truth.y[300]), 0.0)
    est.update(SensorReading(now, fix=PositionFix(now - 2.0, pos, 0.015)), now)  # 2 s late
    assert est.health.counts["fix_too_old"] == 1
    est.update(SensorReading(now + 0.001, fix=PositionFix(now + 0.5, pos, 0.015)), now + 0.001)
    assert est.health.counts["fix_from_future"] == 1
    assert est.health.counts.get("fix_accepted", 0) == before


# --------------------------------------------------------------------------------- outages


@pytest.mark.parametrize("heading", [True, False], ids=["with_heading", "without_heading"])
def test_a_30_s_outage_drifts_under_2_percent_and_recovers(heading: bool) -> None:
    outage = (20.0, 50.0)
    truth = make_truth(s_curve, 60.0)
    readings = make_readings(truth, profile=Profile(outage=outage, heading=heading))
    start = None if heading else Pose(0.0, (0.0, 0.0, 0.0), yaw_rad=float(truth.yaw[0]))
    est = Estimator()
    est.reset(start)
    states = []
    healths = {}
    for r in readings:
        states.append(est.update(r, r.time_s))
        for mark in (19.0, 28.0, 49.99, 60.0):
            if abs(r.time_s - mark) < 1e-6:
                healths[mark] = est.health
    k_end = round(50.15 / DT_S) - 1  # the last tick before the first fix after it arrives
    k_start = round(20.0 / DT_S)
    driven = float(np.sum(truth.v[k_start:k_end]) * DT_S)
    drift = math.hypot(states[k_end].position_m[0] - truth.x[k_end],
                       states[k_end].position_m[1] - truth.y[k_end])  # fmt: skip
    # Measured: 5.3 cm (with heading) and 5.6 cm (without) over 6.0 m, 0.88 % and 0.93 %.
    # Bound: the brief's 2 % (2.2x the worse).
    assert drift < 0.02 * driven, (drift, driven)
    # The covariance grew through the outage, and says so.
    assert healths[49.99].position_std_m > 3 * healths[19.0].position_std_m
    assert healths[28.0].reasons == ()  # 8 s without a fix: still usable
    assert "no_fix" in healths[49.99].reasons
    # The first fixes after it pass the grown gate (none rejected, no forced reset), and the
    # error is back at the RTK level within 2 s. Measured after: 9.6 mm / 10.0 mm.
    counts = est.health.counts
    assert counts.get("fix_rejected", 0) == 0 and counts.get("fix_reset", 0) == 0
    pos, _ = errors(truth, states, start_s=52.0)
    assert rmse(pos) < 0.015, rmse(pos)
    assert healths[60.0].usable


def test_without_a_heading_sensor_the_course_over_ground_sets_the_heading() -> None:
    truth = make_truth(stop_and_go, 40.0, yaw0=2.5)
    est, states = run(make_readings(truth, profile=Profile(heading=False)))
    assert est.health.counts["course_init"] == 1
    assert "heading_unknown" not in est.health.reasons
    pos, yaw = errors(truth, states, start_s=10.0)
    # Measured: 7.4 mm and 0.69 deg (the heading only from fixes and the gyro, and through a
    # 7 s stop and turn in place only from the gyro); bounds ~2x.
    assert rmse(pos) < 0.015, rmse(pos)
    assert math.degrees(rmse(yaw)) < 1.5, math.degrees(rmse(yaw))


def test_an_unknown_heading_is_reported_until_it_is_found() -> None:
    truth = make_truth(straight, 10.0, yaw0=-2.0)
    readings = make_readings(truth, profile=Profile(heading=False))
    est = Estimator()
    assert est.health.reasons[0] == "not_started"
    est.update(readings[0], 0.0)
    assert "heading_unknown" in est.health.reasons
    for r in readings[1:]:
        est.update(r, r.time_s)
    assert est.health.usable, est.health.reasons


def test_without_the_gyro_the_wheels_carry_the_yaw_rate() -> None:
    truth = make_truth(circle, 25.0)
    readings = make_readings(truth)
    # No IMU for 2 s (a driver restart), fixes and headings still coming.
    cut = [replace(r, imu=None) if 15.0 <= r.time_s < 17.0 else r for r in readings]
    est, states = run(cut)
    assert est.health.counts["imu_missing"] == 200
    assert est.health.counts["yaw_rate_from_encoders"] >= 190
    pos, yaw = errors(truth, states, start_s=15.0, end_s=17.0)
    # Measured: 1.2 cm and 2.0 deg through the gap (the skid-steer wheel differential
    # overstates the yaw rate 1.6x; the heading sensor pulls it back). Bounds 2-3x.
    assert float(np.max(pos)) < 0.04, float(np.max(pos))
    assert math.degrees(float(np.max(np.abs(yaw)))) < 4.0
    assert est.health.usable


# --------------------------------------------------------------------------------- slip


def bog_down(t: float) -> tuple[float, float]:
    """Driving, then stuck from 10 s to 20 s (the wheels spin, see ``spinning``), then on."""
    if 10.0 <= t < 20.0:
        return 0.0, 0.0
    return ramp(0.2, t if t < 10.0 else t - 20.0), 0.05


def spinning(readings: list[SensorReading], rim_speed_m_s: float) -> list[SensorReading]:
    """The readings with every wheel spinning at ``rim_speed_m_s`` (plus noise) while
    ``bog_down``'s rover stands still."""
    rng = np.random.default_rng(11)
    w = rim_speed_m_s / RADIUS_M
    out = []
    for r in readings:
        if 10.0 <= r.time_s < 20.0:
            speeds = tuple(float(w + rng.normal(0, 0.05)) for _ in range(4))
            r = replace(r, encoders=EncoderReading(r.time_s, speeds))  # type: ignore[arg-type]
        out.append(r)
    return out


def test_wheels_spinning_on_the_spot_are_seen_as_stopped_from_the_fixes() -> None:
    truth = make_truth(bog_down, 30.0)
    readings = spinning(make_readings(truth, profile=Profile(heading=False)), 0.084)
    _, states = run(readings)
    speeds = [(float(truth.t[k]), s.velocity_body_m_s[0]) for k, s in enumerate(states)]
    # Measured: the speed falls under the stall clock's 2 cm/s 1.25 s after the rover stopped
    # (the encoders say 8.4 cm/s throughout) and stays at 0.6 cm/s on average after; the
    # position follows the fixes (max error 3.9 cm). Without the slip state the speed stays at
    # the encoders' 8.4 cm/s and the position runs 16 cm ahead. Bounds ~1.5x.
    found = next(t for t, v in speeds if t >= 10.0 and abs(v) < STALL_SPEED_M_S) - 10.0
    assert found < 2.0, found
    still = [abs(v) for t, v in speeds if 12.0 <= t < 20.0]
    assert float(np.mean(still)) < 0.015, float(np.mean(still))
    pos, _ = errors(truth, states, start_s=5.0)
    assert float(np.max(pos)) < 0.06, float(np.max(pos))
    # Driving again, the slip it learned fades: the speed is back at the truth's.
    back = [v - truth.v[k] for k, (t, v) in enumerate(speeds) if t >= 25.0]
    assert rmse(np.array(back)) < 0.015


def stuck_timeline(
    states: list[VehicleState],
    t: np.ndarray,
    recovery: StallRecovery,
    stop_s: float = 10.0,
    end_s: float = math.inf,
    failsafe_s: float = 2.0,
) -> tuple[float | None, float | None]:
    """A rover driven full ahead from 5 s, at the 0.1 s control period, seen through the
    estimate ``states`` (at times ``t``): how long after ``stop_s`` the stall recovery starts and
    the runtime's stuck failsafe (``StallClock`` reaching ``failsafe_s``) fires. None: not
    before ``end_s``."""
    clock, recovered = StallClock(), None
    for k in range(0, len(states), 10):
        now = float(t[k])
        if now < 5.0 or now >= end_s:
            continue
        recovery.act(states[k], (1.0, 1.0))
        if now < stop_s:
            continue
        if recovered is None and recovery.active:
            recovered = now - stop_s
        if clock.update(states[k], 1.0, 0.1) >= failsafe_s - 1e-9:
            return recovered, now - stop_s
    return recovered, None


@pytest.mark.parametrize("rim_speed_m_s", [0.084, 0.2])
def test_the_stuck_failsafe_fires_on_the_estimate_of_a_rover_spinning_its_wheels(
    rim_speed_m_s: float,
) -> None:
    """The runtime's stuck failsafe (StallClock, 2 s) runs on the estimate: it must see a stuck
    rover stay stopped, not only dip under 2 cm/s once. At the top speed's rim speed (0.2 m/s)
    a slip that fades in 10 s left the estimate at 1-2 cm/s and the clock never reached 2 s in
    the 10 s stall."""
    truth = make_truth(bog_down, 30.0)
    for seed in range(3):
        readings = spinning(
            make_readings(truth, seed=seed, profile=Profile(heading=False)), rim_speed_m_s
        )
        _, states = run(readings)
        recovered, fired = stuck_timeline(states, truth.t, StallRecovery())
        # Measured: 2.5-3.6 s after the stop (the estimate under 2 cm/s after 0.5-1.6 s, then the
        # 2 s clock); with the 10 s fade 3.3-6.9 s at 0.084 m/s and never at 0.2 m/s. The
        # stall recovery's trigger comes first, 1.4-2.6 s after the stop.
        assert fired is not None and fired < 5.0, (seed, fired)
        assert recovered is not None and recovered < fired, (seed, recovered, fired)


@pytest.mark.parametrize("rim_speed_m_s", [0.15, 0.2])
def test_the_stop_detector_reads_a_hard_stop_sooner(rim_speed_m_s: float) -> None:
    """A rover driving into ground it cannot climb stops in a fraction of a second while its
    wheels spin on. The fixes' along-track innovations then run one way; the detector frees the
    split between speed and slip where they began, so the stop is read in a few fixes rather
    than at the slip random walk's pace."""
    truth = make_truth(bog_down, 30.0)
    found: dict[bool, list[float]] = {True: [], False: []}
    for detector in (True, False):
        settings = EstimatorSettings(slip_release_threshold_sigmas=4.0 if detector else 1e9)
        for seed in range(3):
            readings = spinning(
                make_readings(truth, seed=seed, profile=Profile(heading=False)), rim_speed_m_s
            )
            est, states = run(readings, Estimator(settings))
            below = next(
                float(truth.t[k])
                for k, state in enumerate(states)
                if truth.t[k] >= 10.0 and abs(state.velocity_body_m_s[0]) < STALL_SPEED_M_S
            )
            found[detector].append(below - 10.0)
            assert est.health.counts.get("slip_release", 0) == (2 if detector else 0)
    # Measured (seeds 0-2): under 2 cm/s 0.75-1.15 s after the stop at 0.15 m/s and
    # 0.55-0.67 s at 0.2 m/s; without the detector 1.47-1.76 s and 1.68-1.85 s. The two
    # releases are the stop and the drive on at 20 s. Bounds: 1.3x the worst, and a mean at
    # most 0.7x the detector-less one (measured 0.60x and 0.35x).
    assert max(found[True]) < 1.5, found
    assert np.mean(found[True]) < 0.7 * np.mean(found[False]), found


def test_no_stop_is_detected_in_normal_driving() -> None:
    """A false release costs a moment's noisier speed; in normal driving there are none, nor
    after a fix outage, whose first fixes correct what dead reckoning drifted."""
    for motion, outage in (
        (s_curve, None),
        (stop_and_go, None),
        (circle, None),
        (s_curve, (15.0, 30.0)),
    ):
        truth = make_truth(motion, 40.0)
        for seed in range(3):
            for heading in (True, False):
                profile = Profile(heading=heading, outage=outage)
                est, _ = run(make_readings(truth, seed=seed, profile=profile))
                # Measured: none over these 960 s (nor over 1920 s of four paths, six seeds:
                # python -m benchmarks.stuck_on_estimate --seeds 6); a detector at half the
                # drift (0.5 sigma) releases 7 times there, at a threshold of 3 sigma 4 times.
                assert est.health.counts.get("slip_release", 0) == 0, (motion, seed, heading)


def loose_ground(readings: list[SensorReading], end_s: float, factor: float) -> list[SensorReading]:
    """The readings with the wheels turning ``factor`` times faster than the ground speed
    before ``end_s`` (loose soil), and as usual after (firm ground)."""
    out = []
    for r in readings:
        if r.time_s < end_s and r.encoders is not None:
            speeds = tuple(w * factor for w in r.encoders.wheel_speeds_rad_s)
            r = replace(r, encoders=EncoderReading(r.time_s, speeds))  # type: ignore[arg-type]
        out.append(r)
    return out


def test_a_slip_learned_before_an_outage_fades_in_it() -> None:
    """On loose ground the fixes teach the filter a slip; when the fixes stop as the ground
    firms, that slip is the last ground's, and dead reckoning should trust the encoders again
    soon (``outage_slip_time_constant_s``), not at the 100 s fade that keeps a stuck rover
    read as stopped while fixes come."""
    truth = make_truth(s_curve, 45.0)
    first, last = round(20.15 / DT_S), round(40.15 / DT_S) - 1  # the outage's first, last tick
    driven = float(np.sum(truth.v[first:last]) * DT_S)
    drift: dict[float, list[float]] = {10.0: [], 100.0: []}
    for tau in drift:
        for seed in range(3):
            readings = make_readings(truth, seed=seed, profile=Profile(outage=(20.0, 40.0)))
            settings = EstimatorSettings(outage_slip_time_constant_s=tau)
            _, states = run(loose_ground(readings, 20.0, 1.15), Estimator(settings))
            moved = np.subtract(states[last].position_m, states[first].position_m)
            grown = moved - (truth.position(last) - truth.position(first))
            drift[tau].append(math.hypot(grown[0], grown[1]) / driven)
    # Measured (seeds 0-2, 15 % slip, a 20 s outage over 4 m): 4.3, 3.7 and 6.5 % with the
    # 10 s fade in outages, 8.8, 7.6 and 13.1 % with 100 s. Bounds: 1.25x the worst, and 0.6x
    # the 100 s drift (measured 0.49x each).
    assert max(drift[10.0]) < 0.08, drift
    for fast, slow in zip(drift[10.0], drift[100.0], strict=True):
        assert fast < 0.6 * slow, drift


def test_the_written_out_arithmetic_equals_the_matrix_form() -> None:
    """``_propagate`` and ``_correct`` (the covariance's upper triangle, written out) against
    ``F P F' + Q`` with ``F`` from finite differences of ``_mean``, and the Joseph-form update
    with numpy's matrices, for a random state and covariance."""
    from protocols import estimator as module

    est = Estimator()
    rng = np.random.default_rng(5)
    n = module._N
    a = rng.normal(size=(n, n))
    cov = a @ a.T * 0.01 + np.eye(n) * 0.001
    cov[3, :] *= 0.1  # a known heading: position innovations steer it
    cov[:, 3] *= 0.1
    packed = [float(cov[i, j]) for i, j in module._UPPER]
    x = [1.0, -2.0, 0.3, 0.7, 0.18, 0.004, 0.03]
    step = module._Step(0.0, 0.01, 0.98, 0.2, 1e-4, math.cos(0.1), math.sin(0.1), 0.01, x, packed)

    def unpack(p: list[float]) -> np.ndarray:
        m = np.zeros((n, n))
        for k, (i, j) in enumerate(module._UPPER):
            m[i, j] = m[j, i] = p[k]
        return m

    dt = 0.01
    xn, pn = est._propagate(x, packed, dt, step)
    np.testing.assert_allclose(xn, est._mean(x, dt, step, True), rtol=0, atol=1e-15)
    jac = np.zeros((n, n))
    for j in range(n):
        h = 1e-7
        up, down = list(x), list(x)
        up[j] += h
        down[j] -= h
        jac[:, j] = (np.array(est._mean(up, dt, step, True))
                     - np.array(est._mean(down, dt, step, True))) / (2 * h)  # fmt: skip
    s = est.settings
    q = np.diag([
        s.position_random_walk_m_sqrt_s**2,
        s.position_random_walk_m_sqrt_s**2,
        s.height_random_walk_m_sqrt_s**2,
        step.gain**2 * s.gyro_noise_rad_s_sqrt_hz**2 + step.rate_var,
        s.speed_random_walk_m_s_sqrt_s**2,
        s.gyro_bias_random_walk_rad_s_sqrt_s**2,
        s.wheel_slip_random_walk_m_s_sqrt_s**2,
    ]) * dt  # fmt: skip
    np.testing.assert_allclose(unpack(pn), jac @ cov @ jac.T + q, rtol=0, atol=1e-9)
    # The wheels' measurement observes v + s; a fix observes x and y, one at a time.
    for meas, rows in (
        (((module._WHEELS,), (0.15,), (1e-4,)), [[0, 0, 0, 0, 1, 0, 1]]),
        (((module._X, module._Y), (1.1, -2.05), (2e-4, 2e-4)), [[1, 0, 0, 0, 0, 0, 0],
                                                                [0, 1, 0, 0, 0, 0, 0]]),
    ):  # fmt: skip
        out = est._correct(x, packed, meas, None)
        assert out is not None
        mean, p = np.array(x), cov.copy()
        for h_row, value, var in zip(rows, meas[1], meas[2], strict=True):
            h = np.array(h_row, dtype=float)
            gain = p @ h / (h @ p @ h + var)
            mean = mean + gain * (value - h @ mean)
            i_kh = np.eye(n) - np.outer(gain, h)
            p = i_kh @ p @ i_kh.T + var * np.outer(gain, gain)
        np.testing.assert_allclose(out[0], mean, rtol=0, atol=1e-12)
        np.testing.assert_allclose(unpack(out[1]), p, rtol=0, atol=1e-12)
    # The stop detector's release adds variance along speed minus slip, nothing else.
    out = est._correct(x, packed, ((module._RELEASE,), (0.0225,), ()), None)
    assert out is not None and out[0] == x
    d = np.array([0, 0, 0, 0, 1, 0, -1], dtype=float)
    np.testing.assert_allclose(unpack(out[1]), cov + 0.0225 * np.outer(d, d), rtol=0, atol=1e-15)


# --------------------------------------------------------------------------------- bad input


def test_nan_fields_and_missing_sensors_do_not_poison_it() -> None:
    truth = make_truth(s_curve, 40.0)
    clean = make_readings(truth)
    rng = np.random.default_rng(7)
    nan = float("nan")
    dirty = []
    for r in clean:
        u = rng.random(6)
        imu, enc, fix = r.imu, r.encoders, r.fix
        assert imu is not None and enc is not None
        if u[0] < 0.05:
            imu = None
        elif u[0] < 0.10:
            imu = replace(imu, gyro_rad_s=(imu.gyro_rad_s[0], nan, imu.gyro_rad_s[2]))
        elif u[0] < 0.15:
            imu = replace(imu, accel_m_s2=(nan, nan, nan))
        if u[1] < 0.05:
            enc = None
        elif u[1] < 0.10:
            w = enc.wheel_speeds_rad_s
            enc = replace(enc, wheel_speeds_rad_s=(nan, w[1], w[2], math.inf))
        elif u[1] < 0.12:
            enc = replace(enc, time_s=nan)
        if fix is not None and u[2] < 0.2:
            fix = replace(fix, position_m=(nan, fix.position_m[1], fix.position_m[2]))
        elif fix is not None and u[2] < 0.3:
            fix = replace(fix, std_m=nan)
        elif fix is not None and u[2] < 0.4:
            fix = replace(fix, position_m=(fix.position_m[0], fix.position_m[1], nan))
        heading = r.heading
        if heading is not None and u[3] < 0.2:
            heading = replace(heading, yaw_rad=nan)
        torques = (nan, 0.0, 0.0, 0.0) if u[4] < 0.1 else r.wheel_torques_nm
        dirty.append(replace(r, imu=imu, encoders=enc, fix=fix, heading=heading,
                             wheel_torques_nm=torques))  # fmt: skip
    est, states = run(dirty)
    assert all(s.is_finite() for s in states)
    pos, yaw = errors(truth, states, start_s=5.0)
    _, clean_states = run(clean)
    clean_pos, _ = errors(truth, clean_states, start_s=5.0)
    # Measured: 7.5 mm and 0.09 deg against 6.9 mm clean; bounds 1.5x clean and ~2x.
    assert rmse(pos) < 1.5 * rmse(clean_pos), (rmse(pos), rmse(clean_pos))
    assert math.degrees(rmse(yaw)) < 0.2
    counts = est.health.counts
    for reason in ("imu_missing", "imu_nan", "encoders_missing", "encoders_nan",
                   "encoders_time_nan", "fix_nan", "heading_nan", "torques_nan"):  # fmt: skip
        assert counts.get(reason, 0) > 0, reason
    assert est.health.usable


def test_repeated_and_backward_timestamps_are_refused_and_change_nothing() -> None:
    truth = make_truth(circle, 12.0)
    readings = make_readings(truth)
    _, reference = run(readings)
    est = Estimator()
    states = []
    garbage = ImuReading(0.0, (5.0, 5.0, 5.0), (0.0, 0.0, -50.0))
    for k, r in enumerate(readings):
        states.append(est.update(r, r.time_s))
        if k == 300:
            est.update(r, r.time_s)  # the same reading again
            est.update(replace(r, time_s=r.time_s - 0.05), r.time_s)  # arrival going back
        if k == 600:
            # A later arrival whose parts are stale: IMU from the past, encoders repeated,
            # the last fix again, a heading from before the last one.
            last_fix = next(x.fix for x in reversed(readings[: k + 1]) if x.fix is not None)
            last_head = next(x.heading for x in reversed(readings[: k + 1]) if x.heading)
            assert last_head is not None
            stale = SensorReading(
                r.time_s + 0.005,
                imu=replace(garbage, time_s=r.time_s - 0.03),
                encoders=EncoderReading(r.time_s, (9.0, 9.0, -9.0, -9.0)),
                fix=last_fix,
                heading=replace(last_head, time_s=last_head.time_s - 0.1, yaw_rad=3.0),
            )
            est.update(stale, r.time_s + 0.005)
    counts = est.health.counts
    assert counts["reading_time_repeated"] == 1
    assert counts["reading_time_backwards"] == 1
    assert counts["imu_time_backwards"] == 1
    assert counts["encoders_time_repeated"] == 1
    assert counts["fix_time_repeated"] == 1
    assert counts["heading_time_backwards"] == 1
    assert states == reference  # to the bit: nothing of the refused readings was used


def test_now_going_backwards_is_refused() -> None:
    truth = make_truth(straight, 3.0)
    readings = make_readings(truth)
    est, states = run(readings)
    again = est.update(readings[-1], 1.0)
    assert est.health.counts["now_backwards"] == 1
    assert again == states[-1]
    assert est.update(readings[-1], math.nan) == states[-1]
    assert est.health.counts["now_nan"] == 1


def test_a_5_m_jump_is_rejected_and_a_moved_source_is_followed() -> None:
    truth = make_truth(s_curve, 30.0)
    readings = make_readings(truth)
    jumped, dropped, shifted = [], [], []
    for r in readings:
        fix = r.fix
        if fix is not None and abs(fix.time_s - 15.0) < 1e-6:
            x, y, z = fix.position_m
            jumped.append(replace(r, fix=replace(fix, position_m=(x + 5.0, y, z))))
            dropped.append(replace(r, fix=None))
        else:
            jumped.append(r)
            dropped.append(r)
        if fix is not None and fix.time_s >= 20.0:
            x, y, z = fix.position_m
            shifted.append(replace(r, fix=replace(fix, position_m=(x + 3.0, y - 4.0, z))))
        else:
            shifted.append(r)
    est, states = run(jumped)
    assert est.health.counts["fix_rejected"] == 1
    assert states == run(dropped)[1]  # to the bit: as if that fix had never come
    assert states != run(readings)[1]  # (the true fix there did count)
    # A source that moved for good (a datum change) is followed after 10 rejections in a row.
    est, states = run(shifted)
    assert est.health.counts["fix_rejected"] == 10
    assert est.health.counts["fix_reset"] == 1
    k = len(states) - 1
    offset = (states[k].position_m[0] - truth.x[k], states[k].position_m[1] - truth.y[k])
    assert math.hypot(offset[0] - 3.0, offset[1] + 4.0) < 0.02  # measured 0.6 cm
    assert est.health.usable


def test_a_heading_outlier_is_rejected() -> None:
    truth = make_truth(circle, 20.0)
    clean = make_readings(truth)
    hit = [r.heading is not None and abs(r.heading.time_s - 10.05) < 1e-6 for r in clean]
    readings, dropped = [], []
    for r, is_hit in zip(clean, hit, strict=True):
        if is_hit and r.heading is not None:
            readings.append(replace(r, heading=replace(r.heading, yaw_rad=r.heading.yaw_rad + 1.0)))
            dropped.append(replace(r, heading=None))
        else:
            readings.append(r)
            dropped.append(r)
    assert sum(hit) == 1
    est, states = run(readings)
    assert est.health.counts["heading_rejected"] == 1
    assert states == run(dropped)[1]  # to the bit: as if that heading had never come


def test_it_is_deterministic_to_the_bit() -> None:
    truth = make_truth(stop_and_go, 20.0)
    readings = make_readings(truth, seed=3)
    est_a, a = run(readings)
    est_b, b = run(readings)
    assert a == b
    assert est_a.health == est_b.health
    other = make_readings(truth, seed=4)
    assert run(other)[1] != a  # the comparison can tell runs apart


# --------------------------------------------------------------------------------- reset


def test_reset_to_a_state_and_to_a_pose() -> None:
    truth = make_truth(straight, 5.0, yaw0=1.0)
    readings = make_readings(truth)
    est = Estimator()
    start = VehicleState(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                         (0.0, 0.0, 0.0), 0.0, 0.0, 1.0, (0.0,) * 4, (0.0,) * 4)  # fmt: skip
    est.reset(start)
    assert est.health.reasons == ("not_started",)  # a known pose, but no IMU sample yet
    for r in readings:
        est.update(r, r.time_s)
    assert est.health.counts["resets"] == 1
    est.reset(Pose(10.0, (5.0, 5.0, 0.0), yaw_rad=None))
    assert "heading_unknown" in est.health.reasons
    s = est.update(SensorReading(10.0), 10.0)
    assert s.position_m == (5.0, 5.0, 0.0)
    with pytest.raises(ValueError, match="finite"):
        est.reset(Pose(0.0, (math.nan, 0.0, 0.0)))


# --------------------------------------------------------------------------------- settings


def test_settings_refuse_bad_values_by_name() -> None:
    with pytest.raises(ValueError, match="wheel_radius_m"):
        EstimatorSettings(wheel_radius_m=0.0)
    with pytest.raises(ValueError, match="fix_gate_chi2"):
        EstimatorSettings(fix_gate_chi2=math.nan)
    with pytest.raises(ValueError, match="reset_after_rejections"):
        EstimatorSettings(reset_after_rejections=-1)
    with pytest.raises(ValueError, match="max_reading_age_s"):
        EstimatorSettings(max_reading_age_s=2.0, history_s=1.0)
    with pytest.raises(ValueError, match="fix_expected"):
        EstimatorSettings(fix_expected=1)  # type: ignore[arg-type]
    EstimatorSettings(reset_after_rejections=0)  # 0: never follow a rejected sensor
