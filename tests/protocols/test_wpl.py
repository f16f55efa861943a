"""QGC WPL 110 reading and writing."""

from __future__ import annotations

import contextlib
import math
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from protocols.mission import MissionItem
from protocols.wpl import format_wpl, parse_wpl, read_wpl, write_wpl

MAVPROXY_FILE = (
    "QGC WPL 110\n"
    "0\t1\t0\t16\t0.000000\t0.000000\t0.000000\t0.000000\t35.290000\t-111.450000\t2100.000000\t1\n"
    "1\t0\t3\t16\t0.000000\t0.500000\t0.000000\t0.000000\t35.2901234\t-111.4498765\t0.000000\t1\n"
)


def test_reads_a_mavproxy_file_row_zero_included() -> None:
    home, wp = parse_wpl(MAVPROXY_FILE)
    assert (home.seq, home.current, home.frame, home.command) == (0, 1, 0, 16)
    assert (home.x, home.y, home.z) == (352900000, -1114500000, 2100.0)
    assert (wp.seq, wp.frame, wp.param2, wp.autocontinue) == (1, 3, 0.5, 1)
    assert (wp.x, wp.y) == (352901234, -1114498765)


def test_whitespace_separated_comments_and_blank_lines() -> None:
    text = "\n  QGC WPL 110  \n# a comment\n\n0 0 3 16 0 0 0 0 35.1 -111.2 5 1\n"
    [item] = parse_wpl(text)
    assert (item.x, item.y, item.z) == (351000000, -1112000000, 5.0)


def test_local_and_mission_frames_keep_their_scales() -> None:
    text = (
        "QGC WPL 110\n"
        "0\t0\t1\t16\t0\t0\t0\t0\t1.25\t-2.5\t0\t1\n"
        "1\t0\t2\t178\t1\t2\t-1\t0\t7\t0\t0\t1\n"
    )
    local, speed = parse_wpl(text)
    assert (local.x, local.y) == (12500, -25000)
    assert (speed.x, speed.command, speed.param2) == (7, 178, 2.0)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "line 1: expected 'QGC WPL 110', got an empty file"),
        ("QGC WPL 100\n", "line 1: expected 'QGC WPL 110', got 'QGC WPL 100'"),
        ("\n\nhello\n", "line 3: expected 'QGC WPL 110'"),
        ("QGC WPL 110\n0\t0\t3\t16\t0\t0\t0\t0\t1\t2\t3\n", "line 2: expected 12 fields"),
        ("QGC WPL 110\n# c\n0 0 3 16 0 0 0 0 1 2 3 1 9\n", "line 3: expected 12 fields"),
        ("QGC WPL 110\n0\t0\t3\t16\tx\t0\t0\t0\t1\t2\t3\t1\n", "line 2: field param1 is not a"),
        ("QGC WPL 110\n0\t0\t3.5\t16\t0\t0\t0\t0\t1\t2\t3\t1\n", "line 2: field frame"),
        ("QGC WPL 110\n0\t0\t3\t16\t0\t0\t0\t0\tnan\t2\t3\t1\n", "line 2: x/lat and y/lon must"),
        ("QGC WPL 110\n0\t0\t3\t16\t0\t0\t0\t0\t-111\t35\t3\t1\n", "line 2: lat/lon out of range"),
        ("QGC WPL 110\n-1\t0\t3\t16\t0\t0\t0\t0\t1\t2\t3\t1\n", "line 2: seq must be"),
    ],
)
def test_errors_name_the_line(text: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        parse_wpl(text, source="m.waypoints")


def test_integral_floats_are_accepted_as_integers() -> None:
    [item] = parse_wpl("QGC WPL 110\n0.0 1.0 3 16 0 0 0 0 1 2 3 1.0\n")
    assert (item.seq, item.current, item.autocontinue) == (0, 1, 1)


def test_file_round_trip_and_error_names_the_file(tmp_path: Path) -> None:
    path = tmp_path / "mission.waypoints"
    items = [MissionItem.waypoint(i, 35.29 + i * 1e-4, -111.45, 1.5) for i in range(3)]
    write_wpl(path, items)
    assert path.read_text().startswith("QGC WPL 110\n0\t0\t3\t16\t")
    assert read_wpl(path) == items
    path.write_text("nope\n")
    with pytest.raises(ValueError, match=r"mission\.waypoints line 1"):
        read_wpl(str(path))


def test_nan_params_survive() -> None:
    item = MissionItem(seq=0, frame=3, command=16, param4=math.nan, x=1, y=2)
    [back] = parse_wpl(format_wpl([item]))
    assert math.isnan(back.param4) and (back.x, back.y) == (1, 2)


finite = st.floats(allow_nan=False, allow_infinity=False, width=32)


@st.composite
def items(draw: st.DrawFn) -> MissionItem:
    frame = draw(st.sampled_from([0, 2, 3, 1, 4, 5, 6, 10]))
    if frame in (0, 3, 5, 6, 10):
        x, y = (
            draw(st.integers(-(90 * 10**7), 90 * 10**7)),
            draw(st.integers(-(18 * 10**8), 18 * 10**8)),
        )
    else:
        x, y = draw(st.integers(-(2**31), 2**31 - 1)), draw(st.integers(-(2**31), 2**31 - 1))
    return MissionItem(
        seq=draw(st.integers(0, 65535)),
        frame=frame,
        command=draw(st.integers(0, 65535)),
        current=draw(st.integers(0, 1)),
        autocontinue=draw(st.integers(0, 1)),
        param1=draw(finite),
        param2=draw(finite),
        param3=draw(finite),
        param4=draw(finite),
        x=x,
        y=y,
        z=draw(finite),
    )


@given(st.lists(items(), max_size=8))
def test_write_then_read_is_lossless(mission: list[MissionItem]) -> None:
    assert parse_wpl(format_wpl(mission)) == mission


token = st.one_of(
    st.integers(-(2**40), 2**40).map(str),
    st.floats().map(repr),
    st.text(max_size=4),
)


@given(st.lists(st.lists(token, min_size=10, max_size=13).map("\t".join), max_size=4))
def test_parser_fails_only_with_value_error(rows: list[str]) -> None:
    with contextlib.suppress(ValueError):
        for item in parse_wpl("QGC WPL 110\n" + "\n".join(rows)):
            assert isinstance(item, MissionItem)
