"""Following a mission from telemetry, as a sans-IO state machine.

``MissionWatcher.handle(msg, now)`` turns the vehicle's messages into events (a waypoint
became current, got closer, was reached; the mission completed or failed); ``poll(now)``
notices a vehicle that went silent. No socket and no clock inside, so the rules that decide
``watch``'s exit status are unit-tested with hand-made messages, and the CLI only renders.

What counts, and why:

* Complete: MISSION_CURRENT ``mission_state`` COMPLETE (5), what MAVSDK waits for, or
  MISSION_ITEM_REACHED for the last seq, for vehicles that leave ``mission_state`` unset.
* Failed: a STATUSTEXT of severity ERROR or worse (the runtime's failsafes announce
  themselves that way), a disarm after the vehicle was seen armed, or 5 s without a
  HEARTBEAT (MAVProxy's "no link" threshold).
* A change of MISSION_CURRENT ``total`` means someone replaced the mission mid-drive; the
  CLI then downloads it again so distances refer to the new waypoints.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from protocols.geo import GeoOrigin
from protocols.mavlink import RoverMode, mavlink2
from protocols.mission import MissionItem

HEARTBEAT_LOST_S = 5.0


@dataclass(frozen=True)
class WaypointActive:
    """The vehicle is now heading for ``seq``; ``distance_m`` is None without a position."""

    seq: int
    total: int
    distance_m: float | None


@dataclass(frozen=True)
class Distance:
    seq: int
    distance_m: float


@dataclass(frozen=True)
class WaypointReached:
    seq: int
    total: int
    position_m: tuple[float, float] | None
    """Local (east, north) of the vehicle when the reach was reported."""


@dataclass(frozen=True)
class Note:
    """Something worth a line of output that changes nothing (mode, arming, info text)."""

    text: str


@dataclass(frozen=True)
class MissionReplaced:
    """The vehicle reports a different mission size: fetch the mission again."""

    total: int


@dataclass(frozen=True)
class Finished:
    """The end of the watch: ``ok`` True for a completed mission, else ``reason`` says why."""

    ok: bool
    reason: str
    position_m: tuple[float, float] | None


WatchEvent = WaypointActive | Distance | WaypointReached | Note | MissionReplaced | Finished


def mode_name(custom_mode: int) -> str:
    try:
        return RoverMode(custom_mode).name
    except ValueError:
        return f"mode {custom_mode}"


class MissionWatcher:
    """Decides, from the vehicle's messages, how far the mission got and whether it ended."""

    def __init__(
        self,
        items: Sequence[MissionItem],
        home: GeoOrigin,
        now: float,
        heartbeat_lost_s: float = HEARTBEAT_LOST_S,
    ) -> None:
        self.home = home
        self.heartbeat_lost_s = heartbeat_lost_s
        self.result: Finished | None = None
        self.position_m: tuple[float, float] | None = None
        self.reached: list[int] = []
        self._items: list[MissionItem] = []
        self._targets: dict[int, tuple[float, float]] = {}
        self._total = 0
        self._active: int | None = None
        self._armed: bool | None = None
        self._seen_armed = False
        self._mode: int | None = None
        self._last_heartbeat_s = now
        self.set_mission(items)

    @property
    def total(self) -> int:
        return self._total

    @property
    def active_seq(self) -> int | None:
        return self._active

    def set_mission(self, items: Sequence[MissionItem]) -> None:
        """Take a (re-)downloaded mission: targets for distances, size for completion."""
        self._items = list(items)
        self._total = len(self._items)
        self._targets = {}
        for item in self._items:
            if item.is_global and (item.x, item.y) != (0, 0):
                east, north, _ = self.home.to_enu(item.lat_deg, item.lon_deg, 0.0)
                self._targets[item.seq] = (east, north)

    def distance_to(self, seq: int) -> float | None:
        target = self._targets.get(seq)
        if target is None or self.position_m is None:
            return None
        return math.hypot(target[0] - self.position_m[0], target[1] - self.position_m[1])

    def handle(self, msg: Any, now: float) -> list[WatchEvent]:
        """Feed one message from the vehicle; returns what happened because of it."""
        if self.result is not None:
            return []
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            return self._on_heartbeat(msg, now)
        if kind == "MISSION_CURRENT":
            return self._on_mission_current(msg)
        if kind == "MISSION_ITEM_REACHED":
            return self._on_reached(int(msg.seq))
        if kind == "STATUSTEXT":
            return self._on_statustext(msg)
        if kind == "GLOBAL_POSITION_INT":
            east, north, _ = self.home.to_enu(msg.lat / 1e7, msg.lon / 1e7, 0.0)
            self.position_m = (east, north)
            if self._active is not None and (d := self.distance_to(self._active)) is not None:
                return [Distance(self._active, d)]
        return []

    def poll(self, now: float) -> list[WatchEvent]:
        if self.result is None and now - self._last_heartbeat_s > self.heartbeat_lost_s:
            return self._finish(
                False, f"lost the vehicle: no HEARTBEAT for {self.heartbeat_lost_s:g} s"
            )
        return []

    # --- internals -------------------------------------------------------------------------

    def _finish(self, ok: bool, reason: str) -> list[WatchEvent]:
        self.result = Finished(ok, reason, self.position_m)
        return [self.result]

    def _where(self) -> str:
        if self._active is None:
            return "before the mission started"
        return f"heading for waypoint {self._active + 1}/{self._total}"

    def _on_heartbeat(self, msg: Any, now: float) -> list[WatchEvent]:
        self._last_heartbeat_s = now
        out: list[WatchEvent] = []
        armed = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
        if self._mode != msg.custom_mode:
            self._mode = msg.custom_mode
            out.append(Note(f"mode {mode_name(msg.custom_mode)}"))
        if armed != self._armed:
            was_armed, self._armed = self._seen_armed, armed
            if armed:
                self._seen_armed = True
                out.append(Note("armed"))
            elif was_armed:
                return [*out, *self._finish(False, f"vehicle disarmed {self._where()}")]
            else:
                out.append(Note("disarmed: waiting for arming"))
        return out

    def _on_mission_current(self, msg: Any) -> list[WatchEvent]:
        out: list[WatchEvent] = []
        total = int(getattr(msg, "total", 0) or 0)
        state = int(getattr(msg, "mission_state", 0) or 0)
        if total and total != self._total:
            self._total = total
            self._active = None
            self.reached = []
            out.append(MissionReplaced(total))
        if state == mavlink2.MISSION_STATE_COMPLETE:
            return [*out, *self._finish(True, "mission complete")]
        if state == mavlink2.MISSION_STATE_NO_MISSION or (
            state == 0 and total == 0 and self._total == 0
        ):
            return [*out, *self._finish(False, "the vehicle has no mission")]
        if state in (0, mavlink2.MISSION_STATE_ACTIVE) and msg.seq != self._active:
            self._active = int(msg.seq)
            out.append(WaypointActive(self._active, self._total, self.distance_to(self._active)))
        return out

    def _on_reached(self, seq: int) -> list[WatchEvent]:
        if seq in self.reached:
            return []  # vehicles repeat it while they hold at a waypoint
        self.reached.append(seq)
        out: list[WatchEvent] = [WaypointReached(seq, self._total, self.position_m)]
        if self._total and seq == self._total - 1:
            out.extend(self._finish(True, "mission complete"))
        return out

    def _on_statustext(self, msg: Any) -> list[WatchEvent]:
        text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode(errors="replace")
        text = text.rstrip("\x00").strip()
        if msg.severity <= mavlink2.MAV_SEVERITY_ERROR:
            return self._finish(False, f"vehicle reports: {text}")
        return [Note(f"vehicle: {text}")]
