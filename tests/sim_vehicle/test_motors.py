"""The motor model: ideal is the command bit for bit, latency delays by whole physics steps, the
lag is first order (63 % after one time constant), the speed limit holds without wind-up."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from sim_vehicle.motors import MotorModel, MotorSettings
from sim_vehicle.settings import SimSettings

DT_S = SimSettings().physics_dt_s  # 0.005 s
LIMIT = SimSettings().max_wheel_speed_rad_s  # 2 rad/s


def clip(x: float) -> float:
    """The world's clip (CloverWorld.command)."""
    return min(max(float(x), -LIMIT), LIMIT)


def test_ideal_motors_give_exactly_the_clipped_command() -> None:
    model = MotorModel(MotorSettings(), DT_S, LIMIT)
    assert model.settings.ideal and model.delay_steps == 0
    rng = np.random.default_rng(0)
    for left, right in rng.uniform(-3.0, 3.0, (2000, 2)):
        out = model.step(left, right)
        # Bit for bit, as the world commands today: compare the floats' hex forms.
        assert (out[0].hex(), out[1].hex()) == (clip(left).hex(), clip(right).hex())


def test_latency_delays_by_its_whole_number_of_physics_steps() -> None:
    model = MotorModel(MotorSettings(latency_s=0.1), DT_S)
    assert model.delay_steps == 20  # 0.1 s / 0.005 s
    outputs = [model.step(1.0 if k >= 5 else 0.0, -0.5 if k >= 5 else 0.0) for k in range(60)]
    first = next(k for k, (left, _) in enumerate(outputs) if left != 0.0)
    assert first == 25  # commanded at step 5, applied from step 5 + 20
    assert outputs[first] == (1.0, -0.5)  # and unchanged: no lag configured
    assert all(o == (0.0, 0.0) for o in outputs[:first])  # the FIFO started at rest


def test_latency_must_be_a_whole_number_of_physics_steps() -> None:
    with pytest.raises(ValueError, match="latency_s"):
        MotorModel(MotorSettings(latency_s=0.0037), DT_S)


def test_lag_reaches_63_percent_after_one_time_constant() -> None:
    tau = 0.05
    model = MotorModel(MotorSettings(time_constant_s=tau), DT_S)
    outputs = [model.step(2.0, -1.0)[0] for _ in range(100)]
    n = round(tau / DT_S)  # 10 steps
    assert outputs[n - 1] / 2.0 == pytest.approx(1 - math.exp(-1), abs=1e-12)  # 0.632
    assert outputs[2 * n - 1] / 2.0 == pytest.approx(1 - math.exp(-2), abs=1e-12)  # 0.865
    assert all(b > a for a, b in itertools.pairwise(outputs))  # monotone ...
    assert max(outputs) < 2.0  # ... and no overshoot
    assert model.output_rad_s[1] == pytest.approx(-1.0 * (1 - math.exp(-10)), abs=1e-12)


def test_latency_then_lag() -> None:
    model = MotorModel(MotorSettings(latency_s=0.02, time_constant_s=0.05), DT_S)
    outputs = [model.step(1.0, 1.0)[0] for _ in range(20)]
    assert outputs[:4] == [0.0] * 4  # 4 steps of latency
    assert outputs[4] == pytest.approx(1 - math.exp(-DT_S / 0.05), abs=1e-15)  # the lag begins
    assert outputs[13] == pytest.approx(1 - math.exp(-1), abs=1e-12)  # 10 steps after it began


def test_the_speed_limit_holds_and_the_lag_does_not_wind_up() -> None:
    model = MotorModel(MotorSettings(time_constant_s=0.05), DT_S, LIMIT)
    outputs = [model.step(10.0, -10.0) for _ in range(400)]
    assert max(abs(v) for o in outputs for v in o) <= LIMIT
    assert outputs[-1][0] == pytest.approx(LIMIT, abs=1e-12)
    # Commanded to 0 from the limit: 63 % of the way down after one time constant, from 2
    # rad/s (a lag that had followed the unclipped 10 rad/s would still read 3.7 rad/s).
    down = [model.step(0.0, 0.0)[0] for _ in range(10)]
    assert down[-1] == pytest.approx(LIMIT * math.exp(-1), abs=1e-9)  # 0.736 rad/s


def test_reset_returns_to_rest() -> None:
    model = MotorModel(MotorSettings(latency_s=0.01, time_constant_s=0.02), DT_S)
    for _ in range(50):
        model.step(1.0, 1.0)
    model.reset()
    assert model.output_rad_s == (0.0, 0.0)
    assert model.step(1.0, 1.0) == (0.0, 0.0)  # the FIFO is full of zeros again


def test_non_finite_commands_are_refused() -> None:
    model = MotorModel(MotorSettings(time_constant_s=0.05), DT_S)
    with pytest.raises(ValueError, match="finite"):
        model.step(math.nan, 0.0)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [({"latency_s": -0.1}, "latency_s"), ({"time_constant_s": math.inf}, "time_constant_s")],
)
def test_settings_refuse_bad_values_naming_them(kwargs: dict[str, float], name: str) -> None:
    with pytest.raises(ValueError, match=name):
        MotorSettings(**kwargs)


def test_model_refuses_a_bad_physics_step() -> None:
    with pytest.raises(ValueError, match="physics_dt_s"):
        MotorModel(MotorSettings(), 0.0)
