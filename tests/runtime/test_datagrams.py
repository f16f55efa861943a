"""Each UDP datagram stands alone: a truncated or corrupted frame costs only its own datagram.

Radio bridges and lossy networks deliver datagrams that hold part of a frame. A parser that
carries the partial frame over into the next datagram swallows the valid frame that follows,
so a command is lost that arrived whole. These tests send such datagrams over real UDP to the
runtime (``ppmc-runtime``) and to the ground station's link (``ppmc-gcs``).
"""

from __future__ import annotations

import socket
import time
from pathlib import Path
from typing import Any

import pytest

import ground_station  # noqa: F401  (MAVLink 2 before pymavlink.mavutil loads)
from ground_station.link import VehicleLink
from ground_station.settings import GcsSettings
from protocols.mavlink import VEHICLE_COMPONENT_ID, VEHICLE_SYSTEM_ID, mavlink2, parse_datagram
from sim_vehicle.stack import (
    GCS_COMPONENT_ID,
    GCS_SYSTEM_ID,
    Gcs,
    free_udp_port,
    start_runtime,
    stop,
)


def frame(msg: Any, system_id: int = GCS_SYSTEM_ID, component_id: int = GCS_COMPONENT_ID) -> bytes:
    """``msg`` as a MAVLink 2 frame on the wire."""
    mav = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
    return bytes(msg.pack(mav))


PARAM_LIST = mavlink2.MAVLink_param_request_list_message(1, 1)
READ_WP_BOX = mavlink2.MAVLink_param_request_read_message(1, 1, b"WP_BOX_M", -1)
READ_FENCE = mavlink2.MAVLink_param_request_read_message(1, 1, b"FENCE_RADIUS", -1)

PARTIAL_DATAGRAMS = [
    pytest.param(frame(PARAM_LIST)[:4], id="first 4 bytes of a frame"),
    pytest.param(b"\xfd\xff", id="fd ff"),
    pytest.param(frame(READ_FENCE)[:-3], id="a frame without its last 3 bytes"),
]


def _parser() -> Any:
    """A parser as pymavlink's connections make it: robust, so garbage is BAD_DATA."""
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.robust_parsing = True
    return mav


@pytest.mark.parametrize("partial", PARTIAL_DATAGRAMS)
def test_a_partial_datagram_costs_only_itself(partial: bytes) -> None:
    mav = _parser()
    assert [m for m in parse_datagram(mav, partial) if m.get_type() != "BAD_DATA"] == []
    got = parse_datagram(mav, frame(PARAM_LIST))
    assert [m.get_type() for m in got] == ["PARAM_REQUEST_LIST"]


def test_frames_glued_in_one_datagram_all_count_and_a_split_frame_none() -> None:
    mav = _parser()
    glued = frame(READ_WP_BOX) + frame(READ_FENCE) + frame(PARAM_LIST)
    names = [m.get_type() for m in parse_datagram(mav, glued)]
    assert names == ["PARAM_REQUEST_READ", "PARAM_REQUEST_READ", "PARAM_REQUEST_LIST"]
    whole = frame(READ_WP_BOX)
    first, second = whole[:7], whole[7:]
    assert [m for m in parse_datagram(mav, first) if m.get_type() != "BAD_DATA"] == []
    assert [m for m in parse_datagram(mav, second) if m.get_type() != "BAD_DATA"] == []
    corrupted = bytearray(frame(READ_FENCE))
    corrupted[12] ^= 0xFF  # inside the payload: the CRC fails
    got = parse_datagram(mav, bytes(corrupted) + frame(PARAM_LIST))
    assert [m.get_type() for m in got if m.get_type() != "BAD_DATA"] == ["PARAM_REQUEST_LIST"]


@pytest.mark.slow
@pytest.mark.parametrize("partial", PARTIAL_DATAGRAMS)
def test_the_runtime_answers_the_command_after_a_partial_datagram(
    p_controller_onnx: Path, partial: bytes
) -> None:
    gcs = Gcs()
    runtime = start_runtime(p_controller_onnx, free_udp_port(), gcs.port)  # no simulator
    try:
        gcs.wait("HEARTBEAT", lambda m: m.get_srcSystem() == VEHICLE_SYSTEM_ID, timeout_s=30)
        (vehicle,) = gcs.conn.clients  # the runtime, the one sender heard
        for _ in range(3):
            gcs.conn.port.sendto(partial, vehicle)
            gcs.conn.port.sendto(frame(READ_WP_BOX), vehicle)
            reply = gcs.wait("PARAM_VALUE", lambda m: m.param_id == "WP_BOX_M", timeout_s=2)
            assert reply.param_value > 0
        start = len(gcs.seen)
        gcs.conn.port.sendto(frame(READ_WP_BOX) + frame(READ_FENCE), vehicle)  # glued
        gcs.wait("PARAM_VALUE", lambda m: m.param_id == "FENCE_RADIUS", timeout_s=2)
        answered = [m.param_id for m in gcs.seen[start:] if m.get_type() == "PARAM_VALUE"]
        assert answered == ["WP_BOX_M", "FENCE_RADIUS"]
    finally:
        code, _, err = stop(runtime)
        gcs.close()
    assert code == 0, err


@pytest.mark.parametrize("partial", PARTIAL_DATAGRAMS)
def test_the_ground_station_hears_the_heartbeat_after_a_partial_datagram(partial: bytes) -> None:
    port = free_udp_port()
    settings = GcsSettings(connect=f"udpin:127.0.0.1:{port}")
    heartbeat = mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_GROUND_ROVER, mavlink2.MAV_AUTOPILOT_GENERIC, 0, 4, 3, 3
    )
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as vehicle, VehicleLink(settings) as link:
        link.open()
        deadline = time.monotonic() + 3.0
        found = None
        while found is None and time.monotonic() < deadline:
            vehicle.sendto(partial, ("127.0.0.1", port))
            whole = frame(heartbeat, VEHICLE_SYSTEM_ID, VEHICLE_COMPONENT_ID)
            vehicle.sendto(whole, ("127.0.0.1", port))
            found = link.recv(0.2)
        assert found is not None and found.get_type() == "HEARTBEAT"


def test_stream_links_resynchronize_after_a_bad_crc() -> None:
    """TCP and serial links are byte streams, so they keep stream parsing; after a frame whose
    CRC fails, the parser finds the next frame start and goes on."""
    mav = _parser()
    corrupted = bytearray(frame(READ_FENCE))
    corrupted[12] ^= 0xFF
    stream = bytes(corrupted) + b"\x00\x13" + frame(PARAM_LIST) + frame(READ_WP_BOX)
    got = []
    for i in range(0, len(stream), 5):  # arriving in arbitrary pieces
        got += mav.parse_buffer(stream[i : i + 5]) or []
    assert [m.get_type() for m in got if m.get_type() != "BAD_DATA"] == [
        "PARAM_REQUEST_LIST",
        "PARAM_REQUEST_READ",
    ]
