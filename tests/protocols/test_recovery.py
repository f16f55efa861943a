"""The stall recovery: when it takes over, what it commands, and how it travels in a contract."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from protocols.contract import PolicyContract
from protocols.recovery import RecoverySettings, StallRecovery
from protocols.state import VehicleState

BACK, SPIN = (-1.0, -1.0), (-1.0, 1.0)
POLICY = (1.0, 0.1)


def at(t_s: float, x_m: float = 0.0, yaw_rad: float = 0.0, speed_m_s: float = 0.0) -> VehicleState:
    zero3 = (0.0, 0.0, 0.0)
    return VehicleState(
        t_s, (x_m, 0.0, 0.1), (speed_m_s, 0.0, 0.0), zero3, zero3,
        0.0, 0.0, yaw_rad, (0.0,) * 4, (0.0,) * 4,
    )  # fmt: skip


def drive(recovery: StallRecovery, poses: list[tuple[float, float]], action=POLICY) -> list:
    """Feed (x, yaw) poses at 10 Hz; the commanded actions."""
    return [recovery.act(at(0.1 * i, x, yaw), action) for i, (x, yaw) in enumerate(poses)]


def test_a_rover_that_does_not_get_anywhere_backs_up_then_pivots_then_drives_again() -> None:
    recovery = StallRecovery()
    # Rocking +-3 cm at 3 cm/s: StallClock sees motion, net displacement is nil.
    rocking = [(0.03 * (i % 2), 0.0) for i in range(40)]
    out = drive(recovery, rocking)
    # The window is full from 1.0 s (step 10); its fifth still step triggers the maneuver.
    assert out[:14] == [POLICY] * 14
    assert out[14:24] == [BACK] * 10
    assert out[24:29] == [SPIN] * 5
    # Still going nowhere: the policy gets four more steps, and the fifth brings the maneuver.
    assert out[29:33] == [POLICY] * 4 and out[33] == BACK
    assert recovery.started == 2 and recovery.active


def test_driving_turning_or_standing_still_unpowered_never_triggers_it() -> None:
    for poses, action in (
        ([(0.02 * i, 0.0) for i in range(60)], POLICY),  # 20 cm/s
        ([(0.0, 0.02 * i) for i in range(60)], POLICY),  # pivoting at 0.2 rad/s
        ([(0.0, 0.0)] * 60, (0.1, -0.1)),  # commanded below 20 %: holding still on purpose
    ):
        recovery = StallRecovery()
        assert drive(recovery, poses, action) == [action] * 60
        assert recovery.started == 0


def test_the_yaw_window_wraps_at_pi() -> None:
    recovery = StallRecovery()
    poses = [(0.0, math.pi - 0.01 if i % 2 else -math.pi + 0.01) for i in range(20)]
    assert BACK in drive(recovery, poses)


def test_the_maneuver_follows_the_state_clock_and_reset_forgets_a_stall() -> None:
    recovery = StallRecovery(RecoverySettings(trigger_s=0.2, maneuvers=(((0.5, 0.5, 0.3),),)))
    # 20 Hz: the window and trigger are in seconds, not steps.
    out = [recovery.act(at(0.05 * i), POLICY) for i in range(40)]
    start = out.index((0.5, 0.5))
    assert start == 23  # the window is full at step 20, the fourth still step triggers
    assert out[start : start + 6] == [(0.5, 0.5)] * 6 and out[start + 6] == POLICY
    recovery = StallRecovery()
    drive(recovery, [(0.0, 0.0)] * 13)
    recovery.reset()
    assert drive(recovery, [(0.0, 0.0)] * 14) == [POLICY] * 14


def test_the_stuck_trigger_catches_a_slow_pivot_the_stuck_criterion_would_fail() -> None:
    # 0.05 rad/s: turning enough for the stall trigger, too little for StallClock
    poses = [(0.0, 0.005 * i) for i in range(40)]
    assert BACK not in drive(StallRecovery(), poses)
    recovery = StallRecovery(RecoverySettings(stuck_trigger_s=1.0))
    out = drive(recovery, poses)
    assert out[:10] == [POLICY] * 10 and out[10] == BACK  # driven since step 0's command


def test_the_stuck_window_lets_the_speed_trigger_act_only_on_a_rover_that_stays_put() -> None:
    # StallClock reads the state's speed (0 here) alone: a pivot at 0.1 rad/s is a stall to it
    pivot = [(0.0, 0.01 * i) for i in range(30)]
    clock_alone = StallRecovery(RecoverySettings(stuck_trigger_s=1.0))
    assert drive(clock_alone, pivot)[10] == BACK
    both = RecoverySettings(stuck_trigger_s=1.0, stuck_window_s=0.5)
    assert BACK not in drive(StallRecovery(both), pivot)  # 0.05 rad in 0.5 s: it turns
    # pinned after 0.5 s of that pivot: 0.5 s later the short window reads still, while the
    # 1 s window of the displacement trigger still holds the pivot's start
    pinned = pivot[:5] + [pivot[4]] * 25
    out = drive(StallRecovery(both), pinned)
    assert out[:10] == [POLICY] * 10 and out[10] == BACK
    for bad, message in (
        ({"stuck_window_s": 0.5}, "needs stuck_trigger_s"),
        ({"stuck_trigger_s": 1.0, "stuck_window_s": 2.0}, "must be <= window_s"),
    ):
        with pytest.raises(ValueError, match=message):
            RecoverySettings(**bad)  # type: ignore[arg-type]


def test_the_pivot_trigger_catches_a_pivot_that_does_not_turn_whatever_the_speed_reads() -> None:
    # The encoders' mean of a pivot (-1, 0.5) reads 5 cm/s backing up, and so does an estimate
    # of a rover that stands: a stall to neither other trigger.
    def pivot(
        recovery: StallRecovery, i: int, yaw_rate_rad_s: float, action: tuple[float, float]
    ) -> tuple[float, float]:
        state = at(0.1 * i, -0.005 * i, speed_m_s=-0.05)
        state = replace(state, angular_velocity_body_rad_s=(0.0, 0.0, yaw_rate_rad_s))
        return recovery.act(state, action)

    for settings in (RecoverySettings(), RecoverySettings(pivot_trigger_s=1.0)):
        recovery = StallRecovery(settings)
        out = [pivot(recovery, i, 0.0, (-1.0, 0.5)) for i in range(30)]
        assert (BACK in out) == bool(settings.pivot_trigger_s)
    # driven as a pivot since step 0's command: at step 10 it has lasted 1 s
    assert out[:10] == [(-1.0, 0.5)] * 10 and out[10] == BACK
    assert (recovery.started, recovery.pivots) == (1, 1)
    # turning at StallClock's rate or faster, or not a pivot, or not driven: the policy's own
    for yaw_rate, action in ((-0.08, (-1.0, 0.5)), (0.0, (1.0, 0.5)), (0.0, (-0.15, 0.1))):
        recovery = StallRecovery(RecoverySettings(pivot_trigger_s=1.0))
        assert [pivot(recovery, i, yaw_rate, action) for i in range(30)] == [action] * 30


def test_turn_toward_goal_pivots_toward_the_goal_side_where_asked() -> None:
    # Pinned facing +x: the maneuver starts at step 14 (as above); its pivot at step 24.
    for turn_toward_goal, goal, spin in (
        (False, (5.0, -5.0), SPIN),
        (True, (5.0, -5.0), (1.0, -1.0)),  # to the right: clockwise
        (True, (-5.0, 1.0), SPIN),  # behind, to the left: as given
        (True, None, SPIN),
    ):
        recovery = StallRecovery(RecoverySettings(turn_toward_goal=turn_toward_goal))
        out = [recovery.act(at(0.1 * i), POLICY, goal) for i in range(30)]
        assert out[14:29] == [BACK] * 10 + [spin] * 5, (turn_toward_goal, goal)
    with pytest.raises(ValueError, match="true or false"):
        RecoverySettings.from_dict({"turn_toward_goal": "yes"})


def test_a_maneuver_that_stalls_itself_starts_again_mirrored_where_asked() -> None:
    still = [(0.0, 0.0)] * 30
    assert drive(StallRecovery(), still)[14:24] == [BACK] * 10
    recovery = StallRecovery(RecoverySettings(mirror_stalled_s=0.5))
    out = drive(recovery, still)
    # the maneuver starts at step 14; 0.5 s of it without motion, and it drives forward
    assert out[14:19] == [BACK] * 5 and out[19:24] == [(1.0, 1.0)] * 5 and out[24] == BACK
    assert (recovery.started, recovery.mirrors) == (1, 3)  # at steps 19, 24 and 29
    recovery = StallRecovery(RecoverySettings(mirror_stalled_s=0.5))
    moving = [recovery.act(at(0.1 * i, speed_m_s=0.1 * (i >= 14)), POLICY) for i in range(30)]
    assert moving[14:29] == [BACK] * 10 + [SPIN] * 5  # it moves: as given


def rocking(i: int) -> VehicleState:
    """10 Hz, rocking 0.2 m back and forth along x: moving, so never a stall, and never nearer
    a goal up the y axis."""
    return at(0.1 * i, 0.2 * math.sin(i / 5))


def test_the_progress_watch_drives_toward_the_goal_when_the_rover_gets_nowhere() -> None:
    settings = RecoverySettings(progress_window_s=5.0, min_progress_m=0.3, progress_drive_s=1.0)
    recovery = StallRecovery(settings)
    out = [recovery.act(rocking(i), POLICY, (0.0, 5.0)) for i in range(80)]
    # 5 s without 0.3 m of progress; the goal is 90 deg to the left: a pivot left for 1 s
    assert out[:50] == [POLICY] * 50
    assert out[50:60] == [SPIN] * 10
    assert out[60:] == [POLICY] * 20  # and a new window of 5 s
    assert (recovery.drives, recovery.started) == (1, 0)


def test_progress_or_a_new_goal_keeps_the_watch_quiet_and_it_is_off_by_default() -> None:
    recovery = StallRecovery(RecoverySettings(progress_window_s=5.0))
    toward = [recovery.act(at(0.1 * i, 0.01 * i), POLICY, (10.0, 0.0)) for i in range(100)]
    assert toward == [POLICY] * 100  # 10 cm/s toward the goal: 0.5 m per window
    recovery.reset()
    goals = [(0.0, 5.0)] * 40 + [(0.0, -5.0)] * 45
    legs = [recovery.act(rocking(i), POLICY, goal) for i, goal in enumerate(goals)]
    assert legs == [POLICY] * 85  # the second leg's window starts at 4 s
    recovery = StallRecovery()
    assert all(recovery.act(rocking(i), POLICY, (0.0, 5.0)) == POLICY for i in range(300))
    assert recovery.drives == 0
    assert RecoverySettings.from_json('{"trigger_s": 0.5}').progress_window_s == 0.0


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("progress_window_s", -1.0),
        ("stuck_trigger_s", -0.5),
        ("stuck_window_s", -0.5),
        ("mirror_stalled_s", math.inf),
        ("pivot_trigger_s", -1.0),
        ("min_progress_m", 0.0),
        ("progress_drive_s", math.inf),
        ("window_s", 0.0),
        ("min_travel_m", -1.0),
        ("trigger_s", math.nan),
        ("command_fraction", 1.5),
        ("maneuvers", ()),
        ("maneuvers", (((2.0, 0.0, 1.0),),)),
        ("maneuvers", (((0.0, 0.0, 0.0),),)),
    ],
)
def test_settings_refuse_bad_values(field: str, value: object) -> None:
    with pytest.raises(ValueError, match="recovery"):
        RecoverySettings(**{field: value})  # type: ignore[arg-type]


def test_it_travels_in_the_contract_metadata_and_bad_metadata_is_refused() -> None:
    custom = RecoverySettings(
        trigger_s=0.7,
        maneuvers=(((-0.5, -1.0, 2.0),),),
        progress_window_s=15.0,
        stuck_trigger_s=1.0,
        stuck_window_s=0.5,
        mirror_stalled_s=0.5,
        pivot_trigger_s=1.0,
        turn_toward_goal=True,
    )
    contract = PolicyContract(layout_name="ego-21", recovery=custom)
    meta = contract.to_metadata()
    assert PolicyContract.from_metadata(meta) == contract
    assert "ppmc.recovery" not in PolicyContract().to_metadata()
    assert PolicyContract.from_metadata(PolicyContract().to_metadata()).recovery is None
    for bad, message in (
        ("{", "not JSON"),
        ('{"trigger": 1}', "unknown recovery setting"),
        ('{"trigger_s": "soon"}', "must be numbers"),
        ('{"maneuvers": [[[0, 0]]]}', "steps must be"),
        ("[]", "must be a mapping"),
    ):
        with pytest.raises(ValueError, match=message):
            PolicyContract.from_metadata(meta | {"ppmc.recovery": bad})
