"""The mission executor: the (current, next) window, the reach box, and mission conversion."""

from __future__ import annotations

import pytest

from protocols.geo import DEFAULT_ORIGIN
from protocols.mission import MissionItem, MissionResult
from protocols.state import VehicleState
from runtime.executor import (
    Completed,
    ExecutorSettings,
    MissionExecutor,
    MissionState,
    Reached,
    RoverMissionValidator,
    Waypoint,
    mission_steps,
    mission_waypoints,
)


def at(x: float, y: float) -> VehicleState:
    z3, z4 = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0)
    return VehicleState(0.0, (x, y, 0.1), z3, z3, z3, 0.0, 0.0, 0.0, z4, z4)


WPS = (Waypoint(0, 1.0, 0.0), Waypoint(1, 2.0, 2.0), Waypoint(2, 0.0, 3.0))


def active(waypoints: tuple[Waypoint, ...] = WPS, now: float = 10.0) -> MissionExecutor:
    ex = MissionExecutor()
    ex.load(waypoints)
    ex.start(now)
    return ex


def test_window_slides_and_the_last_goal_doubles() -> None:
    ex = active()
    assert ex.goals() == ((1.0, 0.0), (2.0, 2.0))
    assert ex.update(at(0.0, 0.0)) == []
    assert ex.update(at(1.4, -0.4)) == [Reached(0)]
    assert ex.goals() == ((2.0, 2.0), (0.0, 3.0))
    assert ex.update(at(2.0, 2.0)) == [Reached(1)]
    assert ex.goals() == ((0.0, 3.0), (0.0, 3.0))
    assert ex.update(at(0.1, 3.1)) == [Reached(2), Completed(2)]
    assert ex.state is MissionState.COMPLETE
    assert ex.update(at(0.1, 3.1)) == []  # nothing more once complete


def test_single_waypoint_mission() -> None:
    ex = active((Waypoint(4, -1.0, -1.0),))
    assert ex.goals() == ((-1.0, -1.0), (-1.0, -1.0))
    assert ex.update(at(-1.2, -0.6)) == [Reached(4), Completed(4)]


def test_reach_box_is_a_box_not_a_circle_and_is_configurable() -> None:
    ex = active()
    assert ex.update(at(1.5, 0.5)) == [Reached(0)]  # corner of the 0.5 m box: 0.71 m away
    ex = active()
    assert ex.update(at(1.51, 0.0)) == []
    narrow = MissionExecutor(ExecutorSettings((0.2, 0.2)))
    narrow.load(WPS)
    narrow.start(0.0)
    assert narrow.update(at(1.3, 0.0)) == []
    with pytest.raises(ValueError, match="reach_box_m"):
        ExecutorSettings((0.0, 0.5))


def test_one_waypoint_per_state_as_in_training() -> None:
    ex = active((Waypoint(0, 0.0, 0.0), Waypoint(1, 0.1, 0.1)))
    assert ex.update(at(0.0, 0.0)) == [Reached(0)]  # the second one waits for the next state


def test_no_progress_unless_active_and_clock_from_first_start() -> None:
    ex = MissionExecutor()
    assert ex.state is MissionState.NO_MISSION
    ex.load(WPS)
    assert ex.state is MissionState.NOT_STARTED
    assert ex.update(at(1.0, 0.0)) == []
    ex.start(5.0)
    ex.pause()
    assert ex.state is MissionState.PAUSED
    assert ex.update(at(1.0, 0.0)) == []
    ex.start(9.0)  # resume keeps the episode clock
    assert ex.elapsed_s(12.0) == pytest.approx(7.0)


def test_set_current_and_restart() -> None:
    ex = active()
    assert ex.set_current(2)
    assert ex.goals() == ((0.0, 3.0), (0.0, 3.0))
    assert not ex.set_current(3)
    assert ex.restart(1)
    assert ex.state is MissionState.NOT_STARTED
    ex.start(20.0)
    assert ex.goals()[0] == (2.0, 2.0) and ex.elapsed_s(20.0) == 0.0


def test_new_mission_replaces_the_old_one() -> None:
    ex = active()
    ex.update(at(1.0, 0.0))
    ex.load((Waypoint(0, 5.0, 5.0),))
    assert ex.state is MissionState.NOT_STARTED
    assert ex.goals() == ((5.0, 5.0), (5.0, 5.0))


def _wp(seq: int, x: float, y: float, frame: int = 3, command: int = 16) -> MissionItem:
    lat, lon, _ = DEFAULT_ORIGIN.from_enu(x, y)
    return MissionItem(
        seq=seq, frame=frame, command=command, x=round(lat * 1e7), y=round(lon * 1e7)
    )


def test_mission_items_become_local_waypoints() -> None:
    items = (
        _wp(0, 3.0, 2.0),
        MissionItem(seq=1, frame=2, command=178, param2=0.2),  # DO_CHANGE_SPEED: ignored
        _wp(2, -2.0, 4.0, frame=0),  # GLOBAL (absolute altitude) is as good as relative
        MissionItem(seq=3, frame=2, command=20),  # RTL: back to the start
    )
    wps = mission_waypoints(items, DEFAULT_ORIGIN)
    assert [w.seq for w in wps] == [0, 2, 3]
    assert (wps[0].x_m, wps[0].y_m) == pytest.approx((3.0, 2.0), abs=0.01)
    assert (wps[1].x_m, wps[1].y_m) == pytest.approx((-2.0, 4.0), abs=0.01)
    assert (wps[2].x_m, wps[2].y_m) == (0.0, 0.0)


def test_validator_rejects_what_the_executor_cannot_fly() -> None:
    validate = RoverMissionValidator()
    assert validate((_wp(0, 1.0, 1.0),)) == MissionResult.ACCEPTED
    local = MissionItem(seq=0, frame=1, command=16, x=10000, y=0)  # LOCAL_NED
    assert validate((local,)) == MissionResult.UNSUPPORTED_FRAME
    assert validate((MissionItem(seq=0, frame=2, command=178),)) == MissionResult.INVALID
    assert validate((_wp(0, 1.0, 1.0, command=22),)) == MissionResult.UNSUPPORTED  # TAKEOFF


# --- mission commands ------------------------------------------------------------------------


def cmd_item(seq: int, command: int, p1: float = 0.0, p2: float = 0.0) -> MissionItem:
    return MissionItem(seq=seq, frame=2, command=command, param1=p1, param2=p2)


def steps_of(*items: MissionItem) -> MissionExecutor:
    assert RoverMissionValidator()(items) == MissionResult.ACCEPTED
    ex = MissionExecutor()
    ex.load(mission_steps(items, DEFAULT_ORIGIN))
    ex.start(0.0)
    return ex


def drive(ex: MissionExecutor, until_s: float, period_s: float = 0.1) -> list[tuple[float, int]]:
    """Teleport the rover onto each current goal at each period; (time, seq) of every reach."""
    reached, t = [], 0.0
    while t <= until_s and ex.state is MissionState.ACTIVE:
        t = round(t + period_s, 6)
        cur = ex.current
        assert cur is not None
        for event in ex.update(at(cur.x_m, cur.y_m), t):
            if isinstance(event, Reached):
                reached.append((t, event.seq))
    return reached


def test_waypoint_hold_and_loiter_time_stop_the_rover_then_go_on() -> None:
    ex = steps_of(
        MissionItem(**{**_wp(0, 1.0, 0.0).__dict__, "param1": 2.0}),  # hold 2 s
        MissionItem(**{**_wp(1, 2.0, 0.0, command=19).__dict__, "param1": 1.0}),  # LOITER_TIME
        _wp(2, 3.0, 0.0),
    )
    assert ex.update(at(1.0, 0.0), 1.0) == [Reached(0)]
    assert ex.holding and ex.goals()[0] == pytest.approx((1.0, 0.0), abs=0.01)
    assert ex.update(at(1.0, 0.0), 2.9) == [] and ex.holding
    assert ex.update(at(1.0, 0.0), 3.0) == [] and not ex.holding
    assert ex.goals()[0] == pytest.approx((2.0, 0.0), abs=0.01)
    assert ex.update(at(2.0, 0.0), 3.1) == [Reached(1)] and ex.holding
    ex.update(at(2.0, 0.0), 4.1)
    assert ex.update(at(3.0, 0.0), 4.2) == [Reached(2), Completed(2)]


@pytest.mark.parametrize("repeat", [0, 1, 3])
def test_do_jump_repeats_its_loop_the_right_number_of_times(repeat: int) -> None:
    """WP0, [WP1, WP2, JUMP->1 x repeat], WP4: the loop runs repeat + 1 times."""
    ex = steps_of(
        _wp(0, 1.0, 0.0), _wp(1, 2.0, 0.0), _wp(2, 2.0, 2.0),
        cmd_item(3, 177, 1.0, float(repeat)), _wp(4, 0.0, 2.0),
    )  # fmt: skip
    reached = [seq for _, seq in drive(ex, 100.0)]
    assert reached == [0, *([1, 2] * (repeat + 1)), 4]
    assert ex.state is MissionState.COMPLETE


def test_the_window_looks_through_a_jump_and_counts_its_repeats() -> None:
    ex = steps_of(_wp(0, 1.0, 0.0), _wp(1, 2.0, 0.0), cmd_item(2, 177, 0.0, 1.0), _wp(3, 5.0, 5.0))
    ex.update(at(1.0, 0.0), 0.1)
    assert ex.goals()[1] == pytest.approx((1.0, 0.0), abs=0.01)  # WP1, then back to WP0
    ex.update(at(2.0, 0.0), 0.2)
    ex.update(at(1.0, 0.0), 0.3)
    assert ex.goals()[1] == pytest.approx((5.0, 5.0), abs=0.01)  # the jump is spent


def test_a_jump_forward_skips_items() -> None:
    ex = steps_of(_wp(0, 1.0, 0.0), cmd_item(1, 177, 3.0, 1.0), _wp(2, 9.0, 9.0), _wp(3, 2.0, 0.0))
    assert [seq for _, seq in drive(ex, 10.0)] == [0, 3]


def test_change_speed_caps_and_condition_delay_holds_back_the_commands_after_it() -> None:
    ex = steps_of(
        cmd_item(0, 178, 1.0, 0.15),  # before the first waypoint: at the start
        _wp(1, 5.0, 0.0),
        cmd_item(2, 112, 3.0),  # CONDITION_DELAY 3 s: the speed change after it waits
        cmd_item(3, 178, 1.0, 0.05),
        _wp(4, 6.0, 0.0),
        cmd_item(5, 178, 1.0, -2.0),  # back to the default: no cap
    )
    assert ex.speed_cap_m_s == 0.15
    ex.update(at(0.0, 0.0), 2.9)
    assert ex.speed_cap_m_s == 0.15
    ex.update(at(0.0, 0.0), 3.0)
    assert ex.speed_cap_m_s == 0.05
    ex.update(at(5.0, 0.0), 3.1)  # WP1 reached: WP4's commands run at once
    assert ex.speed_cap_m_s is None
    assert ex.restart() and ex.speed_cap_m_s is None
    ex.start(10.0)
    assert ex.speed_cap_m_s == 0.15  # a restart runs the mission's commands afresh


def test_commands_left_when_their_item_completes_are_skipped() -> None:
    ex = steps_of(_wp(0, 1.0, 0.0), cmd_item(1, 112, 10.0), cmd_item(2, 178, 1.0, 0.05),
                  _wp(3, 2.0, 0.0))  # fmt: skip
    ex.update(at(1.0, 0.0), 1.0)  # WP0 reached before the delay ran out
    ex.update(at(0.0, 0.0), 20.0)
    assert ex.speed_cap_m_s is None


def test_return_to_launch_goes_to_the_nearest_rally_point_and_ends_the_mission() -> None:
    items = (_wp(0, 4.0, 4.0), MissionItem(seq=1, frame=2, command=20), _wp(2, 8.0, 8.0))
    rally = (Waypoint(0, -3.0, 0.0), Waypoint(1, 3.0, 5.0))
    ex = MissionExecutor()
    ex.load(mission_steps(items, DEFAULT_ORIGIN, rally))
    ex.start(0.0)
    assert ex.update(at(4.0, 4.0), 0.1) == [Reached(0)]
    assert ex.goals() == ((3.0, 5.0), (3.0, 5.0))  # the RTL is the last goal
    assert ex.update(at(3.0, 5.0), 0.2) == [Reached(1), Completed(1)]
    home = mission_steps(items, DEFAULT_ORIGIN)[1]
    assert isinstance(home, Waypoint) and (home.x_m, home.y_m) == (0.0, 0.0)


@pytest.mark.parametrize(
    ("items", "result"),
    [
        ((_wp(0, 1.0, 0.0), cmd_item(1, 177, 1.0)), MissionResult.INVALID_PARAM1),  # to itself
        ((_wp(0, 1.0, 0.0), cmd_item(1, 177, 5.0)), MissionResult.INVALID_PARAM1),  # past the end
        # a loop without a waypoint in it would spin without driving
        ((_wp(0, 1.0, 0.0), cmd_item(1, 112, 1.0), cmd_item(2, 177, 1.0, 2.0)),
         MissionResult.INVALID_PARAM1),
        ((_wp(0, 1.0, 0.0), cmd_item(1, 177, 0.0, -1.0)), MissionResult.INVALID_PARAM2),
        ((_wp(0, 1.0, 0.0), cmd_item(1, 177, 0.0, 1e6)), MissionResult.INVALID_PARAM2),
        ((_wp(0, 1.0, 0.0), cmd_item(1, 112, -1.0)), MissionResult.INVALID_PARAM1),
        ((MissionItem(**{**_wp(0, 1.0, 0.0).__dict__, "param1": -2.0}),),
         MissionResult.INVALID_PARAM1),
        ((MissionItem(seq=0, frame=1, command=19, x=10000),), MissionResult.UNSUPPORTED_FRAME),
    ],
)  # fmt: skip
def test_bad_mission_commands_are_refused(
    items: tuple[MissionItem, ...], result: MissionResult
) -> None:
    assert RoverMissionValidator()(items) == result
