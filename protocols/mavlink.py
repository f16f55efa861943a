"""MAVLink 2 identity, constants and small message builders shared by the runtime and the GCS.

pymavlink decides between MAVLink 1 and 2 message classes at import time, and the MAVLink 1
classes silently lack the extension fields this stack depends on (``mission_type`` above all).
Every module in ``protocols/`` therefore gets the dialect from here, never by importing pymavlink
directly, so the environment variable is set before the first import no matter who imports first.

Message objects are plain pymavlink ``MAVLink_*_message`` instances; packing them into bytes
(and choosing source ids) is the job of the process that owns the socket.
"""

from __future__ import annotations

import math
import os
from enum import IntEnum
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink2

__all__ = [
    "MAV_AUTOPILOT_GENERIC",
    "MAV_COMP_ID_AUTOPILOT1",
    "MAV_TYPE_GROUND_ROVER",
    "VEHICLE_CAPABILITIES",
    "VEHICLE_COMPONENT_ID",
    "VEHICLE_SYSTEM_ID",
    "MavState",
    "RoverMode",
    "addressed_to",
    "command_ack",
    "decode_do_set_mode",
    "heartbeat",
    "mavlink2",
    "mission_result_name",
]

MAV_TYPE_GROUND_ROVER = 10
"""HEARTBEAT.type: pymavlink and MAVProxy pick ArduPilot Rover mode names from this alone."""
MAV_AUTOPILOT_GENERIC = 0
"""HEARTBEAT.autopilot: a custom autopilot must not claim PX4 (12) or ArduPilot (3)."""
MAV_COMP_ID_AUTOPILOT1 = 1
VEHICLE_SYSTEM_ID = 1
VEHICLE_COMPONENT_ID = MAV_COMP_ID_AUTOPILOT1

_CUSTOM_MODE_ENABLED = 1  # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
_SAFETY_ARMED = 128  # MAV_MODE_FLAG_SAFETY_ARMED
_PX4_MAIN_MODE_AUTO = 4
_PX4_AUTO_SUB_MODES = {3: "HOLD", 4: "AUTO", 5: "RTL"}  # LOITER, MISSION, RTL


VEHICLE_CAPABILITIES = 4 | 8 | 8192
"""AUTOPILOT_VERSION.capabilities: MISSION_INT | COMMAND_INT | MAVLINK2. MAVSDK fails every
upload to a vehicle without MISSION_INT; fence/rally bits stay off because they are not stored."""


class MavState(IntEnum):
    """HEARTBEAT.system_status values the runtime uses (MAV_STATE)."""

    STANDBY = 3
    ACTIVE = 4
    CRITICAL = 5
    EMERGENCY = 6


class RoverMode(IntEnum):
    """ArduPilot Rover custom-mode numbers (``Rover/mode.h``).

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


def heartbeat(mode: RoverMode, armed: bool, system_status: MavState | int) -> Any:
    """The vehicle's 1 Hz HEARTBEAT, as a GENERIC-autopilot ground rover.

    ``custom_mode`` carries the Rover mode number with the custom-mode flag set, which is what
    MAVProxy and QGC decode mode names from; the armed flag is what their arm checks read.
    """
    if not 0 <= system_status <= 8:
        raise ValueError(f"system_status must be a MAV_STATE 0..8, got {system_status}")
    base_mode = _CUSTOM_MODE_ENABLED | (_SAFETY_ARMED if armed else 0)
    return mavlink2.MAVLink_heartbeat_message(
        MAV_TYPE_GROUND_ROVER, MAV_AUTOPILOT_GENERIC, base_mode, int(mode), int(system_status), 3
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
    if not int(param1) & _CUSTOM_MODE_ENABLED:
        return None
    main_mode, sub_mode = int(param2), int(param3)
    if main_mode == _PX4_MAIN_MODE_AUTO and sub_mode != 0:
        name = _PX4_AUTO_SUB_MODES.get(sub_mode)
        return RoverMode[name] if name is not None else None
    try:
        return RoverMode(main_mode)
    except ValueError:
        return None
