"""The simulated sensors against known truth: noise statistics, bias random walk, quantization,
encoder counts, fix latency and outages, the lunar suite, determinism and independence of the
noise from the physics.

Statistical bounds were set from measured values (seed 0 unless stated), which are in the
comments next to them, with the margin the sample size allows.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from protocols.sensors import GroundScan, SensorReading, ground_scan_points
from protocols.state import VehicleState
from sim_vehicle.profiles import get_profile
from sim_vehicle.sensors import (
    EncoderSettings,
    GnssSettings,
    GroundScanSettings,
    HeadingSettings,
    ImuSettings,
    MapFixSettings,
    SensorSuite,
    SensorSuiteSettings,
    specific_force_body_m_s2,
)

G = 9.81
REST_FORCE = (0.0, 0.0, G)
QUIET_IMU = ImuSettings(
    gyro_bias_std_rad_s=0.0,
    gyro_bias_random_walk_rad_s_sqrt_s=0.0,
    gyro_resolution_rad_s=0.0,
    accel_bias_std_m_s2=0.0,
    accel_bias_random_walk_m_s2_sqrt_s=0.0,
    accel_resolution_m_s2=0.0,
)
"""White noise only."""


def truth(
    t: float,
    x: float = 0.0,
    yaw: float = 0.3,
    rates: tuple[float, float, float] = (0.0, 0.0, 0.0),
    wheels: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
) -> VehicleState:
    return VehicleState(
        time_s=t,
        position_m=(x, -x, 0.5 * x),
        velocity_world_m_s=(0.0, 0.0, 0.0),
        velocity_body_m_s=(0.0, 0.0, 0.0),
        angular_velocity_body_rad_s=rates,
        roll_rad=0.0,
        pitch_rad=0.0,
        yaw_rad=yaw,
        wheel_speeds_rad_s=wheels,
        wheel_torques_nm=(0.5, 0.5, -0.5, -0.5),
    )


def run(
    suite: SensorSuite, duration_s: float, dt_s: float = 0.01, **kw: object
) -> list[SensorReading]:
    """Readings of a suite called every ``dt_s`` over a rover whose x equals the time."""
    out = []
    for k in range(round(duration_s / dt_s) + 1):
        t = k * dt_s
        reading = suite.sample(truth(t, x=t, **kw), REST_FORCE)  # type: ignore[arg-type]
        if reading is not None:
            out.append(reading)
    return out


def suite_of(**sensors: object) -> SensorSuite:
    return SensorSuite(SensorSuiteSettings(**sensors), seed=0)  # type: ignore[arg-type]


# -- IMU --------------------------------------------------------------------------------------


def test_imu_white_noise_has_the_datasheet_density() -> None:
    s = QUIET_IMU
    readings = run(suite_of(imu=s), 100.0)
    gyro = np.array([r.imu.gyro_rad_s for r in readings if r.imu])
    accel = np.array([r.imu.accel_m_s2 for r in readings if r.imu]) - REST_FORCE
    assert len(gyro) == 10001  # 100 Hz over 100 s, both ends
    gyro_std = s.gyro_noise_density_rad_s_sqrt_hz * 10.0  # x sqrt(100 Hz): 2.4e-3 rad/s
    accel_std = s.accel_noise_density_m_s2_sqrt_hz * 10.0  # 1.5e-2 m/s^2
    # 30000 samples: the std's own error is ~0.4 %, the mean's std / 173.
    assert np.std(gyro) / gyro_std == pytest.approx(1.0, abs=0.02)  # measured 0.9985
    assert np.std(accel) / accel_std == pytest.approx(1.0, abs=0.02)  # measured 0.9974
    assert abs(np.mean(gyro)) < 4 * gyro_std / math.sqrt(gyro.size)  # measured 0.62 of that
    assert abs(np.mean(accel)) < 4 * accel_std / math.sqrt(accel.size)  # measured 0.25
    # Axes independent: correlation of x and z well under 4 / sqrt(n) = 0.04.
    assert abs(np.corrcoef(gyro[:, 0], gyro[:, 2])[0, 1]) < 0.04  # measured 0.0014


def test_imu_turn_on_bias_is_constant_without_a_random_walk() -> None:
    s = replace(QUIET_IMU, gyro_noise_density_rad_s_sqrt_hz=0.0, gyro_bias_std_rad_s=0.01)
    suite = suite_of(imu=s)
    readings = run(suite, 10.0)
    gyro = np.array([r.imu.gyro_rad_s for r in readings if r.imu])
    assert np.ptp(gyro, axis=0).max() == 0.0  # the same offset on every sample
    assert suite.gyro_bias_rad_s == tuple(gyro[0])
    assert 0.0 < np.abs(gyro[0]).max() < 0.04  # 4 sigma; measured 0.0144 rad/s


def test_imu_bias_random_walk_grows_as_sqrt_t() -> None:
    """Across 40 seeds x 3 axes, the bias's spread at t is walk x sqrt(t)."""
    walk = 1e-3  # rad/s/sqrt(s)
    s = replace(QUIET_IMU, rate_hz=10.0, gyro_noise_density_rad_s_sqrt_hz=0.0,
                gyro_bias_random_walk_rad_s_sqrt_s=walk)  # fmt: skip
    at: dict[float, list[float]] = {4.0: [], 36.0: []}
    for seed in range(40):
        suite = SensorSuite(SensorSuiteSettings(imu=s), seed)
        for k in range(361):
            t = k * 0.1
            reading = suite.sample(truth(t), REST_FORCE)
            assert reading is not None and reading.imu is not None
            if round(t, 6) in at:
                at[round(t, 6)].extend(reading.imu.gyro_rad_s)
    std_4, std_36 = np.std(at[4.0]), np.std(at[36.0])
    # 120 walks: a std's error is ~6.5 %; 20 % bounds are 3 sigma.
    assert std_4 / (walk * 2.0) == pytest.approx(1.0, abs=0.2)  # measured 1.042
    assert std_36 / (walk * 6.0) == pytest.approx(1.0, abs=0.2)  # measured 0.939
    # sqrt(36 / 4); measured 2.70: a ratio of two noisy stds (~9 % error), 1.1 sigma low.
    assert std_36 / std_4 == pytest.approx(3.0, rel=0.25)


def test_imu_quantizes_to_its_resolution_and_clips_to_its_range() -> None:
    q = 0.01
    s = replace(QUIET_IMU, gyro_noise_density_rad_s_sqrt_hz=0.0, gyro_resolution_rad_s=q,
                gyro_range_rad_s=1.0)  # fmt: skip
    suite = suite_of(imu=s)
    rates = np.linspace(-1.5, 1.5, 3001)
    seen = []
    for k, rate in enumerate(rates):
        reading = suite.sample(truth(k * 0.01, rates=(rate, 0.0, 0.0)), REST_FORCE)
        assert reading is not None and reading.imu is not None
        seen.append(reading.imu.gyro_rad_s[0])
    out = np.array(seen)
    steps = out / q
    assert np.abs(steps - np.round(steps)).max() < 1e-9  # whole steps only
    inside = np.abs(rates) <= 1.0
    assert np.abs(out[inside] - rates[inside]).max() <= q / 2 + 1e-12  # nearest step
    assert np.all(out[~inside] == np.sign(rates[~inside]) * 1.0)  # clipped at the range
    assert len(np.unique(np.round(steps[inside]))) == 201  # -1..1 in 0.01 steps, all reached


# -- encoders ---------------------------------------------------------------------------------


@pytest.mark.parametrize("with_angles", [False, True])
def test_encoders_count_whole_steps_over_the_sample_period(with_angles: bool) -> None:
    s = EncoderSettings(speed_noise_std_rad_s=0.0)
    suite = suite_of(encoders=s)
    step = 2 * math.pi / s.counts_per_rev / 0.01  # one count per 10 ms: 0.1534 rad/s
    speed = 1.234
    out = []
    for k in range(1001):
        t = k * 0.01
        angles = (speed * t,) * 4 if with_angles else None
        reading = suite.sample(truth(t, wheels=(speed,) * 4), REST_FORCE, angles)
        if k == 0:
            assert reading is None  # the count baseline: no interval yet
            continue
        assert reading is not None and reading.encoders is not None
        assert reading.wheel_torques_nm == (0.5, 0.5, -0.5, -0.5)  # they come with the counts
        out.append(reading.encoders.wheel_speeds_rad_s)
    speeds = np.array(out)
    counts = speeds / step
    assert np.abs(counts - np.round(counts)).max() < 1e-6  # whole counts per period
    assert set(np.round(counts).astype(int).ravel()) == {8, 9}  # 1.234 / 0.1534 = 8.04
    # The counts telescope: the mean speed over 10 s is exact to one count over 10 s.
    assert np.abs(speeds.mean(axis=0) - speed).max() < 2 * step / 1000


def test_encoder_noise_has_its_std() -> None:
    s = EncoderSettings(speed_noise_std_rad_s=0.05)
    suite = suite_of(encoders=s)
    quiet = suite_of(encoders=replace(s, speed_noise_std_rad_s=0.0))
    errors = []
    for k in range(2001):
        state = truth(k * 0.01, wheels=(1.0, 1.0, -1.0, -1.0))
        a, b = suite.sample(state, REST_FORCE), quiet.sample(state, REST_FORCE)
        if a is not None and b is not None and a.encoders and b.encoders:
            errors.append(np.subtract(a.encoders.wheel_speeds_rad_s, b.encoders.wheel_speeds_rad_s))
    e = np.array(errors)
    assert e.shape == (2000, 4)
    assert np.std(e) / 0.05 == pytest.approx(1.0, abs=0.03)  # 8000 samples; measured 1.008


# -- position fixes ---------------------------------------------------------------------------


def fixes(readings: list[SensorReading]) -> list[tuple[float, float, tuple[float, ...]]]:
    """(arrival, valid time, position) of every fix."""
    return [(r.time_s, r.fix.time_s, r.fix.position_m) for r in readings if r.fix is not None]


def test_a_fix_valid_at_t_arrives_at_t_plus_latency() -> None:
    s = GnssSettings(horizontal_std_m=0.0, vertical_std_m=0.0)
    got = fixes(run(suite_of(gnss=s), 10.0))
    assert len(got) == 99  # valid at 0.0 .. 9.8 arrive by 10 s; 9.9 arrives at 10.05
    for arrival, valid, position in got:
        assert arrival - valid == pytest.approx(s.latency_s, abs=1e-9)  # 0.15 s late
        assert position == pytest.approx((valid, -valid, 0.5 * valid), abs=1e-12)  # the truth
        # then: x was the valid time, not the arrival
    valid_times = [v for _, v, _ in got]
    assert valid_times == pytest.approx([0.1 * k for k in range(99)], abs=1e-9)  # 10 Hz


def test_fix_noise_has_its_horizontal_and_vertical_std() -> None:
    s = GnssSettings(latency_s=0.0)
    got = fixes(run(suite_of(gnss=s), 400.0, dt_s=0.1))
    e = np.array([np.subtract(p, (v, -v, 0.5 * v)) for _, v, p in got])
    assert len(e) == 4001
    # 8000 horizontal and 4000 vertical samples: std errors ~0.8 % and ~1.1 %.
    assert np.std(e[:, :2]) / s.horizontal_std_m == pytest.approx(1.0, abs=0.04)  # measured 0.991
    assert np.std(e[:, 2]) / s.vertical_std_m == pytest.approx(1.0, abs=0.05)  # measured 0.995
    mean_std = s.horizontal_std_m / math.sqrt(8000)
    assert abs(np.mean(e[:, :2])) < 4 * mean_std  # measured 0.33 mean_std


def test_outages_give_no_fix_and_the_rest_still_arrive() -> None:
    s = GnssSettings(outages_s=((2.0, 5.0),))
    suite = suite_of(gnss=s)
    got = fixes(run(suite, 10.0))
    valid = [v for _, v, _ in got]
    assert not [v for v in valid if 2.0 - 1e-9 <= v < 5.0 - 1e-9]  # none valid in [2, 5)
    assert len(valid) == 99 - 30  # the 30 fixes of 2.0 .. 4.9 are missing
    assert min(v for v in valid if v > 2.0) == pytest.approx(5.0)  # back at 5 s
    assert suite.counts["gnss_outage"] == 30


def test_dropouts_lose_their_fraction_of_fixes() -> None:
    suite = suite_of(gnss=GnssSettings(dropout_probability=0.3, latency_s=0.0))
    got = fixes(run(suite, 200.0, dt_s=0.1))
    lost = suite.counts["gnss_dropped"]
    assert lost + len(got) == 2001
    # Binomial(2001, 0.3): std 0.010; measured 0.296.
    assert lost / 2001 == pytest.approx(0.3, abs=0.04)


def test_calls_slower_than_the_fix_deliver_the_newest_and_count_the_rest() -> None:
    suite = suite_of(gnss=GnssSettings(latency_s=0.0, horizontal_std_m=0.0, vertical_std_m=0.0))
    got = fixes(run(suite, 10.0, dt_s=0.25))
    assert all(arrival == valid for arrival, valid, _ in got)  # no latency: sampled now
    assert len(got) == 41  # one per call; the schedule skips the 10 Hz instants in between
    assert suite.counts["gnss_skipped"] == 60  # 101 instants, 41 sampled


def test_heading_has_its_latency_noise_and_wraps() -> None:
    s = HeadingSettings(rate_hz=10.0, latency_s=0.05, std_rad=0.01)
    readings = run(suite_of(heading=s), 200.0, yaw=math.pi - 0.005)
    got = [(r.time_s, r.heading) for r in readings if r.heading is not None]
    assert len(got) == 2000  # 10 Hz, the last one still in flight at 200 s
    assert all(h.time_s == pytest.approx(t - 0.05, abs=1e-9) for t, h in got)
    yaws = np.array([h.yaw_rad for _, h in got])
    assert yaws.min() >= -math.pi and yaws.max() < math.pi  # wrapped
    assert 0.2 < np.mean(yaws < 0) < 0.4  # the ones past pi came back at -pi; measured 0.32
    err = np.angle(np.exp(1j * (yaws - (math.pi - 0.005))))
    assert np.std(err) / 0.01 == pytest.approx(1.0, abs=0.05)  # 2000 samples; measured 1.008


def test_a_ground_scan_has_its_rate_latency_and_noise_and_the_first_comes_at_once() -> None:
    """The scan is of the truth where it was valid (here a ground that rises 0.1 m per metre
    of x, read relative to the rover), 10 Hz, 0.1 s late but for the first."""
    s = GroundScanSettings()

    def ground(state: VehicleState) -> list[float]:
        return [0.1 * (px - state.position_m[0]) for px, _ in ground_scan_points(state)]

    suite = SensorSuite(SensorSuiteSettings(ground=s), seed=0, ground=ground)
    readings = run(suite, 200.0)
    got = [(r.time_s, r.ground) for r in readings if r.ground is not None]
    assert len(got) == 2000  # the one valid at 200 s is in flight
    assert got[0][0] == got[0][1].time_s == 0.0
    assert all(g.time_s == pytest.approx(t - s.latency_s, abs=1e-9) for t, g in got[1:])
    errors = np.array([np.subtract(g.heights_m, ground(truth(g.time_s, g.time_s))) for _, g in got])
    assert errors.shape == (2000, 15)
    # 30 000 draws: the std's error ~0.4 %
    assert np.std(errors) / s.height_std_m == pytest.approx(1.0, abs=0.03)
    assert suite.counts["ground_skipped"] == 0
    assert SensorSuite(SensorSuiteSettings(ground=s)).sample(truth(0.0), REST_FORCE) is not None


def test_no_ground_scan_comes_of_an_outage_and_the_others_keep_their_noise() -> None:
    """An outage from the start holds back the first scan too; after it the scans are those of
    the same seed without the outage, bit for bit (the noise is drawn all the same)."""
    s = GroundScanSettings()

    def scans(settings: GroundScanSettings) -> tuple[dict[float, GroundScan], SensorSuite]:
        suite = SensorSuite(SensorSuiteSettings(ground=settings), seed=5)
        got = {g.time_s: g for r in run(suite, 5.0) if (g := r.ground) is not None}
        return got, suite

    nominal, _ = scans(s)
    lost, suite = scans(replace(s, outages_s=((0.0, 2.0),)))
    assert min(lost) == pytest.approx(2.0)
    assert lost == {t: g for t, g in nominal.items() if t >= min(lost)}
    assert suite.counts["ground_outage"] == 20
    with pytest.raises(ValueError, match="ground outages_s window"):
        GroundScanSettings(outages_s=((3.0, 1.0),))


def test_a_ground_scan_leaves_the_other_sensors_noise_unchanged() -> None:
    field = get_profile("field").sensors
    assert field is not None and field.ground is not None
    a = run(SensorSuite(field, 3), 2.0)
    b = run(SensorSuite(replace(field, ground=None), 3), 2.0)
    assert [replace(r, ground=None) for r in a] == b


# -- suites -----------------------------------------------------------------------------------


def test_the_lunar_suite_has_no_gnss_only_a_sparse_map_fix_and_a_heading() -> None:
    settings = get_profile("lunar").sensors
    assert settings is not None
    assert settings.gnss is None and isinstance(settings.map_fix, MapFixSettings)
    suite = SensorSuite(settings, seed=0)
    readings = run(suite, 95.0)
    got = fixes(readings)
    assert [v for _, v, _ in got] == pytest.approx([0.0, 30.0, 60.0, 90.0], abs=1e-9)
    assert all(f.std_m == settings.map_fix.horizontal_std_m for r in readings if (f := r.fix))
    assert sum(r.heading is not None for r in readings) == 95  # 1 Hz, 0.1 s late
    assert all(r.imu is not None for r in readings)  # the IMU and the encoders carry the rest


def test_field_suite_is_imu_encoders_and_rtk_at_the_estimators_rates() -> None:
    settings = get_profile("field").sensors
    assert settings is not None
    suite = SensorSuite(settings, seed=0)
    assert suite.sample_period_s == pytest.approx(0.01)  # the IMU's and the encoders' 100 Hz
    readings = run(suite, 1.0)
    assert len(readings) == 101 and all(r.imu is not None for r in readings)
    assert sum(r.encoders is not None for r in readings) == 100  # all but the baseline
    assert [round(v, 6) for _, v, _ in fixes(readings)] == [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6,
                                                           0.7, 0.8]  # fmt: skip
    assert all(r.heading is None for r in readings)


def test_a_seed_gives_the_same_readings_bit_for_bit() -> None:
    settings = get_profile("field").sensors
    assert settings is not None
    a = run(SensorSuite(settings, seed=7), 3.0, rates=(0.1, -0.2, 0.3), wheels=(1.0,) * 4)
    b = run(SensorSuite(settings, seed=7), 3.0, rates=(0.1, -0.2, 0.3), wheels=(1.0,) * 4)
    assert a == b  # dataclass equality of every float: bit-equal (no NaN here)
    reused = SensorSuite(settings, seed=3)
    run(reused, 1.0)
    reused.reset(7)
    assert run(reused, 3.0, rates=(0.1, -0.2, 0.3), wheels=(1.0,) * 4) == a
    c = run(SensorSuite(settings, seed=8), 3.0, rates=(0.1, -0.2, 0.3), wheels=(1.0,) * 4)
    assert c != a  # another seed, other noise


def noise(settings: SensorSuiteSettings, states: list[VehicleState]) -> np.ndarray:
    """Each reading minus the noiseless one over the same states: the noise alone."""
    noisy, quiet = SensorSuite(settings, 5), SensorSuite(replace(settings, noise_scale=0.0), 5)
    out = []
    for state in states:
        a, b = noisy.sample(state, REST_FORCE), quiet.sample(state, REST_FORCE)
        assert (a is None) == (b is None)
        if a is None or b is None:
            continue
        for x, y in ((a.imu, b.imu), (a.encoders, b.encoders), (a.fix, b.fix),
                     (a.heading, b.heading)):  # fmt: skip
            assert (x is None) == (y is None)
        row = []
        if a.imu and b.imu:
            row += [*np.subtract(a.imu.gyro_rad_s, b.imu.gyro_rad_s)]
            row += [*np.subtract(a.imu.accel_m_s2, b.imu.accel_m_s2)]
        if a.encoders and b.encoders:
            w = np.subtract(a.encoders.wheel_speeds_rad_s, b.encoders.wheel_speeds_rad_s)
            row += [*w]
        if a.fix and b.fix:
            row += [*np.subtract(a.fix.position_m, b.fix.position_m)]
        if a.heading and b.heading:
            row += [math.remainder(a.heading.yaw_rad - b.heading.yaw_rad, 2 * math.pi)]
        out.append(np.array(row))
    return np.concatenate(out)


def test_the_noise_is_the_same_whatever_the_truth() -> None:
    """Physics never touches the generators: a rover at rest and one driving and turning see
    the same noise for the same seed."""
    imu = replace(ImuSettings(), gyro_resolution_rad_s=0.0, accel_resolution_m_s2=0.0)
    settings = SensorSuiteSettings(
        imu=imu, encoders=EncoderSettings(), gnss=GnssSettings(), heading=HeadingSettings()
    )
    still = [truth(k * 0.01) for k in range(501)]
    moving = [
        truth(k * 0.01, x=0.2 * k * 0.01, yaw=0.5 * k * 0.01, rates=(0.1, -0.05, 0.5),
              wheels=(1.5, 1.5, 2.0, 2.0))
        for k in range(501)
    ]  # fmt: skip
    a, b = noise(settings, still), noise(settings, moving)
    assert a.shape == b.shape and a.size > 5000
    assert np.abs(a).max() > 1e-3  # there is noise to compare
    assert np.abs(a - b).max() < 1e-9  # the same noise; measured 4.4e-16 (float rounding)


def test_removing_a_sensor_leaves_the_others_noise_unchanged() -> None:
    with_gnss = SensorSuiteSettings(imu=ImuSettings(), gnss=GnssSettings())
    alone = SensorSuiteSettings(imu=ImuSettings())
    a = [r.imu for r in run(SensorSuite(with_gnss, 2), 2.0)]
    b = [r.imu for r in run(SensorSuite(alone, 2), 2.0)]
    assert a == b


def test_noise_scale_scales_the_noise() -> None:
    base = SensorSuiteSettings(imu=QUIET_IMU)
    one = np.array([r.imu.gyro_rad_s for r in run(SensorSuite(base, 1), 2.0) if r.imu])
    two = SensorSuite(replace(base, noise_scale=2.0), 1)
    doubled = np.array([r.imu.gyro_rad_s for r in run(two, 2.0) if r.imu])
    assert np.abs(doubled - 2 * one).max() < 1e-15  # the same draws, twice the size


def test_noise_scale_zero_silences_every_sensor() -> None:
    """Biases, walks and white noise all scale: at 0 every reading is the truth (quantized)."""
    imu = replace(ImuSettings(), gyro_resolution_rad_s=0.0, accel_resolution_m_s2=0.0)
    settings = SensorSuiteSettings(
        imu=imu,
        encoders=EncoderSettings(),
        gnss=GnssSettings(),
        heading=HeadingSettings(rate_hz=10.0),
        noise_scale=0.0,
    )
    readings = run(SensorSuite(settings, 4), 5.0, rates=(0.1, -0.2, 0.3), wheels=(1.0,) * 4)
    step = 2 * math.pi / 4096 / 0.01  # one encoder count per 10 ms
    for r in readings:
        if r.imu:
            assert r.imu.gyro_rad_s == (0.1, -0.2, 0.3) and r.imu.accel_m_s2 == REST_FORCE
        if r.encoders:
            counts = np.divide(r.encoders.wheel_speeds_rad_s, step)
            assert np.abs(counts - np.round(counts)).max() < 1e-9  # no noise on the counts
        if r.fix:
            v = r.fix.time_s
            assert r.fix.position_m == pytest.approx((v, -v, 0.5 * v), abs=1e-12)
        if r.heading:
            assert r.heading.yaw_rad == pytest.approx(0.3, abs=1e-12)  # wrap_angle rounds
    assert sum(r.heading is not None for r in readings) == 50  # all four sensors were seen
    assert sum(r.fix is not None for r in readings) == 49
    assert sum(r.encoders is not None for r in readings) == 500


def test_time_must_increase() -> None:
    suite = suite_of(imu=ImuSettings())
    suite.sample(truth(1.0), REST_FORCE)
    with pytest.raises(ValueError, match="increase"):
        suite.sample(truth(1.0), REST_FORCE)
    with pytest.raises(ValueError, match="increase"):
        suite.sample(truth(0.5), REST_FORCE)


def test_encoders_refuse_switching_between_angles_and_speeds() -> None:
    suite = suite_of(encoders=EncoderSettings())
    suite.sample(truth(0.0), REST_FORCE, (0.0,) * 4)
    with pytest.raises(ValueError, match="wheel_angles_rad"):
        suite.sample(truth(0.01), REST_FORCE)


def test_specific_force_matches_the_sitl_reply_at_rest_and_accelerating() -> None:
    from sim_vehicle.cli import state_reply

    rest = truth(0.0)
    assert specific_force_body_m_s2(rest, None, G) == pytest.approx((0.0, 0.0, G))
    previous = replace(truth(1.0), roll_rad=0.1, pitch_rad=-0.2)
    state = replace(previous, time_s=1.01, velocity_world_m_s=(0.01, -0.005, 0.002))
    f = specific_force_body_m_s2(state, previous, G)
    fx, fy, fz = state_reply(state, previous, G).accel_body_m_s2  # body FRD
    assert f == pytest.approx((fx, -fy, -fz), abs=1e-12)
    assert np.linalg.norm(f) == pytest.approx(np.linalg.norm([1.0, -0.5, 0.2 + G]), abs=1e-9)


@pytest.mark.parametrize(
    ("make", "name"),
    [
        (lambda: ImuSettings(rate_hz=0.0), "rate_hz"),
        (lambda: ImuSettings(gyro_noise_density_rad_s_sqrt_hz=-1.0), "gyro_noise_density"),
        (lambda: ImuSettings(accel_range_m_s2=math.inf), "accel_range_m_s2"),
        (lambda: EncoderSettings(counts_per_rev=0), "counts_per_rev"),
        (lambda: EncoderSettings(counts_per_rev=4096.0), "counts_per_rev"),  # type: ignore[arg-type]
        (lambda: GnssSettings(latency_s=-0.1), "latency_s"),
        (lambda: GnssSettings(dropout_probability=1.0), "dropout_probability"),
        (lambda: GnssSettings(outages_s=((5.0, 2.0),)), "outages_s"),
        (lambda: MapFixSettings(horizontal_std_m=math.nan), "horizontal_std_m"),
        (lambda: HeadingSettings(std_rad=-1.0), "std_rad"),
        (lambda: GroundScanSettings(height_std_m=-0.01), "height_std_m"),
        (lambda: SensorSuiteSettings(noise_scale=-1.0), "noise_scale"),
        (lambda: SensorSuiteSettings(gnss=GnssSettings(), map_fix=MapFixSettings()), "map_fix"),
        (lambda: SensorSuiteSettings(imu=GnssSettings()), "imu"),  # type: ignore[arg-type]
    ],
)
def test_settings_refuse_bad_values_naming_them(make: object, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        make()  # type: ignore[operator]


@pytest.mark.parametrize("name", ["field", "lunar"])
def test_the_estimator_takes_the_suites_readings(name: str) -> None:
    """The profiles' readings over a 0.2 m/s arc, fed to protocols.estimator: none refused for
    its timing, fixes and headings accepted, the estimate usable and near the truth."""
    from protocols.estimator import Estimator, EstimatorSettings

    profile = get_profile(name)
    assert profile.sensors is not None
    suite = SensorSuite(profile.sensors, seed=0)
    # A 30 s map-fix period needs a gap allowance above it (the estimator's default is 10 s).
    est = Estimator(EstimatorSettings(gravity_m_s2=profile.gravity_m_s2, max_fix_gap_s=40.0))
    speed, rate, yaw0, half_track = 0.2, 0.05, 0.7, 0.21
    worst = 0.0
    for k in range(3101):  # 31 s: past lunar's second map fix
        t = k * 0.01
        yaw = yaw0 + rate * t
        x = speed / rate * (math.sin(yaw) - math.sin(yaw0))
        y = -speed / rate * (math.cos(yaw) - math.cos(yaw0))
        left, right = (speed - rate * half_track) / 0.1, (speed + rate * half_track) / 0.1
        state = replace(
            truth(t),
            position_m=(x, y, 0.0),
            velocity_world_m_s=(speed * math.cos(yaw), speed * math.sin(yaw), 0.0),
            velocity_body_m_s=(speed, 0.0, 0.0),
            angular_velocity_body_rad_s=(0.0, 0.0, rate),
            yaw_rad=yaw,
            wheel_speeds_rad_s=(left, left, right, right),
        )
        reading = suite.sample(state, (0.0, rate * speed, profile.gravity_m_s2))
        if reading is None:
            continue
        estimate = est.update(reading, t)
        if t >= 10.0:
            worst = max(worst, math.hypot(estimate.position_m[0] - x, estimate.position_m[1] - y))
    health = est.health
    timing = ("time_nan", "from_future", "too_old", "time_repeated", "time_backwards")
    refused = {k: v for k, v in health.counts.items() if v and k.endswith(timing)}
    assert refused == {}
    assert health.usable, health.reasons
    if name == "field":
        assert health.counts["fix_accepted"] >= 300  # of 309 fixes; measured 309
        # The fix reports its horizontal std, and the vertical noise is twice that, so the
        # estimator gates some heights out: measured 26 of 309.
        assert health.counts["fix_z_rejected"] < 60
        assert worst < 0.05  # RTK: measured 0.016 m
    else:
        assert health.counts["fix_accepted"] == 2  # the map fixes valid at 0 and 30 s
        assert health.counts["heading_accepted"] >= 30  # 1 Hz; measured 31
        assert worst < 0.5  # dead reckoning between map fixes; measured 0.27 m
