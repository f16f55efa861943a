"""The mission executor: which two waypoints the policy sees, and when one counts as reached.

Training shows the policy a window of (current goal, next goal) over its waypoint list and
advances it when the rover is inside the reach box (|x - gx| <= BX and |y - gy| <= BY). The
executor does the same over a mission of any length M >= 1: on the last leg the final waypoint
is both goals, as in the env. It is sans-IO: states in, events out, the clock passed as ``now``.

Mission items become waypoints here (``mission_waypoints``): NAV_WAYPOINT items in the global
frames (MISSION_ITEM_INT x/y in degE7) are projected into local ENU around the home
(``protocols.geo``); RETURN_TO_LAUNCH is a waypoint at home; DO_CHANGE_SPEED is accepted and
ignored (the policy chooses its speed). Seq 0 is the first mission item, not a home position
(the rule of ``protocols.mission``): a file whose row 0 is home makes home the first waypoint.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum

from protocols.geo import GeoOrigin
from protocols.mavlink import mavlink2
from protocols.mission import BasicMissionValidator, MissionItem, MissionResult
from protocols.state import VehicleState


class MissionState(IntEnum):
    """MISSION_CURRENT.mission_state (MISSION_STATE)."""

    NO_MISSION = mavlink2.MISSION_STATE_NO_MISSION
    NOT_STARTED = mavlink2.MISSION_STATE_NOT_STARTED
    ACTIVE = mavlink2.MISSION_STATE_ACTIVE
    PAUSED = mavlink2.MISSION_STATE_PAUSED
    COMPLETE = mavlink2.MISSION_STATE_COMPLETE


@dataclass(frozen=True)
class Waypoint:
    """A target in local ENU, with the seq of the mission item it came from."""

    seq: int
    x_m: float
    y_m: float


@dataclass(frozen=True)
class Reached:
    """The rover entered the reach box of the waypoint from item ``seq``."""

    seq: int


@dataclass(frozen=True)
class Completed:
    """The last waypoint was reached."""

    seq: int


ExecutorEvent = Reached | Completed

NAV_COMMANDS = frozenset({mavlink2.MAV_CMD_NAV_WAYPOINT, mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH})
SUPPORTED_COMMANDS = NAV_COMMANDS | {mavlink2.MAV_CMD_DO_CHANGE_SPEED}


def mission_waypoints(items: Sequence[MissionItem], home: GeoOrigin) -> tuple[Waypoint, ...]:
    """The waypoints an accepted mission stands for, in order."""
    out = []
    for item in items:
        if item.command == mavlink2.MAV_CMD_NAV_WAYPOINT:
            x, y, _ = home.to_enu(item.lat_deg, item.lon_deg, home.alt_m)
            out.append(Waypoint(item.seq, x, y))
        elif item.command == mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            out.append(Waypoint(item.seq, 0.0, 0.0))
    return tuple(out)


def rally_points(items: Sequence[MissionItem], home: GeoOrigin) -> tuple[Waypoint, ...]:
    """The rally points of an accepted RALLY list, in local ENU."""
    out = []
    for item in items:
        if item.command == mavlink2.MAV_CMD_NAV_RALLY_POINT:
            x, y, _ = home.to_enu(item.lat_deg, item.lon_deg, home.alt_m)
            out.append(Waypoint(item.seq, x, y))
    return tuple(out)


def nearest(points: Sequence[Waypoint], x_m: float, y_m: float) -> Waypoint | None:
    """The point closest to (x, y); the first of equals; None for no points."""
    return min(points, key=lambda p: math.hypot(p.x_m - x_m, p.y_m - y_m), default=None)


@dataclass(frozen=True)
class RoverMissionValidator:
    """Accepts only missions the executor can fly: at least one waypoint, global frames, and
    (when the fence is on) every waypoint on the map and inside the fence radius.

    A waypoint off the map is refused with the result naming the axis that is out: north
    (latitude, MISSION_ITEM_INT x) -> INVALID_PARAM5_X, east (longitude, y) ->
    INVALID_PARAM6_Y; one on the map but beyond ``fence_radius_m`` of home -> DENIED (the item
    is well-formed, the vehicle's fence forbids it). Refusing at upload is better than tripping
    the fence failsafe halfway through the mission. ``check_point`` is the same rule for one
    point: GUIDED targets and rally points are judged by it too.
    """

    home: GeoOrigin | None = None
    """Where lat/lon waypoints are projected for the map and fence checks; None skips them."""
    map_half_m: float | None = None
    """Half-width of the square map centred on home; None: no map check."""
    fence_radius_m: float | None = None
    """Largest allowed distance from home; None: no radius check."""

    def __call__(self, items: Sequence[MissionItem]) -> MissionResult:
        result = BasicMissionValidator(supported_commands=SUPPORTED_COMMANDS)(items)
        if result != MissionResult.ACCEPTED:
            return result
        for item in items:
            if item.command == mavlink2.MAV_CMD_NAV_WAYPOINT and not item.is_global:
                return MissionResult.UNSUPPORTED_FRAME
        if not any(item.command in NAV_COMMANDS for item in items):
            return MissionResult.INVALID
        if self.home is not None:
            return self._check_points(mission_waypoints(items, self.home))
        return MissionResult.ACCEPTED

    def check_point(self, x_m: float, y_m: float) -> MissionResult:
        """Whether a local ENU point may be driven to: finite, on the map, inside the fence."""
        if not math.isfinite(y_m) or (self.map_half_m is not None and abs(y_m) > self.map_half_m):
            return MissionResult.INVALID_PARAM5_X
        if not math.isfinite(x_m) or (self.map_half_m is not None and abs(x_m) > self.map_half_m):
            return MissionResult.INVALID_PARAM6_Y
        if self.fence_radius_m is not None and math.hypot(x_m, y_m) > self.fence_radius_m:
            return MissionResult.DENIED
        return MissionResult.ACCEPTED

    def _check_points(self, points: Sequence[Waypoint]) -> MissionResult:
        for wp in points:
            result = self.check_point(wp.x_m, wp.y_m)
            if result != MissionResult.ACCEPTED:
                return result
        return MissionResult.ACCEPTED


@dataclass(frozen=True)
class RoverRallyValidator(RoverMissionValidator):
    """Accepts RALLY lists RTL can drive to: NAV_RALLY_POINT items in global frames, each on
    the map and inside the fence (the mission rule, ``check_point``); an empty list clears."""

    def __call__(self, items: Sequence[MissionItem]) -> MissionResult:
        supported = frozenset({mavlink2.MAV_CMD_NAV_RALLY_POINT})
        result = BasicMissionValidator(supported_commands=supported)(items)
        if result != MissionResult.ACCEPTED:
            return result
        if not all(item.is_global for item in items):
            return MissionResult.UNSUPPORTED_FRAME
        if self.home is not None:
            return self._check_points(rally_points(items, self.home))
        return MissionResult.ACCEPTED


@dataclass(frozen=True)
class ExecutorSettings:
    reach_box_m: tuple[float, float] = (0.5, 0.5)
    """Half-widths (BX, BY) of the reach box; training's default is 0.5 m each."""

    def __post_init__(self) -> None:
        if len(self.reach_box_m) != 2 or not all(
            math.isfinite(v) and v > 0 for v in self.reach_box_m
        ):
            raise ValueError(f"reach_box_m must be two positive numbers, got {self.reach_box_m}")


class MissionExecutor:
    """Progress through the waypoints; ``update`` with each new state while ACTIVE."""

    def __init__(self, settings: ExecutorSettings | None = None) -> None:
        self.settings = settings or ExecutorSettings()
        self._waypoints: tuple[Waypoint, ...] = ()
        self._index = 0
        self._state = MissionState.NO_MISSION
        self._start_s = 0.0

    @property
    def state(self) -> MissionState:
        return self._state

    @property
    def waypoints(self) -> tuple[Waypoint, ...]:
        return self._waypoints

    @property
    def current(self) -> Waypoint | None:
        """The waypoint being driven to (the last one once complete); None without a mission."""
        if not self._waypoints:
            return None
        return self._waypoints[min(self._index, len(self._waypoints) - 1)]

    def goals(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """(current goal, next goal) in ENU metres; the final waypoint doubles on the last leg."""
        if not self._waypoints:
            raise RuntimeError("no mission loaded")
        i = min(self._index, len(self._waypoints) - 1)
        cur, nxt = self._waypoints[i], self._waypoints[min(i + 1, len(self._waypoints) - 1)]
        return (cur.x_m, cur.y_m), (nxt.x_m, nxt.y_m)

    def elapsed_s(self, now: float) -> float:
        """Time since the mission started (the policy's episode time)."""
        return max(0.0, now - self._start_s)

    def load(self, waypoints: Sequence[Waypoint]) -> None:
        """Replace the mission; it waits (NOT_STARTED) until ``start``."""
        self._waypoints = tuple(waypoints)
        self._index = 0
        self._state = MissionState.NOT_STARTED if self._waypoints else MissionState.NO_MISSION

    def set_current(self, seq: int) -> bool:
        """Continue from the first waypoint at or after mission item ``seq``; False if none."""
        for i, wp in enumerate(self._waypoints):
            if wp.seq >= seq:
                self._index = i
                if self._state is MissionState.COMPLETE:
                    self._state = MissionState.PAUSED
                return True
        return False

    def start(self, now: float) -> None:
        """Begin (or resume) driving; the episode clock starts on the first start only."""
        if self._state is MissionState.NOT_STARTED:
            self._start_s = now
            self._state = MissionState.ACTIVE
        elif self._state is MissionState.PAUSED:
            self._state = MissionState.ACTIVE

    def restart(self, seq: int = 0) -> bool:
        """Back to NOT_STARTED at item ``seq`` (MAV_CMD_MISSION_START, AUTO after COMPLETE):
        the next ``start`` begins a fresh episode clock. False if no waypoint is at/after it."""
        if not self._waypoints:
            return False
        previous = (self._index, self._state)
        self._state = MissionState.NOT_STARTED
        if not self.set_current(seq):
            self._index, self._state = previous
            return False
        return True

    def pause(self) -> None:
        if self._state is MissionState.ACTIVE:
            self._state = MissionState.PAUSED

    def update(self, state: VehicleState) -> list[ExecutorEvent]:
        """Check the reach box against a new state; at most one waypoint per state, as in
        training (the next goal is only looked at on the following control step)."""
        if self._state is not MissionState.ACTIVE:
            return []
        goal = self._waypoints[self._index]
        bx, by = self.settings.reach_box_m
        x, y = state.position_m[0], state.position_m[1]
        if abs(x - goal.x_m) > bx or abs(y - goal.y_m) > by:
            return []
        self._index += 1
        events: list[ExecutorEvent] = [Reached(goal.seq)]
        if self._index >= len(self._waypoints):
            self._index = len(self._waypoints) - 1
            self._state = MissionState.COMPLETE
            events.append(Completed(goal.seq))
        return events
