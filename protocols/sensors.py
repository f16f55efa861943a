"""What a small rover's drivers deliver: the readings the onboard state estimator consumes.

These records are data off a wire, not checked values: any field may be missing (``None``) and
any number may be NaN or out of order in time. The constructors therefore validate nothing;
:class:`protocols.estimator.Estimator` decides what of a reading to use and counts what it
refuses. Frames are those of :mod:`protocols.state`: world ENU (x east, y north, z up), body FLU
(x forward, y left, z up). Times are seconds on the one clock the estimator's ``now`` reads.
"""

from __future__ import annotations

from dataclasses import dataclass

from protocols.state import Vec3, Vec4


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
class SensorReading:
    """Everything that arrived at ``time_s`` (arrival time; each part carries its own valid
    time). A part a rover lacks, or that did not come this time, is ``None``."""

    time_s: float
    imu: ImuReading | None = None
    encoders: EncoderReading | None = None
    fix: PositionFix | None = None
    heading: HeadingFix | None = None
    wheel_torques_nm: Vec4 | None = None
