"""The uploaded geofence (mission type FENCE): its zones, who is inside, and what may be stored.

A FENCE list, as QGroundControl and MAVProxy upload it (MAVLink's mission protocol with
``mission_type`` FENCE), holds these items, each with its latitude/longitude in a global frame:

* NAV_FENCE_POLYGON_VERTEX_INCLUSION / _EXCLUSION: one vertex each; a polygon is param1
  (its vertex count, >= 3) consecutive vertices of the same kind, every one carrying that count
  (ArduPilot's rule; QGC and MAVProxy write it so).
* NAV_FENCE_CIRCLE_INCLUSION / _EXCLUSION: a circle of radius param1 (m, > 0) around the item.
* NAV_FENCE_RETURN_POINT: where FENCE_ACTION RTL drives on a breach (at most one).

The rover must stay inside every inclusion zone and outside every exclusion zone (ArduPilot's
AC_Fence: zones of a kind are all enforced). The runtime adds the uploaded zones to its map and
radius fence (``runtime.executor.RoverMissionValidator``): mission waypoints, rally points and
GUIDED targets that break them are refused with DENIED, and a breach trips the geofence
failsafe. Everything here is in local ENU metres around home.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from protocols.geo import GeoOrigin
from protocols.mavlink import mavlink2
from protocols.mission import BasicMissionValidator, MissionItem, MissionResult

Point = tuple[float, float]

POLYGON_COMMANDS = frozenset(
    {
        mavlink2.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
        mavlink2.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
    }
)
CIRCLE_COMMANDS = frozenset(
    {mavlink2.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, mavlink2.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION}
)
FENCE_COMMANDS = POLYGON_COMMANDS | CIRCLE_COMMANDS | {mavlink2.MAV_CMD_NAV_FENCE_RETURN_POINT}
_INCLUSION = frozenset(
    {
        mavlink2.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
        mavlink2.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
    }
)


@dataclass(frozen=True)
class Circle:
    x_m: float
    y_m: float
    radius_m: float

    def contains(self, x_m: float, y_m: float) -> bool:
        return math.hypot(x_m - self.x_m, y_m - self.y_m) <= self.radius_m


@dataclass(frozen=True)
class Polygon:
    vertices: tuple[Point, ...]

    def contains(self, x_m: float, y_m: float) -> bool:
        """Even-odd ray casting; a point on an edge may fall either way (centimetres)."""
        inside = False
        n = len(self.vertices)
        for i in range(n):
            (x1, y1), (x2, y2) = self.vertices[i], self.vertices[(i + 1) % n]
            if (y1 > y_m) != (y2 > y_m):
                x_cross = x1 + (y_m - y1) * (x2 - x1) / (y2 - y1)
                if x_m < x_cross:
                    inside = not inside
        return inside


Zone = Circle | Polygon


@dataclass(frozen=True)
class Fence:
    """The zones of an accepted FENCE list, in local ENU."""

    inclusions: tuple[Zone, ...] = ()
    exclusions: tuple[Zone, ...] = ()
    return_point: Point | None = None

    @property
    def empty(self) -> bool:
        return not (self.inclusions or self.exclusions)

    def breach(self, x_m: float, y_m: float) -> str | None:
        """Why (x, y) breaks the fence ("outside an inclusion zone", "inside an exclusion
        zone"), or None when it is allowed."""
        if not (math.isfinite(x_m) and math.isfinite(y_m)):
            return "not a finite position"
        if any(not zone.contains(x_m, y_m) for zone in self.inclusions):
            return "outside an inclusion zone"
        if any(zone.contains(x_m, y_m) for zone in self.exclusions):
            return "inside an exclusion zone"
        return None


def _enu(item: MissionItem, home: GeoOrigin) -> Point:
    x, y, _ = home.to_enu(item.lat_deg, item.lon_deg, home.alt_m)
    return x, y


def fence_from_items(items: Sequence[MissionItem], home: GeoOrigin) -> Fence:
    """The zones of an accepted FENCE list (``FenceValidator`` has checked its structure)."""
    inclusions: list[Zone] = []
    exclusions: list[Zone] = []
    return_point: Point | None = None
    i = 0
    while i < len(items):
        item = items[i]
        if item.command in POLYGON_COMMANDS:
            count = int(item.param1)
            zone: Zone = Polygon(tuple(_enu(v, home) for v in items[i : i + count]))
            i += count
        elif item.command in CIRCLE_COMMANDS:
            zone = Circle(*_enu(item, home), item.param1)
            i += 1
        else:
            return_point = _enu(item, home)
            i += 1
            continue
        (inclusions if item.command in _INCLUSION else exclusions).append(zone)
    return Fence(tuple(inclusions), tuple(exclusions), return_point)


def check_fence_items(items: Sequence[MissionItem]) -> MissionResult:
    """The structure of a FENCE list: fence commands only, in global frames; polygons of
    param1 >= 3 consecutive vertices of one kind, each with that count (INVALID_PARAM1
    otherwise); circle radii finite and > 0 (INVALID_PARAM1); one return point at most
    (INVALID)."""
    result = BasicMissionValidator(supported_commands=FENCE_COMMANDS)(items)
    if result != MissionResult.ACCEPTED:
        return result
    if not all(item.is_global for item in items):
        return MissionResult.UNSUPPORTED_FRAME
    returns = 0
    i = 0
    while i < len(items):
        item = items[i]
        if item.command in POLYGON_COMMANDS:
            p1 = item.param1
            if not (p1.is_integer() and 3 <= p1 <= len(items) - i):
                return MissionResult.INVALID_PARAM1
            group = items[i : i + int(p1)]
            if any(v.command != item.command or v.param1 != p1 for v in group):
                return MissionResult.INVALID_PARAM1
            i += int(p1)
            continue
        if item.command in CIRCLE_COMMANDS:
            if not (math.isfinite(item.param1) and item.param1 > 0):
                return MissionResult.INVALID_PARAM1
        else:
            returns += 1
            if returns > 1:
                return MissionResult.INVALID
        i += 1
    return MissionResult.ACCEPTED
