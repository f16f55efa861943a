"""MAVLink 2 identity, constants and small message builders shared by the runtime and the GCS.

pymavlink decides between MAVLink 1 and 2 message classes at import time, and the MAVLink 1
classes silently lack the extension fields this stack depends on (``mission_type`` above all).
Every module in ``protocols/`` therefore gets the dialect from here, never by importing pymavlink
directly, so the environment variable is set before the first import no matter who imports first.

Message objects are plain pymavlink ``MAVLink_*_message`` instances; packing them into bytes
(and choosing source ids) is the job of the process that owns the socket.
"""

from __future__ import annotations

import hashlib
import math
import os
import re
import stat
from enum import IntEnum
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink2
from pymavlink.dialects.v20 import development as mavlink_dev

__all__ = [
    "UNSIGNED_ALLOWED",
    "VEHICLE_AUTOPILOT",
    "VEHICLE_CAPABILITIES",
    "VEHICLE_COMPONENT_ID",
    "VEHICLE_SYSTEM_ID",
    "MavState",
    "RoverMode",
    "SigningKeyError",
    "addressed_to",
    "allow_unsigned",
    "available_modes",
    "command_ack",
    "current_mode",
    "decode_do_set_mode",
    "frame_header",
    "heartbeat",
    "mavlink2",
    "mavlink_dev",
    "mission_result_name",
    "parse_datagram",
    "parse_signing_key",
    "read_signing_key",
    "signing_timestamp",
    "statustext",
]

VEHICLE_TYPE = mavlink2.MAV_TYPE_GROUND_ROVER
"""HEARTBEAT.type: pymavlink and MAVProxy pick ArduPilot Rover mode names from this alone."""
VEHICLE_AUTOPILOT = mavlink2.MAV_AUTOPILOT_GENERIC
"""HEARTBEAT.autopilot: a custom autopilot must not claim PX4 or ArduPilot."""
VEHICLE_SYSTEM_ID = 1
VEHICLE_COMPONENT_ID = mavlink2.MAV_COMP_ID_AUTOPILOT1
# PX4 custom modes (not in the common dialect): main mode AUTO and its sub-modes.
_PX4_MAIN_MODE_AUTO = 4
_PX4_AUTO_SUB_MODES = {3: "HOLD", 4: "AUTO", 5: "RTL"}  # LOITER, MISSION, RTL


ARM_FORCE_MAGIC = 21196
"""param2 of MAV_CMD_COMPONENT_ARM_DISARM that skips the vehicle's arming checks (MAVLink)."""
MAVPROXY_ARM_FORCE = 2989
"""param2 that MAVProxy's ``arm throttle force`` sends instead."""

VEHICLE_CAPABILITIES = (
    mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
    | mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
)
"""AUTOPILOT_VERSION.capabilities: MISSION_INT | COMMAND_INT | MAVLINK2 | MISSION_RALLY |
MISSION_FENCE. MAVSDK fails every upload to a vehicle without MISSION_INT; QGC fetches rally
points and the fence on connect only when their bits are set."""


class MavState(IntEnum):
    """HEARTBEAT.system_status values the runtime uses (MAV_STATE)."""

    STANDBY = mavlink2.MAV_STATE_STANDBY
    ACTIVE = mavlink2.MAV_STATE_ACTIVE
    CRITICAL = mavlink2.MAV_STATE_CRITICAL
    EMERGENCY = mavlink2.MAV_STATE_EMERGENCY


class RoverMode(IntEnum):
    """ArduPilot Rover custom-mode numbers (``Rover/mode.h``; not in the common dialect, so
    stated here and checked against pymavlink's ``mavutil.mode_mapping_rover`` by a test).

    Ground stations that see MAV_TYPE_GROUND_ROVER map mode names to these numbers, so
    ``mode auto`` in MAVProxy arrives as custom mode 10. Not every number is implemented by
    the runtime; it answers the ones it lacks with MAV_RESULT_UNSUPPORTED.
    """

    MANUAL = 0
    ACRO = 1
    STEERING = 3
    HOLD = 4
    LOITER = 5
    AUTO = 10
    RTL = 11
    GUIDED = 15


MODE_STANDARD = {
    RoverMode.MANUAL: mavlink_dev.MAV_STANDARD_MODE_NON_STANDARD,
    RoverMode.HOLD: mavlink_dev.MAV_STANDARD_MODE_POSITION_HOLD,
    RoverMode.AUTO: mavlink_dev.MAV_STANDARD_MODE_MISSION,
    RoverMode.RTL: mavlink_dev.MAV_STANDARD_MODE_SAFE_RECOVERY,
    RoverMode.GUIDED: mavlink_dev.MAV_STANDARD_MODE_NON_STANDARD,
}
"""The MAV_STANDARD_MODE each implemented Rover mode is (development dialect), in the order
AVAILABLE_MODES lists them: HOLD is a rover's position hold (it stops), AUTO flies the
mission, RTL is the safe recovery; MANUAL and GUIDED have no standard counterpart."""


def available_modes(index: int = 0) -> list[Any]:
    """AVAILABLE_MODES (development dialect) for MAV_CMD_REQUEST_MESSAGE: every implemented
    mode for ``index`` 0, the one mode at a 1-based ``index`` (ValueError beyond the count)."""
    modes = list(MODE_STANDARD)
    if not 0 <= index <= len(modes):
        raise ValueError(f"mode index must be in [0, {len(modes)}], got {index}")
    chosen = range(1, len(modes) + 1) if index == 0 else (index,)
    out = []
    for i in chosen:
        mode = modes[i - 1]
        name = mode.name.encode("ascii")
        standard = MODE_STANDARD[mode]
        out.append(
            mavlink_dev.MAVLink_available_modes_message(len(modes), i, standard, int(mode), 0, name)
        )
    return out


def current_mode(mode: RoverMode) -> Any:
    """CURRENT_MODE (development dialect): the mode, standard and custom, as it is."""
    standard = MODE_STANDARD.get(mode, mavlink_dev.MAV_STANDARD_MODE_NON_STANDARD)
    return mavlink_dev.MAVLink_current_mode_message(standard, int(mode), int(mode))


def _reset_parser(mav: Any) -> None:
    """Forget a partly received frame: pymavlink's parser state, as its constructor sets it."""
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
    mav.have_prefix_error = False


def parse_datagram(mav: Any, datagram: bytes) -> list[Any]:
    """Every message in one UDP datagram, the datagram parsed on its own.

    MAVLink over UDP puts whole frames in a datagram (one or several), never part of one, so a
    partial frame left at the end is dropped rather than kept for the next datagram: a
    truncated or corrupted datagram costs only itself, not the valid frame that comes next.
    ``mav`` is a pymavlink ``MAVLink`` parser (a connection's ``.mav``: its signing state
    applies) with ``robust_parsing`` on, as every pymavlink connection has it: what fails to
    parse comes back as BAD_DATA messages.
    """
    _reset_parser(mav)
    try:
        return mav.parse_buffer(datagram) or []
    finally:
        _reset_parser(mav)


def frame_header(datagram: bytes) -> tuple[int, int, int] | None:
    """(system id, component id, message id) of the MAVLink 2 frame a datagram starts with,
    read from its header without parsing or checking it; None if it does not start with one.

    For deciding cheaply what to do with a datagram before paying for its parse (the runtime
    drops a flooding sender's datagrams on it): the header is unverified (its CRC and signature
    are checked by the parse), so it may only ever make the receiver do less.
    """
    if len(datagram) < 10 or datagram[0] != mavlink2.PROTOCOL_MARKER_V2:
        return None
    return datagram[5], datagram[6], int.from_bytes(datagram[7:10], "little")


STATUSTEXT_MAX_CHARS = 50


def statustext(severity: int, text: str) -> Any:
    """A STATUSTEXT (MAV_SEVERITY ``severity``), cut to the 50 ASCII characters one carries."""
    raw = text[:STATUSTEXT_MAX_CHARS].encode("ascii", "replace")
    return mavlink2.MAVLink_statustext_message(severity, raw, 0, 0)


def heartbeat(mode: RoverMode, armed: bool, system_status: MavState | int) -> Any:
    """The vehicle's 1 Hz HEARTBEAT, as a GENERIC-autopilot ground rover.

    ``custom_mode`` carries the Rover mode number with the custom-mode flag set, which is what
    MAVProxy and QGC decode mode names from; the armed flag is what their arm checks read.
    """
    if not 0 <= system_status <= 8:
        raise ValueError(f"system_status must be a MAV_STATE 0..8, got {system_status}")
    base_mode = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
        mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
    )
    return mavlink2.MAVLink_heartbeat_message(
        VEHICLE_TYPE, VEHICLE_AUTOPILOT, base_mode, int(mode), int(system_status), 3
    )


def command_ack(request: Any, result: int, progress: int = 0) -> Any:
    """COMMAND_ACK for a COMMAND_LONG/COMMAND_INT, addressed to its sender.

    MAVSDK drops acks addressed to anyone else and retries the command, so the target ids are
    taken from the request itself rather than left to the caller.
    """
    return mavlink2.MAVLink_command_ack_message(
        request.command, result, progress, 0, request.get_srcSystem(), request.get_srcComponent()
    )


def addressed_to(msg: Any, system_id: int, component_id: int) -> bool:
    """Whether ``msg`` targets this system and component; id 0 is broadcast and is accepted.

    Messages without target fields (HEARTBEAT, telemetry) count as addressed to everyone.
    """
    target_system = getattr(msg, "target_system", 0)
    target_component = getattr(msg, "target_component", 0)
    return target_system in (0, system_id) and target_component in (0, component_id)


def mission_result_name(code: int) -> str:
    """``MAV_MISSION_RESULT`` name for a code, e.g. 2 -> ``MAV_MISSION_UNSUPPORTED_FRAME``."""
    entry = mavlink2.enums["MAV_MISSION_RESULT"].get(code)
    if entry is None or entry.name.endswith("ENUM_END"):
        return f"MAV_MISSION_RESULT({code})"
    return str(entry.name)


def decode_do_set_mode(param1: float, param2: float, param3: float) -> RoverMode | None:
    """The Rover mode a MAV_CMD_DO_SET_MODE asks for, or None when it names none we know.

    Two encodings arrive at a GENERIC vehicle:

    * ArduPilot style (MAVProxy, pymavlink ``set_mode``): param1 has the custom-mode flag,
      param2 is the Rover mode number, param3 is 0.
    * PX4 style (MAVSDK decodes a GENERIC autopilot as PX4): param2 = 4 (AUTO main mode) and
      param3 = sub mode: 4 MISSION -> AUTO, 3 LOITER -> HOLD, 5 RTL -> RTL.

    They collide on param2 = 4 (PX4 AUTO vs Rover HOLD); a non-zero param3 decides, because
    ArduPilot-style senders leave it 0. Without the custom-mode flag no mode is named.
    """
    if not all(math.isfinite(p) for p in (param1, param2, param3)):
        return None
    if not int(param1) & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return None
    main_mode, sub_mode = int(param2), int(param3)
    if main_mode == _PX4_MAIN_MODE_AUTO and sub_mode != 0:
        name = _PX4_AUTO_SUB_MODES.get(sub_mode)
        return RoverMode[name] if name is not None else None
    try:
        return RoverMode(main_mode)
    except ValueError:
        return None


# --- MAVLink 2 signing: the key file both ends read ------------------------------------------

SIGNING_EPOCH_UNIX_S = 1420070400
"""Signing timestamps count 10 us units since 2015-01-01 00:00 UTC."""
UNSIGNED_ALLOWED = frozenset({109, 166})
"""RADIO_STATUS and RADIO: telemetry radios inject them unsigned (they do not know the key),
and they carry link quality only. ArduPilot accepts these two unsigned and nothing else."""
_HEX_KEY = re.compile(r"[0-9a-fA-F]{64}")


class SigningKeyError(ValueError):
    """A signing key file that must not be used, with the reason (never the key)."""


def signing_timestamp(unix_s: float) -> int:
    """The signing timestamp for a wall-clock time (the caller's clock: this module has none)."""
    return max(0, int((unix_s - SIGNING_EPOCH_UNIX_S) * 100_000))


def allow_unsigned(mav: Any, msg_id: int) -> bool:
    """pymavlink's ``allow_unsigned_callback`` for signed links: radio messages only."""
    return msg_id in UNSIGNED_ALLOWED


def parse_signing_key(data: bytes) -> bytes:
    """The 32-byte key a key file stands for.

    A file holds either the key as 64 hex digits, or a passphrase on one line, whose key is
    sha256(passphrase): the rule of MAVProxy's ``signing setup PASSPHRASE``, so one passphrase
    works for MAVProxy and for ``ppmc-gcs --signing-key``. A trailing newline is ignored.
    """
    text = data.decode("utf-8", "strict").rstrip("\r\n")
    if not text:
        raise SigningKeyError("is empty: write 64 hex digits or a passphrase")
    if "\n" in text:
        raise SigningKeyError("must hold one line: 64 hex digits or a passphrase")
    key = (
        bytes.fromhex(text)
        if _HEX_KEY.fullmatch(text)
        else hashlib.sha256(data.rstrip(b"\r\n")).digest()
    )
    if key == bytes(32):
        raise SigningKeyError("is the all-zero key, which means signing off: drop --signing-key")
    return key


def read_signing_key(path: Path) -> bytes:
    """Load a key file, refusing one that others can read (the key is the whole secret)."""
    try:
        info = path.stat()
    except OSError as error:
        raise SigningKeyError(f"signing key {path}: {error.strerror}") from None
    if not stat.S_ISREG(info.st_mode):
        raise SigningKeyError(f"signing key {path} is not a regular file")
    if info.st_mode & 0o077:
        raise SigningKeyError(
            f"signing key {path} is accessible by group/others "
            f"(mode {stat.S_IMODE(info.st_mode):o}): chmod 600 {path}"
        )
    try:
        return parse_signing_key(path.read_bytes())
    except UnicodeDecodeError:
        raise SigningKeyError(f"signing key {path} is not text") from None
    except SigningKeyError as error:
        raise SigningKeyError(f"signing key {path} {error}") from None
