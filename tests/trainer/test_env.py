"""The PPMC env: spaces, each reward term, reach detection, goal advance, time extension, fails."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import trainer
from protocols.recovery import RecoverySettings
from protocols.sensors import ground_scan_points
from sim_vehicle.settings import SimSettings
from sim_vehicle.world import CloverWorld
from trainer.env import CloverPpmcEnv, PpmcSettings, RewardWeights, leg_budgets_s
from trainer.evaluation.protocol import evaluation_settings, run_trial

FORWARD = np.array([1.0, 1.0], dtype=np.float32)
STOP = np.zeros(2, dtype=np.float32)


@pytest.fixture(scope="module")
def flat_env() -> CloverPpmcEnv:
    env = CloverPpmcEnv(map="flat")
    yield env
    env.close()


@pytest.mark.parametrize("map_name", ["1", "2", "3"])
def test_check_env_passes_on_every_map(map_name: str) -> None:
    env = gym.make(trainer.ENV_ID, map=map_name)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


@pytest.mark.parametrize("layout", ["paper-29", "ego-20", "ego-36"])
def test_layouts_set_the_observation_space(layout: str) -> None:
    env = CloverPpmcEnv(map="flat", layout=layout)
    obs, info = env.reset(seed=0)
    assert obs.shape == env.observation_space.shape
    assert env.observation_space.contains(obs)
    assert set(info) >= {"position_m", "yaw_rad", "is_success"}
    env.close()


def test_random_waypoints_lie_in_the_perimeter_and_heading_is_random() -> None:
    env = CloverPpmcEnv(map="flat", perimeter_half_m=3.0, num_waypoints=3)
    yaws = []
    for seed in range(10):
        env.reset(seed=seed)
        assert len(env.waypoints) == 3
        assert all(abs(x) <= 3 and abs(y) <= 3 for x, y in env.waypoints)
        yaws.append(env.world.state().yaw_rad)
    assert np.ptp(yaws) > 2.0
    env.close()


def test_a_start_area_spreads_episodes_over_the_map_with_waypoints_around_each_start() -> None:
    env = CloverPpmcEnv(map="flat", perimeter_half_m=3.0, start_area_half_m=12.0)
    starts = []
    for seed in range(10):
        env.reset(seed=seed)
        x, y, _ = env.world.state().position_m
        starts.append((x, y))
        assert all(abs(wx - x) <= 3.05 and abs(wy - y) <= 3.05 for wx, wy in env.waypoints)
    assert np.ptp([x for x, _ in starts]) > 8 and np.ptp([y for _, y in starts]) > 8
    env.close()
    with pytest.raises(ValueError, match="start_area_half_m"):
        CloverPpmcEnv(map="flat", perimeter_half_m=5.0, start_area_half_m=14.0)


def test_reward_terms_follow_eq2(flat_env: CloverPpmcEnv) -> None:
    flat_env.reset(seed=0, options={"waypoints": [(10.0, 0.0), (10.0, 5.0)], "yaw_rad": 0.0})
    for _ in range(20):
        _, reward, *_, info = flat_env.step(FORWARD)
    terms = info["reward_terms"]
    w = RewardWeights()
    assert terms["velocity"] == pytest.approx(w.velocity * 0.2, rel=0.1)
    assert terms["alive"] == pytest.approx(1 / 40)
    assert terms["reverse"] == 0.0
    assert -0.01 < terms["torque"] < 0.0
    assert terms["turn"] == pytest.approx(0.0, abs=0.01)
    assert reward == pytest.approx(sum(terms.values()))

    for _ in range(20):  # driving backwards: away from the goal and reversing
        *_, info = flat_env.step(-FORWARD)
    terms = info["reward_terms"]
    assert terms["velocity"] < 0
    assert terms["reverse"] == pytest.approx(-1 / 100)

    for _ in range(10):  # turning in place
        *_, info = flat_env.step(np.array([-1.0, 1.0], dtype=np.float32))
    assert info["reward_terms"]["turn"] < -0.005


def test_reward_weights_are_configurable() -> None:
    env = CloverPpmcEnv(
        map="flat",
        reward={"velocity": 0.0, "alive": 2.0, "torque": 0.0, "turn": 0.0, "reverse": 0.0},
    )
    env.reset(seed=0)
    _, reward, *_ = env.step(FORWARD)
    assert reward == pytest.approx(2.0)
    env.close()
    with pytest.raises(ValueError, match="alive"):
        RewardWeights(alive=-1.0)


def test_reach_advances_goal_extends_time_and_succeeds(flat_env: CloverPpmcEnv) -> None:
    wps = [(1.0, 0.0), (2.0, 0.0)]
    flat_env.reset(seed=0, options={"waypoints": wps, "yaw_rad": 0.0, "start_xy_m": (0.0, 0.0)})
    limits = leg_budgets_s(wps, (0.0, 0.0), 100.0, 0.2)
    assert flat_env.time_limit_s == limits[0] == 100.0
    reached_at, steps = None, 0
    while True:
        _, _, terminated, truncated, info = flat_env.step(FORWARD)
        steps += 1
        x = info["position_m"][0]
        if info["goal_index"] == 1 and reached_at is None:
            reached_at = x
            assert flat_env.time_limit_s == sum(limits)
            assert not terminated
        if terminated or truncated:
            break
    assert reached_at is not None and 0.5 <= reached_at <= 0.6  # entered the 0.5 m box
    assert terminated and not truncated and info["is_success"] and info["failure"] is None
    assert 1.5 <= info["position_m"][0] <= 1.6


def test_reach_box_is_a_box_not_a_circle(flat_env: CloverPpmcEnv) -> None:
    # (0.45, 0.45) from the goal is inside the 0.5 m box though 0.64 m away.
    flat_env.reset(
        seed=0,
        options={"waypoints": [(0.45, 0.45 + 0.0)], "yaw_rad": 0.0, "start_xy_m": (0.0, 0.0)},
    )
    *_, terminated, _, info = flat_env.step(STOP)
    assert terminated and info["is_success"]


def test_time_limit_truncates(flat_env: CloverPpmcEnv) -> None:
    flat_env.reset(seed=0, options={"waypoints": [(5.0, 5.0)], "yaw_rad": 0.0})
    flat_env.time_limit_s = 1.0
    for _ in range(9):
        *_, terminated, truncated, _ = flat_env.step(STOP)
        assert not (terminated or truncated)
    *_, terminated, truncated, info = flat_env.step(STOP)
    assert truncated and not terminated and not info["is_success"]


def test_case2_budget_follows_the_protocol() -> None:
    budgets = leg_budgets_s([(-10, -10), (10, 10)], (0, 0), 100.0, 0.2)
    assert budgets[0] == pytest.approx(2 * math.hypot(10, 10) / 0.2)
    assert budgets[1] == pytest.approx(2 * math.hypot(20, 20) / 0.2)


def test_excessive_turning_fails(flat_env: CloverPpmcEnv) -> None:
    flat_env.reset(seed=0, options={"waypoints": [(5.0, 5.0)], "yaw_rad": 0.0})
    for _ in range(2000):
        *_, terminated, truncated, info = flat_env.step(np.array([-1.0, 1.0], np.float32))
        if terminated or truncated:
            break
    assert terminated and info["failure"] == "excessive_turning"


def test_roll_over_fails() -> None:
    env = CloverPpmcEnv(map="flat", max_tilt_rad=0.3)
    env.reset(seed=0, options={"waypoints": [(5.0, 5.0)], "yaw_rad": 0.0})
    world = env.world
    c = world._client
    pos, _ = c.getBasePositionAndOrientation(world._rover)
    c.resetBasePositionAndOrientation(
        world._rover, [pos[0], pos[1], 0.4], c.getQuaternionFromEuler([1.2, 0.0, 0.0])
    )
    *_, terminated, _, info = env.step(STOP)
    assert terminated and info["failure"] == "roll_over"
    env.close()


def test_leaving_the_map_fails() -> None:
    env = CloverPpmcEnv(map="flat", map_margin_m=19.5)  # only 1.5 m of map left around the origin
    env.reset(seed=0, options={"waypoints": [(1.0, 0.0)], "yaw_rad": math.pi})
    for _ in range(200):
        *_, terminated, truncated, info = env.step(FORWARD)
        if terminated or truncated:
            break
    assert terminated and info["failure"] == "left_map"
    assert info["position_m"][0] < -1.5
    env.close()


def test_bad_waypoints_and_settings_are_rejected(flat_env: CloverPpmcEnv) -> None:
    with pytest.raises(ValueError, match="not on map"):
        flat_env.reset(options={"waypoints": [(50.0, 0.0)]})
    with pytest.raises(ValueError, match="not on map"):
        flat_env.reset(options={"waypoints": [(math.nan, 0.0)]})
    with pytest.raises(ValueError, match="unknown map"):
        PpmcSettings(map="9")
    with pytest.raises(ValueError, match="unknown observation layout"):
        PpmcSettings(layout="nope")
    with pytest.raises(ValueError, match="unknown PPMC setting"):
        PpmcSettings.from_kwargs(speed=3)


def test_stuck_fails_with_the_fail_penalty() -> None:
    env = CloverPpmcEnv(map="flat", reward={"fail": 50.0}, stuck_time_s=1.0)
    env.reset(seed=0, options={"waypoints": [(5.0, 5.0)], "yaw_rad": 0.0})
    world = env.world
    world._client.changeDynamics(world._rover, -1, mass=0)  # pin the chassis: wheels spin freely
    steps = 0
    while True:
        *_, terminated, truncated, info = env.step(FORWARD)
        steps += 1
        if terminated or truncated:
            break
    assert terminated and info["failure"] == "stuck"
    assert steps == 10  # 1.0 s of 0.1 s control steps
    assert info["reward_terms"]["fail"] == -50.0
    env.close()


def test_the_steep_term_counts_the_slope_under_the_rover_beyond_steep_slope() -> None:
    env = CloverPpmcEnv(map="random:868", reward={"steep": 20.0}, steep_slope=0.4)
    rises = []
    for start in ((4.8, 2.85), (4.6, 2.7)):  # slopes 0.59 and 0.26 (Terrain.slope)
        env.reset(seed=0, options={"waypoints": [(0.0, 0.0)], "start_xy_m": start})
        *_, info = env.step(STOP)
        x, y, _ = info["position_m"]
        rises.append(env.terrain.slope(x, y) - 0.4)
        assert info["reward_terms"]["steep"] == pytest.approx(-20.0 * max(0.0, rises[-1]))
    assert rises[0] > 0.05 and rises[1] < 0  # the rover settles where it was put down
    env.close()
    with pytest.raises(ValueError, match="steep_slope"):
        PpmcSettings(steep_slope=-0.1)


def test_a_config_names_the_stall_recovery_and_it_survives_the_run_folder() -> None:
    settings = PpmcSettings.from_kwargs(recovery={"trigger_s": 1.0})
    assert settings.recovery == RecoverySettings(trigger_s=1.0)
    assert PpmcSettings.from_kwargs(**settings.to_dict()) == settings
    assert PpmcSettings.from_kwargs(**PpmcSettings().to_dict()).recovery is None
    with pytest.raises(ValueError, match="unknown recovery setting"):
        PpmcSettings.from_kwargs(recovery={"after_s": 1.0})


def test_the_stall_recovery_drives_a_stalled_rover_and_says_so() -> None:
    """Pinned, the rover goes nowhere: the recovery takes over after 1.4 s and commands its
    maneuver (back up, then pivot counter-clockwise), which the wheels show."""
    env = CloverPpmcEnv(
        map="flat",
        stuck_time_s=0.0,
        time_limit_s=1.0,
        recovery=RecoverySettings(),
        sim_profile="paper",  # ideal motors: the maneuver shows in the wheels at once
    )
    env.reset(seed=0, options={"waypoints": [(5.0, 5.0)], "yaw_rad": 0.0})
    world = env.world
    world._client.changeDynamics(world._rover, -1, mass=0)
    recovering, wheels = [], []
    for _ in range(30):
        *_, info = env.step(FORWARD)
        recovering.append(info["recovering"])
        wheels.append(env._state.wheel_speeds_rad_s)
    assert recovering == [False] * 14 + [True] * 15 + [False]
    assert all(w < -1.5 for w in wheels[22])  # backing up
    assert wheels[28][0] < -1.5 and wheels[28][2] > 1.5  # pivoting counter-clockwise
    # An evaluation trial counts the maneuvers: one per 1.9 s (1.5 s of maneuver, 0.4 s of
    # policy), over the 10 s budget of a 1 m leg.
    trial = run_trial(env, lambda obs: FORWARD, "pinned", [(1.0, 0.0)], seed=0)
    assert not trial.success and trial.recoveries == 5
    env.close()


def test_slow_driving_is_not_stuck(flat_env: CloverPpmcEnv) -> None:
    flat_env.reset(seed=0, options={"waypoints": [(5.0, 0.0)], "yaw_rad": 0.0})
    for _ in range(50):  # 10 % command: below the stuck detector's 20 % threshold
        *_, terminated, _, info = flat_env.step(np.array([0.1, 0.1], np.float32))
    assert not terminated and info["failure"] is None


def test_wheel_friction_is_drawn_per_episode_and_fixed_in_evaluation() -> None:
    env = CloverPpmcEnv(map="flat", wheel_friction_range=[0.5, 1.25])
    drawn = []
    for seed in range(5):
        env.reset(seed=seed)
        drawn.append(env.world.wheel_friction)
    env.close()
    assert all(0.5 <= mu <= 1.25 for mu in drawn) and len(set(drawn)) == 5
    assert evaluation_settings(env.settings, "1").wheel_friction_range == ()
    with CloverWorld("flat") as world:
        assert world.wheel_friction == SimSettings().wheel_friction
    for bad in ([1.0, 0.5], [0.0, 1.0], [0.5]):
        with pytest.raises(ValueError, match="wheel_friction_range"):
            PpmcSettings.from_kwargs(wheel_friction_range=bad)


def _drive(env: CloverPpmcEnv, seed: int, steps: int = 60) -> list[dict]:  # type: ignore[type-arg]
    _, info = env.reset(seed=seed, options={"waypoints": [(3.0, 2.0)], "yaw_rad": 0.4})
    infos = [info]
    for i in range(steps):
        *_, info = env.step(np.array([1.0, 0.6 + 0.4 * (i % 2)], dtype=np.float32))
        infos.append(info)
    return infos


def test_on_field_the_policy_sees_the_estimate_and_info_carries_both() -> None:
    env = CloverPpmcEnv(map="1", layout="ego-20")  # field, the default
    assert env.settings.sim_profile == "field" and env._onboard is not None
    infos = _drive(env, seed=5)
    again = _drive(env, seed=5)
    other = _drive(env, seed=6)
    env.close()
    errors = [math.dist(i["truth"].position_m[:2], i["estimate"].position_m[:2]) for i in infos[5:]]
    assert 0 < max(errors) < 0.05  # an estimate, an RTK-class one
    assert infos[-1]["estimate"] == again[-1]["estimate"]  # the seed's sensor noise
    assert infos[0]["sensor_seed"] == again[0]["sensor_seed"] != other[0]["sensor_seed"]
    assert infos[-1]["position_m"] == infos[-1]["truth"].position_m  # the path is the truth's
    paper = CloverPpmcEnv(map="1", layout="ego-20", sim_profile="paper")
    for info in _drive(paper, seed=5):
        assert info["estimate"] is info["truth"]
        assert info["seen_stalled_s"] == info["stalled_s"]
    paper.close()


def _scans(**settings: Any) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The ego-36 scans observed over 4 s on Map 3 (heights, m) and the exact scans of the
    truths at each step (from the reset's on)."""
    env = CloverPpmcEnv(map="3", layout="ego-36", **settings)
    obs, info = env.reset(seed=3)
    scans, truths = [], [info["truth"]]
    for _ in range(40):
        scans.append(obs[20:35] * 0.5)
        obs, _, terminated, truncated, info = env.step(np.array([1.0, 0.8], dtype=np.float32))
        truths.append(info["truth"])
        assert not (terminated or truncated)
    env.close()
    exact = [np.array(env.terrain.scan(t.position_m, ground_scan_points(t))) for t in truths]
    return scans, exact


def test_the_ground_scan_is_the_ground_sensors_on_field_and_exact_on_paper() -> None:
    """On Map 3 the ego-36 scan is of the ground around the true pose (not the estimate's):
    on paper the exact one at each step; on field the ground sensor's, one control period
    late (but for the first, at the start) and with its noise."""
    scans, exact = _scans(sim_profile="paper")
    assert max(np.abs(g - e).max() for g, e in zip(scans, exact, strict=False)) < 1e-6
    assert np.abs(scans[-1] - scans[0]).max() > 0.02  # the ground moved under it
    quiet, exact = _scans(perturb={"sensor_noise_scale": 0.0})
    late = [exact[0], *exact]  # the scan observed at step k >= 1 is the one of step k - 1
    assert max(np.abs(g - e).max() for g, e in zip(quiet, late, strict=False)) < 1e-6
    noisy, _ = _scans()
    errors = np.concatenate([g - e for g, e in zip(noisy, late, strict=False)])
    # its 2 cm: measured 0.0201, at most 0.066
    assert 0.015 < np.std(errors) < 0.025 and np.abs(errors).max() < 0.1


def test_info_carries_the_stall_clocks_of_the_truth_and_of_the_estimate() -> None:
    """On near-frictionless ground the wheels spin and the rover stays put: the fail
    criterion's clock (``stalled_s``, on the truth) runs at once, the observation's
    (``seen_stalled_s``, on the estimate) once the estimate has seen the stop."""
    env = CloverPpmcEnv(map="flat", layout="ego-21", perturb={"wheel_friction": 0.02})
    env.reset(seed=5, options={"waypoints": [(3.0, 0.0)], "yaw_rad": 0.0})
    infos = []
    for _ in range(25):
        _, _, terminated, truncated, info = env.step(np.array([1.0, 1.0], dtype=np.float32))
        infos.append(info)
        if terminated or truncated:
            break
    env.close()
    # Measured: the truth's clock at 1.0 s after 25 steps, the estimate's at 0.8 s.
    assert infos[-1]["stalled_s"] >= 0.9
    assert any(i["seen_stalled_s"] < i["stalled_s"] for i in infos)
    assert all(i["seen_stalled_s"] <= i["stalled_s"] + 1e-9 for i in infos[15:])


def test_the_profile_and_perturbations_are_validated_and_reach_the_world() -> None:
    env = CloverPpmcEnv(
        map="flat", sim_profile="lunar", perturb={"mass_scale": 1.2, "com_offset_m": [0.02, 0]}
    )
    assert env.world.settings.gravity_m_s2 == pytest.approx(1.62)
    assert env.world.settings.total_mass_kg == pytest.approx(9.0)
    assert env.world.settings.com_offset_m == (0.02, 0.0)
    assert env.settings.perturb == {"com_offset_m": (0.02, 0.0), "mass_scale": 1.2}
    assert env.settings.to_dict()["perturb"]["com_offset_m"] == [0.02, 0.0]
    env.close()
    with pytest.raises(ValueError, match="wheel_frction"):
        PpmcSettings(perturb={"wheel_frction": 0.3})
    with pytest.raises(ValueError, match="mass_scale"):
        PpmcSettings(perturb={"mass_scale": -1})
    with pytest.raises(ValueError, match="profile 'moon' is unknown"):
        PpmcSettings(sim_profile="moon")
    with pytest.raises(ValueError, match=r"physics\.gravity_m_s2 is set by the profile"):
        PpmcSettings(physics=SimSettings(gravity_m_s2=1.62))


def test_a_rover_that_believes_it_arrived_far_from_the_goal_misses_it() -> None:
    """A biased fix: the estimate follows it, the rover stops where it believes the goal is,
    and the truth is beyond the tolerance: missed_goal, not a success."""
    env = CloverPpmcEnv(map="flat", layout="ego-20", goal_tolerance_m=0.0)
    env.reset(seed=1, options={"waypoints": [(0.9, 0.0)], "yaw_rad": 0.0})
    assert env._onboard is not None
    env._onboard.estimator.reset(None)  # forget the start; the next fixes say we are 0.45 m on
    from dataclasses import replace as _replace

    original = env.world.readings

    def shifted() -> list:  # type: ignore[type-arg]
        out = []
        for r in original():
            if r.fix is not None:
                x, y, z = r.fix.position_m
                r = _replace(r, fix=_replace(r.fix, position_m=(x + 0.45, y, z)))
            out.append(r)
        return out

    env.world.readings = shifted  # type: ignore[method-assign]
    info: dict = {}  # type: ignore[type-arg]
    for _ in range(200):
        *_, terminated, truncated, info = env.step(np.array([0.5, 0.5], dtype=np.float32))
        if terminated or truncated:
            break
    env.close()
    assert info["failure"] == "missed_goal" and not info["is_success"]
