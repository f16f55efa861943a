"""Domain randomization (``PpmcSettings.randomize``): each drawn quantity changes the physics or
the sensors it names, the draws are in reset's info and the same for the same seed, and a bad
range is refused by name before any episode runs."""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest

from trainer.env import RANDOMIZABLE, CloverPpmcEnv, PpmcSettings
from trainer.evaluation.protocol import evaluation_settings

pytestmark = pytest.mark.sim

FULL = np.array([1.0, 1.0], np.float32)
"""Both wheel pairs forward at top speed."""


def _env(**randomize: tuple[float, float]) -> CloverPpmcEnv:
    """A flat-map field env with each key pinned to one value or drawn from a range."""
    return CloverPpmcEnv(map="flat", layout="ego-21", randomize=randomize)


def _start(env: CloverPpmcEnv, seed: int = 0) -> dict:  # type: ignore[type-arg]
    _, info = env.reset(seed=seed, options={"waypoints": [(8.0, 0.0)], "yaw_rad": 0.0})
    return info


def _distance_after(env: CloverPpmcEnv, steps: int) -> float:
    """Metres the truth drove in ``steps`` control periods of full forward command."""
    x0 = env.world.state().position_m[0]
    for _ in range(steps):
        env.step(FULL)
    return env.world.state().position_m[0] - x0


def test_the_draws_are_in_info_within_their_ranges_and_the_same_for_a_seed() -> None:
    ranges = {
        "wheel_friction": (0.3, 1.2),
        "mass_scale": (1.0, 1.25),
        "com_offset_m": (-0.05, 0.05),
        "motor_strength": (0.8, 1.0),
        "motor_lag_s": (0.02, 0.1),
        "latency_s": (0.0, 0.2),
        "sensor_noise_scale": (1.0, 3.0),
        "gravity_m_s2": (1.62, 9.81),
        "fix_outage_s": (5.0, 20.0),
    }
    assert set(ranges) == set(RANDOMIZABLE)
    env = _env(**ranges)
    draws = [_start(env, seed)["randomization"] for seed in (0, 1, 0)]
    assert draws[0] == draws[2] and draws[0] != draws[1]
    for key, (low, high) in ranges.items():
        value = draws[1][key]
        if key == "com_offset_m":
            assert all(low <= v <= high for v in value)
        elif key == "fix_outage_s":
            start, end = value
            assert low <= end - start <= high and start >= 0 and end <= env.time_limit_s
        else:
            assert low <= value <= high
    # The world runs the draw: friction and gravity as drawn, the estimator told the gravity.
    _start(env, 1)
    assert env.world.wheel_friction == draws[1]["wheel_friction"]
    assert env.world.settings.gravity_m_s2 == draws[1]["gravity_m_s2"]
    assert env._onboard is not None
    assert env._onboard.settings.gravity_m_s2 == draws[1]["gravity_m_s2"]
    # The same seed drives the same episode, after other episodes ran in between.
    fresh = _env(**ranges)
    _start(fresh, 0)
    a = [fresh.step(FULL)[4]["truth"] for _ in range(20)]
    _start(env, 0)
    b = [env.step(FULL)[4]["truth"] for _ in range(20)]
    assert a == b
    env.close()
    fresh.close()
    # The protocol never randomizes.
    assert evaluation_settings(env.settings, "1").randomize == {}


def test_a_heavier_rover_with_weak_motors_accelerates_slower() -> None:
    # 0.1 % of 200 N m: 0.2 N m a wheel, 8 N in all on 7.5 kg, so the start is torque-limited.
    light = _env(motor_strength=(0.001, 0.001))
    heavy = _env(motor_strength=(0.001, 0.001), mass_scale=(2.0, 2.0))
    distances = []
    for env in (light, heavy):
        _start(env)
        distances.append(_distance_after(env, 3))
        env.close()
    # Measured: 1.5 cm against 0.46 cm in 0.3 s (twice the mass: less than half the
    # acceleration, the wheels also sink deeper into the contact). Full torque: 3.1 cm, limited
    # by field's 0.1 s latency and 50 ms lag alone.
    assert distances[1] < 0.5 * distances[0], distances
    strong = _env()
    _start(strong)
    assert _distance_after(strong, 3) > 1.5 * distances[0]
    strong.close()


def test_mass_and_centre_of_mass_are_the_rebuilt_bodys() -> None:
    env = _env(mass_scale=(1.5, 1.5), com_offset_m=(0.04, 0.04))
    _start(env)
    world = env.world
    info = p.getDynamicsInfo(world._rover, -1, physicsClientId=world._id)
    assert info[0] == pytest.approx(world.settings.chassis_mass_kg)
    assert world.settings.total_mass_kg == pytest.approx(1.5 * 7.5)
    assert info[3][:2] == pytest.approx((0.04, 0.04))  # the base's inertial frame
    # The state is still the chassis centre: the rover starts where it was put.
    assert env.world.state().position_m[:2] == pytest.approx((0.0, 0.0), abs=0.01)
    env.close()


def test_a_longer_lag_and_latency_delay_the_wheels_by_their_time() -> None:
    def wheel_speed_after(**randomize: tuple[float, float]) -> float:
        env = _env(**randomize)
        _start(env)
        env.step(FULL)
        env.step(FULL)  # 0.2 s after the first command
        w = float(np.mean(env.world.state().wheel_speeds_rad_s))
        env.close()
        return w

    quick = wheel_speed_after(latency_s=(0.0, 0.0), motor_lag_s=(0.02, 0.02))
    lagging = wheel_speed_after(latency_s=(0.0, 0.0), motor_lag_s=(0.5, 0.5))
    late = wheel_speed_after(latency_s=(0.25, 0.25), motor_lag_s=(0.02, 0.02))
    assert quick == pytest.approx(2.0, abs=0.1)  # top speed within 0.2 s
    # A first-order lag of 0.5 s reaches 1 - exp(-0.2 / 0.5) = 33 % of the step in 0.2 s.
    assert lagging == pytest.approx(2.0 * (1 - math.exp(-0.2 / 0.5)), abs=0.15)
    assert abs(late) < 0.05  # 0.25 s of latency: not moved yet


def _readings_at_rest(env: CloverPpmcEnv, seconds: float) -> list:  # type: ignore[type-arg]
    """The episode's world stepped at rest for ``seconds``, its readings collected (the
    world's own calls: the env's step would hand them to the estimator)."""
    world = env.world
    readings = world.readings()
    world.command(0.0, 0.0)
    for _ in range(round(seconds / 0.1)):
        world.step()
        readings += world.readings()
    return readings


def test_sensor_noise_gravity_and_the_outage_reach_the_readings() -> None:
    def gyro_std(scale: float) -> float:
        env = _env(sensor_noise_scale=(scale, scale))
        _start(env)
        zs = [r.imu.gyro_rad_s[2] for r in _readings_at_rest(env, 1.0) if r.imu is not None]
        env.close()
        return float(np.std(zs))

    assert gyro_std(5.0) > 3.0 * gyro_std(1.0)
    moon = _env(gravity_m_s2=(1.62, 1.62))
    _start(moon)
    az = [r.imu.accel_m_s2[2] for r in _readings_at_rest(moon, 0.5) if r.imu is not None]
    moon.close()
    assert az and abs(float(np.mean(az)) - 1.62) < 0.1
    out = _env(fix_outage_s=(3.0, 3.0))
    info = _start(out, 2)
    start, end = info["randomization"]["fix_outage_s"]
    fixes = [r.fix.time_s for r in _readings_at_rest(out, end + 1.0) if r.fix is not None]
    out.close()
    assert not any(start <= t < end for t in fixes)
    assert any(t < start for t in fixes) or start < 0.2
    assert any(t >= end for t in fixes)


@pytest.mark.parametrize(
    ("randomize", "match"),
    [
        ({"wind": (0.0, 1.0)}, "'wind' is not randomizable"),
        ({"mass_scale": (1.2, 1.0)}, "randomize.mass_scale"),
        ({"mass_scale": (1.0,)}, r"randomize.mass_scale must be \[low, high\]"),
        ({"motor_lag_s": (0.0, math.nan)}, "randomize.motor_lag_s"),
        ({"wheel_friction": (-1.0, 1.0)}, "randomize.wheel_friction"),
        ({"fix_outage_s": (0.0, 5.0)}, "outage lengths must be > 0"),
    ],
)
def test_a_bad_range_is_refused_by_name(randomize: dict, match: str) -> None:  # type: ignore[type-arg]
    with pytest.raises(ValueError, match=match):
        PpmcSettings.from_kwargs(map="flat", randomize=randomize)


def test_paper_has_no_sensors_to_make_noisy_and_the_legacy_friction_range_excludes_its_key() -> (
    None
):
    with pytest.raises(ValueError, match="sensor_noise_scale"):
        PpmcSettings.from_kwargs(sim_profile="paper", randomize={"sensor_noise_scale": [1, 2]})
    with pytest.raises(ValueError, match="set one"):
        PpmcSettings.from_kwargs(
            wheel_friction_range=[0.5, 1.0], randomize={"wheel_friction": [0.5, 1.0]}
        )
