"""The ground station's settings: one frozen record, validated before any socket opens.

Validation happens here rather than in the socket loop so that a typo on the command line
(``--retries -1``, a sysid of 0) is reported as a usage error before anything is sent to the
vehicle, and so that the link and the commands can trust every value they are given.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from protocols.geo import DEFAULT_ORIGIN, GeoOrigin
from protocols.mavlink import mavlink2

DEFAULT_CONNECT = "udpin:0.0.0.0:14550"
"""Listen where the runtime's default ``--gcs udpout:127.0.0.1:14550`` sends, so a GCS and a
runtime on one machine find each other without flags (MAVProxy and QGC use the same port)."""

"""The component id ground stations send from (MAVProxy and Mission Planner use it)."""

_URL_SCHEMES = ("udpin:", "udpout:", "udp:", "udpbcast:", "tcp:", "tcpin:")


@dataclass(frozen=True)
class GcsSettings:
    """How ``ppmc-gcs`` talks to the vehicle; every field maps to a global command-line option."""

    connect: str = DEFAULT_CONNECT
    """pymavlink connection URL (``udpin:HOST:PORT`` listens, ``udpout:HOST:PORT`` sends first,
    ``tcp:HOST:PORT`` connects); a serial device path also works on a real rover."""
    heartbeat_timeout_s: float = 10.0
    """How long to wait for the vehicle's first HEARTBEAT before giving up."""
    reply_timeout_s: float = 1.5
    """Resend a command or mission message after this long without an answer (spec: 1.5 s)."""
    retries: int = 5
    """Resends of one unanswered message before the operation fails (spec and QGC: 5)."""
    system_id: int = 255
    """This GCS's MAVLink system id; 255 is the ground-station convention."""
    component_id: int = mavlink2.MAV_COMP_ID_MISSIONPLANNER
    tlog: Path | None = None
    """Record every packet sent and received here, MAVProxy's .tlog format."""
    home: GeoOrigin = DEFAULT_ORIGIN
    """The lat/lon of the vehicle's local origin; converts ``--local`` metres and the local
    coordinates shown by ``download`` and ``watch``. Must match the runtime's home."""
    signing_key: bytes | None = field(default=None, repr=False)
    """MAVLink 2 signing key (32 bytes): sign everything sent, accept only validly signed
    messages (and RADIO_STATUS). ``repr=False`` keeps it out of every log and traceback."""

    def __post_init__(self) -> None:
        if not self.connect or not (
            self.connect.startswith(_URL_SCHEMES) or self.connect.startswith(("/", "COM"))
        ):
            raise ValueError(
                f"connect must be a pymavlink URL such as {DEFAULT_CONNECT} "
                f"(or a serial device), got {self.connect!r}"
            )
        for name in ("heartbeat_timeout_s", "reply_timeout_s"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number of seconds, got {value!r}")
        _check_int("retries", self.retries, 0, 100)
        _check_int("system_id", self.system_id, 1, 255)
        _check_int("component_id", self.component_id, 0, 255)
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise ValueError("signing_key must be 32 bytes")


def _check_int(name: str, value: int, low: int, high: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise ValueError(f"{name} must be an integer in [{low}, {high}], got {value!r}")
