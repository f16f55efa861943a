"""Each failsafe: what trips it, what it does, and its reaction time, measured on the vehicle's
own clock in a 10 Hz control loop like the runtime's (the figures in docs/reliability.md come
from ``pytest tests/runtime/test_failsafes.py -s``, which prints them)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from protocols.contract import ActionMapping
from protocols.mavlink import mavlink2
from protocols.state import VehicleState
from runtime.cli import wheel_command
from runtime.vehicle import RoverVehicle
from tests.runtime.test_vehicle import ack, cmd, driving, of, state, upload, wire

PERIOD_S = 0.1
AUTO, HOLD = 10, 4


def set_param(v: RoverVehicle, name: str, value: float) -> None:
    v.handle(wire(mavlink2.MAVLink_param_set_message(1, 1, name.encode(), value, 9)), 0.0)
    assert v.params[name] == value


def statustexts(out: list[Any]) -> list[str]:
    return [m.text for m in of(out, "STATUSTEXT")]


def run_loop(
    v: RoverVehicle,
    make_state: Callable[[float], VehicleState],
    onset_s: float,
    throttle: float = 1.0,
    until_s: float = 10.0,
) -> tuple[float | None, list[str]]:
    """Step the vehicle at 10 Hz from t = 0.1; returns (time from ``onset_s`` until the first
    failsafe STATUSTEXT, all texts then)."""
    t = PERIOD_S
    while t <= until_s + 1e-9:
        out = v.update(make_state(t), t, throttle) + v.poll(t)
        texts = [x for x in statustexts(out) if x.startswith("Failsafe")]
        if texts:
            return round(t - onset_s, 6), texts
        t = round(t + PERIOD_S, 6)
    return None, []


def tilted(roll_deg: float, t: float) -> VehicleState:
    return replace(state(t=t), roll_rad=math.radians(roll_deg))


def test_roll_over_disarms_within_one_control_period() -> None:
    v = driving(RoverVehicle())
    reaction, texts = run_loop(v, lambda t: tilted(70.0 if t >= 1.0 else 0.0, t), onset_s=1.0)
    print(f"\nroll-over (FS_CRASH_ANGLE 60 deg): reaction {reaction} s")
    assert reaction is not None and reaction <= PERIOD_S
    assert "tilt" in texts[0] and not v.armed and v.mode == HOLD and v.guidance(2.0) is None
    assert v.heartbeat().system_status == 6  # EMERGENCY
    # Still tipped: arming is refused (unless forced), so the wheels stay stopped.
    out = v.handle(cmd(400, 1), 2.0)
    assert ack(out).result == 1 and "tilted" in statustexts(out)[0]
    v.update(tilted(5.0, 2.1), 2.1)
    assert ack(v.handle(cmd(400, 1), 2.1)).result == 0


def test_roll_over_check_uses_the_combined_tilt_and_can_be_turned_off() -> None:
    v = driving(RoverVehicle())
    both = replace(state(t=0.1), roll_rad=math.radians(46), pitch_rad=math.radians(46))
    v.update(both, 0.1)  # 46 deg each way is 61 deg of tilt; either alone is not
    assert not v.armed
    v = driving(RoverVehicle())
    set_param(v, "FS_CRASH_ANGLE", 0.0)
    v.update(tilted(80.0, 0.1), 0.1)
    assert v.armed


def still(t: float) -> VehicleState:
    return state(t=t)


def test_stuck_holds_after_fs_stuck_time() -> None:
    v = driving(RoverVehicle())
    # StallClock (training's stuck criterion too) counts the period that led to the first still
    # state as stalled, so the stall began at the state before it, t = 0.
    reaction, texts = run_loop(v, still, onset_s=0.0)
    print(f"\nstuck (FS_STUCK_TIME 2 s): reaction {reaction} s")
    assert reaction is not None and 2.0 <= reaction <= 2.0 + PERIOD_S
    assert texts == ["Failsafe: stuck, HOLD"] and v.mode == HOLD and v.armed


@pytest.mark.parametrize(
    ("throttle", "make_state"),
    [
        (0.1, still),  # not asked to drive
        (1.0, lambda t: replace(state(t=t), velocity_world_m_s=(0.1, 0.0, 0.0))),  # moving
        (1.0, lambda t: replace(state(t=t), angular_velocity_body_rad_s=(0, 0, 0.5))),  # turning
    ],
)
def test_not_stuck(throttle: float, make_state: Callable[[float], VehicleState]) -> None:
    v = driving(RoverVehicle())
    assert run_loop(v, make_state, 0.0, throttle=throttle, until_s=5.0) == (None, [])
    assert v.mode == AUTO


def test_geofence_holds_on_the_first_state_outside() -> None:
    v = driving(RoverVehicle())
    reaction, texts = run_loop(
        v, lambda t: state(x=20.5 if t >= 1.0 else 0.0, t=t), onset_s=1.0, throttle=0.0
    )
    print(f"\ngeofence (FENCE_MAP_HALF 20 m): reaction {reaction} s")
    assert reaction is not None and reaction <= PERIOD_S and v.mode == HOLD
    assert texts == ["Failsafe: outside the geofence, HOLD"]
    # Radius: (18, 18) is on the map but 25.5 m from home.
    v = driving(RoverVehicle())
    v.update(state(18.0, 18.0, 0.1), 0.1)
    assert v.mode == HOLD and v.system_status == 5
    # AUTO again while still outside: held again on the next state.
    assert ack(v.handle(cmd(176, 1, 10), 0.2)).result == 0
    v.update(state(18.0, 18.0, 0.3), 0.3)
    assert v.mode == HOLD
    out = v.update(state(1.0, 1.0, 0.4), 0.4)
    assert "inside the fence" in statustexts(out)[0]
    v = driving(RoverVehicle())
    set_param(v, "FENCE_ENABLE", 0.0)
    v.update(state(30.0, 30.0, 0.1), 0.1)
    assert v.mode == AUTO


@pytest.mark.parametrize(
    ("xy", "result"),
    [
        ((0.0, 20.5), 10),  # north off the map: INVALID_PARAM5_X (latitude)
        ((20.5, 0.0), 11),  # east off the map: INVALID_PARAM6_Y (longitude)
        ((18.0, 18.0), 14),  # on the map, beyond FENCE_RADIUS: DENIED
    ],
)
def test_missions_beyond_the_fence_are_refused(xy: tuple[float, float], result: int) -> None:
    v = RoverVehicle()
    assert upload(v, [(1.0, 1.0)]) == 0
    before = v.mission_server.mission
    assert upload(v, [(2.0, 0.0), xy]) == result
    assert v.mission_server.mission == before and len(v.executor.waypoints) == 1
    set_param(v, "FENCE_ENABLE", 0.0)
    assert upload(v, [(2.0, 0.0), xy]) == 0


def test_vehicle_link_loss_holds_after_fs_link_timeout() -> None:
    v = driving(RoverVehicle())
    v.update(state(t=1.0), 1.0)
    t, fired = 1.0, None
    while fired is None and t < 5.0:  # the runtime polls about every FS_LINK_TIMEOUT / 2
        t = round(t + 0.05, 6)
        if any("link lost" in x for x in statustexts(v.poll(t))):
            fired = round(t - 1.0, 6)
    print(f"\nvehicle link (FS_LINK_TIMEOUT 0.5 s, polled at 20 Hz): reaction {fired} s")
    assert fired is not None and 0.5 < fired <= 0.55 and v.mode == HOLD
    assert v.system_status == 5


def test_gcs_failsafe_uses_the_wall_clock_not_lockstep_time() -> None:
    """In lockstep ``now`` runs ~10x faster than real time: a GCS beating at 1 Hz of wall time
    is 10 s of ``now`` apart, and must not trip a 5 s FS_GCS_TIMEOUT."""
    v = driving(RoverVehicle())
    set_param(v, "FS_GCS_ENABLE", 1.0)
    beat = wire(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    now = wall = 0.0
    fired = None
    last_beat = 0.0
    while wall < 30.0 and fired is None:
        wall = round(wall + 0.1, 6)
        now = round(now + 1.0, 6)  # 10x real time
        if wall <= 10.0 and wall - last_beat >= 1.0:
            v.handle(beat, now, wall_s=wall)
            last_beat = wall
        v.update(state(t=now), now)
        if any("GCS" in x for x in statustexts(v.poll(now, wall_s=wall))):
            fired = round(wall - last_beat, 6)
    print(f"\nGCS heartbeat (FS_GCS_TIMEOUT 5 s, wall clock): reaction {fired} s")
    assert fired is not None and 5.0 < fired <= 5.1 and last_beat == 10.0
    assert v.mode == HOLD


@pytest.mark.parametrize(
    "action", [[math.nan, 0.0], [0.0, math.inf], [-math.inf, math.nan], [1.0], [1.0, 2.0, 3.0]]
)
def test_a_non_finite_policy_output_gives_no_wheel_command(action: list[float]) -> None:
    assert wheel_command(np.array(action, dtype=np.float32), ActionMapping()) is None


def test_finite_policy_output_is_clipped_to_the_wheel_limit() -> None:
    assert wheel_command(np.array([0.5, -3.0]), ActionMapping()) == (1.0, -2.0)


def test_policy_fault_holds() -> None:
    v = driving(RoverVehicle())
    out = v.policy_fault("output", 1.0)
    assert statustexts(out) == ["Failsafe: policy output not finite, HOLD"]
    assert v.mode == HOLD and v.guidance(1.0) is None and v.failsafes_fired == ["policy"]


def test_parameters_have_documented_defaults() -> None:
    v = RoverVehicle()
    assert {k: v.params[k] for k in (
        "FS_LINK_TIMEOUT", "FS_GCS_ENABLE", "FS_GCS_TIMEOUT", "FS_CRASH_ANGLE", "FS_STUCK_TIME",
        "FS_STUCK_SPEED", "FENCE_ENABLE", "FENCE_MAP_HALF", "FENCE_RADIUS",
    )} == {
        "FS_LINK_TIMEOUT": 0.5, "FS_GCS_ENABLE": 0.0, "FS_GCS_TIMEOUT": 5.0,
        "FS_CRASH_ANGLE": 60.0, "FS_STUCK_TIME": 2.0, "FS_STUCK_SPEED": 0.02,
        "FENCE_ENABLE": 1.0, "FENCE_MAP_HALF": 20.0, "FENCE_RADIUS": 25.0,
    }  # fmt: skip


def test_restored_parameters_are_range_checked() -> None:
    v = RoverVehicle()
    warnings = v.load_params({"FS_LINK_TIMEOUT": 2.0, "FENCE_RADIUS": -1.0, "NOPE": 1.0})
    assert v.params["FS_LINK_TIMEOUT"] == 2.0 and v.params["FENCE_RADIUS"] == 25.0
    assert len(warnings) == 2


def _at_rest(t0: float, fix: bool) -> list[Any]:
    """One control period's readings of a rover at rest at the origin: IMU and encoders at
    100 Hz, and a fix valid 0.1 s before the period's end (none during an outage)."""
    from protocols.sensors import EncoderReading, ImuReading, PositionFix, SensorReading

    out = []
    for k in range(1, 11):
        t = round(t0 + k * 0.01, 6)
        out.append(
            SensorReading(
                t,
                imu=ImuReading(t, (0.0, 0.0, 0.0), (0.0, 0.0, 9.81)),
                encoders=EncoderReading(t, (0.0, 0.0, 0.0, 0.0)),
                fix=PositionFix(round(t - 0.1, 6), (0.0, 0.0, 0.1), 0.015)
                if fix and k == 10
                else None,
            )
        )
    return out


def test_an_unusable_estimate_holds_the_rover_refuses_auto_and_clears() -> None:
    """A fix outage on a profile that needs fixes: the estimator reports no_fix after its
    max_fix_gap_s and the rover HOLDs; AUTO is refused until fixes are back."""
    from protocols.estimator import EstimatorSettings
    from protocols.onboard import OnboardState

    onboard = OnboardState(EstimatorSettings(max_fix_gap_s=2.0))
    onboard.reset(0.0)
    v = RoverVehicle()
    outage = (3.0, 8.0)

    def period(t: float) -> list[Any]:
        fix = not outage[0] <= t < outage[1]
        estimate = onboard.update(_at_rest(round(t - PERIOD_S, 6), fix), t)
        return v.update(estimate, t, 0.0, onboard.health, onboard.last_fix) + v.poll(t)

    period(0.1)
    assert upload(v, [(2.0, 0.0)]) == 0
    assert ack(v.handle(cmd(400, 1), 0.1)).result == 0
    assert ack(v.handle(cmd(176, 1, AUTO), 0.1)).result == 0
    t, reaction, texts = 0.2, None, []
    while t < 7.0:
        texts = [x for x in statustexts(period(t)) if x.startswith("Failsafe")]
        if texts:
            reaction = round(t - outage[0], 6)
            break
        t = round(t + PERIOD_S, 6)
    print(f"\nestimate (no fix, max_fix_gap_s 2 s): reaction {reaction} s after the outage began")
    # The last fix before the outage was valid 0.1 s before it; the gap counts from there.
    assert reaction is not None and 1.8 <= reaction <= 2.0 + PERIOD_S
    assert "no_fix" in texts[0] and v.mode == HOLD and v.guidance(t) is None
    assert v.heartbeat().system_status == 5  # CRITICAL
    gps = v._telemetry(mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT, t)
    assert gps.fix_type == mavlink2.GPS_FIX_TYPE_NO_FIX
    status = v._telemetry(mavlink2.MAVLINK_MSG_ID_ESTIMATOR_STATUS, t)
    assert not status.flags & mavlink2.ESTIMATOR_POS_HORIZ_ABS
    out = v.handle(cmd(176, 1, AUTO), t)
    assert ack(out).result == mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
    assert "estimate unusable (no_fix)" in statustexts(out)[0]
    cleared = []
    while t < 9.0:
        t = round(t + PERIOD_S, 6)
        cleared += statustexts(period(t))
    assert "Failsafe cleared: estimate" in cleared
    gps = v._telemetry(mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT, t)
    assert gps.fix_type == mavlink2.GPS_FIX_TYPE_RTK_FIXED and gps.h_acc == 15
    status = v._telemetry(mavlink2.MAVLINK_MSG_ID_ESTIMATOR_STATUS, t)
    assert status.flags & mavlink2.ESTIMATOR_POS_HORIZ_ABS and status.pos_horiz_ratio < 0.2
    assert ack(v.handle(cmd(176, 1, AUTO), t)).result == 0 and v.guidance(t) is not None


def test_the_estimate_failsafe_can_be_turned_off_and_follows_fs_ekf_pos() -> None:
    from protocols.onboard import OnboardState

    onboard = OnboardState()
    onboard.reset(0.0)
    estimate = onboard.update(_at_rest(0.0, fix=True), 0.1)
    v = driving(RoverVehicle())
    assert v.update(estimate, 0.1, 1.0, onboard.health, onboard.last_fix) == []
    set_param(v, "FS_EKF_POS", 2**-7)  # 7.8 mm: tighter than the 1.5 cm fix
    out = v.update(estimate, 0.2, 1.0, onboard.health, onboard.last_fix)
    assert "position_std" in statustexts(out)[0] and v.mode == HOLD
    v = driving(RoverVehicle())
    set_param(v, "FS_EKF_ACTION", 0.0)
    set_param(v, "FS_EKF_POS", 2**-7)
    assert v.update(estimate, 0.1, 1.0, onboard.health, onboard.last_fix) == []
    assert v.guidance(0.1) is not None
