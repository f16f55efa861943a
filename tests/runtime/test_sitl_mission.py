"""The closed loop over real UDP: ppmc-sim + ppmc-runtime + a plain pymavlink ground station.

Lockstep makes the whole stack deterministic, so besides "every waypoint is reached" the
trajectory through the stack is compared with the in-process env running the same ONNX policy.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest

from protocols.mavlink import RoverMode, mavlink2
from sim_vehicle.stack import as_commanded, as_flown, stack

pytestmark = [pytest.mark.slow, pytest.mark.sim]

# the exported recovery of the from-scratch recipe (configs/from_scratch.yaml)
FROM_SCRATCH_RECOVERY = (
    '{"maneuvers": [[[-1, -1, 2.5], [-1, 1, 1]]], "progress_window_s": 20, '
    '"stuck_trigger_s": 1, "mirror_stalled_s": 0.5}'
)


def _read_log(path: Path) -> list[dict[str, float]]:
    with path.open() as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def _start(gcs, waypoints) -> None:  # type: ignore[no-untyped-def]
    """Upload the mission, arm and switch to AUTO, each accepted."""
    assert gcs.upload(waypoints) == mavlink2.MAV_RESULT_ACCEPTED
    assert gcs.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink2.MAV_RESULT_ACCEPTED
    auto = RoverMode.AUTO  # ArduPilot's number, as MAVProxy sends it
    assert gcs.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, auto) == mavlink2.MAV_RESULT_ACCEPTED


def _fly(gcs, waypoints, timeout_s: float = 60.0):  # type: ignore[no-untyped-def]
    _start(gcs, waypoints)
    return gcs.wait(
        "MISSION_CURRENT", lambda m: m.mission_state == mavlink2.MISSION_STATE_COMPLETE, timeout_s
    )


@pytest.mark.parametrize("profile", ["field", "paper"])
def test_mission_reaches_every_waypoint(
    p_controller_onnx: Path, tmp_path: Path, profile: str
) -> None:
    """On field the runtime flies on its sensors alone (no exact state on the wire); on paper
    on the exact state (--state-source truth, as ppmc-sitl starts it there)."""
    waypoints = [(2.0, 1.0), (0.5, 2.5), (-0.5, 1.5)]
    log = tmp_path / "path.csv"
    sim_args = ("--map", "1", "--log", str(log), "--sim-profile", profile)
    with stack(p_controller_onnx, sim_args) as (gcs, results):
        complete = _fly(gcs, waypoints)
        reached = [m.seq for m in gcs.seen if m.get_type() == "MISSION_ITEM_REACHED"]
        heartbeat = gcs.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 1)
        gcs.pump(0.6)  # the 2 Hz GPS_RAW_INT, where there is one
    fixes = [m for m in gcs.seen if m.get_type() == "GPS_RAW_INT"]
    assert bool(fixes) == (profile == "field")
    source = "truth" if profile == "paper" else "sensors"
    assert f"state from {source}" in results["runtime"][1]
    assert reached == [0, 1, 2]
    assert complete.seq == 2 and complete.total == 3
    assert heartbeat.custom_mode == 4  # HOLD after completion
    rows = _read_log(log)
    # The ground truth passes through every waypoint's 0.5 m box, in order.
    row = 0
    for gx, gy in waypoints:
        while not (abs(rows[row]["x_m"] - gx) <= 0.5 and abs(rows[row]["y_m"] - gy) <= 0.5):
            row += 1
            assert row < len(rows), f"the logged path never reaches {(gx, gy)}"
    assert results["runtime"][0] == 0 and results["sim"][0] == 0


def _env_trajectory(
    model: Path,
    waypoints: list[tuple[float, float]],
    start: tuple[float, float, float],
    idle_steps: int,
    through_pwm: bool,
    steps: int | None = None,
    profile: str = "field",
) -> np.ndarray:
    """(x, y) after each policy step of the in-process env, optionally replaying what the wire
    does: ``idle_steps`` neutral steps before the mission, actions quantized to 1 us PWM and
    waypoints quantized to degE7. ``steps``: drive that many steps with the fail criteria off
    (a policy that does not seek the goal); None: until the mission succeeds."""
    from protocols.contract import PolicyContract
    from trainer.env import CloverPpmcEnv

    if through_pwm:
        waypoints = [as_flown(x, y) for x, y in waypoints]
    session = ort.InferenceSession(str(model), providers=["CPUExecutionProvider"])
    contract = PolicyContract.from_metadata(session.get_modelmeta().custom_metadata_map)
    fails_off = {"stuck_time_s": 0.0, "max_turn_rad": 1e9} if steps is not None else {}
    env = CloverPpmcEnv(
        map="1",
        layout=contract.layout_name,
        recovery=contract.recovery,
        sim_profile=profile,
        **fails_off,
    )
    try:
        obs, _ = env.reset(
            options={
                "waypoints": waypoints,
                "yaw_rad": start[2],
                "start_xy_m": start[:2],
                "sensor_seed": 0,  # ppmc-sim's default --sensor-seed
            }
        )
        for _ in range(idle_steps):
            obs, *_ = env.step(np.zeros(2, dtype=np.float32))
        if env._recovery:  # the runtime's starts afresh with the mission, not with the sim
            env._recovery.reset()
        path = []
        for _ in range(steps or 3000):
            action = session.run(None, {"obs": obs[None]})[0][0]
            if through_pwm:
                action = as_commanded(action)
            obs, _, terminated, truncated, info = env.step(action)
            path.append(info["position_m"][:2])
            if steps is None and (terminated or truncated):
                assert info["is_success"], info
                break
        return np.array(path)
    finally:
        env.close()


@pytest.mark.parametrize("start", [(0.0, 0.0, 0.0), (0.5, -0.5, 0.8)])
def test_lockstep_trajectory_matches_the_env(
    p_controller_onnx: Path, tmp_path: Path, start: tuple[float, float, float]
) -> None:
    waypoints = [(2.0, 1.0), (0.5, 2.5)]
    log = tmp_path / "path.csv"
    sim_args = (
        "--map", "1", "--log", str(log),
        "--start-x", str(start[0]), "--start-y", str(start[1]), "--start-yaw", str(start[2]),
    )  # fmt: skip
    with stack(p_controller_onnx, sim_args) as (gcs, _):
        _fly(gcs, [(x, y) for x, y in waypoints])
    rows = _read_log(log)
    driving = [i for i, r in enumerate(rows) if (r["left_rad_s"], r["right_rad_s"]) != (0, 0)]
    first = driving[0]
    stack_path = np.array([(r["x_m"], r["y_m"]) for r in rows[first:]])

    # The wire's own effects replayed in the env: the stack must then match it exactly.
    replay = _env_trajectory(p_controller_onnx, waypoints, start, first - 1, through_pwm=True)
    assert len(driving) == len(replay)
    replay_error = np.abs(stack_path[: len(replay)] - replay).max()
    # The plain env episode: no idle time before the mission, unquantized actions.
    plain = _env_trajectory(p_controller_onnx, waypoints, start, 0, through_pwm=False)
    n = min(len(plain), len(stack_path))
    plain_error = np.abs(stack_path[:n] - plain[:n]).max()
    # Not asserted: the wire's inputs (a few idle steps of settling, 1 us PWM, ~1 cm degE7
    # waypoints) are real differences, and this test policy's switch to turning in place
    # amplifies them (a few mm to ~12 cm measured). The stack itself must add nothing.
    print(f"parity: replay {replay_error:.3g} m, plain env {plain_error:.3g} m, idle {first - 1}")
    assert replay_error < 1e-6
    assert math.dist(stack_path[len(replay) - 1], waypoints[-1]) < 0.75


@pytest.mark.parametrize(
    "recovery",
    [None, "{}", FROM_SCRATCH_RECOVERY],
    ids=["policy", "policy+recovery", "policy+from-scratch-recovery"],
)
def test_the_runtime_keeps_the_stall_clock_as_the_env_does(
    tmp_path: Path, recovery: str | None
) -> None:
    """An ego-21 policy that acts on nothing but the stall clock: the stack's path equals the
    env's only if the runtime's clock is the env's, step for step. With a stall recovery in
    its contract, only if the runtime also runs the recovery as the env does: its maneuvers, or
    with the from-scratch recipe's options the progress watch's drive toward the waypoint."""
    from protocols.recovery import RecoverySettings
    from tests.policy_fixture import write_stall_escape_onnx

    settings = None if recovery is None else RecoverySettings.from_json(recovery)
    model = write_stall_escape_onnx(tmp_path / "stall.onnx", settings)
    log = tmp_path / "path.csv"
    with stack(model, ("--map", "1", "--log", str(log))) as (gcs, _):
        _start(gcs, [(8.0, 8.0)])
        gcs.wait("GLOBAL_POSITION_INT", lambda m: m.time_boot_ms > 40_000, timeout_s=60)
    texts = [m.text for m in gcs.seen if m.get_type() == "STATUSTEXT"]
    acted = [t for t in texts if t.startswith(("Stalled: recovery maneuver", "No progress:"))]
    assert bool(acted) == (recovery is not None), texts
    rows = _read_log(log)
    driving = [i for i, r in enumerate(rows) if (r["left_rad_s"], r["right_rad_s"]) != (0, 0)]
    first = driving[0]
    assert driving == list(range(first, first + len(driving)))
    stack_path = np.array([(r["x_m"], r["y_m"]) for r in rows[first : first + len(driving)]])
    replay = _env_trajectory(
        model, [(8.0, 8.0)], (0.0, 0.0, 0.0), first - 1, through_pwm=True, steps=len(driving)
    )
    # The clock mattered: a rover always fed 0 would pivot in place (0.5, 0) and stay put
    # (on field's lagging motors the escapes cover 0.29-0.4 m in these 40 s).
    assert len(driving) > 300 and math.dist(stack_path[0], stack_path[-1]) > 0.2
    assert np.abs(stack_path - replay).max() < 1e-6


@pytest.mark.parametrize("profile", ["field", "paper"])
def test_the_runtime_observes_the_ground_scan_as_the_env_does(tmp_path: Path, profile: str) -> None:
    """An ego-36 policy that steers on nothing but the ground scan: over real UDP the scans go
    from ppmc-sim's terrain sensor (on paper, the exact scan beside the exact state) in its JSON
    replies to the runtime's observation, and the stack's path equals the env's only if each
    observed scan is the env's, bit for bit."""
    from tests.policy_fixture import write_ground_steer_onnx

    model = write_ground_steer_onnx(tmp_path / "ground.onnx")
    log = tmp_path / "path.csv"
    sim_args = ("--map", "1", "--log", str(log), "--sim-profile", profile)
    with stack(model, sim_args) as (gcs, results):
        _start(gcs, [(8.0, 8.0)])
        gcs.wait("GLOBAL_POSITION_INT", lambda m: m.time_boot_ms > 25_000, timeout_s=60)
    texts = [m.text for m in gcs.seen if m.get_type() == "STATUSTEXT"]
    assert not any(t.startswith("Failsafe") for t in texts), texts
    assert "ground scans refused 0" in results["runtime"][2]
    rows = _read_log(log)
    driving = [i for i, r in enumerate(rows) if (r["left_rad_s"], r["right_rad_s"]) != (0, 0)]
    first = driving[0]
    stack_rows = rows[first : first + len(driving)]
    stack_path = np.array([(r["x_m"], r["y_m"]) for r in stack_rows])
    replay = _env_trajectory(
        model,
        [(8.0, 8.0)],
        (0.0, 0.0, 0.0),
        first - 1,
        through_pwm=True,
        steps=len(driving),
        profile=profile,
    )
    # The scan mattered: straight ahead the two sides' commands would be equal.
    steer = max(abs(r["left_rad_s"] - r["right_rad_s"]) for r in stack_rows)
    assert len(driving) > 150 and steer > 0.2, steer
    assert np.abs(stack_path - replay).max() < 1e-6


def test_without_a_ground_scan_an_ego36_policy_holds(tmp_path: Path) -> None:
    """With the terrain sensor out from the start (``--perturb ground_outage_s``) no scan comes:
    the runtime does not drive an ego-36 policy blind but HOLDs at once, saying why."""
    from tests.policy_fixture import write_ground_steer_onnx

    model = write_ground_steer_onnx(tmp_path / "ground.onnx")
    sim_args = ("--map", "1", "--perturb", "ground_outage_s=0,1000")
    with stack(model, sim_args) as (gcs, _):
        _start(gcs, [(8.0, 8.0)])
        # the failsafe fires on the first driving period: maybe before the command's ACK
        said = [m for m in gcs.seen if m.get_type() == "STATUSTEXT" and "Failsafe" in m.text]
        text = said[0] if said else gcs.wait("STATUSTEXT", lambda m: "Failsafe" in m.text)
        hold = gcs.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 1)
        position = gcs.wait("LOCAL_POSITION_NED", lambda m: True)
    assert text.text == "Failsafe: policy ground scan not finite, HOLD"
    assert hold.custom_mode == 4
    assert math.hypot(position.x, position.y) < 0.05


def test_a_runtime_on_its_sensors_against_paper_says_they_are_missing(
    p_controller_onnx: Path,
) -> None:
    """paper sends the exact state and a ground scan, none of the IMU and encoder readings the
    estimator needs: a runtime told to use its sensors says so (the scan does not count)."""
    sim_args = ("--map", "1", "--sim-profile", "paper")
    with stack(p_controller_onnx, sim_args, ("--state-source", "sensors")) as (gcs, results):
        gcs.wait("SYS_STATUS", lambda m: True)
    assert "frames without IMU or encoder readings" in results["runtime"][2]


def test_a_fix_outage_trips_the_estimate_failsafe_over_real_udp(
    p_controller_onnx: Path, tmp_path: Path
) -> None:
    """field with the RTK fix lost from t = 4 s and an estimator that allows 2 s without one:
    the runtime, on its sensors alone, drives, then HOLDs with the failsafe's STATUSTEXT and
    reports the lost fix in GPS_RAW_INT; the replies carried no exact state."""
    sim_args = ("--map", "1", "--perturb", "fix_outage_s=4,1000")
    with stack(p_controller_onnx, sim_args, ("--estimator", "max_fix_gap_s=2")) as (gcs, res):
        gcs.wait("GPS_RAW_INT", lambda m: m.fix_type == mavlink2.GPS_FIX_TYPE_RTK_FIXED)
        _start(gcs, [(8.0, 0.0)])
        text = gcs.wait(
            "STATUSTEXT", lambda m: m.text.startswith("Failsafe: estimate"), timeout_s=60
        )
        hold = gcs.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 1)
        lost = gcs.wait("GPS_RAW_INT", lambda m: m.fix_type == mavlink2.GPS_FIX_TYPE_NO_FIX)
        status = gcs.wait("ESTIMATOR_STATUS", lambda m: True)
        refused = gcs.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, 10)
    assert "no_fix" in text.text and text.severity == mavlink2.MAV_SEVERITY_CRITICAL
    assert hold.custom_mode == 4 and hold.system_status == mavlink2.MAV_STATE_CRITICAL
    assert lost.fix_type == mavlink2.GPS_FIX_TYPE_NO_FIX
    assert not status.flags & mavlink2.ESTIMATOR_POS_HORIZ_ABS
    assert refused == mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
    positions = [m for m in gcs.seen if m.get_type() == "LOCAL_POSITION_NED"]
    assert max(m.y for m in positions) > 0.2  # it drove east on the estimate before the outage
    code, _, err = res["runtime"]
    assert code == 0 and "estimator:" in err and "fix_accepted" in err
