"""The uploaded fence (mission type FENCE): geometry, what a list may hold, and what it does to
missions, rally points, GUIDED targets and the geofence failsafe (FENCE_ACTION)."""

from __future__ import annotations

import math
from typing import Any

import pytest

from protocols.geo import DEFAULT_ORIGIN
from protocols.mavlink import RoverMode, mavlink2
from protocols.mission import MissionItem, MissionResult
from runtime.fence import Circle, Fence, Polygon, check_fence_items, fence_from_items
from runtime.vehicle import RoverVehicle
from tests.runtime.test_guided import armed, e7, goal, rally_upload, reposition, snapshot
from tests.runtime.test_vehicle import ack, cmd, of, state, upload, wire

FENCE = mavlink2.MAV_MISSION_TYPE_FENCE
INCL, EXCL = 5001, 5002  # NAV_FENCE_POLYGON_VERTEX_INCLUSION / _EXCLUSION
C_INCL, C_EXCL, RETURN = 5003, 5004, 5000


def fitem(seq: int, command: int, x: float, y: float, p1: float = 0.0, frame: int = 3) -> Any:
    lat, lon = e7(x, y)
    return MissionItem(seq=seq, frame=frame, command=command, param1=p1, x=lat, y=lon,
                       mission_type=FENCE)  # fmt: skip


SQUARE = [(-6.0, -6.0), (6.0, -6.0), (6.0, 6.0), (-6.0, 6.0)]
"""An inclusion square of 12 m around home."""


def square_fence(extra: list[tuple[int, float, float, float]] = ()) -> list[MissionItem]:
    items = [fitem(i, INCL, x, y, 4) for i, (x, y) in enumerate(SQUARE)]
    for command, x, y, p1 in extra:
        items.append(fitem(len(items), command, x, y, p1))
    return items


def fence_upload(v: RoverVehicle, items: list[MissionItem]) -> int:
    out = v.handle(wire(mavlink2.MAVLink_mission_count_message(1, 1, len(items), FENCE)), 0.0)
    for it in items:
        (request,) = of(out, "MISSION_REQUEST_INT")
        assert (request.seq, request.mission_type) == (it.seq, FENCE)
        out = v.handle(wire(it.to_message(1, 1)), 0.0)
    (a,) = of(out, "MISSION_ACK")
    assert a.mission_type == FENCE
    return int(a.type)


def test_polygon_and_circle_geometry() -> None:
    square = Polygon(((0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.0, 2.0)))
    assert square.contains(1.0, 1.0) and not square.contains(3.0, 1.0)
    notch = Polygon(((0.0, 0.0), (4.0, 0.0), (4.0, 4.0), (2.0, 1.0), (0.0, 4.0)))  # concave
    assert notch.contains(1.0, 1.0) and not notch.contains(2.0, 3.0)
    assert Circle(1.0, 1.0, 1.0).contains(1.5, 1.5) and not Circle(1.0, 1.0, 1.0).contains(2, 2)
    fence = Fence((square,), (Circle(1.0, 1.0, 0.3),))
    assert fence.breach(0.2, 0.2) is None
    assert fence.breach(1.1, 1.0) == "inside an exclusion zone"
    assert fence.breach(5.0, 5.0) == "outside an inclusion zone"
    assert fence.breach(math.nan, 0.0) == "not a finite position"


def test_fence_items_become_zones() -> None:
    items = square_fence([(C_EXCL, 2.0, 2.0, 1.5), (RETURN, -1.0, -1.0, 0.0)])
    assert check_fence_items(items) == MissionResult.ACCEPTED
    fence = fence_from_items(items, DEFAULT_ORIGIN)
    (poly,) = fence.inclusions
    flat = [c for v in poly.vertices for c in v]
    assert flat == pytest.approx([c for v in SQUARE for c in v], abs=0.01)
    (circle,) = fence.exclusions
    assert isinstance(circle, Circle) and circle.radius_m == 1.5
    assert fence.return_point == pytest.approx((-1.0, -1.0), abs=0.01)


@pytest.mark.parametrize(
    ("items", "result"),
    [
        ([fitem(0, INCL, 0, 0, 3), fitem(1, INCL, 1, 0, 3)], MissionResult.INVALID_PARAM1),
        ([fitem(i, INCL, i, i % 2, 2) for i in range(2)], MissionResult.INVALID_PARAM1),
        ([fitem(0, INCL, 0, 0, 3), fitem(1, INCL, 1, 0, 3), fitem(2, EXCL, 0, 1, 3)],
         MissionResult.INVALID_PARAM1),  # a polygon of two kinds
        ([fitem(0, INCL, 0, 0, 3), fitem(1, INCL, 1, 0, 4), fitem(2, INCL, 0, 1, 3)],
         MissionResult.INVALID_PARAM1),  # vertex counts that disagree
        ([fitem(0, INCL, 0, 0, 3.5)], MissionResult.INVALID_PARAM1),
        ([fitem(0, C_INCL, 0, 0, 0.0)], MissionResult.INVALID_PARAM1),
        ([fitem(0, C_INCL, 0, 0, math.nan)], MissionResult.INVALID_PARAM1),
        ([fitem(0, C_INCL, 0, 0, math.inf)], MissionResult.INVALID_PARAM1),
        ([fitem(0, RETURN, 0, 0), fitem(1, RETURN, 1, 1)], MissionResult.INVALID),
        ([fitem(0, 16, 0, 0)], MissionResult.UNSUPPORTED),
        ([fitem(0, C_INCL, 0, 0, 3.0, frame=1)], MissionResult.UNSUPPORTED_FRAME),
    ],
)  # fmt: skip
def test_bad_fence_lists_are_refused(items: list[MissionItem], result: MissionResult) -> None:
    assert check_fence_items(items) == result
    v = RoverVehicle()
    assert fence_upload(v, square_fence()) == MissionResult.ACCEPTED
    before = (v.fence, v.mission_server.items(FENCE))
    assert fence_upload(v, items) == result
    assert (v.fence, v.mission_server.items(FENCE)) == before


def test_a_return_point_outside_the_new_fence_is_denied() -> None:
    v = RoverVehicle()
    outside = square_fence([(RETURN, 8.0, 0.0, 0.0)])
    assert fence_upload(v, outside) == MissionResult.DENIED and v.fence.empty
    off_map = square_fence([(RETURN, 0.0, 30.0, 0.0)])
    assert fence_upload(v, off_map) == MissionResult.INVALID_PARAM5_X


def test_missions_rally_points_and_targets_must_keep_to_the_fence() -> None:
    v = armed()
    assert fence_upload(v, square_fence([(C_EXCL, 3.0, 0.0, 1.0)])) == 0
    assert upload(v, [(2.0, 0.0), (8.0, 0.0)]) == MissionResult.DENIED  # outside the square
    assert upload(v, [(3.0, 0.5)]) == MissionResult.DENIED  # inside the exclusion circle
    assert upload(v, [(1.0, 1.0), (-4.0, 4.0)]) == MissionResult.ACCEPTED
    assert rally_upload(v, [(7.0, 7.0)]) == MissionResult.DENIED
    before = snapshot(v)
    assert ack(v.handle(reposition(8.0, 0.0), 0.0)).result == mavlink2.MAV_RESULT_DENIED
    assert ack(v.handle(reposition(3.0, 0.2), 0.0)).result == mavlink2.MAV_RESULT_DENIED
    assert snapshot(v) == before
    assert ack(v.handle(reposition(-2.0, 2.0), 0.0)).result == mavlink2.MAV_RESULT_ACCEPTED
    # FENCE_ENABLE 0 lifts the zones with the rest of the fence
    v.handle(wire(mavlink2.MAVLink_param_set_message(1, 1, b"FENCE_ENABLE", 0, 9)), 0.0)
    assert ack(v.handle(reposition(8.0, 0.0, flags=0), 0.0)).result == 0


@pytest.mark.parametrize("action", [2, 1], ids=["HOLD", "RTL"])
def test_a_breach_in_guided_is_answered_by_fence_action(action: int) -> None:
    v = armed()
    assert fence_upload(v, square_fence([(RETURN, -2.0, -1.0, 0.0)])) == 0
    v.handle(wire(mavlink2.MAVLink_param_set_message(1, 1, b"FENCE_ACTION", action, 9)), 0.0)
    assert v.params["FENCE_ACTION"] == action
    assert ack(v.handle(reposition(5.0, 0.0), 0.0)).result == 0
    out = v.update(state(6.3, 0.0, t=1.0), 1.0)  # pushed out of the square
    texts = [m.text for m in of(out, "STATUSTEXT")]
    if action == 2:
        assert v.mode is RoverMode.HOLD and "Failsafe: outside the geofence, HOLD" in texts
    else:
        assert v.mode is RoverMode.RTL and "Failsafe: outside the geofence, RTL" in texts
        assert goal(v) == pytest.approx((-2.0, -1.0), abs=0.01)  # the fence's return point
        v.update(state(6.1, 0.0, t=1.1), 1.1)
        assert v.mode is RoverMode.RTL  # RTL may drive back in from outside
        out = v.update(state(5.0, 0.0, t=2.0), 2.0)
        assert "Failsafe cleared: back inside the fence" in [m.text for m in of(out, "STATUSTEXT")]


def test_clearing_the_fence_lifts_its_zones() -> None:
    v = armed()
    assert fence_upload(v, square_fence()) == 0
    assert upload(v, [(8.0, 0.0)]) == MissionResult.DENIED
    clear = wire(mavlink2.MAVLink_mission_clear_all_message(1, 1, FENCE))
    assert of(v.handle(clear, 0.0), "MISSION_ACK")[0].type == 0 and v.fence.empty
    assert upload(v, [(8.0, 0.0)]) == MissionResult.ACCEPTED
    assert ack(v.handle(cmd(176, 1, 10), 0.0)).result == 0
