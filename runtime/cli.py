"""``ppmc-runtime``: the onboard process. ONNX policy + mission executor + MAVLink vehicle.

Usage::

    ppmc-runtime --model policy.onnx [--gcs udpout:127.0.0.1:14550] [--vehicle 127.0.0.1:9002]
                 [--home LAT,LON[,ALT]] [--realtime]

``--gcs`` is a pymavlink connection string: ``udpout:HOST:PORT`` sends to a ground station
listening there (MAVProxy ``--master=udpin:0.0.0.0:14550``, QGC's default) and takes its
replies on the same socket; ``udpin:HOST:PORT`` waits for a GCS to send first.

The loop, once per control period (the model's ``control_period_s``, 0.1 s):
send the wheel commands of the last decision as one servo frame (frame rate 1/period, so the
simulator takes exactly one control step per frame, as the trainer's env does), receive the
state, feed the ground-station messages and the state to ``RoverVehicle``, send what it
returns, and decide the next wheel commands: the policy's while a mission is active, zero
otherwise.

Clock. In lockstep (the default) the runtime's ``now`` is the simulator's timestamp, made
monotonic across simulator restarts, and the loop runs as fast as the simulator answers while
the policy drives; while nothing drives (disarmed, HOLD, no mission) it paces itself at one
frame per control period of wall time, so an idle stack costs no CPU and telemetry stays at
its nominal wall-clock rates for the GCS. With ``--realtime`` every frame is paced by the wall
clock and ``now`` is wall time since start. While the vehicle link is silent ``now`` advances
with the wall clock, so heartbeats keep flowing, and after FS_LINK_TIMEOUT the vehicle HOLDs.
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from protocols.contract import observe
from protocols.geo import DEFAULT_ORIGIN, GeoOrigin
from protocols.mavlink import VEHICLE_COMPONENT_ID, VEHICLE_SYSTEM_ID  # sets MAVLINK20 first
from runtime.policy import Policy, PolicyError
from runtime.vehicle import RoverVehicle, VehicleSettings
from runtime.vehicle_link import SitlLink, SitlLinkSettings, VehicleLink

from pymavlink import mavutil  # isort: skip  (after protocols.mavlink chose MAVLink 2)


@dataclass(frozen=True)
class RuntimeSettings:
    model_path: Path
    gcs_url: str = "udpout:127.0.0.1:14550"
    vehicle_host: str = "127.0.0.1"
    vehicle_port: int = 9002
    home: GeoOrigin = DEFAULT_ORIGIN
    realtime: bool = False

    def __post_init__(self) -> None:
        if not 1 <= self.vehicle_port <= 65535:
            raise ValueError(f"vehicle port must be in [1, 65535], got {self.vehicle_port}")
        if not self.gcs_url.startswith(("udpout:", "udpin:", "udp:", "tcp:", "tcpin:")):
            raise ValueError(
                f"--gcs must be a pymavlink URL like udpout:HOST:PORT, got {self.gcs_url!r}"
            )


class RuntimeClock:
    """The runtime's ``now``: simulator time in lockstep, wall time with ``realtime``.

    Always non-decreasing: a simulator restart (its timestamp drops) continues from the last
    ``now``, and time without vehicle states advances with the wall clock.
    """

    def __init__(self, realtime: bool, wall_s: float) -> None:
        self.realtime = realtime
        self._wall0 = wall_s
        self._offset_s = 0.0
        self._last_sim_s: float | None = None
        self.now = 0.0
        self._last_wall_s = wall_s

    def on_state(self, sim_time_s: float, wall_s: float) -> float:
        if self.realtime:
            return self.on_silence(wall_s)
        candidate = self._offset_s + sim_time_s
        if candidate < self.now:
            self._offset_s += self.now - candidate
            candidate = self.now
        self.now, self._last_sim_s, self._last_wall_s = candidate, sim_time_s, wall_s
        return self.now

    def on_silence(self, wall_s: float) -> float:
        if self.realtime:
            self.now = max(self.now, wall_s - self._wall0)
        else:
            self.now += max(0.0, wall_s - self._last_wall_s)
        self._last_wall_s = wall_s
        return self.now


class _Stop(Exception):
    pass


class Runtime:
    """The process loop; ``step`` is one control period."""

    def __init__(self, settings: RuntimeSettings, policy: Policy, link: VehicleLink, gcs: Any):
        self.settings = settings
        self.policy = policy
        self.link = link
        self.gcs = gcs
        self.vehicle = RoverVehicle(VehicleSettings(home=settings.home))
        self.period_s = policy.contract.control_period_s
        self.mapping = policy.contract.action
        self.layout = policy.contract.layout
        wall = time.monotonic()
        self.clock = RuntimeClock(settings.realtime, wall)
        self._last_state_wall_s = wall
        self.command: tuple[float, float] = (0.0, 0.0)

    def _send(self, messages: list[Any]) -> None:
        for msg in messages:
            if msg.get_type() == "STATUSTEXT":
                text = msg.text
                if isinstance(text, bytes):
                    text = text.decode("ascii", "replace")
                print(f"ppmc-runtime: {text.rstrip(chr(0))}", file=sys.stderr, flush=True)
            self.gcs.mav.send(msg)

    def _gcs_messages(self) -> list[Any]:
        out = []
        for _ in range(200):  # bounded: a flood must not starve the control loop
            msg = self.gcs.recv_msg()
            if msg is None:
                break
            if msg.get_type() != "BAD_DATA":
                out.append(msg)
        return out

    def step(self) -> None:
        frame_wall_s = time.monotonic()
        state = self.link.exchange(*self.command)
        wall = time.monotonic()
        out: list[Any] = []
        if state is None:
            now = self.clock.on_silence(wall)
            for msg in self._gcs_messages():
                out += self.vehicle.handle(msg, now)
            if wall - self._last_state_wall_s > self.vehicle.link_timeout_s:
                out += self.vehicle.link_lost(now)
            out += self.vehicle.poll(now)
            self._send(out)
            self.command = (0.0, 0.0)
            return
        self._last_state_wall_s = wall
        now = self.clock.on_state(state.time_s, wall)
        for msg in self._gcs_messages():
            out += self.vehicle.handle(msg, now)
        out += self.vehicle.update(state, now)
        out += self.vehicle.poll(now)
        self._send(out)
        guidance = self.vehicle.guidance(now)
        self.command = (0.0, 0.0)
        if guidance is not None:
            obs = observe(
                self.layout, state, guidance.goal_xy_m, guidance.next_goal_xy_m, guidance.elapsed_s
            )
            if np.all(np.isfinite(obs)):
                self.command = self.mapping.to_wheel_speeds(self.policy.act(obs))
            else:
                self._send(self.vehicle.link_lost(now))
        if self.settings.realtime or guidance is None:
            delay = frame_wall_s + self.period_s - time.monotonic()
            if delay > 0:
                time.sleep(delay)

    def run(self) -> None:
        try:
            while True:
                self.step()
        finally:
            with contextlib.suppress(_Stop):  # leave the motors stopped
                self.link.exchange(0.0, 0.0)
            self.link.close()
            self.gcs.close()


def _parse_home(text: str) -> GeoOrigin:
    parts = text.split(",")
    if len(parts) not in (2, 3):
        raise ValueError(f"--home must be LAT,LON or LAT,LON,ALT, got {text!r}")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise ValueError(f"--home must be numbers, got {text!r}") from None
    return GeoOrigin(*values)


def _parse_host_port(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ValueError(f"--vehicle must be HOST:PORT, got {text!r}")
    return host, int(port)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ppmc-runtime", description="Onboard PPMC runtime: ONNX policy behind MAVLink."
    )
    parser.add_argument("--model", required=True, type=Path, help="exported PPMC ONNX policy")
    parser.add_argument(
        "--gcs", default="udpout:127.0.0.1:14550", help="ground-station link (pymavlink URL)"
    )
    parser.add_argument(
        "--vehicle", default="127.0.0.1:9002", help="JSON-SITL physics backend HOST:PORT"
    )
    parser.add_argument(
        "--home",
        default=f"{DEFAULT_ORIGIN.lat_deg},{DEFAULT_ORIGIN.lon_deg},{DEFAULT_ORIGIN.alt_m}",
        help="LAT,LON[,ALT] of the local origin (the rover's start)",
    )
    parser.add_argument("--realtime", action="store_true", help="pace by the wall clock")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        host, port = _parse_host_port(args.vehicle)
        settings = RuntimeSettings(
            model_path=args.model,
            gcs_url=args.gcs,
            vehicle_host=host,
            vehicle_port=port,
            home=_parse_home(args.home),
            realtime=args.realtime,
        )
        policy = Policy(settings.model_path)
    except (PolicyError, ValueError) as error:
        print(f"ppmc-runtime: {error}", file=sys.stderr)
        return 2
    contract = policy.contract
    frame_rate = round(1.0 / contract.control_period_s)
    try:
        link = SitlLink(
            SitlLinkSettings(
                host=settings.vehicle_host,
                port=settings.vehicle_port,
                frame_rate_hz=frame_rate,
                max_wheel_speed_rad_s=contract.action.max_wheel_speed_rad_s,
            )
        )
        gcs = mavutil.mavlink_connection(
            settings.gcs_url,
            source_system=VEHICLE_SYSTEM_ID,
            source_component=VEHICLE_COMPONENT_ID,
            dialect="common",
        )
    except (ValueError, OSError) as error:
        print(f"ppmc-runtime: {error}", file=sys.stderr)
        return 2

    def stop(signum: int, frame: object) -> None:
        raise _Stop

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    print(
        f"ppmc-runtime: model {settings.model_path.name} ({contract.layout_name} "
        f"v{contract.layout_version}), vehicle {host}:{port} at {frame_rate} Hz, "
        f"gcs {settings.gcs_url}, {'realtime' if settings.realtime else 'lockstep'}",
        flush=True,
    )
    with contextlib.suppress(_Stop):
        Runtime(settings, policy, link, gcs).run()
    return 0


if __name__ == "__main__":
    sys.exit(main())
