"""``ppmc-sim``: the simulated CLOVER as an ArduPilot JSON-SITL physics backend over UDP.

Usage::

    ppmc-sim --map 1 [--sim-profile field|paper|lunar] [--perturb KEY=VALUE ...]
             [--send-truth] [--sensor-seed N] [--port 9002] [--host 127.0.0.1] [--realtime]
             [--log path.csv] [--start-x M] [--start-y M] [--start-yaw RAD] [--busy-poll-ms 5]

Lockstep on the servo packet (``protocols.sitl_json``): every NEW ``frame_count`` sets the wheel
commands from PWM channel 1 (left pair) and 3 (right pair), steps the world by 1/frame_rate
seconds and answers the sender with the state. A repeated ``frame_count`` is a resend (the reply
was lost): it is answered again without stepping. A ``frame_count`` lower than the last one means
the autopilot restarted: the rover goes back to its start pose and time restarts at 0.

The step is a whole number of physics steps (5 ms by default): a frame rate that does not divide
the physics rate is rounded to the nearest whole number of steps (at least one) and reported once
on stderr. That is safe because the autopilot advances its clock by the change in ``timestamp``,
which always tells the truth.

What a reply carries depends on the profile (``sim_vehicle.profiles``). With sensors (``field``,
``lunar``) it is what the rover's drivers deliver: ``ppmc_sensors``, the readings that arrived
during the step (IMU, encoders, torques, a position fix valid some latency ago, a heading where
the profile has one), and ArduPilot's ``imu`` fields holding the newest IMU sample; the runtime's
estimator makes its state from them, as the env's does from the same readings. The exact state
goes out only with ``--send-truth``: ArduPilot's position, velocity and attitude (which its own
SITL needs: it makes its GPS and compass from them), the wheel speeds and torques, and
``ppmc_state``, the exact ``protocols.state.VehicleState`` in ENU (NED <-> ENU round trips lose
the last bits of the yaw and the body velocity). The ``paper`` profile has no sensors and
always sends the exact state, with the exact ground scan around it in ``ppmc_sensors`` (for a
policy that observes the ground ahead, as the env gives it there). ArduPilot ignores the extra
keys.

The ground-truth log (``--log``) is CSV with one row per stepped frame, the state after the step:
``time_s,x_m,y_m,z_m,yaw_rad,left_rad_s,right_rad_s`` (ENU; the wheel commands applied during the
step), plus one row at time 0 after every reset. Bad packets are counted and ignored.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import socket
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from protocols.geo import enu_to_ned, enu_yaw_to_ned_heading
from protocols.sensors import GroundScan, ImuReading, SensorReading
from protocols.sitl_json import (
    EXACT_STATE_KEY,
    SENSORS_KEY,
    ServoPacket,
    SitlProtocolError,
    StateReply,
    exact_state_to_json,
    readings_to_json,
)
from protocols.state import VehicleState
from sim_vehicle.profiles import (
    DEFAULT_PROFILE,
    Profile,
    add_world_arguments,
    get_profile,
    profile_from_arguments,
)
from sim_vehicle.sensors import specific_force_body_m_s2
from sim_vehicle.terrain import map_params


@dataclass(frozen=True)
class SimServerSettings:
    """What ``ppmc-sim`` serves and how."""

    map_name: str = "1"
    host: str = "127.0.0.1"
    port: int = 9002
    """0 picks a free port; the bound port is printed on stdout either way."""
    realtime: bool = False
    """Pace physics time by the wall clock (replies wait until their time has come)."""
    log_path: Path | None = None
    start_x_m: float = 0.0
    start_y_m: float = 0.0
    start_yaw_rad: float = 0.0
    busy_poll_s: float = 0.005
    """How long to spin for the next frame before blocking (0: always block); see ``_receive``."""
    profile: Profile = field(default_factory=lambda: get_profile(DEFAULT_PROFILE))
    """The simulated world: sensors, motors, gravity and perturbations."""
    send_truth: bool = False
    """Also send the exact state (always, on a profile without sensors: it is all there is)."""
    sensor_seed: int = 0
    """The sensors' noise seed; a reset (a restarted autopilot) replays the same noise."""

    def __post_init__(self) -> None:
        map_params(self.map_name)  # ValueError for an unknown map
        if isinstance(self.sensor_seed, bool) or not 0 <= self.sensor_seed < 2**63:
            raise ValueError(f"sensor seed must be an integer >= 0, got {self.sensor_seed!r}")
        if not 0 <= self.port <= 65535:
            raise ValueError(f"port must be in [0, 65535], got {self.port}")
        for name in ("start_x_m", "start_y_m", "start_yaw_rad"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite, got {getattr(self, name)!r}")
        if not 0 <= self.busy_poll_s <= 1:
            raise ValueError(f"busy_poll_s must be in [0, 1], got {self.busy_poll_s!r}")


def state_reply(
    state: VehicleState,
    previous: VehicleState | None,
    gravity_m_s2: float,
    readings: Sequence[SensorReading] | None = None,
    send_truth: bool = True,
    imu: ImuReading | None = None,
) -> StateReply:
    """The JSON-SITL reply for ``state``: NED / body FRD as ArduPilot expects, plus extras.

    With ``readings`` (a profile with sensors) the reply carries them under ``SENSORS_KEY``.
    ArduPilot's fields: with ``send_truth`` all of them are the exact state (the IMU fields the
    body rates and the specific force, ``sim_vehicle.sensors.specific_force_body_m_s2``: the
    velocity change since ``previous`` minus gravity), with position, velocity, attitude, the
    wheels and ``EXACT_STATE_KEY``; otherwise the IMU fields hold the newest IMU sample among
    (``imu``: the newest IMU sample, or the one before when a fast frame holds none) and nothing
    else of the truth goes out.
    """
    extra: dict[str, Any] = {}
    if readings is not None:
        extra[SENSORS_KEY] = readings_to_json(readings)
    truth: dict[str, Any] = {}
    if send_truth or imu is None:
        gyro = state.angular_velocity_body_rad_s
        force = specific_force_body_m_s2(state, previous, gravity_m_s2)
    else:
        gyro, force = imu.gyro_rad_s, imu.accel_m_s2
    if send_truth:
        truth = {
            "position_ned_m": enu_to_ned(*state.position_m),
            "velocity_ned_m_s": enu_to_ned(*state.velocity_world_m_s),
            "attitude_rad": (
                state.roll_rad,
                -state.pitch_rad,
                enu_yaw_to_ned_heading(state.yaw_rad),
            ),
            "wheel_speeds_rad_s": state.wheel_speeds_rad_s,
            "wheel_torques_nm": state.wheel_torques_nm,
        }
        extra[EXACT_STATE_KEY] = exact_state_to_json(state)
    return StateReply(
        timestamp_s=state.time_s,
        gyro_rad_s=(gyro[0], -gyro[1], -gyro[2]),
        accel_body_m_s2=(force[0], -force[1], -force[2]),
        extra=extra,
        **truth,
    )


class _Stop(Exception):
    """Raised from the signal handler so a blocking recvfrom ends at once."""


class SimServer:
    """The lockstep loop around a CloverWorld; replies go to whoever sent the frame."""

    def __init__(self, settings: SimServerSettings) -> None:
        from sim_vehicle.world import CloverWorld  # pybullet is slow to import: after arg checks

        self.settings = settings
        profile = settings.profile
        self.physics = profile.sim_settings()
        self.send_truth = settings.send_truth or profile.exact_state
        self.world = CloverWorld(settings.map_name, self.physics, profile.sensors)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((settings.host, settings.port))
        self.port: int = self.sock.getsockname()[1]
        self.frames = self.resends = self.resets = self.bad_packets = 0
        self._last_count: int | None = None
        self._last_reply = b""
        self._warned_rates: set[int] = set()
        self._last_wait_s = 0.0
        self._log: IO[str] | None = None
        if settings.log_path is not None:
            self._log = settings.log_path.open("w", encoding="utf-8", buffering=1)  # tail -f
            self._log.write("time_s,x_m,y_m,z_m,yaw_rad,left_rad_s,right_rad_s\n")
        self._reset()

    def _reset(self) -> None:
        s = self.settings
        self._state = self.world.reset(
            s.start_x_m, s.start_y_m, s.start_yaw_rad, sensor_seed=s.sensor_seed
        )
        self._previous: VehicleState | None = None
        self._held_imu: ImuReading | None = None
        self._wall0 = time.monotonic()
        self._log_row(self._state, (0.0, 0.0))

    def _log_row(self, state: VehicleState, command: tuple[float, float]) -> None:
        if self._log is not None:
            x, y, z = state.position_m
            self._log.write(
                f"{state.time_s:.3f},{x!r},{y!r},{z!r},{state.yaw_rad!r},"
                f"{command[0]!r},{command[1]!r}\n"
            )

    def steps_for(self, frame_rate_hz: int) -> int:
        """Physics steps per frame: the nearest whole number, at least one."""
        physics_hz = 1.0 / self.physics.physics_dt_s
        steps = max(1, round(physics_hz / frame_rate_hz))
        exact = abs(steps * frame_rate_hz - physics_hz) <= 1e-6
        if not exact and frame_rate_hz not in self._warned_rates:
            self._warned_rates.add(frame_rate_hz)
            print(
                f"ppmc-sim: frame rate {frame_rate_hz} Hz does not divide the physics rate "
                f"{physics_hz:g} Hz; stepping {steps * self.physics.physics_dt_s:g} s per frame",
                file=sys.stderr,
            )
        return steps

    def handle(self, data: bytes) -> bytes | None:
        """One datagram in, the reply out (None for a bad packet)."""
        try:
            packet = ServoPacket.decode(data)
        except (SitlProtocolError, ValueError):
            self.bad_packets += 1
            return None
        if packet.frame_rate_hz == 0:
            self.bad_packets += 1
            return None
        if self._last_count is not None and packet.frame_count == self._last_count:
            self.resends += 1
            return self._last_reply
        if self._last_count is not None and packet.frame_count < self._last_count:
            self.resets += 1
            self._reset()
        self._last_count = packet.frame_count
        max_speed = self.physics.max_wheel_speed_rad_s
        command = (packet.left_command * max_speed, packet.right_command * max_speed)
        self.world.command(*command)
        self.world.step(self.steps_for(packet.frame_rate_hz))
        self._previous, self._state = self._state, self.world.state()
        self.frames += 1
        self._log_row(self._state, command)
        if self.settings.profile.sensors is not None:
            readings = self.world.readings()
        else:  # no sensors: the truth, and the exact ground scan with it
            t = self._state.time_s
            scan = GroundScan(t, tuple(self.world.exact_ground_scan(self._state)))
            readings = [SensorReading(t, ground=scan)]
        self._held_imu = next(
            (r.imu for r in reversed(readings) if r.imu is not None), self._held_imu
        )
        self._last_reply = state_reply(
            self._state,
            self._previous,
            self.physics.gravity_m_s2,
            readings,
            self.send_truth,
            self._held_imu,
        ).encode()
        if self.settings.realtime:
            delay = self._wall0 + self._state.time_s - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        return self._last_reply

    def _receive(self) -> tuple[bytes, Any]:
        """The next datagram. Spins (for ``busy_poll_s``) before it blocks while frames come fast.

        A process that blocks gives its CPU back, and on the VMs this runs on a woken process
        then steps Bullet up to 40 % slower than one that kept its CPU busy. In lockstep the
        next frame comes within a millisecond or two of the reply, so waiting for it spinning
        costs that much CPU and keeps the physics at full speed; when the last frame took longer
        than ``busy_poll_s`` (an idle or real-time autopilot) it blocks and costs nothing.
        """
        start = time.perf_counter()
        if self._last_wait_s < self.settings.busy_poll_s:
            while time.perf_counter() - start < self.settings.busy_poll_s:
                try:
                    received = self.sock.recvfrom(65536, socket.MSG_DONTWAIT)
                except BlockingIOError:
                    os.sched_yield()
                    continue
                self._last_wait_s = time.perf_counter() - start
                return received
        received = self.sock.recvfrom(65536)
        self._last_wait_s = time.perf_counter() - start
        return received

    def serve(self) -> None:
        while True:
            data, sender = self._receive()
            reply = self.handle(data)
            if reply is not None:
                try:
                    self.sock.sendto(reply, sender)
                except OSError:
                    self.bad_packets += 1  # e.g. an unreachable sender; it will resend

    def close(self) -> None:
        if self._log is not None:
            self._log.close()
            self._log = None
        self.sock.close()
        self.world.close()


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ppmc-sim",
        description="CLOVER on a rough map, as an ArduPilot JSON-SITL physics backend: one "
        "servo packet in, one physics step, one JSON state line out.",
        epilog="Exit status: 2 bad arguments (one line on stderr), 0 stopped by a signal.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--map", required=True, help="terrain: 1, 2, 3, flat or random:SEED")
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on")
    parser.add_argument("--port", type=int, default=9002, help="UDP port (0: any free port)")
    parser.add_argument(
        "--realtime",
        action="store_true",
        help="pace physics by the wall clock instead of stepping as fast as frames come",
    )
    parser.add_argument(
        "--busy-poll-ms",
        type=float,
        default=5.0,
        help="while frames come faster than this, wait for the next one spinning instead of "
        "sleeping (Bullet steps slower on a CPU that was just woken); 0: always sleep",
    )
    add_world_arguments(parser)
    parser.add_argument(
        "--send-truth",
        action="store_true",
        help="also send the exact state (ArduPilot's position, velocity and attitude, and "
        "ppmc_state): for debugging, for ppmc-runtime --state-source truth, and for "
        "ArduPilot's own SITL, which makes its sensors from it; always on with "
        "--sim-profile paper",
    )
    parser.add_argument(
        "--sensor-seed", type=int, default=0, help="noise seed of the simulated sensors"
    )
    parser.add_argument("--log", type=Path, help="ground-truth path CSV to write (default: none)")
    parser.add_argument("--start-x", type=float, default=0.0, help="start x east (m)")
    parser.add_argument("--start-y", type=float, default=0.0, help="start y north (m)")
    parser.add_argument("--start-yaw", type=float, default=0.0, help="start yaw (rad, ENU)")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        settings = SimServerSettings(
            map_name=args.map,
            host=args.host,
            port=args.port,
            realtime=args.realtime,
            log_path=args.log,
            busy_poll_s=args.busy_poll_ms / 1000,
            start_x_m=args.start_x,
            start_y_m=args.start_y,
            start_yaw_rad=args.start_yaw,
            profile=profile_from_arguments(args),
            send_truth=args.send_truth,
            sensor_seed=args.sensor_seed,
        )
        server = SimServer(settings)
    except (ValueError, OSError) as error:
        print(f"ppmc-sim: {error}", file=sys.stderr)
        return 2

    def stop(signum: int, frame: object) -> None:
        raise _Stop

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    profile = settings.profile
    perturbed = " ".join(f"{k}={v}" for k, v in profile.perturbations.items())
    print(
        f"ppmc-sim: map {settings.map_name}, profile {profile.name}"
        + (f" with {perturbed}" if perturbed else "")
        + (", sending the exact state" if server.send_truth else f", sensor seed "
           f"{settings.sensor_seed}"),
        file=sys.stderr,
        flush=True,
    )  # fmt: skip
    print(f"ppmc-sim: listening on udp {settings.host}:{server.port}", flush=True)
    try:
        server.serve()
    except _Stop:
        pass
    finally:
        server.close()
    print(
        f"ppmc-sim: {server.frames} frames, {server.resends} resends, {server.resets} resets, "
        f"{server.bad_packets} bad packets",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
