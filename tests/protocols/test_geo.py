"""Local ENU <-> lat/lon, and the NED helpers."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from protocols.geo import (
    DEFAULT_ORIGIN,
    WGS84_A_M,
    WGS84_E2,
    GeoOrigin,
    deg_to_e7,
    e7_to_deg,
    enu_to_ned,
    enu_yaw_to_ned_heading,
    ned_heading_to_enu_yaw,
    ned_to_enu,
)


def ecef(lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    n = WGS84_A_M / math.sqrt(1 - WGS84_E2 * math.sin(lat) ** 2)
    return (
        (n + alt_m) * math.cos(lat) * math.cos(lon),
        (n + alt_m) * math.cos(lat) * math.sin(lon),
        (n * (1 - WGS84_E2) + alt_m) * math.sin(lat),
    )


def tangent_plane_en(origin: GeoOrigin, lat_deg: float, lon_deg: float) -> tuple[float, float]:
    """Reference: exact (east, north) in the tangent plane at the origin, via ECEF."""
    p, o = ecef(lat_deg, lon_deg, 0.0), ecef(origin.lat_deg, origin.lon_deg, 0.0)
    d = [a - b for a, b in zip(p, o, strict=True)]
    lat, lon = math.radians(origin.lat_deg), math.radians(origin.lon_deg)
    east = -math.sin(lon) * d[0] + math.cos(lon) * d[1]
    north = (
        -math.sin(lat) * math.cos(lon) * d[0]
        - math.sin(lat) * math.sin(lon) * d[1]
        + math.cos(lat) * d[2]
    )
    return east, north


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"lat_deg": 90.0, "lon_deg": 0.0}, "lat_deg"),
        ({"lat_deg": 0.0, "lon_deg": 181.0}, "lon_deg"),
        ({"lat_deg": 0.0, "lon_deg": 0.0, "alt_m": math.nan}, "alt_m"),
    ],
)
def test_origin_is_validated(kwargs: dict[str, float], name: str) -> None:
    with pytest.raises(ValueError, match=name):
        GeoOrigin(**kwargs)


def test_origin_maps_to_zero() -> None:
    o = DEFAULT_ORIGIN
    assert o.to_enu(o.lat_deg, o.lon_deg, o.alt_m) == (0.0, 0.0, 0.0)
    assert o.from_enu(0.0, 0.0) == (o.lat_deg, o.lon_deg, o.alt_m)


@given(
    st.floats(-1000, 1000),
    st.floats(-1000, 1000),
    st.floats(-100, 100),
    st.floats(-80, 80),
    st.floats(-180, 180),
)
def test_round_trip_is_exact_to_a_micrometre(
    x: float, y: float, z: float, lat: float, lon: float
) -> None:
    origin = GeoOrigin(lat, lon, 10.0)
    back = origin.to_enu(*origin.from_enu(x, y, z))
    assert all(abs(a - b) < 1e-6 for a, b in zip(back, (x, y, z), strict=True))
    ned = origin.to_ned(*origin.from_ned(y, x, -z))
    assert all(abs(a - b) < 1e-6 for a, b in zip(ned, (y, x, -z), strict=True))


@pytest.mark.parametrize("distance_m", [12.0, 100.0, 1000.0])
def test_error_against_the_true_tangent_plane_is_as_documented(distance_m: float) -> None:
    origin = DEFAULT_ORIGIN
    bound_m = 2 * distance_m**2 * math.tan(math.radians(origin.lat_deg)) / 6.37e6 + 1e-6
    for ang in range(0, 360, 30):
        x = distance_m * math.cos(math.radians(ang))
        y = distance_m * math.sin(math.radians(ang))
        lat, lon, _ = origin.from_enu(x, y)
        east, north = tangent_plane_en(origin, lat, lon)
        assert math.hypot(east - x, north - y) < bound_m
    assert bound_m < (1e-4 if distance_m <= 12 else 0.25)


def test_a_degree_of_latitude_is_the_meridional_arc() -> None:
    origin = GeoOrigin(45.0, 0.0)
    # 1 degree of latitude at 45 deg is 111 132 m on WGS84 (standard tables)
    assert origin.to_enu(46.0, 0.0, 0.0)[1] == pytest.approx(111_132, abs=2)
    assert origin.to_enu(45.0, 1.0, 0.0)[0] == pytest.approx(78_847, abs=2)


def test_longitude_wraps_at_the_antimeridian() -> None:
    origin = GeoOrigin(0.0, 179.9999)
    x, _, _ = origin.to_enu(0.0, -179.9999, 0.0)
    assert x == pytest.approx(22.26, abs=0.01)
    _, lon, _ = origin.from_enu(x, 0.0)
    assert lon == pytest.approx(-179.9999, abs=1e-9)


def test_ned_helpers() -> None:
    assert enu_to_ned(1.0, 2.0, 3.0) == (2.0, 1.0, -3.0)
    assert ned_to_enu(*enu_to_ned(1.0, 2.0, 3.0)) == (1.0, 2.0, 3.0)


@pytest.mark.parametrize(
    ("yaw", "heading"),
    [(0.0, math.pi / 2), (math.pi / 2, 0.0), (math.pi, -math.pi / 2), (-math.pi / 2, -math.pi)],
)
def test_yaw_heading_conversion(yaw: float, heading: float) -> None:
    assert enu_yaw_to_ned_heading(yaw) == pytest.approx(heading)
    assert math.cos(ned_heading_to_enu_yaw(heading) - yaw) == pytest.approx(1.0)


def test_e7() -> None:
    assert deg_to_e7(35.1234567) == 351234567 and e7_to_deg(-1114500000) == -111.45
    with pytest.raises(ValueError, match="inf"):
        deg_to_e7(math.inf)
