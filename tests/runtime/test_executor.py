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
