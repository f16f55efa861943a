"""The onboard view's ground hold: the newest good ground scan while it is fresh, NaN otherwise."""

from __future__ import annotations

import math

import pytest

from protocols.onboard import GroundHold
from protocols.sensors import GroundScan, SensorReading


def scan(time_s: float, height_m: float = 0.1, n: int = 3) -> SensorReading:
    return SensorReading(time_s + 0.1, ground=GroundScan(time_s, (height_m,) * n))


def test_the_hold_gives_the_newest_scan_while_fresh_then_nan() -> None:
    hold = GroundHold(3, max_age_s=0.5)
    assert all(math.isnan(h) for h in hold.heights(0.0))  # none yet
    hold.update([scan(0.0, 0.1), SensorReading(0.15), scan(0.2, 0.2)])
    assert hold.heights(0.3) == (0.2, 0.2, 0.2)
    assert hold.heights(0.7) == (0.2, 0.2, 0.2)  # 0.5 s old
    assert all(math.isnan(h) for h in hold.heights(0.71))  # the sensor stopped
    hold.reset()
    assert all(math.isnan(h) for h in hold.heights(0.3))


def test_the_hold_refuses_bad_and_old_scans_and_keeps_the_good_one() -> None:
    hold = GroundHold(3)
    hold.update([scan(1.0, 0.3)])
    bad = [
        scan(0.9, 0.5),  # older than the one held
        scan(1.0, 0.5),  # the same time again
        scan(1.1, 0.5, n=2),  # the wrong length
        scan(1.1, math.nan),
        scan(math.nan, 0.5),
        SensorReading(1.2, ground=GroundScan(1.1, (0.5, math.inf, 0.5))),
    ]
    hold.update(bad)
    assert hold.refused == len(bad)
    assert hold.heights(1.2) == (0.3, 0.3, 0.3)


def test_bad_settings_are_refused() -> None:
    for points, age in ((-1, 0.5), (3, 0.0), (3, math.nan)):
        with pytest.raises(ValueError, match="GroundHold"):
            GroundHold(points, age)
