"""The runtime's ground-station links on real loopback sockets: a udpin link that two ground
stations send to, and a udpout link; what goes to all and what to the asker alone; and
RuntimeSettings' checks of repeated --gcs."""

from __future__ import annotations

import os
import socket
from pathlib import Path
from typing import Any

import pytest

from protocols.mavlink import mavlink2, statustext
from runtime.cli import RuntimeSettings
from runtime.links import GcsLinks, Origin, to_everyone

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

_parser = mavlink2.MAVLink(None)


def udp(port: int = 0) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    sock.settimeout(0.5)
    return sock


def received(sock: socket.socket) -> list[str]:
    kinds = []
    while True:
        try:
            data = sock.recv(65536)
        except TimeoutError:
            return kinds
        sock.settimeout(0.1)
        kinds += [m.get_type() for m in (_parser.parse_buffer(data) or [])]


def beat(sock: socket.socket, port: int) -> None:
    packer = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    msg = mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
    sock.sendto(bytes(msg.pack(packer)), ("127.0.0.1", port))


def test_replies_go_to_the_asker_and_telemetry_to_all() -> None:
    listener = udp()  # a ground station the udpout link sends to
    udpin = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=1, dialect="common")
    port = udpin.port.getsockname()[1]
    udpout = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{listener.getsockname()[1]}", source_system=1, dialect="common"
    )
    links = GcsLinks([udpin, udpout])
    b, c = udp(), udp()
    try:
        beat(b, port)
        beat(c, port)
        got: list[tuple[bytes, Any]] = []
        for _ in range(50):
            r = links.receive(0)
            if r is not None:
                got.append(r)
            if len(got) == 2:
                break
        assert {a for _, a in got} == {b.getsockname(), c.getsockname()}
        assert links.receive(0) is None and links.receive(1) is None  # nothing waiting

        links.send_all(mavlink2.MAVLink_sys_status_message(*[0] * 16))
        assert received(b) == received(c) == received(listener) == ["SYS_STATUS"]

        ack = mavlink2.MAVLink_command_ack_message(512, 0, 0, 0, 255, 190)
        links.send_to(Origin(0, b.getsockname()), ack)
        assert received(b) == ["COMMAND_ACK"] and received(c) == [] and received(listener) == []
        links.send_to(Origin(1, None), ack)
        assert received(listener) == ["COMMAND_ACK"] and received(b) == received(c) == []
        # A stranger writing to the udpout link's port gets its own answer, not the listener.
        links.send_to(Origin(1, c.getsockname()), ack)
        assert received(c) == ["COMMAND_ACK"] and received(listener) == []
        seq = udpin.mav.seq
        links.send_to(Origin(0, c.getsockname()), ack)
        assert udpin.mav.seq == (seq + 1) % 256  # numbered as MAVLink.send numbers
    finally:
        links.close()
        for sock in (listener, b, c):
            sock.close()


def test_what_every_station_must_see_goes_to_all() -> None:
    value = mavlink2.MAVLink_param_value_message(b"WP_BOX_M", 0.6, 9, 20, 0)
    assert to_everyone("PARAM_SET", value) and not to_everyone("PARAM_REQUEST_LIST", value)
    assert to_everyone("COMMAND_LONG", statustext(mavlink2.MAV_SEVERITY_INFO, "Armed"))
    assert to_everyone("COMMAND_LONG", mavlink2.MAVLink_heartbeat_message(10, 0, 129, 4, 4, 3))
    ack = mavlink2.MAVLink_command_ack_message(400, 0, 0, 0, 255, 190)
    assert not to_everyone("COMMAND_LONG", ack)


@pytest.mark.parametrize(
    ("urls", "match"),
    [((), "at least one"), (("udpout:1.2.3.4:5", "udpout:1.2.3.4:5"), "same link twice"),
     (("udpout:127.0.0.1:14550", "14551"), "pymavlink URL")],
)  # fmt: skip
def test_repeated_gcs_links_are_checked(urls: tuple[str, ...], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        RuntimeSettings(model_path=Path("m.onnx"), gcs_urls=urls)
    with pytest.raises(ValueError, match="at least one"):
        GcsLinks([])


def test_gcs_repeats_and_replaces_its_default() -> None:
    from runtime.cli import DEFAULT_GCS_URL, _parser

    assert _parser().parse_args(["--model", "m.onnx"]).gcs == [DEFAULT_GCS_URL]
    args = _parser().parse_args(["--model", "m.onnx", "--gcs", "udpin:0.0.0.0:1", "--gcs",
                                 "udpout:10.0.0.2:14550"])  # fmt: skip
    assert args.gcs == ["udpin:0.0.0.0:1", "udpout:10.0.0.2:14550"]
