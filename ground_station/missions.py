"""Missions as a user types or reads them: ``--local`` metres, ``--home``, and the table view.

Pure functions only (no sockets), so everything a user can type wrong is checked, and tested,
without a vehicle. The seq-0 rule matters here: this stack follows PX4 and treats seq 0 as the
first waypoint, not a home position (``protocols.mission``). Missions built from ``--local``
therefore start at their first point, and ``upload FILE`` sends a file's rows exactly as
written, like MAVProxy's ``wp load``. Files saved by MAVProxy from an ArduPilot vehicle or by
Mission Planner carry home in row 0; uploaded as is, this vehicle would drive there first,
which is why ``upload --skip-home`` exists.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

from protocols.geo import GeoOrigin
from protocols.mavlink import mavlink2
from protocols.mission import MissionItem


def parse_local_points(text: str) -> list[tuple[float, float]]:
    """``"12,7 -12,7"`` -> [(12.0, 7.0), (-12.0, 7.0)]: east,north metres per waypoint.

    Points are separated by spaces or semicolons; each is ``EAST,NORTH``. ValueError names the
    offending point and its position, because the whole string arrives as one argument.
    """
    chunks = [c for c in text.replace(";", " ").split() if c]
    if not chunks:
        raise ValueError('--local needs at least one EAST,NORTH point, e.g. "12,7 -12,7"')
    return [parse_point(chunk, f"--local point {i}") for i, chunk in enumerate(chunks, start=1)]


def local_mission(
    points: Sequence[tuple[float, float]],
    home: GeoOrigin,
    *,
    acceptance_radius_m: float = 0.0,
    hold_s: float = 0.0,
) -> list[MissionItem]:
    """NAV_WAYPOINTs at local ENU points, in GLOBAL_RELATIVE_ALT around ``home``.

    Row 0 is the first point and is marked ``current=1``: MAVSDK refuses a mission without
    exactly one current item, and the vehicle reads seq 0 as a waypoint, not as home.
    """
    if not (math.isfinite(acceptance_radius_m) and acceptance_radius_m >= 0):
        raise ValueError(f"acceptance radius must be >= 0 m, got {acceptance_radius_m!r}")
    if not (math.isfinite(hold_s) and hold_s >= 0):
        raise ValueError(f"hold time must be >= 0 s, got {hold_s!r}")
    items = []
    for seq, (east, north) in enumerate(points):
        lat, lon, _ = home.from_enu(east, north)
        items.append(
            MissionItem.waypoint(
                seq,
                lat,
                lon,
                0.0,
                hold_s=hold_s,
                acceptance_radius_m=acceptance_radius_m,
                current=1 if seq == 0 else 0,
            )
        )
    return items


def command_name(command: int) -> str:
    """``16`` -> ``NAV_WAYPOINT``; unknown numbers stay numbers."""
    entry = mavlink2.enums["MAV_CMD"].get(command)
    if entry is None:
        return str(command)
    return str(entry.name).removeprefix("MAV_CMD_")


def local_xy(item: MissionItem, home: GeoOrigin) -> tuple[float, float] | None:
    """(east, north) metres of a global-frame item around ``home``; None for other frames."""
    if not item.is_global or (item.x == 0 and item.y == 0):
        return None  # lat/lon 0,0 is MAVLink's "no position" for DO_ items
    east, north, _ = home.to_enu(item.lat_deg, item.lon_deg, 0.0)
    return east, north


def format_table(items: Sequence[MissionItem], home: GeoOrigin) -> str:
    """A fixed-width table of a mission, with local metres next to lat/lon for checking."""
    if not items:
        return "(no mission stored on the vehicle)"
    header = (
        f"{'seq':>3} {'cur':>3} {'frame':>5} {'command':<16} {'lat':>12} {'lon':>13} "
        f"{'alt_m':>7} {'east_m':>8} {'north_m':>8} {'p1':>6} {'p2':>6}"
    )
    rows = [header]
    for it in items:
        xy = local_xy(it, home)
        lat = f"{it.lat_deg:12.7f}" if it.is_global else f"{it.x:>12}"
        lon = f"{it.lon_deg:13.7f}" if it.is_global else f"{it.y:>13}"
        east, north = (f"{xy[0]:8.2f}", f"{xy[1]:8.2f}") if xy else (f"{'-':>8}", f"{'-':>8}")
        rows.append(
            f"{it.seq:>3} {it.current:>3} {it.frame:>5} {command_name(it.command):<16} "
            f"{lat} {lon} {it.z:7.2f} {east} {north} {it.param1:6.2f} {it.param2:6.2f}"
        )
    return "\n".join(rows)


def parse_point(text: str, what: str) -> tuple[float, float]:
    """``"3,-2"`` -> (3.0, -2.0): one pair of finite numbers; ValueError names ``what``."""
    parts = text.split(",")
    if len(parts) != 2:
        raise ValueError(f"{what} {text!r}: expected two numbers separated by a comma")
    try:
        a, b = float(parts[0]), float(parts[1])
    except ValueError:
        raise ValueError(f"{what} {text!r}: not a number") from None
    if not (math.isfinite(a) and math.isfinite(b)):
        raise ValueError(f"{what} {text!r}: coordinates must be finite")
    return a, b


def goto_target(point: str | None, latlon: str | None, home: GeoOrigin) -> tuple[float, float]:
    """The (lat, lon) degrees of ``goto E,N`` (metres east,north of ``home``) or
    ``goto --latlon LAT,LON``; ValueError for a malformed or out-of-range point."""
    if latlon is not None and point is not None:
        raise ValueError("goto takes EAST,NORTH metres or --latlon LAT,LON, not both")
    if latlon is not None:
        lat, lon = parse_point(latlon, "--latlon")
        if not (abs(lat) <= 90.0 and abs(lon) <= 180.0):
            raise ValueError(f"--latlon {latlon!r}: latitude within +-90, longitude +-180")
        return lat, lon
    if point is None:
        raise ValueError("goto needs EAST,NORTH metres or --latlon LAT,LON")
    east, north = parse_point(point, "goto")
    lat, lon, _ = home.from_enu(east, north)
    return lat, lon


ITEM_LISTS: dict[str, tuple[int, frozenset[int], str]] = {
    "rally": (
        mavlink2.MAV_MISSION_TYPE_RALLY,
        frozenset({mavlink2.MAV_CMD_NAV_RALLY_POINT}),
        "rally points",
    ),
    "fence": (
        mavlink2.MAV_MISSION_TYPE_FENCE,
        frozenset(
            {
                mavlink2.MAV_CMD_NAV_FENCE_RETURN_POINT,
                mavlink2.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                mavlink2.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
                mavlink2.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
                mavlink2.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
            }
        ),
        "fence items",
    ),
}
"""The lists besides the mission: ``ppmc-gcs rally|fence``'s mission type, the commands a
file's rows may hold, and what to call them."""


def list_items(items: Sequence[MissionItem], source: str, kind: str) -> list[MissionItem]:
    """A WPL file's rows as a RALLY or FENCE list (``kind``: a key of ITEM_LISTS): every row
    one of its commands in a global frame, as MAVProxy's ``rally save`` / ``fence save`` write
    them; ValueError naming the first row that is not. The vehicle judges the rest (a
    polygon's vertex count, a circle's radius)."""
    mission_type, commands, label = ITEM_LISTS[kind]
    if not items:
        raise ValueError(f"{source}: no {label} (use `ppmc-gcs {kind} clear` to remove them)")
    out = []
    allowed = " or ".join(sorted(command_name(c) for c in commands))
    for index, item in enumerate(items):
        if item.command not in commands or not item.is_global:
            raise ValueError(
                f"{source}: row {index} is {command_name(item.command)} in frame {item.frame}, "
                f"not {allowed} with latitude/longitude"
            )
        out.append(replace(item, mission_type=mission_type))
    return out
