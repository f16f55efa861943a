"""Several ground stations at once, and the connect sequence, over real UDP between real
processes (ppmc-sim + ppmc-runtime + pymavlink ground stations).

The runtime gets two ``--gcs`` links: the helper's ``udpout`` (ground station A) and a
``udpin`` that two ground stations (B and C) send to from their own ports. Every one gets the
telemetry; each one's command is answered to it alone, though all three use system id 255
(as ppmc-gcs, MAVProxy and QGC do by default); a changed parameter and the mode reach all.
Then QGroundControl's connect sequence from B, timed until every request is answered. The
routing rule and the answers themselves are unit tests (``test_connect.py``, ``test_cli_links``
below).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from protocols.ftp import ftp_header, ftp_request
from protocols.mavlink import mavlink2
from sim_vehicle.stack import Gcs as Station
from sim_vehicle.stack import free_udp_port
from tests.ground_station.helpers import SimulatedRover

os.environ.setdefault("MAVLINK20", "1")

pytestmark = [pytest.mark.slow, pytest.mark.sim]

CONNECT_TARGET_S = 1.0
"""The whole connect sequence answered within this (QGC's first timeouts are 1-3 s)."""


def pump_all(stations: list[Station], seconds: float) -> None:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        for s in stations:
            s.pump(0.02)


def acks(station: Station, command: int) -> list[Any]:
    return [m for m in station.seen if m.get_type() == "COMMAND_ACK" and m.command == command]


def test_three_ground_stations_on_two_links_and_the_connect_sequence(
    p_controller_onnx: Path, tmp_path: Path
) -> None:
    port_a, port_bc = free_udp_port(), free_udp_port()
    a = Station(f"udpin:127.0.0.1:{port_a}")
    args = ("--gcs", f"udpin:127.0.0.1:{port_bc}")
    with SimulatedRover(p_controller_onnx, port_a, tmp_path, runtime_args=args) as sim:
        b = Station(f"udpout:127.0.0.1:{port_bc}", dialect="development")
        c = Station(f"udpout:127.0.0.1:{port_bc}")
        stations = [a, b, c]
        try:
            a.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 1, timeout_s=60)
            for s in (b, c):  # udpin: the runtime hears of B and C from their heartbeats
                s.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 1, timeout_s=30)
            a.mav.param_set_send(1, 1, b"FS_LINK_TIMEOUT", 5.0, 9)
            a.wait("PARAM_VALUE", lambda m: m.param_id == "FS_LINK_TIMEOUT")

            # Every station gets the telemetry.
            for s in stations:
                s.seen.clear()
            pump_all(stations, 2.5)
            for name, s in zip("ABC", stations, strict=True):
                kinds = {m.get_type() for m in s.seen if m.get_srcSystem() == 1}
                assert {"HEARTBEAT", "SYS_STATUS", "BATTERY_STATUS", "GLOBAL_POSITION_INT"} <= (
                    kinds
                ), (name, kinds)

            # Each one's command is answered to it alone.
            for s in stations:
                s.seen.clear()
            home = mavlink2.MAV_CMD_GET_HOME_POSITION
            c.mav.command_long_send(1, 1, home, 0, 0, 0, 0, 0, 0, 0, 0)
            c.wait("COMMAND_ACK", lambda m: m.command == home)
            a.mav.command_long_send(1, 1, mavlink2.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0,
                                    0, 0)  # fmt: skip
            a.wait("AUTOPILOT_VERSION")
            pump_all(stations, 1.0)
            assert len(acks(c, home)) == 1 and acks(a, home) == [] and acks(b, home) == []
            request = mavlink2.MAV_CMD_REQUEST_MESSAGE
            assert len(acks(a, request)) == 1 and acks(b, request) == [] and acks(c, request) == []

            # A parameter changed by one and the mode and arming reach all.
            c.mav.param_set_send(1, 1, b"WP_BOX_M", 0.6, 9)
            arm = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM
            b.mav.command_long_send(1, 1, arm, 0, 1, 0, 0, 0, 0, 0, 0)
            b.wait("COMMAND_ACK", lambda m: m.command == arm and m.result == 0)
            pump_all(stations, 1.5)
            for name, s in zip("ABC", stations, strict=True):
                assert any(
                    m.get_type() == "PARAM_VALUE" and m.param_id == "WP_BOX_M"
                    and abs(m.param_value - 0.6) < 1e-6 for m in s.seen
                ), name  # fmt: skip
                beats = [m for m in s.seen if m.get_type() == "HEARTBEAT"
                         and m.get_srcSystem() == 1]  # fmt: skip
                assert beats and beats[-1].base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED, name
            assert acks(a, arm) == [] and acks(c, arm) == []
            b.mav.command_long_send(1, 1, arm, 0, 0, 0, 0, 0, 0, 0, 0)
            b.wait("COMMAND_ACK", lambda m: m.command == arm)

            # QGC's connect sequence, from B (which knows the development dialect).
            elapsed, answered = connect_sequence(b)
            print(f"\nconnect sequence answered in {elapsed * 1000:.0f} ms: {answered}")
            assert elapsed < CONNECT_TARGET_S, answered
            sim.check_alive()
        finally:
            for s in stations:
                s.close()


def connect_sequence(s: Station) -> tuple[float, dict[str, float]]:
    """Send what QGC sends on connect, at once, and wait until everything is answered;
    returns the time to the last answer and the time to each."""
    m = s.mav
    s.seen.clear()
    started = time.monotonic()
    request = mavlink2.MAV_CMD_REQUEST_MESSAGE
    m.command_long_send(1, 1, request, 0, 148, 0, 0, 0, 0, 0, 0)  # AUTOPILOT_VERSION
    m.command_long_send(1, 1, mavlink2.MAV_CMD_REQUEST_PROTOCOL_VERSION, 0, 1, 0, 0, 0, 0, 0, 0)
    m.command_long_send(1, 1, request, 0, 435, 0, 0, 0, 0, 0, 0)  # AVAILABLE_MODES, all
    m.command_long_send(1, 1, request, 0, 436, 0, 0, 0, 0, 0, 0)  # CURRENT_MODE
    path = b"@PARAM/param.pck"
    m.file_transfer_protocol_send(
        0, 1, 1, ftp_request(0, 0, mavlink2.MAV_FTP_OPCODE_OPENFILERO, path)
    )
    m.param_request_list_send(1, 1)
    for mission_type in (0, 1, 2):
        m.mission_request_list_send(1, 1, mission_type)
    want: dict[str, Callable[[list[Any]], bool]] = {
        "AUTOPILOT_VERSION": lambda seen: any(x.get_type() == "AUTOPILOT_VERSION" for x in seen),
        "PROTOCOL_VERSION (unsupported)": lambda seen: any(
            x.get_type() == "COMMAND_ACK"
            and x.command == mavlink2.MAV_CMD_REQUEST_PROTOCOL_VERSION
            and x.result == mavlink2.MAV_RESULT_UNSUPPORTED for x in seen
        ),
        "AVAILABLE_MODES": lambda seen: sum(x.get_type() == "AVAILABLE_MODES" for x in seen) == 5,
        "CURRENT_MODE": lambda seen: any(x.get_type() == "CURRENT_MODE" for x in seen),
        "FTP NAK": lambda seen: any(
            x.get_type() == "FILE_TRANSFER_PROTOCOL"
            and ftp_header(x.payload)[2] == mavlink2.MAV_FTP_OPCODE_NAK for x in seen
        ),
        "all parameters": lambda seen: _all_params(seen),
        "mission, fence, rally counts": lambda seen: {
            x.mission_type for x in seen if x.get_type() == "MISSION_COUNT"
        } == {0, 1, 2},
    }  # fmt: skip
    answered: dict[str, float] = {}
    deadline = started + 10.0
    while len(answered) < len(want) and time.monotonic() < deadline:
        s.pump(0.01)
        for name, test in want.items():
            if name not in answered and test(s.seen):
                answered[name] = round(time.monotonic() - started, 3)
    assert len(answered) == len(want), f"unanswered: {set(want) - set(answered)}"
    return max(answered.values()), answered


def _all_params(seen: list[Any]) -> bool:
    values = [x for x in seen if x.get_type() == "PARAM_VALUE"]
    return bool(values) and len({x.param_index for x in values}) == values[0].param_count
