"""Physics sanity of the simulated CLOVER: speed, turning both ways, no tunnelling, determinism."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from protocols.state import wrap_angle
from sim_vehicle.settings import LUNAR_GRAVITY_M_S2, SimSettings
from sim_vehicle.terrain import MAPS, Terrain, load_terrain, map_params
from sim_vehicle.world import CloverWorld


@pytest.fixture(scope="module")
def flat() -> CloverWorld:
    world = CloverWorld("flat")
    yield world
    world.close()


def test_full_forward_settles_at_top_speed_on_flat_ground(flat: CloverWorld) -> None:
    flat.reset(0, 0, 0.3)
    flat.command(2.0, 2.0)
    for _ in range(30):  # 3 s
        flat.step()
    speeds = []
    for _ in range(20):
        flat.step()
        speeds.append(flat.state().velocity_body_m_s[0])
    assert np.mean(speeds) == pytest.approx(0.2, rel=0.10)
    state = flat.state()
    heading = math.atan2(state.velocity_world_m_s[1], state.velocity_world_m_s[0])
    assert abs(wrap_angle(heading - 0.3)) < 0.05  # drives straight along its yaw


@pytest.mark.parametrize(("left", "right", "sign"), [(-2.0, 2.0, 1.0), (2.0, -2.0, -1.0)])
def test_opposite_commands_turn_in_place(
    flat: CloverWorld, left: float, right: float, sign: float
) -> None:
    start = flat.reset(1.0, -1.0, 0.0)
    flat.command(left, right)
    turned = 0.0
    yaw = start.yaw_rad
    for _ in range(30):
        flat.step()
        state = flat.state()
        turned += wrap_angle(state.yaw_rad - yaw)
        yaw = state.yaw_rad
    assert sign * turned > 0.5  # at least 0.5 rad in 3 s, in the commanded direction
    assert sign * state.angular_velocity_body_rad_s[2] > 0.1
    moved = math.dist(state.position_m[:2], start.position_m[:2])
    assert moved < 0.1  # in place


@pytest.mark.parametrize("friction", [1.0, 0.3])
def test_wheels_pull_with_the_configured_friction(friction: float) -> None:
    """Spinning up from rest, the wheels slip: traction / load is the friction coefficient.

    (PyBullet once left every wheel at its default 0.5 whatever was set: ``changeDynamics``
    with ``maxJointVelocity`` beside ``lateralFriction`` wrote the friction to the base.)"""
    with CloverWorld("flat", SimSettings(wheel_friction=friction)) as world:
        world.reset(0, 0, 0)
        world.command(2.0, 2.0)
        world.step(1)
        contacts = world._client.getContactPoints(world._rover, world._ground)
        load = sum(c[9] for c in contacts)
        traction = sum(c[10] * np.array(c[11]) + c[12] * np.array(c[13]) for c in contacts)
        assert {c[3] for c in contacts} == {0, 1, 2, 3}  # all four wheels, no chassis
        assert np.linalg.norm(traction) / load == pytest.approx(friction, rel=0.05)
        assert world.wheel_friction == friction


@pytest.mark.slow
def test_random_commands_on_map3_never_go_through_the_terrain() -> None:
    rng = np.random.default_rng(0)
    with CloverWorld("3") as world:
        world.reset(0, 0, 0)
        lowest = math.inf
        for step in range(10_000):
            if step % 20 == 0:
                world.command(*rng.uniform(-2, 2, 2))
            world.step()
            x, y, _ = world.state().position_m
            if not world.terrain.contains(x, y, margin_m=2.0):
                world.reset(0, 0, float(rng.uniform(-math.pi, math.pi)))
                continue
            lowest = min(lowest, *world.wheel_contact_heights())
        assert lowest > -0.02  # a wheel never sinks more than 2 cm into the surface


@pytest.mark.slow
def test_same_commands_give_identical_trajectories() -> None:
    def run() -> list[tuple[float, ...]]:
        rng = np.random.default_rng(5)
        with CloverWorld("1") as world:
            world.reset(0.5, -0.5, 1.0)
            out = []
            for _ in range(100):
                world.command(*rng.uniform(-2, 2, 2))
                world.step()
                s = world.state()
                out.append((*s.position_m, s.yaw_rad, *s.wheel_torques_nm))
            return out

    assert run() == run()


def test_lunar_gravity_is_configurable() -> None:
    with CloverWorld("flat", SimSettings(gravity_m_s2=LUNAR_GRAVITY_M_S2)) as world:
        world.reset()
        world.command(2.0, 2.0)
        world.step(200)
        assert world.state().velocity_body_m_s[0] == pytest.approx(0.2, rel=0.1)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("physics_dt_s", 0.0),
        ("total_mass_kg", 1.0),
        ("control_period_s", 0.0123),
        ("max_wheel_speed_rad_s", math.nan),
        ("track_m", 0.1),
        ("solver_residual_threshold", -1e-4),
        ("solver_residual_threshold", math.inf),
    ],
)
def test_settings_are_validated(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field):
        SimSettings(**{field: value})


def test_defaults_are_the_papers_rover() -> None:
    s = SimSettings()
    assert (s.chassis_length_m, s.chassis_width_m, s.wheel_radius_m) == (0.3, 0.3, 0.1)
    assert (s.total_mass_kg, s.max_wheel_torque_nm, s.max_wheel_speed_rad_s) == (7.5, 200.0, 2.0)
    assert (s.physics_dt_s, s.solver_iterations, s.steps_per_control) == (0.005, 100, 20)
    assert s.top_speed_m_s == pytest.approx(0.2)


@pytest.mark.slow
def test_solver_tolerance_is_numerical_not_physical() -> None:
    """The default early exit of Bullet's solver drives where running all 100 iterations does."""
    ends = []
    for threshold in (0.0, SimSettings().solver_residual_threshold):
        with CloverWorld("1", replace(SimSettings(), solver_residual_threshold=threshold)) as w:
            w.command(2.0, 1.5)
            for _ in range(50):
                w.step()
            ends.append(w.state().position_m)
    assert math.dist(ends[0], (0, 0, ends[0][2])) > 0.5  # it drove
    assert math.dist(*ends) < 0.01


def test_maps_order_by_roughness_and_random_maps_lie_between() -> None:
    slopes = [map_params(m).rms_slope for m in ("2", "1", "3")]
    assert slopes == sorted(slopes)
    for seed in range(20):
        p = map_params(f"random:{seed}")
        assert MAPS["2"].amplitude_m <= p.amplitude_m <= MAPS["3"].amplitude_m
        assert MAPS["2"].frequency_per_m <= p.frequency_per_m <= MAPS["3"].frequency_per_m
    assert map_params("random:4") == map_params("random:4")
    with pytest.raises(ValueError, match="unknown map"):
        map_params("7")


def test_terrain_covers_the_test_cases_and_its_std_is_the_amplitude() -> None:
    t = load_terrain("1")
    assert t.contains(20.0, -20.0)
    assert float(np.std(t.heights_m)) == pytest.approx(MAPS["1"].amplitude_m, rel=1e-6)
    assert t.height(0.0, 0.0) == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(ValueError, match="off map"):
        t.height(30.0, 0.0)


def test_height_query_matches_the_physics_surface() -> None:
    with CloverWorld("3") as world:
        client = world._client
        rng = np.random.default_rng(1)
        for x, y in rng.uniform(-15, 15, (50, 2)):
            hit = client.rayTest([x, y, 5.0], [x, y, -5.0])[0]
            assert hit[0] == world._ground
            assert hit[3][2] == pytest.approx(world.terrain.height(x, y), abs=1e-4)


def test_the_slope_is_the_rise_of_the_height_query_per_metre() -> None:
    """On Map 3, at points inside one triangle: the height's central differences across 1 mm
    give the slope; on flat ground it is zero."""
    t = load_terrain("3")
    rng = np.random.default_rng(2)
    eps = 5e-4
    slopes = []
    for x, y in rng.uniform(-15, 15, (200, 2)):
        tx, ty = (
            ((x + t.half_extent_m) / t.params.cell_m) % 1,
            ((y + t.half_extent_m) / t.params.cell_m) % 1,
        )
        if min(tx, ty, 1 - tx, 1 - ty, abs(tx + ty - 1)) < 0.02:
            continue  # too near an edge of the triangle for the differences
        dzdx = (t.height(x + eps, y) - t.height(x - eps, y)) / (2 * eps)
        dzdy = (t.height(x, y + eps) - t.height(x, y - eps)) / (2 * eps)
        assert t.slope(x, y) == pytest.approx(math.hypot(dzdx, dzdy), rel=1e-6, abs=1e-9)
        slopes.append(t.slope(x, y))
    assert len(slopes) > 100 and 0.1 < float(np.mean(slopes)) < 0.4  # Map 3: RMS slope 0.22
    assert load_terrain("flat").slope(3.0, -2.0) == 0.0


def test_the_ground_scan_is_the_height_query_relative_to_the_centre_and_the_edge_off_the_map():
    t = load_terrain("3")
    h = t.half_extent_m
    points = [(1.0, 2.0), (-3.5, 0.25), (h + 2.0, 1.0), (-h - 1.0, -h - 3.0)]
    base = t.height(0.5, -0.5)
    assert t.scan((0.5, -0.5, 9.0), points) == [
        t.height(1.0, 2.0) - base,
        t.height(-3.5, 0.25) - base,
        t.height(h, 1.0) - base,
        t.height(-h, -h) - base,
    ]
    assert t.scan((0.5, -0.5), [(0.5, -0.5)]) == [0.0]


def test_generation_is_deterministic() -> None:
    a, b = Terrain(map_params("random:3")), Terrain(map_params("random:3"))
    assert np.array_equal(a.heights_m, b.heights_m)


def test_latency_and_lag_delay_the_wheels_by_their_settings() -> None:
    """A step command on a lifted rover (no ground: the wheels spin freely): nothing moves for
    the latency, then the wheels follow the first-order lag, 63 % of the command one time
    constant later."""
    from sim_vehicle.motors import MotorSettings

    motors = MotorSettings(latency_s=0.1, time_constant_s=0.05)
    with CloverWorld("flat", SimSettings(motors=motors)) as world:
        world.reset()
        world._client.changeDynamics(world._rover, -1, mass=0)  # pinned in the air
        world._client.resetBasePositionAndOrientation(world._rover, [0, 0, 2], [0, 0, 0, 1])
        world.command(2.0, 2.0)
        speeds = []
        for _ in range(40):  # 0.2 s in 5 ms steps
            world.step(1)
            speeds.append(world.state().wheel_speeds_rad_s[0])
    assert max(abs(s) for s in speeds[:19]) < 1e-6  # the latency: 20 steps of nothing
    assert speeds[19 + 10] == pytest.approx(2.0 * (1 - math.exp(-1)), rel=0.05)  # +0.05 s


def test_an_ideal_motor_world_is_the_papers_bit_for_bit() -> None:
    """The motor model, with ideal settings, and a sensor suite change nothing of the physics."""
    from sim_vehicle.profiles import get_profile

    paths = []
    for sensors in (None, get_profile("field").sensors):
        with CloverWorld("1", SimSettings(), sensors) as world:
            world.reset(0.3, -0.2, 0.5, sensor_seed=3)
            for i in range(40):
                world.command(2.0, 1.0 + (i % 3) * 0.3)
                world.step()
            paths.append(world.state())
            assert bool(world.readings()) == (sensors is not None)
    assert paths[0] == paths[1]


def test_a_moved_centre_of_mass_keeps_the_chassis_centre_as_the_position() -> None:
    offset = (0.05, -0.03)
    with CloverWorld("flat", SimSettings(com_offset_m=offset)) as world:
        start = world.reset(1.0, 2.0, 0.7)
        assert start.position_m[:2] == pytest.approx((1.0, 2.0), abs=0.01)
        base = world._client.getBasePositionAndOrientation(world._rover)[0]
        expected = (1.0 + math.cos(0.7) * 0.05 + math.sin(0.7) * 0.03,
                    2.0 + math.sin(0.7) * 0.05 - math.cos(0.7) * 0.03)  # fmt: skip
        assert base[:2] == pytest.approx(expected, abs=0.01)  # Bullet's base is the CoM
        dynamics = world._client.getDynamicsInfo(world._rover, -1)
        assert dynamics[3][:2] == pytest.approx(offset)
    with pytest.raises(ValueError, match="within the chassis"):
        SimSettings(com_offset_m=(0.5, 0.0))


def test_the_sensors_sample_at_their_rates_with_the_seeds_noise() -> None:
    from sim_vehicle.profiles import get_profile

    readings = []
    for seed in (1, 1, 2):
        with CloverWorld("1", get_profile("field").sim_settings(),
                         get_profile("field").sensors) as world:  # fmt: skip
            world.reset(0.0, 0.0, 0.0, sensor_seed=seed)
            world.command(2.0, 2.0)
            for _ in range(20):  # 2 s
                world.step()
            readings.append(world.readings())
    first = readings[0]
    assert len(first) == 201  # 100 Hz from t = 0 to 2 s
    assert sum(r.imu is not None for r in first) == 201
    fixes = [r.fix for r in first if r.fix is not None]
    assert 18 <= len(fixes) <= 20 and all(r.time_s < 2.0 for r in fixes)
    assert readings[0] == readings[1] and readings[0] != readings[2]
