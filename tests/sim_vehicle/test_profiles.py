"""Profiles and perturbations: the three named worlds, field's one control period of latency,
``--perturb`` parsing and its one-line errors, apply / to_dict / from_dict round trips."""

from __future__ import annotations

import json

import pytest

from sim_vehicle.motors import MotorModel, MotorSettings
from sim_vehicle.profiles import (
    PERTURBATION_KEYS,
    PROFILES,
    Profile,
    get_profile,
    parse_perturbations,
)
from sim_vehicle.sensors import MapFixSettings
from sim_vehicle.settings import EARTH_GRAVITY_M_S2, LUNAR_GRAVITY_M_S2, SimSettings

NOMINAL = SimSettings()


def test_the_three_profiles() -> None:
    assert tuple(PROFILES) == ("paper", "field", "lunar")
    paper, field, lunar = (get_profile(n) for n in PROFILES)
    assert paper.exact_state and paper.motors.ideal and paper.gravity_m_s2 == EARTH_GRAVITY_M_S2
    assert paper.sensors is None
    assert field.sensors is not None and not field.exact_state
    assert field.sensors.imu and field.sensors.encoders and field.sensors.gnss
    assert field.sensors.map_fix is None and field.sensors.heading is None
    assert field.gravity_m_s2 == EARTH_GRAVITY_M_S2
    assert lunar.sensors is not None and lunar.sensors.gnss is None  # no GNSS on the Moon
    assert lunar.sensors.imu and lunar.sensors.encoders and lunar.sensors.heading
    assert isinstance(lunar.sensors.map_fix, MapFixSettings)
    assert lunar.sensors.map_fix.rate_hz == pytest.approx(1 / 30)  # a sparse absolute fix
    assert lunar.gravity_m_s2 == LUNAR_GRAVITY_M_S2 == 1.62
    assert all(p.perturbations == {} for p in PROFILES.values())


def test_field_has_one_control_period_of_latency_and_a_lag() -> None:
    field = get_profile("field")
    assert field.motors.latency_s == NOMINAL.control_period_s == 0.1
    model = MotorModel(field.motors, NOMINAL.physics_dt_s)
    assert model.delay_steps == NOMINAL.steps_per_control == 20
    assert field.motors.time_constant_s > 0


def test_unknown_profile_names_the_allowed() -> None:
    with pytest.raises(ValueError, match="'mars' is unknown; allowed: paper, field, lunar"):
        get_profile("mars")


def test_parse_perturbations() -> None:
    parsed = parse_perturbations(
        ["wheel_friction=0.4", "com_offset_m=0.02,-0.01", "fix_outage_s=20,40", "latency_s=0"]
    )
    assert parsed == {
        "wheel_friction": 0.4,
        "com_offset_m": (0.02, -0.01),
        "fix_outage_s": (20.0, 40.0),
        "latency_s": 0.0,
    }
    assert parse_perturbations([]) == {}


@pytest.mark.parametrize(
    ("item", "key", "allowed"),
    [
        ("wheel_frction=0.4", "wheel_frction", "allowed keys: com_offset_m"),
        ("wheel_friction=0", "wheel_friction", "> 0"),
        ("wheel_friction=abc", "wheel_friction", "> 0"),
        ("mass_scale=nan", "mass_scale", "> 0"),
        ("motor_strength=inf", "motor_strength", "> 0"),
        ("motor_lag_s=-0.1", "motor_lag_s", ">= 0"),
        ("latency_s=0.1,0.2", "latency_s", ">= 0"),
        ("sensor_noise_scale=", "sensor_noise_scale", ">= 0"),
        ("gravity_m_s2=-9.81", "gravity_m_s2", "> 0"),
        ("com_offset_m=0.02", "com_offset_m", "X,Y"),
        ("com_offset_m=0.5,0", "com_offset_m", "within"),
        ("fix_outage_s=40,20", "fix_outage_s", "START < END"),
        ("fix_outage_s=-1,5", "fix_outage_s", "0 <= START"),
        ("wheel_friction", "wheel_friction", "KEY=VALUE"),
    ],
)
def test_parse_errors_are_one_line_naming_the_key_and_what_is_allowed(
    item: str, key: str, allowed: str
) -> None:
    with pytest.raises(ValueError) as info:
        parse_perturbations([item])
    message = str(info.value)
    assert key in message and allowed in message
    assert "\n" not in message


def test_a_key_given_twice_is_refused() -> None:
    with pytest.raises(ValueError, match="wheel_friction is given twice"):
        parse_perturbations(["wheel_friction=0.4", "wheel_friction=0.5"])


def test_apply_changes_motor_and_sensor_settings_and_records_every_key() -> None:
    field = get_profile("field")
    items = [f"{k}={v}" for k, v in {
        "wheel_friction": 0.4, "mass_scale": 1.2, "com_offset_m": "0.02,-0.01",
        "motor_strength": 0.8, "motor_lag_s": 0.2, "latency_s": 0.05,
        "sensor_noise_scale": 2, "gravity_m_s2": 3.7, "fix_outage_s": "20,40",
        "ground_outage_s": "5,6",
    }.items()]  # fmt: skip
    perturbed = field.apply(parse_perturbations(items))
    assert set(perturbed.perturbations) == set(PERTURBATION_KEYS)  # all ten recorded
    assert perturbed.motors == MotorSettings(latency_s=0.05, time_constant_s=0.2)
    assert perturbed.sensors is not None and perturbed.sensors.noise_scale == 2.0
    assert perturbed.sensors.gnss is not None
    assert perturbed.sensors.gnss.outages_s == ((20.0, 40.0),)
    assert perturbed.sensors.ground is not None
    assert perturbed.sensors.ground.outages_s == ((5.0, 6.0),)
    assert perturbed.gravity_m_s2 == 3.7
    assert field.perturbations == {} and field.motors.time_constant_s == 0.05  # untouched
    sim = perturbed.sim_settings()
    assert sim.wheel_friction == 0.4 and sim.gravity_m_s2 == 3.7
    assert sim.total_mass_kg == pytest.approx(1.2 * NOMINAL.total_mass_kg)
    assert sim.wheel_mass_kg == pytest.approx(1.2 * NOMINAL.wheel_mass_kg)
    assert sim.max_wheel_torque_nm == pytest.approx(0.8 * NOMINAL.max_wheel_torque_nm)
    assert get_profile("lunar").sim_settings().gravity_m_s2 == LUNAR_GRAVITY_M_S2
    assert get_profile("paper").sim_settings() == NOMINAL  # today's world


def test_fix_outage_lands_on_the_lunar_map_fix() -> None:
    lunar = get_profile("lunar").apply({"fix_outage_s": (30.0, 90.0)})
    assert lunar.sensors is not None and lunar.sensors.map_fix is not None
    assert lunar.sensors.map_fix.outages_s == ((30.0, 90.0),)


def test_apply_sets_values_so_applying_twice_is_applying_the_update() -> None:
    field = get_profile("field")
    a = {"sensor_noise_scale": 2.0, "motor_lag_s": 0.1}
    b = {"sensor_noise_scale": 3.0, "wheel_friction": 0.3}
    assert field.apply(a).apply(b) == field.apply({**a, **b})
    assert field.apply(a).apply(b).sensors.noise_scale == 3.0  # type: ignore[union-attr]


@pytest.mark.parametrize("key", ["sensor_noise_scale", "fix_outage_s", "ground_outage_s"])
def test_sensor_perturbations_of_the_exact_state_are_refused(key: str) -> None:
    value = (1.0, 2.0) if key.endswith("outage_s") else 2.0
    with pytest.raises(ValueError, match=f"perturbation {key}: profile paper"):
        get_profile("paper").apply({key: value})


def test_apply_validates_its_mapping() -> None:
    with pytest.raises(ValueError, match="'gravity' is unknown"):
        get_profile("paper").apply({"gravity": 1.62})
    with pytest.raises(ValueError, match="motor_lag_s"):
        get_profile("paper").apply({"motor_lag_s": -1.0})


@pytest.mark.parametrize("name", list(PROFILES))
def test_to_dict_round_trips_through_json(name: str) -> None:
    profile = get_profile(name)
    if name != "paper":
        profile = profile.apply(
            parse_perturbations(["com_offset_m=0.02,-0.01", "fix_outage_s=5,10", "mass_scale=2"])
        )
    record = json.loads(json.dumps(profile.to_dict()))  # through results.json
    assert record["name"] == name
    assert record["exact_state"] == (name == "paper")
    assert record["perturbations"] == {k: list(v) if isinstance(v, tuple) else v
                                       for k, v in profile.perturbations.items()}  # fmt: skip
    assert Profile.from_dict(record) == profile


def test_from_dict_refuses_a_record_this_build_would_not_make() -> None:
    record = get_profile("field").to_dict()
    record["motors"]["time_constant_s"] = 0.3  # a profile changed since the record
    with pytest.raises(ValueError, match=r"differs .* in: motors"):
        Profile.from_dict(record)


def test_ppmc_sitl_configures_the_runtime_for_the_profiles_rover() -> None:
    from sim_vehicle.sitl import runtime_arguments

    assert runtime_arguments(get_profile("paper"), 0.5) == ["--state-source", "truth"]
    assert runtime_arguments(get_profile("field"), 0.5) == ["--start-yaw", "0.5"]
    lunar = runtime_arguments(get_profile("lunar"), -1.0)
    assert lunar[:3] == ["--start-yaw", "-1.0", "--estimator"]
    assert set(lunar[3:]) == {
        "gravity_m_s2=1.62",
        "max_fix_gap_s=75.0",
        "wheel_slip_random_walk_m_s_sqrt_s=0.001",  # a fix every 30 s cannot observe slip
        "wheel_slip_time_constant_s=10.0",
    }
    moved = runtime_arguments(get_profile("field").apply({"gravity_m_s2": 3.7}), 0.0)
    assert "gravity_m_s2=3.7" in moved  # the rover knows its gravity; not its sensors' noise
    noisy = runtime_arguments(get_profile("field").apply({"sensor_noise_scale": 3.0}), 0.0)
    assert noisy == ["--start-yaw", "0.0"]
