"""MissionWatcher: the rules behind `ppmc-gcs watch`'s exit status, fed real wire messages."""

from __future__ import annotations

import math
from typing import Any

import pytest

from ground_station.missions import local_mission
from ground_station.watch import (
    Distance,
    Finished,
    MissionReplaced,
    MissionWatcher,
    Note,
    WaypointActive,
    WaypointReached,
)
from protocols.geo import DEFAULT_ORIGIN
from protocols.mavlink import MavState, RoverMode, heartbeat, mavlink2

_packer = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
_parser = mavlink2.MAVLink(None)


def wire(msg: Any) -> Any:
    """The message as the GCS receives it: packed, sent and parsed by pymavlink."""
    return _parser.decode(bytearray(msg.pack(_packer)))


def hb(armed: bool, mode: RoverMode = RoverMode.AUTO) -> Any:
    return wire(heartbeat(mode, armed, MavState.ACTIVE if armed else MavState.STANDBY))


def current(seq: int, total: int, state: int) -> Any:
    return wire(mavlink2.MAVLink_mission_current_message(seq, total, state, 0))


def reached(seq: int) -> Any:
    return wire(mavlink2.MAVLink_mission_item_reached_message(seq))


def position(east: float, north: float) -> Any:
    lat, lon, _ = DEFAULT_ORIGIN.from_enu(east, north)
    return wire(
        mavlink2.MAVLink_global_position_int_message(
            0, round(lat * 1e7), round(lon * 1e7), 0, 0, 0, 0, 0, 0
        )
    )


def text(severity: int, words: str) -> Any:
    return wire(mavlink2.MAVLink_statustext_message(severity, words.encode(), 0, 0))


def watcher(points: list[tuple[float, float]] | None = None) -> MissionWatcher:
    items = local_mission(points or [(2.0, 0.0), (2.0, 2.0)], DEFAULT_ORIGIN)
    return MissionWatcher(items, DEFAULT_ORIGIN, now=0.0)


def feed(w: MissionWatcher, msgs: list[Any], now: float = 1.0) -> list[Any]:
    events: list[Any] = []
    for msg in msgs:
        events += w.handle(msg, now)
    return events


def test_a_mission_followed_to_complete() -> None:
    w = watcher()
    events = feed(w, [hb(False), hb(True), position(0.0, 0.0), current(0, 2, 3)])
    assert Note("armed") in events
    (active,) = [e for e in events if isinstance(e, WaypointActive)]
    assert (active.seq, active.total) == (0, 2)
    assert active.distance_m == pytest.approx(2.0, abs=0.02)
    (d,) = feed(w, [position(1.5, 0.0)])
    assert isinstance(d, Distance) and d.seq == 0 and d.distance_m == pytest.approx(0.5, abs=0.02)
    events = feed(w, [reached(0), current(1, 2, 3)])
    assert isinstance(events[0], WaypointReached) and events[0].seq == 0
    assert events[0].position_m == pytest.approx((1.5, 0.0), abs=0.02)
    (active,) = [e for e in events if isinstance(e, WaypointActive)]
    assert (active.seq, active.total) == (1, 2)
    assert active.distance_m == pytest.approx(math.hypot(0.5, 2.0), abs=0.02)
    assert w.result is None
    events = feed(w, [position(2.0, 2.0), current(1, 2, 5)])
    assert isinstance(events[-1], Finished) and events[-1].ok
    assert feed(w, [text(0, "late emergency")]) == []  # nothing after the end


def test_the_last_item_reached_completes_without_mission_state() -> None:
    w = watcher()
    feed(w, [hb(True), current(0, 2, 0), reached(0), reached(0)])
    assert w.reached == [0] and w.result is None  # a repeated reach counts once
    (r, done) = feed(w, [reached(1)])
    assert isinstance(r, WaypointReached) and r.seq == 1
    assert isinstance(done, Finished) and done.ok


@pytest.mark.parametrize(("severity", "fails"), [(0, True), (2, True), (3, True), (4, False)])
def test_statustext_error_or_worse_fails(severity: int, fails: bool) -> None:
    w = watcher()
    feed(w, [hb(True), current(0, 2, 3)])
    (event,) = feed(w, [text(severity, "Failsafe: crash check")])
    if fails:
        assert isinstance(event, Finished) and not event.ok
        assert event.reason == "vehicle reports: Failsafe: crash check"
    else:
        assert event == Note("vehicle: Failsafe: crash check") and w.result is None


def test_disarm_mid_mission_fails_but_waiting_for_arming_does_not() -> None:
    w = watcher()
    assert Note("disarmed: waiting for arming") in feed(w, [hb(False), current(0, 2, 2)])
    assert w.result is None
    feed(w, [hb(True), current(0, 2, 3)])
    events = feed(w, [hb(False, RoverMode.HOLD)])
    assert Note("mode HOLD") in events
    assert events[-1] == Finished(False, "vehicle disarmed heading for waypoint 1/2", None)


def test_a_silent_vehicle_fails_after_five_seconds() -> None:
    w = watcher()
    w.handle(hb(True), 10.0)
    assert w.poll(14.9) == []
    (event,) = w.poll(15.1)
    assert isinstance(event, Finished) and not event.ok and "no HEARTBEAT" in event.reason


def test_a_replaced_mission_is_reported_and_followed() -> None:
    w = watcher()
    feed(w, [hb(True), current(0, 2, 3), reached(0), current(1, 2, 3)])
    events = feed(w, [current(0, 3, 3)])
    assert events[0] == MissionReplaced(3)
    assert isinstance(events[1], WaypointActive) and events[1].seq == 0
    assert w.reached == []  # the old mission's reaches no longer count
    w.set_mission(local_mission([(1.0, 0.0), (1.0, 1.0), (0.0, 1.0)], DEFAULT_ORIGIN))
    feed(w, [reached(0), reached(1)])
    assert w.result is None  # seq 1 is no longer the last item
    assert isinstance(feed(w, [reached(2)])[-1], Finished)


def test_no_mission_on_the_vehicle_fails() -> None:
    w = watcher()
    (event,) = feed(w, [current(0, 0, 1)])
    assert isinstance(event, Finished) and event.reason == "the vehicle has no mission"
