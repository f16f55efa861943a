"""The MAVLink mission protocol as two sans-IO state machines: the vehicle's and the GCS's.

Both sides take decoded pymavlink messages plus ``now`` (seconds, any monotonic origin) and
return the messages to send, already addressed; ``poll(now)`` drives the retry timers. No
sockets, no clock: lockstep simulation, real time and the in-memory tests run the same code.

Field knowledge baked in (what MAVProxy, QGroundControl and MAVSDK do; docs/design.md):

* Items are requested one at a time with MISSION_REQUEST_INT, never the deprecated
  MISSION_REQUEST (MAVSDK rejects it); a GCS that still sends MISSION_REQUEST gets
  MISSION_ITEM_INT back.
* An out-of-order item is dropped and the expected one requested again: QGC aborts on an
  INVALID_SEQUENCE ack from a non-ArduPilot vehicle.
* ``mission_type`` is echoed in every COUNT, REQUEST_INT and ACK: QGC drops mismatches.
* A new mission is validated as a whole and swapped in only after the last item arrived;
  any error or timeout leaves the stored mission exactly as it was.
* Seq 0 is the first mission item (the PX4 rule), not a home position: MAVProxy's ``wp load``
  sends a file's row 0 as it is, and this vehicle takes its home from ``protocols.geo``.
* The vehicle stores one list per mission type it has a validator for (MISSION always; RALLY
  and FENCE when the runtime gives validators for them), each uploaded, downloaded, cleared
  and versioned on its own; other types are answered UNSUPPORTED (uploads) or empty
  (downloads), so QGC's connect sequence never waits on them.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from enum import Enum, IntEnum
from typing import Any, Literal

from protocols.mavlink import (
    VEHICLE_COMPONENT_ID,
    VEHICLE_SYSTEM_ID,
    addressed_to,
    mavlink2,
    mission_result_name,
)

GLOBAL_FRAMES = frozenset(
    {
        mavlink2.MAV_FRAME_GLOBAL,
        mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        mavlink2.MAV_FRAME_GLOBAL_INT,
        mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        mavlink2.MAV_FRAME_GLOBAL_TERRAIN_ALT,
        mavlink2.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    }
)
"""Frames whose MISSION_ITEM_INT x/y are latitude/longitude in degE7 (QGC and MAVProxy also
put the non-INT global frames GLOBAL and GLOBAL_RELATIVE_ALT inside MISSION_ITEM_INT and still
scale by 1e7)."""
LOCAL_FRAMES = frozenset(
    {
        mavlink2.MAV_FRAME_LOCAL_NED,
        mavlink2.MAV_FRAME_LOCAL_ENU,
        mavlink2.MAV_FRAME_LOCAL_OFFSET_NED,
        mavlink2.MAV_FRAME_BODY_NED,
        mavlink2.MAV_FRAME_BODY_OFFSET_NED,
        mavlink2.MAV_FRAME_BODY_FRD,
        mavlink2.MAV_FRAME_LOCAL_FRD,
        mavlink2.MAV_FRAME_LOCAL_FLU,
    }
)
"""Frames whose MISSION_ITEM_INT x/y are metres times 1e4."""

_INT32_MIN, _INT32_MAX = -(2**31), 2**31 - 1


class MissionResult(IntEnum):
    """MAV_MISSION_RESULT: the ``type`` of a MISSION_ACK."""

    ACCEPTED = mavlink2.MAV_MISSION_ACCEPTED
    ERROR = mavlink2.MAV_MISSION_ERROR
    UNSUPPORTED_FRAME = mavlink2.MAV_MISSION_UNSUPPORTED_FRAME
    UNSUPPORTED = mavlink2.MAV_MISSION_UNSUPPORTED
    NO_SPACE = mavlink2.MAV_MISSION_NO_SPACE
    INVALID = mavlink2.MAV_MISSION_INVALID
    INVALID_PARAM1 = mavlink2.MAV_MISSION_INVALID_PARAM1
    INVALID_PARAM2 = mavlink2.MAV_MISSION_INVALID_PARAM2
    INVALID_PARAM3 = mavlink2.MAV_MISSION_INVALID_PARAM3
    INVALID_PARAM4 = mavlink2.MAV_MISSION_INVALID_PARAM4
    INVALID_PARAM5_X = mavlink2.MAV_MISSION_INVALID_PARAM5_X
    INVALID_PARAM6_Y = mavlink2.MAV_MISSION_INVALID_PARAM6_Y
    INVALID_PARAM7 = mavlink2.MAV_MISSION_INVALID_PARAM7
    INVALID_SEQUENCE = mavlink2.MAV_MISSION_INVALID_SEQUENCE
    DENIED = mavlink2.MAV_MISSION_DENIED
    OPERATION_CANCELLED = mavlink2.MAV_MISSION_OPERATION_CANCELLED


def xy_scale(frame: int) -> float:
    """Factor from a frame's natural x/y unit (degrees, metres) to MISSION_ITEM_INT integers."""
    if frame in GLOBAL_FRAMES:
        return 1e7
    if frame in LOCAL_FRAMES:
        return 1e4
    return 1.0


def _check_int(name: str, value: int, low: int, high: int) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or not low <= value <= high:
        raise ValueError(f"{name} must be an integer in [{low}, {high}], got {value!r}")


@dataclass(frozen=True)
class MissionItem:
    """One mission item, exactly as MISSION_ITEM_INT carries it.

    ``x``/``y`` keep the wire integers so a round trip through the vehicle is lossless: for
    global frames latitude/longitude in degE7 (see ``lat_deg``), for local frames metres * 1e4,
    otherwise the raw param5/param6. ``param1..4`` may be NaN, which MAVLink uses for "keep
    the current value"; whether a value is acceptable is the mission validator's call.
    """

    seq: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    mission_type: int = mavlink2.MAV_MISSION_TYPE_MISSION

    def __post_init__(self) -> None:
        _check_int("seq", self.seq, 0, 65535)
        _check_int("frame", self.frame, 0, 255)
        _check_int("command", self.command, 0, 65535)
        _check_int("current", self.current, 0, 255)
        _check_int("autocontinue", self.autocontinue, 0, 255)
        _check_int("x", self.x, _INT32_MIN, _INT32_MAX)
        _check_int("y", self.y, _INT32_MIN, _INT32_MAX)
        _check_int("mission_type", self.mission_type, 0, 255)
        for name in ("param1", "param2", "param3", "param4", "z"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"{name} must be a number, got {value!r}")
            object.__setattr__(self, name, float(value))

    @classmethod
    def waypoint(
        cls,
        seq: int,
        lat_deg: float,
        lon_deg: float,
        alt_m: float = 0.0,
        *,
        hold_s: float = 0.0,
        acceptance_radius_m: float = 0.0,
        current: int = 0,
    ) -> MissionItem:
        """A NAV_WAYPOINT in GLOBAL_RELATIVE_ALT, the frame QGC and MAVProxy generate."""
        for name, value in (("lat_deg", lat_deg), ("lon_deg", lon_deg)):
            if not math.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value!r}")
        return cls(
            seq=seq,
            frame=mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT,
            command=mavlink2.MAV_CMD_NAV_WAYPOINT,
            current=current,
            param1=hold_s,
            param2=acceptance_radius_m,
            x=round(lat_deg * 1e7),
            y=round(lon_deg * 1e7),
            z=alt_m,
        )

    @property
    def is_global(self) -> bool:
        return self.frame in GLOBAL_FRAMES

    @property
    def lat_deg(self) -> float:
        """Latitude in degrees; only meaningful for global frames (see ``is_global``)."""
        return self.x / 1e7

    @property
    def lon_deg(self) -> float:
        return self.y / 1e7

    @classmethod
    def from_message(cls, msg: Any) -> MissionItem:
        """From MISSION_ITEM_INT, or legacy MISSION_ITEM whose float x/y are scaled here.

        Raises ValueError for values that fit neither (NaN or out-of-range coordinates).
        """
        x, y = msg.x, msg.y
        if msg.get_type() == "MISSION_ITEM":
            scale = xy_scale(msg.frame)
            if not (math.isfinite(x) and math.isfinite(y)):
                raise ValueError(f"MISSION_ITEM x/y must be finite, got x={x!r} y={y!r}")
            x, y = round(x * scale), round(y * scale)
        return cls(
            seq=msg.seq,
            frame=msg.frame,
            command=msg.command,
            current=msg.current,
            autocontinue=msg.autocontinue,
            param1=msg.param1,
            param2=msg.param2,
            param3=msg.param3,
            param4=msg.param4,
            x=x,
            y=y,
            z=msg.z,
            mission_type=msg.mission_type,
        )

    def to_message(self, target_system: int, target_component: int) -> Any:
        """MISSION_ITEM_INT addressed to the given system/component."""
        return mavlink2.MAVLink_mission_item_int_message(
            target_system,
            target_component,
            self.seq,
            self.frame,
            self.command,
            self.current,
            self.autocontinue,
            self.param1,
            self.param2,
            self.param3,
            self.param4,
            self.x,
            self.y,
            self.z,
            self.mission_type,
        )


_PARAM_RESULTS = (
    MissionResult.INVALID_PARAM1,
    MissionResult.INVALID_PARAM2,
    MissionResult.INVALID_PARAM3,
    MissionResult.INVALID_PARAM4,
)

MissionValidator = Callable[[Sequence[MissionItem]], MissionResult]
"""Judges a complete uploaded mission; anything but ACCEPTED rejects it as a whole."""


@dataclass(frozen=True)
class BasicMissionValidator:
    """Rejects what the executor could not fly, with the most specific MAV_MISSION_RESULT.

    The runtime passes the commands its executor implements; unknown commands get
    UNSUPPORTED and unknown frames UNSUPPORTED_FRAME, so the GCS can say what was wrong.
    """

    supported_commands: frozenset[int] = frozenset(
        {
            mavlink2.MAV_CMD_NAV_WAYPOINT,
            mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH,
            mavlink2.MAV_CMD_DO_CHANGE_SPEED,
        }
    )
    supported_frames: frozenset[int] = GLOBAL_FRAMES | {mavlink2.MAV_FRAME_MISSION}

    def __call__(self, items: Sequence[MissionItem]) -> MissionResult:
        for index, item in enumerate(items):
            if item.seq != index:
                return MissionResult.INVALID_SEQUENCE
            if item.frame not in self.supported_frames:
                return MissionResult.UNSUPPORTED_FRAME
            if item.command not in self.supported_commands:
                return MissionResult.UNSUPPORTED
            params = (item.param1, item.param2, item.param3, item.param4)
            for code, value in zip(_PARAM_RESULTS, params, strict=True):
                if math.isinf(value):  # NaN is MAVLink's "unchanged"; infinity is never valid
                    return code
            if not math.isfinite(item.z):
                return MissionResult.INVALID_PARAM7
            if item.is_global:
                if abs(item.x) > 90 * 10**7:
                    return MissionResult.INVALID_PARAM5_X
                if abs(item.y) > 180 * 10**7:
                    return MissionResult.INVALID_PARAM6_Y
        return MissionResult.ACCEPTED


@dataclass(frozen=True)
class MissionChanged:
    """A stored list was replaced (upload) or emptied (clear); the runtime takes it over.
    ``mission_type``: which list (MAV_MISSION_TYPE); ``mission_id`` counts that list's changes."""

    items: tuple[MissionItem, ...]
    mission_id: int
    mission_type: int = mavlink2.MAV_MISSION_TYPE_MISSION


@dataclass(frozen=True)
class MissionServerSettings:
    """Vehicle side of the mission protocol."""

    system_id: int = VEHICLE_SYSTEM_ID
    component_id: int = VEHICLE_COMPONENT_ID
    request_timeout_s: float = 1.5
    """Re-request the expected item after this long without it (spec and QGC: 1.5 s)."""
    max_retries: int = 5
    """Re-requests of one item before the upload is cancelled (spec and QGC: 5)."""
    max_items: int = 1000
    """Larger uploads get MAV_MISSION_NO_SPACE before any item is requested."""
    download_timeout_s: float = 10.0
    """Forget a download's snapshot after this long without a request from its GCS."""

    def __post_init__(self) -> None:
        _check_int("system_id", self.system_id, 1, 255)
        _check_int("component_id", self.component_id, 1, 255)
        _check_int("max_retries", self.max_retries, 0, 1000)
        _check_int("max_items", self.max_items, 1, 65535)
        for name in ("request_timeout_s", "download_timeout_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number of seconds, got {value!r}")


class ServerState(Enum):
    IDLE = "idle"
    RECEIVING = "receiving"  # an upload is in progress
    SENDING = "sending"  # a download is in progress


Peer = tuple[int, int]  # (system id, component id)


@dataclass
class _Upload:
    peer: Peer
    mission_type: int
    count: int
    last_request_s: float
    items: list[MissionItem] = field(default_factory=list)
    retries: int = 0


@dataclass
class _Download:
    peer: Peer
    mission_type: int
    items: tuple[MissionItem, ...]
    last_activity_s: float


def _peer(msg: Any) -> Peer:
    return (msg.get_srcSystem(), msg.get_srcComponent())


def _ack(peer: Peer, result: int, mission_type: int) -> Any:
    return mavlink2.MAVLink_mission_ack_message(peer[0], peer[1], int(result), mission_type)


_MISSION = mavlink2.MAV_MISSION_TYPE_MISSION


class VehicleMissionServer:
    """The vehicle's side: stores one list per supported mission type and serves uploads and
    downloads of each (the MISSION list, plus the types ``type_validators`` names).

    Transitions (anything not listed is ignored; ``peer`` = the GCS that started the upload):

    =========  =====================================  ====================================
    state      input                                  effect
    =========  =====================================  ====================================
    any        COUNT n, another GCS mid-upload        ACK DENIED to that GCS
    any        COUNT, type not supported              ACK UNSUPPORTED
    any        COUNT n > max_items                    ACK NO_SPACE
    any        COUNT 0                                clear; ACK ACCEPTED
    any        COUNT n (restarts peer's own upload)   RECEIVING; REQUEST_INT 0
    RECEIVING  ITEM seq == expected                   store; REQUEST_INT next, or validate:
                                                      swap in + ACK ACCEPTED / ACK error
    RECEIVING  ITEM seq > expected                    drop; REQUEST_INT expected again
    RECEIVING  ITEM seq == expected - 1 (a resend)    REQUEST_INT expected again
    RECEIVING  poll, request_timeout_s elapsed        REQUEST_INT again; after max_retries
                                                      ACK OPERATION_CANCELLED, IDLE
    RECEIVING  ACK OPERATION_CANCELLED from peer      IDLE (mission unchanged)
    not RECV   ITEM from the last upload's GCS        repeat that upload's ACK (it was lost)
    any        REQUEST_LIST (cancels peer's upload)   COUNT (0 for unsupported types); SENDING
    any        REQUEST_INT/REQUEST seq                ITEM_INT seq, or ACK INVALID_SEQUENCE
    SENDING    ACK from the downloading GCS           IDLE
    any        CLEAR_ALL (DENIED mid-upload of other) clear that type (ALL: every type); ACK
    =========  =====================================  ====================================
    """

    def __init__(
        self,
        settings: MissionServerSettings | None = None,
        validator: MissionValidator | None = None,
        type_validators: Mapping[int, MissionValidator] | None = None,
    ) -> None:
        self.settings = settings or MissionServerSettings()
        self.validator: MissionValidator = validator or BasicMissionValidator()
        """Judges MISSION uploads; the runtime replaces it when the fence parameters change."""
        self.type_validators: dict[int, MissionValidator] = dict(type_validators or {})
        """Validators of the other mission types this vehicle stores (RALLY, FENCE)."""
        if {_MISSION, mavlink2.MAV_MISSION_TYPE_ALL} & set(self.type_validators):
            raise ValueError("type_validators names other types than MISSION and ALL")
        self._stored: dict[int, tuple[MissionItem, ...]] = {}
        self._ids: dict[int, int] = {}
        self._upload: _Upload | None = None
        self._download: _Download | None = None
        self._last_upload: tuple[Peer, int, MissionResult] | None = None
        self._events: list[MissionChanged] = []
        self._handlers: dict[str, Callable[[Any, float], list[Any]]] = {
            "MISSION_COUNT": self._on_count,
            "MISSION_ITEM_INT": self._on_item,
            "MISSION_ITEM": self._on_item,
            "MISSION_REQUEST_LIST": self._on_request_list,
            "MISSION_REQUEST_INT": self._on_request,
            "MISSION_REQUEST": self._on_request,
            "MISSION_ACK": self._on_ack,
            "MISSION_CLEAR_ALL": self._on_clear_all,
        }

    @property
    def mission(self) -> tuple[MissionItem, ...]:
        """The stored mission; changes only on an accepted upload, a clear or ``load``."""
        return self.items(_MISSION)

    @property
    def mission_id(self) -> int:
        """Incremented on every change of the stored mission, so consumers can spot a swap."""
        return self.items_id(_MISSION)

    def items(self, mission_type: int) -> tuple[MissionItem, ...]:
        """The stored list of a mission type (empty for a type this vehicle does not store)."""
        return self._stored.get(mission_type, ())

    def items_id(self, mission_type: int) -> int:
        """Incremented on every change of that type's list."""
        return self._ids.get(mission_type, 0)

    def supports(self, mission_type: int) -> bool:
        return mission_type == _MISSION or mission_type in self.type_validators

    def _validator_of(self, mission_type: int) -> MissionValidator:
        return self.validator if mission_type == _MISSION else self.type_validators[mission_type]

    @property
    def state(self) -> ServerState:
        if self._upload is not None:
            return ServerState.RECEIVING
        if self._download is not None:
            return ServerState.SENDING
        return ServerState.IDLE

    def pop_events(self) -> list[MissionChanged]:
        """Mission changes since the last call, oldest first."""
        events, self._events = self._events, []
        return events

    def load(self, items: Iterable[MissionItem], mission_type: int = _MISSION) -> MissionResult:
        """Replace a list locally (a restored mission or rally list), validated as an upload."""
        if not self.supports(mission_type):
            return MissionResult.UNSUPPORTED
        numbered = tuple(
            replace(item, seq=i, mission_type=mission_type) for i, item in enumerate(items)
        )
        result = self._validator_of(mission_type)(numbered) if numbered else MissionResult.ACCEPTED
        if result == MissionResult.ACCEPTED:
            self._store(numbered, mission_type)
        return result

    def handle(self, msg: Any, now: float) -> list[Any]:
        """Feed one received message; returns the messages to send."""
        handler = self._handlers.get(msg.get_type())
        if handler is None or not addressed_to(
            msg, self.settings.system_id, self.settings.component_id
        ):
            return []
        return handler(msg, now)

    def poll(self, now: float) -> list[Any]:
        """Retry timers: re-request a missing item, give up on a silent GCS."""
        out: list[Any] = []
        up = self._upload
        if up is not None and now - up.last_request_s >= self.settings.request_timeout_s:
            if up.retries >= self.settings.max_retries:
                self._upload = None
                out.append(_ack(up.peer, MissionResult.OPERATION_CANCELLED, up.mission_type))
            else:
                up.retries += 1
                up.last_request_s = now
                out.append(self._request(up))
        down = self._download
        if down is not None and now - down.last_activity_s >= self.settings.download_timeout_s:
            self._download = None
        return out

    # --- internals -------------------------------------------------------------------------

    def _store(self, items: tuple[MissionItem, ...], mission_type: int) -> None:
        self._stored[mission_type] = items
        self._ids[mission_type] = mission_id = self.items_id(mission_type) + 1
        self._events.append(MissionChanged(items, mission_id, mission_type))

    def _request(self, up: _Upload) -> Any:
        return mavlink2.MAVLink_mission_request_int_message(
            up.peer[0], up.peer[1], len(up.items), up.mission_type
        )

    def _busy_with_other(self, peer: Peer) -> bool:
        return self._upload is not None and self._upload.peer != peer

    def _finish_upload(self, peer: Peer, mission_type: int, result: MissionResult) -> Any:
        self._upload = None
        self._last_upload = (peer, mission_type, result)
        return _ack(peer, result, mission_type)

    def _on_count(self, msg: Any, now: float) -> list[Any]:
        peer, mission_type, count = _peer(msg), msg.mission_type, msg.count
        if self._busy_with_other(peer):
            return [_ack(peer, MissionResult.DENIED, mission_type)]
        self._upload = None
        if not self.supports(mission_type):
            return [self._finish_upload(peer, mission_type, MissionResult.UNSUPPORTED)]
        if count > self.settings.max_items:
            return [self._finish_upload(peer, mission_type, MissionResult.NO_SPACE)]
        if count == 0:
            if self.items(mission_type):
                self._store((), mission_type)
            return [self._finish_upload(peer, mission_type, MissionResult.ACCEPTED)]
        self._upload = _Upload(peer, mission_type, count, last_request_s=now)
        return [self._request(self._upload)]

    def _on_item(self, msg: Any, now: float) -> list[Any]:
        peer, up = _peer(msg), self._upload
        if up is None or up.peer != peer:
            last = self._last_upload
            if up is None and last is not None and last[:2] == (peer, msg.mission_type):
                return [_ack(peer, last[2], last[1])]
            return []
        if msg.mission_type != up.mission_type:
            return []  # another transfer's item
        if msg.seq < len(up.items):
            if msg.seq == len(up.items) - 1:
                # The GCS resent the item it last sent: our request for the next one was lost.
                # Asking again now, rather than on our own (slower) timer, is what lets a GCS
                # with a short timeout finish on a lossy link.
                up.last_request_s = now
                return [self._request(up)]
            return []  # a duplicate of an older item: the request it answered was served

        if msg.seq > len(up.items):
            up.last_request_s = now
            return [self._request(up)]
        try:
            item = MissionItem.from_message(msg)
        except ValueError:
            return [self._finish_upload(peer, up.mission_type, MissionResult.INVALID)]
        up.items.append(item)
        up.retries, up.last_request_s = 0, now
        if len(up.items) < up.count:
            return [self._request(up)]
        candidate = tuple(up.items)
        result = self._validator_of(up.mission_type)(candidate)
        if result == MissionResult.ACCEPTED:
            self._store(candidate, up.mission_type)
        return [self._finish_upload(peer, up.mission_type, result)]

    def _on_request_list(self, msg: Any, now: float) -> list[Any]:
        peer, mission_type = _peer(msg), msg.mission_type
        if self._upload is not None and self._upload.peer == peer:
            self._upload = None  # that GCS gave up on its upload
        items = self.items(mission_type)
        self._download = _Download(peer, mission_type, items, now)
        return [mavlink2.MAVLink_mission_count_message(peer[0], peer[1], len(items), mission_type)]

    def _on_request(self, msg: Any, now: float) -> list[Any]:
        peer, mission_type, seq = _peer(msg), msg.mission_type, msg.seq
        down = self._download
        if down is not None and down.peer == peer and down.mission_type == mission_type:
            items, down.last_activity_s = down.items, now
        else:
            items = self.items(mission_type)
        if seq >= len(items):
            return [_ack(peer, MissionResult.INVALID_SEQUENCE, mission_type)]
        return [replace(items[seq], mission_type=mission_type).to_message(*peer)]

    def _on_ack(self, msg: Any, now: float) -> list[Any]:
        peer, mission_type = _peer(msg), msg.mission_type
        down, up = self._download, self._upload
        if down is not None and down.peer == peer and down.mission_type == mission_type:
            self._download = None
        if (
            up is not None
            and up.peer == peer
            and up.mission_type == mission_type
            and msg.type == MissionResult.OPERATION_CANCELLED
        ):
            self._upload = None
        return []

    def _on_clear_all(self, msg: Any, now: float) -> list[Any]:
        peer, mission_type = _peer(msg), msg.mission_type
        if self._busy_with_other(peer):
            return [_ack(peer, MissionResult.DENIED, mission_type)]
        self._upload = None
        if mission_type == mavlink2.MAV_MISSION_TYPE_ALL:
            types = [_MISSION, *self.type_validators]
        elif self.supports(mission_type):
            types = [mission_type]
        else:
            return [_ack(peer, MissionResult.UNSUPPORTED, mission_type)]
        for cleared in types:
            if self.items(cleared):
                self._store((), cleared)
        return [_ack(peer, MissionResult.ACCEPTED, mission_type)]


# --- ground station side ---------------------------------------------------------------------

Operation = Literal["upload", "download", "clear"]


class ClientState(Enum):
    IDLE = "idle"
    UPLOADING = "uploading"
    AWAITING_COUNT = "awaiting_count"  # download: REQUEST_LIST sent
    DOWNLOADING = "downloading"  # download: requesting items
    CLEARING = "clearing"


class MissionProtocolError(RuntimeError):
    """Local misuse of a state machine (e.g. starting a transfer while one is running)."""


@dataclass(frozen=True)
class TransferResult:
    """How a GCS transfer ended; ``error`` is a MAV_MISSION_RESULT name or ``"timeout"``."""

    operation: Operation
    ok: bool
    items: tuple[MissionItem, ...] = ()
    error: str | None = None


@dataclass(frozen=True)
class MissionClientSettings:
    """Ground-station side of the mission protocol."""

    system_id: int = 255
    component_id: int = 190  # MAV_COMP_ID_MISSIONPLANNER
    target_system: int = VEHICLE_SYSTEM_ID
    target_component: int = VEHICLE_COMPONENT_ID
    timeout_s: float = 1.5
    """Resend after this long without an answer (spec and QGC: 1.5 s)."""
    max_retries: int = 5
    mission_type: int = mavlink2.MAV_MISSION_TYPE_MISSION

    def __post_init__(self) -> None:
        _check_int("system_id", self.system_id, 1, 255)
        _check_int("component_id", self.component_id, 0, 255)
        _check_int("target_system", self.target_system, 1, 255)
        _check_int("target_component", self.target_component, 0, 255)
        _check_int("max_retries", self.max_retries, 0, 1000)
        _check_int("mission_type", self.mission_type, 0, 255)
        if not (math.isfinite(self.timeout_s) and self.timeout_s > 0):
            raise ValueError(f"timeout_s must be positive seconds, got {self.timeout_s!r}")


class GroundMissionClient:
    """The GCS's side: one transfer at a time, ending in ``result``.

    Upload: COUNT, then each MISSION_REQUEST(_INT) is answered with that item (any order,
    repeats included); ACK ACCEPTED after the last item was sent ends it. On a timeout COUNT is
    resent while no request has arrived, afterwards the last item sent (MAVProxy never resends
    COUNT, which stalls on a lost COUNT).
    Download: REQUEST_LIST until COUNT, then REQUEST_INT for each seq in turn, re-requested on a
    timeout; the GCS's ACK ACCEPTED ends it. Clear: CLEAR_ALL until its ACK.
    An error ACK ends any transfer; ``max_retries`` timeouts in a row end it with "timeout".
    """

    def __init__(self, settings: MissionClientSettings | None = None) -> None:
        self.settings = settings or MissionClientSettings()
        self._state = ClientState.IDLE
        self.result: TransferResult | None = None
        self._items: list[MissionItem] = []
        self._count = 0
        self._done = 0
        self._last_item_sent = False
        self._last_sent: Any = None
        self._deadline_s = 0.0
        self._retries = 0

    @property
    def state(self) -> ClientState:
        return self._state

    @property
    def busy(self) -> bool:
        return self._state is not ClientState.IDLE

    @property
    def progress(self) -> tuple[int, int]:
        """(items done, total) of the running or last transfer."""
        return self._done, self._count

    def start_upload(self, items: Sequence[MissionItem], now: float) -> list[Any]:
        """Begin uploading ``items``; they are renumbered 0..n-1 in the order given."""
        if len(items) > 65535:
            raise ValueError(f"a mission holds at most 65535 items, got {len(items)}")
        self._begin(ClientState.UPLOADING, now)
        mission_type = self.settings.mission_type
        self._items = [replace(it, seq=i, mission_type=mission_type) for i, it in enumerate(items)]
        self._count = len(self._items)
        return self._send(self._message("mission_count", self._count))

    def start_download(self, now: float) -> list[Any]:
        self._begin(ClientState.AWAITING_COUNT, now)
        return self._send(self._message("mission_request_list"))

    def start_clear(self, now: float) -> list[Any]:
        self._begin(ClientState.CLEARING, now)
        return self._send(self._message("mission_clear_all"))

    def handle(self, msg: Any, now: float) -> list[Any]:
        """Feed one received message; returns the messages to send."""
        s = self.settings
        if (
            self._state is ClientState.IDLE
            or getattr(msg, "mission_type", None) != s.mission_type
            or not addressed_to(msg, s.system_id, s.component_id)
            or msg.get_srcSystem() != s.target_system
            or s.target_component not in (0, msg.get_srcComponent())
        ):
            return []
        kind = msg.get_type()
        if kind == "MISSION_ACK":
            return self._on_ack(msg.type)
        uploading = self._state is ClientState.UPLOADING
        if uploading and kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            if msg.seq >= self._count:
                return []
            self._done = max(self._done, msg.seq)
            self._last_item_sent = self._last_item_sent or msg.seq == self._count - 1
            return self._progressed(now, self._items[msg.seq].to_message(*self._target))
        if self._state is ClientState.AWAITING_COUNT and kind == "MISSION_COUNT":
            self._count = msg.count
            if self._count == 0:
                return self._finish(True, ack=True)
            self._state = ClientState.DOWNLOADING
            return self._progressed(now, self._request_next())
        if self._state is ClientState.DOWNLOADING and kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            if msg.seq != len(self._items):
                return []
            try:
                self._items.append(MissionItem.from_message(msg))
            except ValueError:
                invalid = _ack(self._target, MissionResult.INVALID, s.mission_type)
                return [*self._finish(False, mission_result_name(MissionResult.INVALID)), invalid]
            self._done = len(self._items)
            if self._done == self._count:
                return self._finish(True, ack=True)
            return self._progressed(now, self._request_next())
        return []

    def poll(self, now: float) -> list[Any]:
        """Resend the last message after ``timeout_s``; give up after ``max_retries``."""
        if self._state is ClientState.IDLE or now < self._deadline_s:
            return []
        if self._retries >= self.settings.max_retries:
            cancel = self._state is ClientState.UPLOADING
            out = self._finish(False, "timeout")
            if cancel:  # lets the vehicle drop the half-done upload at once
                t = self._target
                out.append(_ack(t, MissionResult.OPERATION_CANCELLED, self.settings.mission_type))
            return out
        self._retries += 1
        self._deadline_s = now + self.settings.timeout_s
        return [self._last_sent]

    # --- internals -------------------------------------------------------------------------

    @property
    def _target(self) -> Peer:
        return (self.settings.target_system, self.settings.target_component)

    @property
    def _operation(self) -> Operation:
        if self._state is ClientState.UPLOADING:
            return "upload"
        if self._state is ClientState.CLEARING:
            return "clear"
        return "download"

    def _message(self, name: str, *fields: int) -> Any:
        cls = getattr(mavlink2, f"MAVLink_{name}_message")
        return cls(*self._target, *fields, self.settings.mission_type)

    def _begin(self, state: ClientState, now: float) -> None:
        if self.busy:
            raise MissionProtocolError(f"a mission {self._operation} is already in progress")
        self._state, self.result = state, None
        self._items, self._count, self._done, self._last_item_sent = [], 0, 0, False
        self._retries, self._deadline_s = 0, now + self.settings.timeout_s

    def _send(self, msg: Any) -> list[Any]:
        self._last_sent = msg
        return [msg]

    def _progressed(self, now: float, msg: Any) -> list[Any]:
        self._retries, self._deadline_s = 0, now + self.settings.timeout_s
        return self._send(msg)

    def _request_next(self) -> Any:
        return self._message("mission_request_int", len(self._items))

    def _on_ack(self, code: int) -> list[Any]:
        if code != MissionResult.ACCEPTED:
            return self._finish(False, mission_result_name(code))
        if self._state is ClientState.CLEARING or (
            self._state is ClientState.UPLOADING and (self._count == 0 or self._last_item_sent)
        ):
            self._done = self._count
            return self._finish(True)
        return []  # a stale ACCEPTED from an earlier transfer

    def _finish(self, ok: bool, error: str | None = None, *, ack: bool = False) -> list[Any]:
        items = tuple(self._items) if ok and self._state is not ClientState.CLEARING else ()
        self.result = TransferResult(self._operation, ok, items, error)
        self._state = ClientState.IDLE
        if ack:
            return [_ack(self._target, MissionResult.ACCEPTED, self.settings.mission_type)]
        return []
