"""The runtime's one small interface to the vehicle's motors and sensors, and its SITL form.

On the real rover this link is the motor and sensor drivers; in simulation it is ArduPilot's
JSON-SITL protocol to ``ppmc-sim`` (docs/design.md). Everything above it sees a
:class:`LinkFrame`: the sensor readings of one control period (``protocols.sensors``, local
ENU / body FLU) and, where the backend sends it, the exact state, so the estimator is fed the
same numbers on either. The link is also the runtime's clock in lockstep: the frame's
``time_s`` is the simulator's timestamp.
"""

from __future__ import annotations

import contextlib
import math
import select
import socket
import time
from dataclasses import dataclass
from typing import Protocol

from protocols.geo import ned_heading_to_enu_yaw, ned_to_enu, zyx_rotation
from protocols.sensors import SensorReading
from protocols.sitl_json import (
    EXACT_STATE_KEY,
    SENSORS_KEY,
    ServoPacket,
    SitlProtocolError,
    StateReply,
    exact_state_from_json,
    readings_from_json,
)
from protocols.state import VehicleState


@dataclass(frozen=True)
class LinkFrame:
    """What one control period brought from the vehicle."""

    time_s: float
    """The vehicle's clock at the end of the period."""
    readings: tuple[SensorReading, ...] = ()
    """The sensor readings that arrived during the period, oldest first."""
    truth: VehicleState | None = None
    """The exact state, where the backend sends it (a simulator; never a rover)."""
    dropped_parts: int = 0
    """Sensor parts of the wrong shape that the decoder dropped (counted by the runtime)."""


class VehicleLink(Protocol):
    """Send wheel commands, receive what the period brought."""

    def exchange(
        self, left_rad_s: float, right_rad_s: float, timeout_s: float = 1.0
    ) -> LinkFrame | None:
        """Apply the commands for one control period; its frame, or None if none came
        within ``timeout_s``."""
        ...

    def close(self) -> None: ...


def state_from_ned(reply: StateReply) -> VehicleState:
    """The ENU VehicleState from ArduPilot's NED / body-FRD fields alone (any JSON backend
    that sends the truth; ValueError for a reply without it).

    Exact up to the last bits of yaw and the body velocity, which are recomputed; wheel speeds
    and torques default to zero when the backend does not send them.
    """
    if reply.position_ned_m is None or reply.velocity_ned_m_s is None:
        raise ValueError("the reply carries no exact state (position, velocity, attitude)")
    roll_ned, pitch_ned, yaw_ned = reply.euler_rad
    rot = zyx_rotation(roll_ned, pitch_ned, yaw_ned)  # body FRD -> NED
    v = reply.velocity_ned_m_s
    v_frd = [sum(rot[r][c] * v[r] for r in range(3)) for c in range(3)]  # R^T v
    gx, gy, gz = reply.gyro_rad_s
    return VehicleState(
        time_s=reply.timestamp_s,
        position_m=ned_to_enu(*reply.position_ned_m),
        velocity_world_m_s=ned_to_enu(*reply.velocity_ned_m_s),
        velocity_body_m_s=(v_frd[0], -v_frd[1], -v_frd[2]),
        angular_velocity_body_rad_s=(gx, -gy, -gz),
        roll_rad=roll_ned,
        pitch_rad=-pitch_ned,
        yaw_rad=ned_heading_to_enu_yaw(yaw_ned),
        wheel_speeds_rad_s=reply.wheel_speeds_rad_s or (0.0, 0.0, 0.0, 0.0),
        wheel_torques_nm=reply.wheel_torques_nm or (0.0, 0.0, 0.0, 0.0),
    )


def state_from_reply(reply: StateReply) -> VehicleState | None:
    """The exact state from ppmc-sim's ENU extra when present, else rebuilt from NED, else
    None (a backend that sends sensors only)."""
    extra = reply.extra.get(EXACT_STATE_KEY)
    if extra is not None:
        return exact_state_from_json(extra)
    return state_from_ned(reply) if reply.has_truth else None


def frame_from_reply(reply: StateReply) -> LinkFrame:
    """The frame of one reply: its readings (``SENSORS_KEY``) and its exact state if any.
    ValueError when the exact state is malformed or the readings are not a list."""
    raw = reply.extra.get(SENSORS_KEY)
    readings, dropped = readings_from_json(raw) if raw is not None else ([], 0)
    return LinkFrame(reply.timestamp_s, tuple(readings), state_from_reply(reply), dropped)


@dataclass(frozen=True)
class SitlLinkSettings:
    """The JSON-SITL link to a physics backend."""

    host: str = "127.0.0.1"
    port: int = 9002
    frame_rate_hz: int = 10
    """Physics step per servo packet; the runtime's control period (0.1 s -> 10 Hz)."""
    max_wheel_speed_rad_s: float = 2.0
    """Wheel speed that full PWM (2000 us) stands for, the policy contract's action scale."""
    resend_s: float = 0.25
    """Resend the same frame (same frame_count) after this long without a reply."""

    def __post_init__(self) -> None:
        if not 1 <= self.port <= 65535:
            raise ValueError(f"port must be in [1, 65535], got {self.port}")
        if not 1 <= self.frame_rate_hz <= 65535:
            raise ValueError(f"frame_rate_hz must be in [1, 65535], got {self.frame_rate_hz}")
        for name in ("max_wheel_speed_rad_s", "resend_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be > 0, got {value!r}")


class SitlLink:
    """Lockstep client of a JSON-SITL backend: one servo frame out, one state reply back.

    Replies carry no frame number, so a late duplicate (the answer to a resend) is told apart by
    its timestamp: a reply with the same timestamp as the last accepted one is dropped. Bad
    replies are counted and dropped.

    An exchange that got no reply leaves its frame pending: the next exchange sends the same
    ``frame_count`` again (with the new commands), so a backend that did step on it answers
    from its cache instead of stepping twice. That is what lets the runtime wait only a
    fraction of FS_LINK_TIMEOUT per exchange without a slow reply ever doubling a step.
    """

    def __init__(self, settings: SitlLinkSettings | None = None) -> None:
        self.settings = settings or SitlLinkSettings()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("0.0.0.0", 0))
        self._address = (self.settings.host, self.settings.port)
        self._frame_count = 0
        self._last_timestamp_s: float | None = None
        self._pending = False
        self.bad_replies = 0
        self.resends = 0

    def _normalized(self, wheel_rad_s: float) -> float:
        if not math.isfinite(wheel_rad_s):
            return 0.0
        return wheel_rad_s / self.settings.max_wheel_speed_rad_s

    def exchange(
        self, left_rad_s: float, right_rad_s: float, timeout_s: float = 1.0
    ) -> LinkFrame | None:
        if not self._pending:
            self._frame_count = (self._frame_count + 1) & 0xFFFFFFFF
        self._pending = True
        packet = ServoPacket.from_commands(
            self._normalized(left_rad_s),
            self._normalized(right_rad_s),
            self.settings.frame_rate_hz,
            self._frame_count,
        ).encode()
        deadline = time.monotonic() + timeout_s
        while True:
            self._send(packet)
            resend_at = min(deadline, time.monotonic() + self.settings.resend_s)
            while (remaining := resend_at - time.monotonic()) > 0:
                ready, _, _ = select.select([self._sock], [], [], remaining)
                if not ready:
                    break
                frame = self._receive()
                if frame is not None:
                    self._pending = False
                    return frame
            if time.monotonic() >= deadline:
                return None
            self.resends += 1

    def _send(self, packet: bytes) -> None:
        with contextlib.suppress(OSError):  # backend not up yet: the resend timer tries again
            self._sock.sendto(packet, self._address)

    def _receive(self) -> LinkFrame | None:
        try:
            data = self._sock.recv(65536)
        except OSError:  # ECONNREFUSED from an earlier send to a closed port
            return None
        try:
            frame = frame_from_reply(StateReply.decode(data))
        except (SitlProtocolError, ValueError):
            self.bad_replies += 1
            return None
        if frame.time_s == self._last_timestamp_s:
            return None  # the answer to a resend of the frame already answered
        self._last_timestamp_s = frame.time_s
        return frame

    def close(self) -> None:
        self._sock.close()
