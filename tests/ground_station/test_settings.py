"""GcsSettings refuses values that would only fail later, on the wire."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest

from ground_station.settings import DEFAULT_CONNECT, GcsSettings


def test_defaults_pair_with_the_runtime() -> None:
    s = GcsSettings()
    assert s.connect == DEFAULT_CONNECT == "udpin:0.0.0.0:14550"
    assert (s.system_id, s.retries, s.reply_timeout_s) == (255, 5, 1.5)
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.retries = 3  # type: ignore[misc]


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("connect", ""),
        ("connect", "14550"),
        ("connect", "http://vehicle"),
        ("heartbeat_timeout_s", 0.0),
        ("heartbeat_timeout_s", math.inf),
        ("reply_timeout_s", -1.0),
        ("reply_timeout_s", math.nan),
        ("retries", -1),
        ("retries", 1.5),
        ("retries", True),
        ("system_id", 0),
        ("system_id", 256),
        ("component_id", -1),
    ],
)
def test_invalid_values_are_named(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=field.removesuffix("_s")):
        GcsSettings(**{field: value})  # type: ignore[arg-type]


def test_accepts_other_link_kinds() -> None:
    for url in ("udpout:127.0.0.1:14550", "tcp:10.0.0.2:5760", "/dev/ttyUSB0"):
        assert GcsSettings(connect=url, tlog=Path("x.tlog")).connect == url
