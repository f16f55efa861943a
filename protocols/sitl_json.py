"""Codec for ArduPilot's SITL "JSON" physics backend (``libraries/SITL/examples/JSON``).

The runtime (or a real ArduPilot Rover SITL) sends a binary servo packet per physics frame; the
simulator answers with one JSON object of vehicle state. Keeping to this existing convention
lets the same simulator be driven by ArduPilot itself. This module only encodes and decodes:
frames are as on the wire (NED, body FRD), and the ENU conversion is the caller's.

Servo packet, little-endian ``<HHI16H>``: magic 18458, ``frame_rate`` (Hz; the step the physics
should take), ``frame_count`` (+1 per frame; a repeat means a resend, a drop to a lower value a
restarted autopilot, which lets the physics reset the vehicle), 16 PWM values in microseconds.
A 32-channel form uses magic 29569 and ``<HHI32H>``. Skid steer as in ArduPilot Rover:
channel 1 (index 0) = left wheel pair, channel 3 (index 2) = right wheel pair, 1000..2000 us
mapping linearly to a normalized command in [-1, 1] (1500 = stop, 0 = channel not driven).

State reply: ``"\\n" + JSON object + "\\n"`` with the keys documented on ``StateReply``.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from protocols.sensors import (
    GROUND_SCAN_POINTS_M,
    EncoderReading,
    GroundScan,
    HeadingFix,
    ImuReading,
    PositionFix,
    SensorReading,
)
from protocols.state import Vec3, Vec4, VehicleState

SERVO_MAGIC_16 = 18458
SERVO_MAGIC_32 = 29569
_SERVO_STRUCTS = {
    SERVO_MAGIC_16: struct.Struct("<HHI16H"),
    SERVO_MAGIC_32: struct.Struct("<HHI32H"),
}
_MAGIC_BY_CHANNELS = {16: SERVO_MAGIC_16, 32: SERVO_MAGIC_32}

LEFT_CHANNEL_INDEX = 0
RIGHT_CHANNEL_INDEX = 2
PWM_MIN_US = 1000
PWM_NEUTRAL_US = 1500
PWM_MAX_US = 2000


class SitlProtocolError(ValueError):
    """A packet or state reply that does not follow the SITL JSON protocol."""


def pwm_to_command(pwm_us: int) -> float:
    """Normalized command in [-1, 1]; 0 us (an undriven channel) reads as 0 (stop)."""
    if pwm_us == 0:
        return 0.0
    span = (PWM_MAX_US - PWM_MIN_US) / 2
    return min(1.0, max(-1.0, (pwm_us - PWM_NEUTRAL_US) / span))


def command_to_pwm(command: float) -> int:
    """PWM in microseconds for a normalized command, clipped to [-1, 1]."""
    if not math.isfinite(command):
        raise ValueError(f"command must be finite, got {command!r}")
    span = (PWM_MAX_US - PWM_MIN_US) / 2
    return round(PWM_NEUTRAL_US + span * min(1.0, max(-1.0, command)))


@dataclass(frozen=True)
class ServoPacket:
    """One autopilot -> physics frame."""

    frame_rate_hz: int
    frame_count: int
    pwm_us: tuple[int, ...]
    """16 or 32 channels, microseconds."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "pwm_us", tuple(self.pwm_us))
        if not 0 <= self.frame_rate_hz <= 0xFFFF:
            raise ValueError(f"frame_rate_hz must fit uint16, got {self.frame_rate_hz!r}")
        if not 0 <= self.frame_count <= 0xFFFFFFFF:
            raise ValueError(f"frame_count must fit uint32, got {self.frame_count!r}")
        if len(self.pwm_us) not in _MAGIC_BY_CHANNELS:
            raise ValueError(f"pwm_us must have 16 or 32 channels, got {len(self.pwm_us)}")
        for i, pwm in enumerate(self.pwm_us):
            if not isinstance(pwm, int) or not 0 <= pwm <= 0xFFFF:
                raise ValueError(f"pwm_us[{i}] must be an integer in [0, 65535], got {pwm!r}")

    @classmethod
    def from_commands(
        cls, left: float, right: float, frame_rate_hz: int, frame_count: int
    ) -> ServoPacket:
        """A 16-channel packet driving the left/right pairs; other channels at neutral."""
        pwm = [PWM_NEUTRAL_US] * 16
        pwm[LEFT_CHANNEL_INDEX] = command_to_pwm(left)
        pwm[RIGHT_CHANNEL_INDEX] = command_to_pwm(right)
        return cls(frame_rate_hz, frame_count, tuple(pwm))

    @property
    def left_command(self) -> float:
        return pwm_to_command(self.pwm_us[LEFT_CHANNEL_INDEX])

    @property
    def right_command(self) -> float:
        return pwm_to_command(self.pwm_us[RIGHT_CHANNEL_INDEX])

    def encode(self) -> bytes:
        magic = _MAGIC_BY_CHANNELS[len(self.pwm_us)]
        return _SERVO_STRUCTS[magic].pack(magic, self.frame_rate_hz, self.frame_count, *self.pwm_us)

    @classmethod
    def decode(cls, data: bytes) -> ServoPacket:
        if len(data) < 2:
            raise SitlProtocolError(f"servo packet too short: {len(data)} bytes")
        (magic,) = struct.unpack_from("<H", data)
        layout = _SERVO_STRUCTS.get(magic)
        if layout is None:
            raise SitlProtocolError(
                f"servo packet magic {magic} is neither {SERVO_MAGIC_16} nor {SERVO_MAGIC_32}"
            )
        if len(data) != layout.size:
            raise SitlProtocolError(
                f"servo packet with magic {magic} must be {layout.size} bytes, got {len(data)}"
            )
        _, frame_rate_hz, frame_count, *pwm = layout.unpack(data)
        return cls(frame_rate_hz, frame_count, tuple(pwm))


_MANDATORY = ("timestamp", "imu")
_KNOWN = {
    *_MANDATORY,
    "position",
    "velocity",
    "attitude",
    "quaternion",
    "wheel_speeds_rad_s",
    "wheel_torques_nm",
}


def _vector(name: str, value: Any, length: int) -> tuple[float, ...]:
    if not isinstance(value, Sequence) or isinstance(value, str) or len(value) != length:
        raise ValueError(f"{name} must be a list of {length} numbers, got {value!r}")
    for v in value:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ValueError(f"{name} must hold {length} finite numbers, got {value!r}")
    return tuple(float(v) for v in value)


@dataclass(frozen=True)
class StateReply:
    """One physics -> autopilot state message. JSON keys in brackets.

    ArduPilot's mandatory fields: [timestamp] s of physics time, absolute (lockstep: the
    autopilot advances its clock by the change); [imu.gyro] rad/s, body FRD; [imu.accel_body]
    m/s^2 specific force, body FRD (so about (0, 0, -9.81) at rest, level); [position] m, NED
    from the origin; [velocity] m/s, NED; and [attitude] roll, pitch, yaw rad (NED, yaw from
    north) and/or [quaternion] w, x, y, z body-to-NED; the quaternion wins if both are given.
    Position, velocity and attitude are the simulator's exact state (ArduPilot makes its own
    GPS and compass from them): a reply carries all three or none (``ppmc-sim`` sends them only
    when asked for the truth; the rover's sensors travel under ``SENSORS_KEY``).

    PPMC's extra keys, ignored by ArduPilot: [wheel_speeds_rad_s] and [wheel_torques_nm], four
    each, in the order front-left, rear-left, front-right, rear-right (``protocols.contract``).
    Any other keys (ArduPilot's optional rng_1, battery, ...) travel in ``extra`` untouched.
    """

    timestamp_s: float
    gyro_rad_s: Vec3
    accel_body_m_s2: Vec3
    position_ned_m: Vec3 | None = None
    velocity_ned_m_s: Vec3 | None = None
    attitude_rad: Vec3 | None = None
    quaternion: Vec4 | None = None
    wheel_speeds_rad_s: Vec4 | None = None
    wheel_torques_nm: Vec4 | None = None
    extra: Mapping[str, Any] = field(default_factory=dict, hash=False)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.timestamp_s) and self.timestamp_s >= 0):
            raise ValueError(f"timestamp_s must be finite and >= 0, got {self.timestamp_s!r}")
        for name in ("gyro_rad_s", "accel_body_m_s2"):
            object.__setattr__(self, name, _vector(name, getattr(self, name), 3))
        for name, length in (
            ("position_ned_m", 3),
            ("velocity_ned_m_s", 3),
            ("attitude_rad", 3),
            ("quaternion", 4),
            ("wheel_speeds_rad_s", 4),
            ("wheel_torques_nm", 4),
        ):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, _vector(name, value, length))
        truth = (
            self.position_ned_m is not None,
            self.velocity_ned_m_s is not None,
            self.attitude_rad is not None or self.quaternion is not None,
        )
        if any(truth) and not all(truth):
            raise ValueError(
                "position, velocity and attitude (or quaternion) come together or not at all"
            )
        if self.quaternion is not None and math.hypot(*self.quaternion) < 1e-6:
            raise ValueError(f"quaternion must not be zero, got {self.quaternion!r}")
        clash = _KNOWN & set(self.extra)
        if clash:
            raise ValueError(f"extra must not repeat protocol keys: {sorted(clash)}")

    @property
    def has_truth(self) -> bool:
        """Whether the reply carries ArduPilot's exact-state fields."""
        return self.position_ned_m is not None

    @property
    def euler_rad(self) -> Vec3:
        """(roll, pitch, yaw) in NED; from the quaternion when there is one, as ArduPilot does."""
        quaternion = self.quaternion
        if quaternion is None:
            if self.attitude_rad is None:  # unreachable: __post_init__ requires one of the two
                raise ValueError("state reply has no attitude")
            return self.attitude_rad
        n = math.hypot(*quaternion)
        w, x, y, z = (q / n for q in quaternion)
        roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        return roll, pitch, yaw

    def to_json_object(self) -> dict[str, Any]:
        obj: dict[str, Any] = {
            "timestamp": self.timestamp_s,
            "imu": {"gyro": list(self.gyro_rad_s), "accel_body": list(self.accel_body_m_s2)},
        }
        optional = {
            "position": self.position_ned_m,
            "velocity": self.velocity_ned_m_s,
            "attitude": self.attitude_rad,
            "quaternion": self.quaternion,
            "wheel_speeds_rad_s": self.wheel_speeds_rad_s,
            "wheel_torques_nm": self.wheel_torques_nm,
        }
        obj.update({k: list(v) for k, v in optional.items() if v is not None})
        obj.update(self.extra)
        return obj

    def encode(self) -> bytes:
        """The datagram: newline, compact JSON, newline (what SIM_JSON.cpp scans for)."""
        text = json.dumps(self.to_json_object(), separators=(",", ":"), allow_nan=False)
        return b"\n" + text.encode("utf-8") + b"\n"

    @classmethod
    def decode(cls, data: bytes | str) -> StateReply:
        try:
            text = data.decode("utf-8") if isinstance(data, bytes) else data
            obj = json.loads(text, parse_constant=_reject_constant, parse_float=_finite_float)
        except (UnicodeDecodeError, json.JSONDecodeError) as error:
            raise SitlProtocolError(f"state reply is not JSON text: {error}") from None
        if not isinstance(obj, dict):
            raise SitlProtocolError(f"state reply must be a JSON object, got {type(obj).__name__}")
        missing = [key for key in _MANDATORY if key not in obj]
        imu = obj.get("imu", {})
        if isinstance(imu, dict):
            missing += [f"imu.{key}" for key in ("gyro", "accel_body") if key not in imu]
        else:
            raise SitlProtocolError(f"imu must be an object with gyro and accel_body, got {imu!r}")
        if missing:
            raise SitlProtocolError(f"state reply lacks mandatory field(s): {', '.join(missing)}")
        timestamp = obj["timestamp"]
        if isinstance(timestamp, bool) or not isinstance(timestamp, int | float):
            raise SitlProtocolError(f"timestamp must be a number, got {timestamp!r}")
        try:
            return cls(
                timestamp_s=float(timestamp),
                gyro_rad_s=obj["imu"]["gyro"],
                accel_body_m_s2=obj["imu"]["accel_body"],
                position_ned_m=obj.get("position"),
                velocity_ned_m_s=obj.get("velocity"),
                attitude_rad=obj.get("attitude"),
                quaternion=obj.get("quaternion"),
                wheel_speeds_rad_s=obj.get("wheel_speeds_rad_s"),
                wheel_torques_nm=obj.get("wheel_torques_nm"),
                extra={k: v for k, v in obj.items() if k not in _KNOWN},
            )
        except ValueError as error:
            raise SitlProtocolError(f"bad state reply: {error}") from None


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):  # e.g. 1e400, which json would turn into infinity
        raise SitlProtocolError(f"state reply holds a non-finite number: {text}")
    return value


def _reject_constant(name: str) -> Any:
    raise SitlProtocolError(f"state reply holds a non-finite number: {name}")


EXACT_STATE_KEY = "ppmc_state"
"""Reply key under which ``ppmc-sim`` sends the exact ENU :class:`~protocols.state.VehicleState`
(:func:`exact_state_to_json`); ArduPilot ignores keys it does not know."""

_EXACT_VECTORS = (
    ("position_m", 3),
    ("velocity_world_m_s", 3),
    ("velocity_body_m_s", 3),
    ("angular_velocity_body_rad_s", 3),
    ("wheel_speeds_rad_s", 4),
    ("wheel_torques_nm", 4),
)
_EXACT_SCALARS = ("time_s", "roll_rad", "pitch_rad", "yaw_rad")


def exact_state_to_json(state: VehicleState) -> dict[str, Any]:
    """The state as plain JSON values (floats round-trip exactly through json)."""
    out: dict[str, Any] = {name: getattr(state, name) for name in _EXACT_SCALARS}
    out |= {name: list(getattr(state, name)) for name, _ in _EXACT_VECTORS}
    return out


def exact_state_from_json(value: Any) -> VehicleState:
    """The inverse of :func:`exact_state_to_json`; ValueError naming what is malformed."""
    if not isinstance(value, dict):
        raise ValueError(f"{EXACT_STATE_KEY} must be an object, got {value!r}")
    try:
        fields: dict[str, Any] = {name: _vector(name, value[name], n) for name, n in _EXACT_VECTORS}
        for name in _EXACT_SCALARS:
            fields[name] = float(value[name])
    except (KeyError, TypeError) as error:
        raise ValueError(f"{EXACT_STATE_KEY} is malformed: {error!r}") from None
    return VehicleState(**fields)


SENSORS_KEY = "ppmc_sensors"
"""Reply key under which ``ppmc-sim`` sends the sensor readings that arrived since its last
reply (:func:`readings_to_json`), oldest first, in ENU / body FLU as :mod:`protocols.sensors`
defines them; ArduPilot ignores it."""

_PARTS: dict[str, tuple[type, tuple[tuple[str, int], ...]]] = {
    # part key: (record, its fields after time_s with their lengths; 0 = a scalar)
    "imu": (ImuReading, (("gyro_rad_s", 3), ("accel_m_s2", 3))),
    "encoders": (EncoderReading, (("wheel_speeds_rad_s", 4),)),
    "fix": (PositionFix, (("position_m", 3), ("std_m", 0))),
    "heading": (HeadingFix, (("yaw_rad", 0), ("std_rad", 0))),
    "ground": (GroundScan, (("heights_m", len(GROUND_SCAN_POINTS_M)),)),
}


def readings_to_json(readings: Sequence[SensorReading]) -> list[dict[str, Any]]:
    """The readings as plain JSON values (floats round-trip exactly through json); a part a
    reading lacks is left out."""
    out = []
    for reading in readings:
        obj: dict[str, Any] = {"time_s": reading.time_s}
        for key, (_, spec) in _PARTS.items():
            part = getattr(reading, key)
            if part is not None:
                obj[key] = {"time_s": part.time_s}
                for name, n in spec:
                    value = getattr(part, name)
                    obj[key][name] = list(value) if n else value
        if reading.wheel_torques_nm is not None:
            obj["wheel_torques_nm"] = list(reading.wheel_torques_nm)
        out.append(obj)
    return out


def _number(value: Any) -> float:
    """A wire number; anything else (null, how a driver reports a value it has not got; a
    string) reads as NaN, which the estimator refuses field by field and counts. (JSON has no
    NaN: a reply with a NaN token is refused whole by :meth:`StateReply.decode`.)"""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return math.nan
    return float(value)


def _numbers(value: Any, n: int) -> tuple[float, ...] | None:
    if not isinstance(value, list) or len(value) != n:
        return None
    return tuple(_number(v) for v in value)


def readings_from_json(value: Any) -> tuple[list[SensorReading], int]:
    """(readings, parts dropped) from a :data:`SENSORS_KEY` value.

    Data off a wire: a number that is not one becomes NaN (the estimator drops that field and
    counts it); a part of the wrong shape (not an object, a vector of the wrong length) is
    dropped and counted here; a reading that is not an object is dropped and counted. ValueError
    only if the value is not a list at all.
    """
    if not isinstance(value, list):
        raise ValueError(f"{SENSORS_KEY} must be a list, got {type(value).__name__}")
    readings, dropped = [], 0
    for obj in value:
        if not isinstance(obj, dict):
            dropped += 1
            continue
        parts: dict[str, Any] = {}
        for key, (record, spec) in _PARTS.items():
            raw = obj.get(key)
            if raw is None:
                continue
            fields_: dict[str, Any] = {}
            if isinstance(raw, dict):
                fields_["time_s"] = _number(raw.get("time_s"))
                for name, n in spec:
                    fields_[name] = _numbers(raw.get(name), n) if n else _number(raw.get(name))
            if not fields_ or any(v is None for v in fields_.values()):
                dropped += 1
                continue
            parts[key] = record(**fields_)
        torques = obj.get("wheel_torques_nm")
        if torques is not None:
            parts["wheel_torques_nm"] = _numbers(torques, 4)
            if parts["wheel_torques_nm"] is None:
                dropped += 1
        readings.append(SensorReading(time_s=_number(obj.get("time_s")), **parts))
    return readings, dropped
