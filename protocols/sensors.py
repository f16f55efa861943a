"""What a small rover's drivers deliver: the readings the onboard state estimator consumes.

These records are data off a wire, not checked values: any field may be missing (``None``) and
any number may be NaN or out of order in time. The constructors therefore validate nothing;
:class:`protocols.estimator.Estimator` decides what of a reading to use and counts what it
refuses. Frames are those of :mod:`protocols.state`: world ENU (x east, y north, z up), body FLU
(x forward, y left, z up). Times are seconds on the one clock the estimator's ``now`` reads.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from protocols.state import Vec2, Vec3, Vec4, VehicleState

GROUND_SCAN_FAN: tuple[tuple[float, int], ...] = tuple(
    (r_m, a_deg) for r_m in (0.4, 0.8, 1.2) for a_deg in (-60, -30, 0, 30, 60)
)
"""Where a :class:`GroundScan` is sampled, as (distance m, angle deg) from the rover in its
heading frame: 0.4, 0.8 and 1.2 m out (about 1.3 to 4 body lengths), 60 deg to either side of
its heading (positive to the left), so the slope it is about to climb and the ground it could
turn to."""

GROUND_SCAN_POINTS_M: tuple[Vec2, ...] = tuple(
    (r_m * math.cos(math.radians(a_deg)), r_m * math.sin(math.radians(a_deg)))
    for r_m, a_deg in GROUND_SCAN_FAN
)
"""The fan's points in the heading frame (x forward, y left), m."""


def ground_scan_points(state: VehicleState) -> list[Vec2]:
    """Where a rover at ``state`` samples its ground scan, in world (x, y) m.

    The heading frame turns with the yaw alone, so the scan is level whatever the rover's roll
    and pitch (a terrain sensor's elevation map is gravity-aligned with the IMU's attitude)."""
    x, y = state.position_m[0], state.position_m[1]
    c, s = math.cos(state.yaw_rad), math.sin(state.yaw_rad)
    return [(x + c * px - s * py, y + s * px + c * py) for px, py in GROUND_SCAN_POINTS_M]


@dataclass(frozen=True)
class ImuReading:
    """One IMU sample, body frame.

    ``accel_m_s2`` is specific force (what an accelerometer measures: acceleration minus
    gravity), so a rover at rest on flat ground reads about (0, 0, +9.81).
    """

    time_s: float
    gyro_rad_s: Vec3
    accel_m_s2: Vec3


@dataclass(frozen=True)
class EncoderReading:
    """Wheel speeds, front-left, rear-left, front-right, rear-right (as ``VehicleState``)."""

    time_s: float
    wheel_speeds_rad_s: Vec4


@dataclass(frozen=True)
class PositionFix:
    """A position fix (RTK or other GNSS projected to local ENU, or any absolute positioning).

    ``time_s`` is when the fix was valid, which precedes its arrival by the receiver's latency;
    ``std_m`` is the receiver's one-sigma accuracy, applied to each axis.
    """

    time_s: float
    position_m: Vec3
    std_m: float


@dataclass(frozen=True)
class HeadingFix:
    """An absolute heading (dual-antenna GNSS, sun sensor, compass): yaw counter-clockwise from
    +x east, valid at ``time_s``, with its one-sigma accuracy."""

    time_s: float
    yaw_rad: float
    std_rad: float


@dataclass(frozen=True)
class GroundScan:
    """The ground around the rover from its terrain sensor (stereo hazard cameras or a lidar
    and the elevation map made from them): one height per point of
    :data:`GROUND_SCAN_POINTS_M`, each the ground there minus the ground under the rover, valid
    at ``time_s``."""

    time_s: float
    heights_m: tuple[float, ...]


@dataclass(frozen=True)
class SensorReading:
    """Everything that arrived at ``time_s`` (arrival time; each part carries its own valid
    time). A part a rover lacks, or that did not come this time, is ``None``."""

    time_s: float
    imu: ImuReading | None = None
    encoders: EncoderReading | None = None
    fix: PositionFix | None = None
    heading: HeadingFix | None = None
    wheel_torques_nm: Vec4 | None = None
    ground: GroundScan | None = None
