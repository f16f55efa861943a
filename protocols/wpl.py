"""QGC WPL 110 mission files, the format MAVProxy's ``wp load`` / ``wp save`` use.

One header line ``QGC WPL 110``, then one item per line with 12 fields::

    seq current frame command param1 param2 param3 param4 x/lat y/lon z/alt autocontinue

Fields are tab-separated; runs of spaces are accepted too, as MAVProxy's reader does. Blank
lines and ``#`` comments are skipped. Latitude/longitude are decimal degrees in the file and
degE7 integers in ``MissionItem``; local-frame x/y are metres (1e4 in ``MissionItem``).
Rows are read as they are, row 0 included: see ``protocols.mission`` for the seq-0 rule.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from pathlib import Path

from protocols.mission import GLOBAL_FRAMES, MissionItem, xy_scale

HEADER = "QGC WPL 110"
_FIELDS = (
    *("seq", "current", "frame", "command", "param1", "param2", "param3", "param4"),
    *("x/lat", "y/lon", "z/alt", "autocontinue"),
)


def _int(text: str) -> int:
    """Integers, tolerating an integral float such as ``3.0`` (some tools write those)."""
    try:
        return int(text)
    except ValueError:
        value = float(text)
        if not value.is_integer():
            raise ValueError(f"not an integer: {text!r}") from None
        return int(value)


def _parse_line(line: str) -> MissionItem:
    fields = line.split("\t")
    if len(fields) != len(_FIELDS):
        fields = line.split()
    if len(fields) != len(_FIELDS):
        raise ValueError(f"expected {len(_FIELDS)} fields ({' '.join(_FIELDS)}), got {len(fields)}")
    values: list[float] = []
    for index, (name, text) in enumerate(zip(_FIELDS, fields, strict=True)):
        try:
            values.append(_int(text) if index in (0, 1, 2, 3, 11) else float(text))
        except ValueError:
            raise ValueError(f"field {name} is not a number: {text!r}") from None
    seq, current, frame, command = (int(v) for v in values[:4])
    x, y = values[8], values[9]
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ValueError(f"x/lat and y/lon must be finite, got {x!r} and {y!r}")
    if frame in GLOBAL_FRAMES and not (abs(x) <= 90.0 and abs(y) <= 180.0):
        raise ValueError(f"lat/lon out of range: {x!r}, {y!r} (decimal degrees expected)")
    scale = xy_scale(frame)
    return MissionItem(
        seq=seq,
        frame=frame,
        command=command,
        current=current,
        autocontinue=int(values[11]),
        param1=values[4],
        param2=values[5],
        param3=values[6],
        param4=values[7],
        x=round(x * scale),
        y=round(y * scale),
        z=values[10],
    )


def parse_wpl(text: str, source: str = "<string>") -> list[MissionItem]:
    """Items of a QGC WPL 110 text; ValueError names ``source`` and the line number."""
    lines = text.splitlines()
    first = next((i for i, line in enumerate(lines) if line.strip()), None)
    if first is None or lines[first].strip() != HEADER:
        got = repr(lines[first].strip()) if first is not None else "an empty file"
        raise ValueError(f"{source} line {(first or 0) + 1}: expected {HEADER!r}, got {got}")
    items: list[MissionItem] = []
    for number, row in enumerate(lines[first + 1 :], start=first + 2):
        stripped = row.strip()
        if not stripped or stripped.startswith("#"):
            continue
        try:
            items.append(_parse_line(stripped))
        except ValueError as error:
            raise ValueError(f"{source} line {number}: {error}") from None
    return items


def read_wpl(path: str | os.PathLike[str]) -> list[MissionItem]:
    """Items of a QGC WPL 110 file."""
    return parse_wpl(Path(path).read_text(encoding="utf-8"), source=str(path))


def _coordinate(value: int, frame: int) -> str:
    if frame in GLOBAL_FRAMES:
        return f"{value / 1e7:.7f}"  # degE7 resolution exactly: rereading gives the same int
    scale = xy_scale(frame)
    return f"{value / scale:.4f}" if scale != 1.0 else str(value)


def format_wpl(items: Iterable[MissionItem]) -> str:
    """QGC WPL 110 text for ``items``, tab-separated, newline-terminated."""
    rows = [HEADER]
    for it in items:
        fields = [
            str(it.seq),
            str(it.current),
            str(it.frame),
            str(it.command),
            *(repr(p) for p in (it.param1, it.param2, it.param3, it.param4)),
            _coordinate(it.x, it.frame),
            _coordinate(it.y, it.frame),
            repr(it.z),
            str(it.autocontinue),
        ]
        rows.append("\t".join(fields))
    return "\n".join(rows) + "\n"


def write_wpl(path: str | os.PathLike[str], items: Iterable[MissionItem]) -> None:
    Path(path).write_text(format_wpl(items), encoding="utf-8")
