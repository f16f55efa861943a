"""GUIDED targets, RTL and rally points in the vehicle logic: every way a target arrives, every
way one is refused (with its result code, and nothing changed), and the policy's goal window.

Messages are packed and parsed by pymavlink as on a socket (``tests.runtime.test_vehicle``).
"""

from __future__ import annotations

import math
from typing import Any

import pytest

from protocols.geo import DEFAULT_ORIGIN
from protocols.mavlink import RoverMode, mavlink2
from protocols.mission import MissionResult
from runtime.executor import MissionState, RoverRallyValidator, Waypoint, nearest
from runtime.vehicle import RoverVehicle
from tests.runtime.test_vehicle import ack, cmd, of, state, upload, wire

GUIDED, RTL, HOLD, AUTO = RoverMode.GUIDED, RoverMode.RTL, RoverMode.HOLD, RoverMode.AUTO
CHANGE_MODE = mavlink2.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE


def e7(x: float, y: float) -> tuple[int, int]:
    lat, lon, _ = DEFAULT_ORIGIN.from_enu(x, y)
    return round(lat * 1e7), round(lon * 1e7)


def reposition(
    x: float,
    y: float,
    *,
    flags: float = CHANGE_MODE,
    frame: int = mavlink2.MAV_FRAME_GLOBAL_INT,
    lat_lon: tuple[int, int] | None = None,
) -> Any:
    lat, lon = lat_lon or e7(x, y)
    return wire(
        mavlink2.MAVLink_command_int_message(
            1, 1, frame, mavlink2.MAV_CMD_DO_REPOSITION, 0, 0, -1, flags, 0, 0, lat, lon, 0
        )
    )


def guided_item(
    x: float, y: float, *, frame: int = 3, command: int = 16, legacy: bool = False
) -> Any:
    lat, lon = e7(x, y)
    if legacy:
        return wire(
            mavlink2.MAVLink_mission_item_message(
                1, 1, 0, frame, command, 2, 0, 0, 0, 0, 0, lat / 1e7, lon / 1e7, 0, 0
            )
        )
    return wire(
        mavlink2.MAVLink_mission_item_int_message(
            1, 1, 0, frame, command, 2, 0, 0, 0, 0, 0, lat, lon, 0, 0
        )
    )


def target_global(
    x: float, y: float, *, frame: int = mavlink2.MAV_FRAME_GLOBAL_INT, mask: int = 0b110111111000
) -> Any:
    lat, lon = e7(x, y)
    return wire(
        mavlink2.MAVLink_set_position_target_global_int_message(
            0, 1, 1, frame, mask, lat, lon, 0, 0, 0, 0, 0, 0, 0, 0, 0
        )
    )


def target_local(
    north: float, east: float, *, frame: int = mavlink2.MAV_FRAME_LOCAL_NED, mask: int = 0
) -> Any:
    return wire(
        mavlink2.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, frame, mask, north, east, 0, 0, 0, 0, 0, 0, 0, 0, 0
        )
    )


def armed(mode: RoverMode | None = None) -> RoverVehicle:
    v = RoverVehicle()
    v.update(state(), 0.0)
    assert ack(v.handle(cmd(400, 1), 0.0)).result == 0
    if mode is not None:
        assert ack(v.handle(cmd(176, 1, int(mode)), 0.0)).result == 0
    return v


def goal(v: RoverVehicle) -> tuple[float, float]:
    g = v.guidance(0.0)
    assert g is not None
    return g.goal_xy_m


def snapshot(v: RoverVehicle) -> tuple[Any, ...]:
    """Everything a refused target must leave as it was."""
    t = v.target
    return (v.mode, v.armed, t.state, t.waypoints, v.executor.state, v.mission_server.mission)


def test_do_reposition_enters_guided_and_drives_the_policy_to_the_target() -> None:
    v = armed()
    out = v.handle(reposition(3.0, 1.0), 0.0)
    assert ack(out).result == mavlink2.MAV_RESULT_ACCEPTED and v.mode is GUIDED
    assert of(out, "HEARTBEAT")[0].custom_mode == GUIDED
    g = v.guidance(0.0)
    assert g is not None
    assert g.goal_xy_m == pytest.approx((3.0, 1.0), abs=0.01)
    assert g.next_goal_xy_m == g.goal_xy_m  # one waypoint: it doubles, as on a last leg


def test_a_new_target_replaces_the_old_at_once_and_arrival_holds_in_guided() -> None:
    v = armed(GUIDED)
    assert v.guidance(0.0) is None  # GUIDED without a target: stopped
    assert ack(v.handle(reposition(3.0, 0.0, flags=0), 0.0)).result == 0
    v.update(state(1.0, 0.0, t=1.0), 1.0)
    assert ack(v.handle(reposition(-2.0, 4.0, flags=0), 1.0)).result == 0
    assert goal(v) == pytest.approx((-2.0, 4.0), abs=0.01)
    out = v.update(state(-1.6, 3.7, t=2.0), 2.0)  # inside the 0.5 m reach box
    assert "Guided: arrived, holding" in [m.text for m in of(out, "STATUSTEXT")]
    assert v.mode is GUIDED and v.guidance(2.0) is None
    assert v.target.state is MissionState.COMPLETE


def test_the_same_target_streamed_does_not_restart_the_route() -> None:
    v = armed(GUIDED)
    assert v.handle(target_global(3.0, 0.0), 0.0) == []
    first = v.guidance(5.0)
    v.handle(target_global(3.0, 0.0), 5.0)
    assert v.guidance(5.0) == first and first is not None and first.elapsed_s == 5.0


def test_reposition_outside_guided_without_change_mode_is_denied() -> None:
    v = armed()
    before = snapshot(v)
    for flags in (0.0, math.nan):  # NaN: MAVLink's "default", which is no flag
        out = v.handle(reposition(3.0, 0.0, flags=flags), 0.0)
        assert ack(out).result == mavlink2.MAV_RESULT_DENIED and snapshot(v) == before
        assert "not in GUIDED" in of(out, "STATUSTEXT")[0].text


def test_reposition_as_command_long_is_command_int_only() -> None:
    v = armed(GUIDED)
    before = snapshot(v)
    out = v.handle(cmd(mavlink2.MAV_CMD_DO_REPOSITION, -1, CHANGE_MODE, 0, 0, 35.1, -111.5), 0.0)
    assert ack(out).result == mavlink2.MAV_RESULT_COMMAND_INT_ONLY and snapshot(v) == before


@pytest.mark.parametrize(
    "message",
    [
        pytest.param(lambda: reposition(0, 0, lat_lon=(91 * 10**7, 0)), id="lat-out-of-range"),
        pytest.param(lambda: reposition(0, 0, lat_lon=(0, -181 * 10**7)), id="lon-out-of-range"),
        pytest.param(lambda: reposition(0, 0, lat_lon=(2**31 - 1, 0)), id="lat-int32-max"),
        pytest.param(lambda: reposition(3, 0, frame=mavlink2.MAV_FRAME_LOCAL_NED), id="frame"),
        pytest.param(lambda: reposition(3, 0, frame=77), id="unknown-frame"),
        pytest.param(lambda: reposition(30.0, 0.0), id="off-the-map"),
        pytest.param(lambda: reposition(18.0, 18.0), id="beyond-the-fence-radius"),
    ],
)
def test_bad_repositions_are_denied_and_change_nothing(message: Any) -> None:
    for mode in (None, GUIDED):
        v = armed(mode)
        v.handle(reposition(1.0, 1.0), 0.0)  # a target to keep
        v.handle(cmd(176, 1, int(mode or HOLD)), 0.0)
        before = snapshot(v)
        out = v.handle(message(), 0.0)
        assert ack(out).result == mavlink2.MAV_RESULT_DENIED and snapshot(v) == before


def test_reposition_is_temporarily_rejected_while_the_estimate_is_unusable() -> None:
    from protocols.estimator import EstimatorHealth

    v = armed()
    health = EstimatorHealth(
        counts={}, position_std_m=0.1, heading_std_rad=0.01, speed_std_m_s=0.01,
        gyro_bias_rad_s=0.0, since_fix_s=math.inf, since_imu_s=0.0, usable=False,
        reasons=("no_fix",),
    )  # fmt: skip
    v.update(state(), 0.0, health=health)
    before = snapshot(v)
    out = v.handle(reposition(3.0, 0.0), 0.0)
    assert ack(out).result == mavlink2.MAV_RESULT_TEMPORARILY_REJECTED and snapshot(v) == before


@pytest.mark.parametrize("legacy", [False, True], ids=["MISSION_ITEM_INT", "MISSION_ITEM"])
def test_mavproxy_guided_item_sets_the_target_in_guided(legacy: bool) -> None:
    v = armed()
    assert upload(v, [(1.0, 0.0)]) == 0
    refused = v.handle(guided_item(3.0, 2.0, legacy=legacy), 0.0)  # not in GUIDED: ERROR
    (a,) = of(refused, "MISSION_ACK")
    assert (a.type, a.target_system, a.mission_type) == (MissionResult.ERROR, 255, 0)
    assert v.target.state is MissionState.NO_MISSION and len(v.mission_server.mission) == 1
    v.handle(cmd(176, 1, int(GUIDED)), 0.0)
    (a,) = of(v.handle(guided_item(3.0, 2.0, legacy=legacy), 0.0), "MISSION_ACK")
    # MISSION_ITEM's float32 latitude resolves about 0.4 m here: why MISSION_ITEM_INT exists
    assert a.type == MissionResult.ACCEPTED
    assert goal(v) == pytest.approx((3.0, 2.0), abs=0.5 if legacy else 0.01)
    assert len(v.mission_server.mission) == 1  # the stored mission is not touched


@pytest.mark.parametrize(
    ("message", "result"),
    [
        (lambda: guided_item(3.0, 0.0, frame=1), MissionResult.UNSUPPORTED_FRAME),
        (lambda: guided_item(3.0, 0.0, command=22), MissionResult.UNSUPPORTED),
        (lambda: guided_item(30.0, 0.0), MissionResult.INVALID_PARAM6_Y),
        (lambda: guided_item(0.0, -30.0), MissionResult.INVALID_PARAM5_X),
        (lambda: guided_item(18.0, 18.0), MissionResult.DENIED),
        (
            lambda: wire(
                mavlink2.MAVLink_mission_item_message(
                    1, 1, 0, 3, 16, 2, 0, 0, 0, 0, 0, math.nan, 0.0, 0, 0
                )
            ),
            MissionResult.INVALID_PARAM5_X,
        ),
        (
            lambda: wire(
                mavlink2.MAVLink_mission_item_message(
                    1, 1, 0, 3, 16, 2, 0, 0, 0, 0, 0, 35.0, 200.0, 0, 0
                )
            ),
            MissionResult.INVALID_PARAM6_Y,
        ),
    ],
)
def test_bad_guided_items_get_their_mission_result_and_change_nothing(
    message: Any, result: MissionResult
) -> None:
    v = armed(GUIDED)
    v.handle(reposition(1.0, 1.0), 0.0)
    before = snapshot(v)
    (a,) = of(v.handle(message(), 0.0), "MISSION_ACK")
    assert a.type == result and snapshot(v) == before


def test_position_targets_global_and_local_frames() -> None:
    v = armed(GUIDED)
    v.handle(target_global(2.0, -1.0), 0.0)
    assert goal(v) == pytest.approx((2.0, -1.0), abs=0.01)
    v.handle(target_local(4.0, 1.0), 0.0)  # LOCAL_NED from home: 4 m north, 1 m east
    assert goal(v) == pytest.approx((1.0, 4.0))
    v.update(state(1.0, 1.0, t=0.1), 0.1)
    v.handle(target_local(1.0, 2.0, frame=mavlink2.MAV_FRAME_LOCAL_OFFSET_NED), 0.1)
    assert goal(v) == pytest.approx((3.0, 2.0))
    # body frames: x forward, y right; the rover faces east (yaw 0)
    v.handle(target_local(2.0, 1.0, frame=mavlink2.MAV_FRAME_BODY_OFFSET_NED), 0.1)
    assert goal(v) == pytest.approx((3.0, 0.0))


@pytest.mark.parametrize(
    "message",
    [
        pytest.param(lambda: target_global(2.0, 0.0, frame=1), id="global-in-local-frame"),
        pytest.param(lambda: target_global(2.0, 0.0, mask=0b11), id="position-ignored"),
        pytest.param(lambda: target_global(30.0, 0.0), id="global-off-the-map"),
        pytest.param(
            lambda: wire(
                mavlink2.MAVLink_set_position_target_global_int_message(
                    0, 1, 1, 6, 0, 91 * 10**7, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0
                )
            ),
            id="lat-out-of-range",
        ),
        pytest.param(lambda: target_local(math.nan, 0.0), id="local-nan"),
        pytest.param(lambda: target_local(0.0, math.inf), id="local-inf"),
        pytest.param(lambda: target_local(1.0, 1.0, frame=3), id="local-in-global-frame"),
        pytest.param(lambda: target_local(1.0, 1.0, frame=77), id="unknown-frame"),
        pytest.param(lambda: target_local(1.0, 1.0, mask=1), id="local-position-ignored"),
        pytest.param(lambda: target_local(0.0, 21.0), id="local-off-the-map"),
    ],
)
def test_bad_position_targets_are_refused_with_a_statustext(message: Any) -> None:
    v = armed(GUIDED)
    v.handle(reposition(1.0, 1.0), 0.0)
    before = snapshot(v)
    out = v.handle(message(), 0.0)
    assert [m.get_type() for m in out] == ["STATUSTEXT"] and "refused" in out[0].text
    assert snapshot(v) == before


def test_position_targets_outside_guided_are_refused() -> None:
    v = armed()
    before = snapshot(v)
    assert "not in GUIDED" in v.handle(target_local(1.0, 1.0), 0.0)[0].text
    assert snapshot(v) == before


def rally_upload(v: RoverVehicle, points: list[tuple[float, float]], command: int = 5100) -> Any:
    rally = mavlink2.MAV_MISSION_TYPE_RALLY
    out = v.handle(wire(mavlink2.MAVLink_mission_count_message(1, 1, len(points), rally)), 0.0)
    for seq, (x, y) in enumerate(points):
        (request,) = of(out, "MISSION_REQUEST_INT")
        assert (request.seq, request.mission_type) == (seq, rally)
        lat, lon = e7(x, y)
        item = mavlink2.MAVLink_mission_item_int_message(
            1, 1, seq, 3, command, 0, 0, 0, 0, 0, 0, lat, lon, 0, rally
        )
        out = v.handle(wire(item), 0.0)
    (a,) = of(out, "MISSION_ACK")
    assert a.mission_type == rally
    return a.type


def test_rtl_goes_to_home_without_rally_points_then_holds() -> None:
    v = armed()
    v.update(state(3.0, 3.0, t=0.1), 0.1)
    out = v.handle(cmd(176, 1, int(RTL)), 0.1)
    assert "RTL to home" in [m.text for m in of(out, "STATUSTEXT")]
    assert goal(v) == (0.0, 0.0)
    out = v.update(state(0.2, -0.3, t=5.0), 5.0)
    assert v.mode is HOLD and "RTL: arrived, HOLD" in [m.text for m in of(out, "STATUSTEXT")]
    assert of(out, "HEARTBEAT")[0].custom_mode == HOLD and v.guidance(5.0) is None


def test_rtl_goes_to_the_nearest_rally_point() -> None:
    v = armed()
    assert rally_upload(v, [(-5.0, 0.0), (4.0, 4.0), (6.0, -6.0)]) == MissionResult.ACCEPTED
    flat = [c for p in v.rally for c in (p.x_m, p.y_m)]
    assert flat == pytest.approx([-5.0, 0.0, 4.0, 4.0, 6.0, -6.0], abs=0.01)
    v.update(state(3.0, 2.0, t=0.1), 0.1)
    out = v.handle(cmd(176, 1, int(RTL)), 0.1)
    assert "RTL to rally point #1" in [m.text for m in of(out, "STATUSTEXT")]
    assert goal(v) == pytest.approx((4.0, 4.0), abs=0.01)
    assert v.mission_server.mission == ()  # the rally list is not the mission


def test_rally_points_download_and_clear_on_their_own() -> None:
    v = armed()
    assert upload(v, [(1.0, 0.0)]) == 0
    assert rally_upload(v, [(2.0, 2.0)]) == 0
    rally = mavlink2.MAV_MISSION_TYPE_RALLY
    count = of(v.handle(wire(mavlink2.MAVLink_mission_request_list_message(1, 1, rally)), 0.0),
               "MISSION_COUNT")[0]  # fmt: skip
    assert (count.count, count.mission_type) == (1, rally)
    item = of(v.handle(wire(mavlink2.MAVLink_mission_request_int_message(1, 1, 0, rally)), 0.0),
              "MISSION_ITEM_INT")[0]  # fmt: skip
    assert (item.command, item.mission_type) == (mavlink2.MAV_CMD_NAV_RALLY_POINT, rally)
    clear = of(v.handle(wire(mavlink2.MAVLink_mission_clear_all_message(1, 1, rally)), 0.0),
               "MISSION_ACK")[0]  # fmt: skip
    assert clear.type == 0 and v.rally == () and len(v.mission_server.mission) == 1


@pytest.mark.parametrize(
    ("points", "command", "result"),
    [
        ([(30.0, 0.0)], 5100, MissionResult.INVALID_PARAM6_Y),
        ([(0.0, 30.0)], 5100, MissionResult.INVALID_PARAM5_X),
        ([(18.0, 18.0)], 5100, MissionResult.DENIED),
        ([(1.0, 1.0)], 16, MissionResult.UNSUPPORTED),  # a waypoint is not a rally point
    ],
)
def test_bad_rally_lists_are_refused_and_the_old_one_kept(
    points: list[tuple[float, float]], command: int, result: MissionResult
) -> None:
    v = armed()
    assert rally_upload(v, [(2.0, 2.0)]) == 0
    before = (v.rally, v.mission_server.items(mavlink2.MAV_MISSION_TYPE_RALLY))
    assert rally_upload(v, points, command) == result
    assert (v.rally, v.mission_server.items(mavlink2.MAV_MISSION_TYPE_RALLY)) == before


def test_rally_validator_frames_and_fields() -> None:
    validate = RoverRallyValidator(DEFAULT_ORIGIN, 20.0, 25.0)
    from protocols.mission import MissionItem

    lat, lon = e7(1.0, 1.0)
    good = MissionItem(seq=0, frame=3, command=5100, x=lat, y=lon)
    assert validate((good,)) == MissionResult.ACCEPTED and validate(()) == MissionResult.ACCEPTED
    local = MissionItem(seq=0, frame=1, command=5100, x=10000, y=0)
    assert validate((local,)) == MissionResult.UNSUPPORTED_FRAME
    mission_frame = MissionItem(seq=0, frame=2, command=5100)
    assert validate((mission_frame,)) == MissionResult.UNSUPPORTED_FRAME
    nan_z = MissionItem(seq=0, frame=3, command=5100, x=lat, y=lon, z=math.nan)
    assert validate((nan_z,)) == MissionResult.INVALID_PARAM7


def test_nearest_point() -> None:
    points = (Waypoint(0, 5.0, 0.0), Waypoint(1, -1.0, 0.0), Waypoint(2, 1.0, 0.0))
    assert nearest(points, 0.0, 0.0) == points[1]  # the first of equals
    assert nearest((), 0.0, 0.0) is None


def test_gcs_failsafe_action_rtl() -> None:
    v = armed()
    assert rally_upload(v, [(2.0, 2.0)]) == 0
    v.handle(wire(mavlink2.MAVLink_param_set_message(1, 1, b"FS_GCS_ENABLE", 1, 9)), 0.0)
    v.handle(wire(mavlink2.MAVLink_param_set_message(1, 1, b"FS_ACTION", 1, 9)), 0.0)
    assert v.params["FS_ACTION"] == 1
    v.handle(reposition(4.0, 0.0), 0.0)
    v.handle(wire(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)), 0.0, wall_s=0.0)
    out = v.poll(0.1, wall_s=6.0)
    assert "Failsafe: GCS heartbeat lost, RTL" in [m.text for m in of(out, "STATUSTEXT")]
    assert v.mode is RTL and goal(v) == pytest.approx((2.0, 2.0), abs=0.01)


def test_fs_action_takes_only_its_two_values() -> None:
    v = RoverVehicle()
    for bad in (0.0, 1.5, 3.0, math.nan):
        out = v.handle(wire(mavlink2.MAVLink_param_set_message(1, 1, b"FS_ACTION", bad, 9)), 0.0)
        assert "whole number in [1, 2]" in of(out, "STATUSTEXT")[0].text
        assert v.params["FS_ACTION"] == 2
    assert v.load_params({"FS_ACTION": 1.5}) and v.params["FS_ACTION"] == 2


def test_fence_failsafe_holds_guided_and_rtl() -> None:
    v = armed()
    v.handle(reposition(4.0, 0.0), 0.0)
    out = v.update(state(21.0, 0.0, t=1.0), 1.0)
    assert v.mode is HOLD and "Failsafe: outside the geofence, HOLD" in [
        m.text for m in of(out, "STATUSTEXT")
    ]
    v.handle(cmd(176, 1, int(RTL)), 1.0)
    v.update(state(21.0, 0.0, t=1.1), 1.1)
    assert v.mode is HOLD  # still outside: driving modes stay refused


def test_autopilot_version_announces_rally_and_fence() -> None:
    v = RoverVehicle()
    out = v.handle(cmd(mavlink2.MAV_CMD_REQUEST_MESSAGE, 148), 0.0)
    (version,) = of(out, "AUTOPILOT_VERSION")
    assert version.capabilities & mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
    assert version.capabilities & mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE


def test_a_mission_in_auto_is_not_disturbed_by_guided_messages() -> None:
    v = armed()
    assert upload(v, [(2.0, 0.0)]) == 0
    v.handle(cmd(176, 1, int(AUTO)), 0.0)
    before = snapshot(v)
    v.handle(target_local(1.0, 1.0), 0.0)
    v.handle(reposition(3.0, 0.0, flags=0), 0.0)
    assert snapshot(v) == before and goal(v) == pytest.approx((2.0, 0.0), abs=0.01)
