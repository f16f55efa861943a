"""Pure mission helpers: --local / --home parsing, building missions, the example case files."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from ground_station.missions import (
    command_name,
    format_table,
    local_mission,
    local_xy,
    parse_local_points,
)
from protocols.geo import DEFAULT_ORIGIN, GeoOrigin, parse_home
from protocols.mavlink import mavlink2
from protocols.mission import MissionItem
from protocols.wpl import parse_wpl, read_wpl

MISSIONS = Path(__file__).resolve().parents[2] / "configs" / "missions"
PAPER_CASES = {
    1: [(12.0, 7.0), (-12.0, 7.0)],
    2: [(-10.0, -10.0), (10.0, 10.0)],
    3: [(7.0, -1.0), (-7.0, 9.0)],
    4: [(0.0, 8.0), (3.0, 10.0)],
}


def test_local_points_accept_spaces_and_semicolons() -> None:
    assert parse_local_points("12,7 -12,7") == [(12.0, 7.0), (-12.0, 7.0)]
    assert parse_local_points(" 1.5,-2;3e0,4  ") == [(1.5, -2.0), (3.0, 4.0)]


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("", "at least one"),
        ("  ", "at least one"),
        ("1,2 3", "point 2 '3'"),
        ("1,2,3", "point 1"),
        ("1,x", "not a number"),
        ("nan,1", "finite"),
        ("1,inf", "finite"),
    ],
)
def test_local_points_errors_name_the_point(text: str, fragment: str) -> None:
    with pytest.raises(ValueError, match="--local") as info:
        parse_local_points(text)
    assert fragment in str(info.value)


def test_home_parsing_and_errors() -> None:
    assert parse_home("35.29,-111.45") == GeoOrigin(35.29, -111.45)
    assert parse_home("1,2,30") == GeoOrigin(1.0, 2.0, 30.0)
    for bad in ("1", "1,2,3,4", "a,b", "95,0", "0,200"):
        with pytest.raises(ValueError, match="--home"):
            parse_home(bad)


@given(
    st.lists(
        st.tuples(st.floats(-500, 500, allow_nan=False), st.floats(-500, 500, allow_nan=False)),
        min_size=1,
        max_size=20,
    )
)
def test_local_mission_round_trips_to_the_centimetre(points: list[tuple[float, float]]) -> None:
    items = local_mission(points, DEFAULT_ORIGIN)
    assert [it.seq for it in items] == list(range(len(points)))
    assert [it.current for it in items] == [1] + [0] * (len(points) - 1)
    for item, (east, north) in zip(items, points, strict=True):
        assert item.frame == mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT
        assert item.command == mavlink2.MAV_CMD_NAV_WAYPOINT
        xy = local_xy(item, DEFAULT_ORIGIN)
        assert xy is not None
        assert math.hypot(xy[0] - east, xy[1] - north) < 0.02  # degE7 is ~1 cm


def test_local_mission_carries_radius_and_hold_and_rejects_negatives() -> None:
    (item,) = local_mission([(1.0, 2.0)], DEFAULT_ORIGIN, acceptance_radius_m=0.5, hold_s=3.0)
    assert (item.param1, item.param2) == (3.0, 0.5)
    with pytest.raises(ValueError, match="radius"):
        local_mission([(1.0, 2.0)], DEFAULT_ORIGIN, acceptance_radius_m=-1.0)
    with pytest.raises(ValueError, match="hold"):
        local_mission([(1.0, 2.0)], DEFAULT_ORIGIN, hold_s=math.nan)


@pytest.mark.parametrize("case", sorted(PAPER_CASES))
def test_example_missions_are_the_paper_cases(case: int) -> None:
    """Row 0 is the intermediate waypoint (seq 0 = first waypoint), marked current."""
    items = read_wpl(MISSIONS / f"case{case}.waypoints")
    assert len(items) == 2
    assert [it.current for it in items] == [1, 0]
    for item, (east, north) in zip(items, PAPER_CASES[case], strict=True):
        assert (item.frame, item.command, item.autocontinue) == (3, 16, 1)
        xy = local_xy(item, DEFAULT_ORIGIN)
        assert xy is not None
        assert math.hypot(xy[0] - east, xy[1] - north) < 0.02


def test_table_shows_local_metres_and_command_names() -> None:
    items = local_mission([(3.0, 4.0)], DEFAULT_ORIGIN)
    items.append(MissionItem(seq=1, frame=2, command=178, param2=0.1))
    table = format_table(items, DEFAULT_ORIGIN).splitlines()
    assert table[0].split()[:4] == ["seq", "cur", "frame", "command"]
    row = table[1].split()
    assert row[3] == "NAV_WAYPOINT"
    assert (float(row[7]), float(row[8])) == pytest.approx((3.0, 4.0), abs=0.02)
    assert "DO_CHANGE_SPEED" in table[2] and " - " in table[2]
    assert format_table([], DEFAULT_ORIGIN) == "(no mission stored on the vehicle)"
    assert command_name(65000) == "65000"


def test_table_parses_as_what_was_built() -> None:
    """The file written by `download FILE` is the WPL the protocols module reads back."""
    text = "QGC WPL 110\n0\t1\t3\t16\t0\t0\t0\t0\t35.29\t-111.45\t0\t1\n"
    (item,) = parse_wpl(text)
    assert local_xy(item, DEFAULT_ORIGIN) == pytest.approx((0.0, 0.0), abs=1e-6)
