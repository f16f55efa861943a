"""GUIDED and RTL over real UDP: ppmc-sim + ppmc-runtime + a plain pymavlink ground station.

One short drive (lockstep, flat-ish map 2, the P-controller policy): a GUIDED target, bad
target messages refused with their result codes while the target stays, the target replaced
mid-drive, arrival within the reach box; then rally points uploaded and RTL to the nearest one,
ending in HOLD. And a mission whose DO_JUMP repeats a loop. The many refusal cases and
mission-command rules are unit tests (``tests/runtime/test_guided.py``,
``tests/runtime/test_executor.py``).
"""

from __future__ import annotations

import csv
import math
import time
from pathlib import Path
from typing import Any

import pytest

from protocols.mavlink import RoverMode, mavlink2
from sim_vehicle.stack import Gcs, as_flown, stack, to_e7

pytestmark = [pytest.mark.slow, pytest.mark.sim]

BOX_M = 0.5
"""The runtime's reach box (WP_BOX_M), on its estimate."""
TRUTH_TOLERANCE_M = 0.25
"""How far the simulator's truth may lie outside the box the estimate was in (the env's
``goal_tolerance_m``)."""


def ready(gcs: Gcs) -> None:
    """A usable estimate (driving modes wait for one), and a vehicle-link failsafe that a
    loaded 2-core CI machine does not trip by stalling the simulator for half a second."""
    gcs.mav.param_set_send(1, 1, b"FS_LINK_TIMEOUT", 5.0, mavlink2.MAV_PARAM_TYPE_REAL32)
    gcs.wait("PARAM_VALUE", lambda m: m.param_id == "FS_LINK_TIMEOUT" and m.param_value == 5.0)
    usable = mavlink2.ESTIMATOR_POS_HORIZ_ABS
    gcs.wait("ESTIMATOR_STATUS", lambda m: bool(m.flags & usable), timeout_s=30)


def reposition(gcs: Gcs, lat_e7: int, lon_e7: int, flags: int = 0, frame: int = 6) -> int:
    gcs.mav.command_int_send(
        1, 1, frame, mavlink2.MAV_CMD_DO_REPOSITION, 0, 0, -1, flags, 0, 0, lat_e7, lon_e7, 0
    )
    ack = gcs.wait("COMMAND_ACK", lambda m: m.command == mavlink2.MAV_CMD_DO_REPOSITION)
    return int(ack.result)


def upload_rally(gcs: Gcs, points: list[tuple[float, float]]) -> int:
    rally = mavlink2.MAV_MISSION_TYPE_RALLY
    gcs.mav.mission_count_send(1, 1, len(points), rally)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        for msg in gcs.pump():
            if msg.get_type() == "MISSION_REQUEST_INT" and msg.mission_type == rally:
                lat, lon = to_e7(*points[msg.seq])
                gcs.mav.mission_item_int_send(
                    1, 1, msg.seq, 3, mavlink2.MAV_CMD_NAV_RALLY_POINT, 0, 0, 0, 0, 0, 0,
                    lat, lon, 0, rally,
                )  # fmt: skip
            elif msg.get_type() == "MISSION_ACK" and msg.mission_type == rally:
                return int(msg.type)
    raise AssertionError("rally upload did not finish")


def position(gcs: Gcs) -> tuple[float, float]:
    """(east, north) of the next LOCAL_POSITION_NED."""
    msg = gcs.wait("LOCAL_POSITION_NED", lambda m: m.get_srcSystem() == 1)
    return float(msg.y), float(msg.x)


def texts(gcs: Gcs) -> list[str]:
    return [m.text for m in gcs.seen if m.get_type() == "STATUSTEXT"]


def target_distance(gcs: Gcs) -> int:
    gcs.seen.clear()
    return int(gcs.wait("NAV_CONTROLLER_OUTPUT", timeout_s=5).wp_dist)


def in_box(xy: tuple[float, float], goal: tuple[float, float], box_m: float) -> bool:
    return abs(xy[0] - goal[0]) <= box_m and abs(xy[1] - goal[1]) <= box_m


def _truth(path: Path) -> list[tuple[float, float]]:
    with path.open() as f:
        return [(float(r["x_m"]), float(r["y_m"])) for r in csv.DictReader(f)]


def test_guided_target_replaced_mid_drive_then_rtl_to_the_nearest_rally_point(
    p_controller_onnx: Path, tmp_path: Path
) -> None:
    log = tmp_path / "path.csv"
    first, second, rally = (4.0, 0.0), (1.0, 2.5), [(-1.5, 2.5), (6.0, -6.0)]
    with stack(p_controller_onnx, ("--map", "2", "--log", str(log))) as (gcs, results):
        ready(gcs)
        guided = RoverMode.GUIDED
        assert gcs.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, guided) == 0
        assert reposition(gcs, *to_e7(*first)) == mavlink2.MAV_RESULT_ACCEPTED
        assert target_distance(gcs) == 4

        # Bad target messages: each refused with its code, the target unchanged.
        denied = mavlink2.MAV_RESULT_DENIED
        assert reposition(gcs, 91 * 10**7, 0) == denied  # latitude out of range
        assert reposition(gcs, *to_e7(2.0, 2.0), frame=mavlink2.MAV_FRAME_LOCAL_NED) == denied
        assert reposition(gcs, *to_e7(30.0, 0.0)) == denied  # off the map
        gcs.mav.mission_item_send(1, 1, 0, 3, 16, 2, 0, 0, 0, 0, 0, math.nan, 0.0, 0, 0)
        ack: Any = gcs.wait("MISSION_ACK")
        assert ack.type == mavlink2.MAV_MISSION_INVALID_PARAM5_X
        gcs.mav.set_position_target_local_ned_send(
            0, 1, 1, mavlink2.MAV_FRAME_LOCAL_NED, 0, math.nan, 1.0, 0, 0, 0, 0, 0, 0, 0, 0, 0
        )
        gcs.wait("STATUSTEXT", lambda m: "Position target refused" in m.text)
        assert target_distance(gcs) == 4

        # Drive; replace the target once the rover is a metre along.
        assert gcs.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        while position(gcs)[0] < 1.0:
            pass
        north, east = second[1], second[0]
        gcs.mav.set_position_target_local_ned_send(
            0, 1, 1, mavlink2.MAV_FRAME_LOCAL_NED, 0b110111111000, north, east, 0,
            0, 0, 0, 0, 0, 0, 0, 0,
        )  # fmt: skip
        gcs.wait("STATUSTEXT", lambda m: m.text == "Guided: arrived, holding", timeout_s=60)
        arrived = position(gcs)
        heartbeat = gcs.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 1)
        assert heartbeat.custom_mode == guided

        # RTL: to the nearer of two rally points, then HOLD.
        assert upload_rally(gcs, rally) == mavlink2.MAV_MISSION_ACCEPTED
        assert gcs.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, RoverMode.RTL) == 0
        gcs.wait("HEARTBEAT", lambda m: m.custom_mode == RoverMode.HOLD, timeout_s=60)
        home = position(gcs)
    seen = texts(gcs)
    why = f"{seen}\n{results['runtime'][2][-3000:]}"
    assert "RTL to rally point #0" in seen and "RTL: arrived, HOLD" in seen, why
    assert in_box(arrived, as_flown(*second), BOX_M + 0.05)  # telemetry is 4 Hz behind
    assert in_box(home, as_flown(*rally[0]), BOX_M + 0.05)
    truth = _truth(log)
    assert max(x for x, _ in truth) < first[0] - 1.0  # it turned away from the first target
    for goal in (second, rally[0]):  # the truth passed through each box (within tolerance)
        assert any(in_box(p, goal, BOX_M + TRUTH_TOLERANCE_M) for p in truth)
    assert results["runtime"][0] == 0 and results["sim"][0] == 0


def upload_items(gcs: Gcs, items: list[tuple[int, int, float, float, float, float]]) -> int:
    """(frame, command, param1, param2, east_m, north_m) rows; returns the MISSION_ACK type."""
    gcs.mav.mission_count_send(1, 1, len(items), 0)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        for msg in gcs.pump():
            if msg.get_type() == "MISSION_REQUEST_INT" and msg.mission_type == 0:
                frame, command, p1, p2, x, y = items[msg.seq]
                lat, lon = to_e7(x, y) if frame == 3 else (0, 0)
                gcs.mav.mission_item_int_send(
                    1, 1, msg.seq, frame, command, int(msg.seq == 0), 1, p1, p2, 0, 0,
                    lat, lon, 0, 0,
                )  # fmt: skip
            elif msg.get_type() == "MISSION_ACK" and msg.mission_type == 0:
                return int(msg.type)
    raise AssertionError("upload did not finish")


def test_do_jump_repeats_a_loop_the_right_number_of_times(p_controller_onnx: Path) -> None:
    """WP0, WP1, DO_JUMP to 0 twice, WP3: the loop is driven three times, then WP3."""
    jump = mavlink2.MAV_CMD_DO_JUMP
    mission = [(3, 16, 0, 0, 1.0, 0.0), (3, 16, 0, 0, 1.0, 1.2), (2, jump, 0, 2, 0, 0),
               (3, 16, 0, 0, 0.0, 1.0)]  # fmt: skip
    with stack(p_controller_onnx, ("--map", "2")) as (gcs, results):
        ready(gcs)
        assert upload_items(gcs, mission) == mavlink2.MAV_MISSION_ACCEPTED
        assert gcs.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        assert gcs.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, RoverMode.AUTO) == 0
        gcs.wait(
            "MISSION_CURRENT",
            lambda m: m.mission_state == mavlink2.MISSION_STATE_COMPLETE,
            timeout_s=90,
        )
    reached = [m.seq for m in gcs.seen if m.get_type() == "MISSION_ITEM_REACHED"]
    assert reached == [0, 1, 0, 1, 0, 1, 3]
    assert results["runtime"][0] == 0 and results["sim"][0] == 0


def upload_fence(gcs: Gcs, rows: list[tuple[int, float, float, float]]) -> int:
    """(command, param1, east_m, north_m) rows as a FENCE list; returns the MISSION_ACK type."""
    fence = mavlink2.MAV_MISSION_TYPE_FENCE
    gcs.mav.mission_count_send(1, 1, len(rows), fence)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        for msg in gcs.pump():
            if msg.get_type() == "MISSION_REQUEST_INT" and msg.mission_type == fence:
                command, p1, x, y = rows[msg.seq]
                lat, lon = to_e7(x, y)
                gcs.mav.mission_item_int_send(
                    1, 1, msg.seq, 3, command, 0, 0, p1, 0, 0, 0, lat, lon, 0, fence
                )
            elif msg.get_type() == "MISSION_ACK" and msg.mission_type == fence:
                return int(msg.type)
    raise AssertionError("fence upload did not finish")


def test_a_fence_refuses_an_outside_waypoint_and_a_breach_in_guided_is_answered_by_rtl(
    p_controller_onnx: Path, tmp_path: Path
) -> None:
    """An inclusion square of 3 m with a return point; a waypoint outside it is refused; a
    GUIDED target set before the fence lies outside it, and FENCE_ACTION RTL brings the rover
    back to the return point when it crosses the edge."""
    log = tmp_path / "path.csv"
    vertex, ret = mavlink2.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, (-0.5, 0.5)
    square = [(vertex, 4.0, x, y) for x, y in ((-1.5, -1.5), (1.5, -1.5), (1.5, 1.5), (-1.5, 1.5))]
    with stack(p_controller_onnx, ("--map", "2", "--log", str(log))) as (gcs, results):
        ready(gcs)
        assert gcs.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, RoverMode.GUIDED) == 0
        assert reposition(gcs, *to_e7(3.0, 0.0)) == mavlink2.MAV_RESULT_ACCEPTED
        rows = [*square, (mavlink2.MAV_CMD_NAV_FENCE_RETURN_POINT, 0.0, *ret)]
        assert upload_fence(gcs, rows) == mavlink2.MAV_MISSION_ACCEPTED
        assert gcs.upload([(1.0, 0.0), (2.5, 0.0)]) == mavlink2.MAV_MISSION_DENIED
        assert reposition(gcs, *to_e7(2.0, 1.0)) == mavlink2.MAV_RESULT_DENIED
        gcs.mav.param_set_send(1, 1, b"FENCE_ACTION", 1.0, mavlink2.MAV_PARAM_TYPE_REAL32)
        gcs.wait("PARAM_VALUE", lambda m: m.param_id == "FENCE_ACTION" and m.param_value == 1)
        assert gcs.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        gcs.wait("HEARTBEAT", lambda m: m.custom_mode == RoverMode.RTL, timeout_s=60)
        gcs.wait("HEARTBEAT", lambda m: m.custom_mode == RoverMode.HOLD, timeout_s=60)
        back = position(gcs)
    seen = texts(gcs)
    why = f"{seen}\n{results['runtime'][2][-3000:]}"
    assert "Failsafe: outside the geofence, RTL" in seen, why
    assert "RTL to the return point" in seen and "RTL: arrived, HOLD" in seen, why
    assert in_box(back, as_flown(*ret), BOX_M + 0.05)
    truth = _truth(log)
    assert 1.5 < max(x for x, _ in truth) < 2.5  # it crossed the edge, and turned back
    assert results["runtime"][0] == 0 and results["sim"][0] == 0
