"""The vehicle-state record and the rules both sides read from it.

The trainer's env and the onboard runtime each keep their own copy of these, fed by their own
clock: :class:`VehicleState` (what the rover knows about itself), angle wrapping and the heading
error to a goal, :class:`StallClock` (driven but not moving: the ``ego-21`` observation, the
env's stuck criterion and the runtime's stuck failsafe) and :func:`tilt_rad` (the env's
roll-over criterion and the runtime's roll-over failsafe). Defining each once here keeps the
criteria a policy is trained against equal to the ones the vehicle enforces.

Frames: local ENU (x east, y north, z up), yaw counter-clockwise from +x; the body frame is
x forward, y left, z up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]
Vec4 = tuple[float, float, float, float]


@dataclass(frozen=True)
class VehicleState:
    """What the rover knows about itself at one instant (simulator or real sensors).

    Wheel order is front-left, rear-left, front-right, rear-right (left pair, then right pair).
    """

    time_s: float
    position_m: Vec3
    velocity_world_m_s: Vec3
    velocity_body_m_s: Vec3
    angular_velocity_body_rad_s: Vec3
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    wheel_speeds_rad_s: Vec4
    wheel_torques_nm: Vec4

    def is_finite(self) -> bool:
        values = (
            self.time_s,
            *self.position_m,
            *self.velocity_world_m_s,
            *self.velocity_body_m_s,
            *self.angular_velocity_body_rad_s,
            self.roll_rad,
            self.pitch_rad,
            self.yaw_rad,
            *self.wheel_speeds_rad_s,
            *self.wheel_torques_nm,
        )
        return all(map(math.isfinite, values))  # no generator: this runs at every step


def wrap_angle(angle_rad: float) -> float:
    """Wrap to [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def heading_error(state: VehicleState, goal_xy_m: Vec2) -> float:
    """Angle from the heading to the direction of the goal, in [-pi, pi); positive = left."""
    dx = goal_xy_m[0] - state.position_m[0]
    dy = goal_xy_m[1] - state.position_m[1]
    return wrap_angle(math.atan2(dy, dx) - state.yaw_rad)


def tilt_rad(state: VehicleState) -> float:
    """Angle between the body's up axis and the world's: one number for roll and pitch.

    The roll-over criterion compares this with its limit. Rolled 46 deg and pitched 46 deg, the
    chassis leans 61 deg, which neither angle alone shows.
    """
    c = math.cos(state.roll_rad) * math.cos(state.pitch_rad)
    return math.acos(max(-1.0, min(1.0, c)))


STALL_COMMAND_FRACTION = 0.2
"""Fraction of top wheel speed above which the rover counts as driven. ArduPilot's crash check
uses 5 % throttle; a skid-steer policy creeping at 5 % barely moves on rough ground, so a
higher bar keeps slow careful driving from reading as stalled."""
STALL_SPEED_M_S = 0.02
"""Ground speed below which a driven rover is not moving."""
STALL_YAW_RATE_RAD_S = 0.08
"""A rover turning faster than this is turning in place, not stalled (ArduPilot's value)."""


@dataclass
class StallClock:
    """How long the rover has been driven without moving: some wheel commanded at
    >= ``STALL_COMMAND_FRACTION`` of top speed, yet ground speed < ``speed_m_s`` and yaw rate
    < ``STALL_YAW_RATE_RAD_S``. Update it once per control step with the command that produced
    ``state``; a step that moves or is not driven resets it."""

    speed_m_s: float = STALL_SPEED_M_S
    stalled_s: float = 0.0

    def update(self, state: VehicleState, command_fraction: float, dt_s: float) -> float:
        """``command_fraction``: the larger wheel command / top wheel speed (0..1)."""
        vx, vy, _ = state.velocity_world_m_s
        moving = (
            math.hypot(vx, vy) >= self.speed_m_s
            or abs(state.angular_velocity_body_rad_s[2]) >= STALL_YAW_RATE_RAD_S
        )
        driven = command_fraction >= STALL_COMMAND_FRACTION
        self.stalled_s = self.stalled_s + dt_s if driven and not moving else 0.0
        return self.stalled_s

    def reset(self) -> None:
        self.stalled_s = 0.0
