"""Local ENU metres <-> latitude/longitude around a fixed home, plus ENU <-> NED.

The simulator, trainer and policy live in a flat local ENU frame (x east, y north, z up,
origin at the map centre). Ground stations only speak lat/lon and NED, so the runtime converts
at its edge around a ``GeoOrigin`` that maps to the local origin.

The projection is equirectangular on the WGS84 ellipsoid: the meridional and prime-vertical
radii of curvature are taken at the origin's latitude. It is an exact inverse pair (a round
trip returns the input to ~1e-9 m), and against true ellipsoidal geometry the error grows like
d^2 * tan(lat0) / R: under 0.1 mm on the ±12 m maps, ~1 mm at 100 m, ~0.1 m at 1 km. degE7
already quantizes mission coordinates to ~1 cm, and both ends of every link use this same
mapping, so nothing in the stack notices the difference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from protocols.state import wrap_angle

WGS84_A_M = 6_378_137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)


@dataclass(frozen=True)
class GeoOrigin:
    """The geodetic point (home) that the local frame's origin sits on.

    ``alt_m`` is the altitude (above mean sea level) of local z = 0. Latitudes within 0.1 deg
    of a pole are refused: longitude stops meaning anything there.
    """

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0

    def __post_init__(self) -> None:
        for name in ("lat_deg", "lon_deg", "alt_m"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite, got {getattr(self, name)!r}")
        if not -89.9 <= self.lat_deg <= 89.9:
            raise ValueError(f"lat_deg must be within [-89.9, 89.9], got {self.lat_deg!r}")
        if not -180.0 <= self.lon_deg <= 180.0:
            raise ValueError(f"lon_deg must be within [-180, 180], got {self.lon_deg!r}")

    @property
    def _metres_per_rad(self) -> tuple[float, float]:
        """(north, east) metres per radian of latitude, longitude at the origin."""
        s = math.sin(math.radians(self.lat_deg))
        w = 1.0 - WGS84_E2 * s * s
        meridional_m = WGS84_A_M * (1.0 - WGS84_E2) / w**1.5
        prime_vertical_m = WGS84_A_M / math.sqrt(w)
        return meridional_m, prime_vertical_m * math.cos(math.radians(self.lat_deg))

    def to_enu(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        """(x_east_m, y_north_m, z_up_m) of a geodetic point."""
        north_per_rad, east_per_rad = self._metres_per_rad
        dlon_deg = (lon_deg - self.lon_deg + 180.0) % 360.0 - 180.0
        return (
            math.radians(dlon_deg) * east_per_rad,
            math.radians(lat_deg - self.lat_deg) * north_per_rad,
            alt_m - self.alt_m,
        )

    def from_enu(
        self, x_east_m: float, y_north_m: float, z_up_m: float = 0.0
    ) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m) of a local point; longitude wrapped into [-180, 180)."""
        north_per_rad, east_per_rad = self._metres_per_rad
        lat_deg = self.lat_deg + math.degrees(y_north_m / north_per_rad)
        lon_deg = self.lon_deg + math.degrees(x_east_m / east_per_rad)
        if not -180.0 <= lon_deg < 180.0:
            lon_deg = (lon_deg + 180.0) % 360.0 - 180.0
        return lat_deg, lon_deg, self.alt_m + z_up_m

    def to_ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        """(north_m, east_m, down_m) of a geodetic point, as MAVLink's LOCAL_POSITION_NED wants."""
        return enu_to_ned(*self.to_enu(lat_deg, lon_deg, alt_m))

    def from_ned(self, north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m) of a local NED point."""
        return self.from_enu(*ned_to_enu(north_m, east_m, down_m))


DEFAULT_ORIGIN = GeoOrigin(lat_deg=35.29, lon_deg=-111.45, alt_m=2100.0)
"""Cinder Lake Crater Field near Flagstaff, Arizona (approximate): craters blasted into cinder
in 1967 to rehearse Apollo lunar-surface operations. It is only where ground-station maps draw
the rover; the physics is local, so any site away from the poles gives the same behaviour."""


def enu_to_ned(x_east_m: float, y_north_m: float, z_up_m: float) -> tuple[float, float, float]:
    """(north, east, down) from (east, north, up); the same vector, axes swapped."""
    return y_north_m, x_east_m, -z_up_m


def ned_to_enu(north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
    """(east, north, up) from (north, east, down)."""
    return east_m, north_m, -down_m


def enu_yaw_to_ned_heading(yaw_rad: float) -> float:
    """NED heading (from north, clockwise) of an ENU yaw (from east, counter-clockwise)."""
    return wrap_angle(math.pi / 2.0 - yaw_rad)


def ned_heading_to_enu_yaw(heading_rad: float) -> float:
    """ENU yaw of an NED heading; the mapping is its own inverse."""
    return wrap_angle(math.pi / 2.0 - heading_rad)


Matrix3 = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]


def zyx_rotation(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Matrix3:
    """Rz(yaw) Ry(pitch) Rx(roll), rows first: body -> world for Euler angles in that order.

    The same matrix for both conventions in the stack: body FLU -> world ENU with Bullet's
    angles, and body FRD -> world NED with ArduPilot's.
    """
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return (
        (cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
        (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
        (-sp, cp * sr, cp * cr),
    )


def parse_home(text: str) -> GeoOrigin:
    """``--home``: ``"35.29,-111.45"`` or ``"35.29,-111.45,2100"`` (lat, lon deg; alt m)."""
    parts = text.split(",")
    if len(parts) not in (2, 3):
        raise ValueError(f"--home {text!r}: expected LAT,LON or LAT,LON,ALT")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise ValueError(f"--home {text!r}: not a number") from None
    try:
        return GeoOrigin(*values)
    except ValueError as error:
        raise ValueError(f"--home {text!r}: {error}") from None


def deg_to_e7(deg: float) -> int:
    """Degrees to MAVLink's degE7 integers (GLOBAL_POSITION_INT, MISSION_ITEM_INT)."""
    if not math.isfinite(deg):
        raise ValueError(f"degrees must be finite, got {deg!r}")
    return round(deg * 1e7)


def e7_to_deg(e7: int) -> float:
    return e7 / 1e7
