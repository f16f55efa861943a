"""The vehicle-state helpers that the env and the runtime share (protocols.state)."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from protocols.state import StallClock, VehicleState, heading_error, tilt_rad, wrap_angle

REST = VehicleState(
    time_s=0.0,
    position_m=(0.0, 0.0, 0.0),
    velocity_world_m_s=(0.0, 0.0, 0.0),
    velocity_body_m_s=(0.0, 0.0, 0.0),
    angular_velocity_body_rad_s=(0.0, 0.0, 0.0),
    roll_rad=0.0,
    pitch_rad=0.0,
    yaw_rad=0.0,
    wheel_speeds_rad_s=(0.0, 0.0, 0.0, 0.0),
    wheel_torques_nm=(0.0, 0.0, 0.0, 0.0),
)


@pytest.mark.parametrize(
    ("roll_deg", "pitch_deg", "tilt_deg"),
    [(0, 0, 0), (70, 0, 70), (0, -70, 70), (46, 46, 61.15), (50, 40, 60.50), (180, 0, 180)],
)
def test_tilt_combines_roll_and_pitch(roll_deg: float, pitch_deg: float, tilt_deg: float) -> None:
    s = replace(REST, roll_rad=math.radians(roll_deg), pitch_rad=math.radians(pitch_deg))
    assert math.degrees(tilt_rad(s)) == pytest.approx(tilt_deg, abs=0.01)


def test_wrap_and_heading_error() -> None:
    assert wrap_angle(math.pi) == pytest.approx(-math.pi)
    assert wrap_angle(-3 * math.pi / 2) == pytest.approx(math.pi / 2)
    facing_north = replace(REST, yaw_rad=math.pi / 2)
    assert heading_error(facing_north, (1.0, 0.0)) == pytest.approx(-math.pi / 2)  # goal right


def test_stall_clock_counts_driven_still_steps_and_resets_on_motion() -> None:
    clock = StallClock()
    for _ in range(5):
        clock.update(REST, command_fraction=1.0, dt_s=0.1)
    assert clock.stalled_s == pytest.approx(0.5)
    assert clock.update(replace(REST, velocity_world_m_s=(0.05, 0, 0)), 1.0, 0.1) == 0.0
    clock.update(REST, 1.0, 0.1)
    assert clock.update(REST, 0.1, 0.1) == 0.0  # not driven: not stalled
    turning = replace(REST, angular_velocity_body_rad_s=(0.0, 0.0, 0.1))
    assert clock.update(turning, 1.0, 0.1) == 0.0
    slow = StallClock(speed_m_s=0.1)  # the runtime's FS_STUCK_SPEED sets the speed
    assert slow.update(replace(REST, velocity_world_m_s=(0.05, 0, 0)), 1.0, 0.1) == 0.1
