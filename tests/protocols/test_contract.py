"""The policy contract: layouts, scaling into (-1, 1), the action mapping and model metadata."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from protocols.contract import (
    EGO_20,
    EGO_21,
    EGO_36,
    LAYOUTS,
    PAPER_29,
    ActionMapping,
    PolicyContract,
    get_layout,
    observe,
)
from protocols.sensors import ground_scan_points
from protocols.state import StallClock, VehicleState, heading_error

finite = st.floats(-1e4, 1e4, allow_nan=False)
vec3 = st.tuples(finite, finite, finite)
vec4 = st.tuples(finite, finite, finite, finite)
states = st.builds(
    VehicleState,
    time_s=finite,
    position_m=vec3,
    velocity_world_m_s=vec3,
    velocity_body_m_s=vec3,
    angular_velocity_body_rad_s=vec3,
    roll_rad=finite,
    pitch_rad=finite,
    yaw_rad=finite,
    wheel_speeds_rad_s=vec4,
    wheel_torques_nm=vec4,
)
goal = st.tuples(finite, finite)


def rover(x: float = 0.0, y: float = 0.0, yaw: float = 0.0) -> VehicleState:
    zero3 = (0.0, 0.0, 0.0)
    return VehicleState(
        0.0, (x, y, 0.1), zero3, zero3, zero3, 0.0, 0.0, yaw, (0.0,) * 4, (0.0,) * 4
    )


@given(states, goal, goal, st.floats(0, 1e4))
def test_every_layout_lies_strictly_inside_unit_interval(s, g, n, t) -> None:
    for layout in LAYOUTS.values():
        obs = observe(layout, s, g, n, t, t, [-t] * layout.ground_size)
        assert obs.dtype == np.float32 and obs.shape == (layout.size,)
        assert np.all(np.abs(obs) < 1.0)


def test_paper29_has_the_papers_29_values_in_order() -> None:
    assert PAPER_29.size == 29
    names = [f.name for f in PAPER_29.fields]
    assert names[:4] == ["wheel_speed_fl", "wheel_speed_rl", "wheel_speed_fr", "wheel_speed_rr"]
    assert names[-4:] == ["goal_x", "goal_y", "next_goal_x", "next_goal_y"]
    obs = observe(PAPER_29, rover(2.0, -4.0, 0.0), (4.0, -4.0), (6.0, 8.0), 60.0, 0.0)
    assert obs[8] == pytest.approx(2.0 / 20) and obs[9] == pytest.approx(-4.0 / 20)
    assert obs[23] == pytest.approx(60.0 / 600)
    assert obs[24] == pytest.approx(0.0)  # goal dead ahead
    assert list(obs[25:]) == pytest.approx([0.2, -0.2, 0.3, 0.4])


def test_ego20_is_invariant_to_where_on_the_map_the_rover_is() -> None:
    a = observe(EGO_20, rover(0, 0, 0.5), (3.0, 1.0), (3.0, 5.0), 10.0, 0.0)
    b = observe(EGO_20, rover(-11, 6, 0.5), (-8.0, 7.0), (-8.0, 11.0), 90.0, 0.0)
    assert np.allclose(a, b, atol=1e-6)


def test_ego20_saturates_far_goals() -> None:
    near = observe(EGO_20, rover(), (0.0, 5.0), (0.0, 5.0), 0.0, 0.0)
    far = observe(EGO_20, rover(), (0.0, 28.0), (0.0, 28.0), 0.0, 0.0)
    assert near[14] == pytest.approx(0.5)
    assert far[14] == pytest.approx(1.0, abs=1e-5)
    assert far[12:14] == pytest.approx(near[12:14])


def test_ego21_is_ego20_plus_the_stall_clock() -> None:
    args = (rover(1, 2, 0.3), (4.0, 6.0), (-3.0, 5.0), 12.0)
    base = observe(EGO_20, *args, 0.0)
    for stalled_s, expected in ((0.0, 0.0), (1.0, 0.5), (7.0, 1.0)):
        obs = observe(EGO_21, *args, stalled_s)
        assert np.array_equal(obs[:20], base)
        assert obs[20] == pytest.approx(expected, abs=1e-5)
    assert [f.name for f in EGO_21.fields[:20]] == [f.name for f in EGO_20.fields]


def test_ego36_is_ego20_then_the_ground_scan_then_the_stall_clock() -> None:
    args = (rover(1, 2, 0.3), (4.0, 6.0), (-3.0, 5.0), 12.0)
    ground = [0.05 * i - 0.3 for i in range(15)]  # -0.3 .. 0.4 m
    obs = observe(EGO_36, *args, 1.0, ground)
    assert np.array_equal(obs[:20], observe(EGO_20, *args, 0.0))
    assert obs[20:35] == pytest.approx(np.array(ground) / 0.5, abs=1e-6)
    assert obs[35] == pytest.approx(0.5)
    assert EGO_36.fields[-1] == EGO_21.fields[-1]  # the reflex fit finds the clock last
    for layout, scan in ((EGO_36, []), (EGO_36, ground[:14]), (EGO_21, ground)):
        with pytest.raises(ValueError, match="takes a ground scan of"):
            observe(layout, *args, 1.0, scan)


def test_the_ground_scan_is_a_fan_ahead_in_the_heading_frame() -> None:
    """Facing north from (1, 2), ahead is +y and the scan's right (negative angles) is +x;
    roll and pitch do not tilt it."""
    state = VehicleState(
        0.0, (1.0, 2.0, 0.4), (0.0,) * 3, (0.0,) * 3, (0.0,) * 3,
        0.2, -0.3, math.pi / 2, (0.0,) * 4, (0.0,) * 4,
    )  # fmt: skip
    names = [f.name for f in EGO_36.fields[20:35]]
    points = dict(zip(names, ground_scan_points(state), strict=True))
    assert points["ground_0.4m_+0deg"] == pytest.approx((1.0, 2.4))
    assert points["ground_1.2m_+0deg"] == pytest.approx((1.0, 3.2))
    r = 0.8 * math.sin(math.radians(60))
    assert points["ground_0.8m_-60deg"] == pytest.approx((1.0 + r, 2.4))
    assert points["ground_0.8m_+60deg"] == pytest.approx((1.0 - r, 2.4))
    assert (EGO_36.ground_size, EGO_21.ground_size) == (15, 0)


def moving(speed_m_s: float = 0.0, yaw_rate_rad_s: float = 0.0) -> VehicleState:
    zero3 = (0.0, 0.0, 0.0)
    return VehicleState(
        0.0, zero3, (0.0, speed_m_s, 0.0), zero3, (0.0, 0.0, yaw_rate_rad_s),
        0.0, 0.0, 0.0, (0.0,) * 4, (0.0,) * 4,
    )  # fmt: skip


def test_stall_clock_counts_only_while_driven_without_moving() -> None:
    clock = StallClock()
    for _ in range(5):
        clock.update(moving(), 1.0, 0.1)
    assert clock.stalled_s == pytest.approx(0.5)
    # Moving, turning, or not driven hard enough: the clock starts again.
    for state, fraction in ((moving(0.05), 1.0), (moving(yaw_rate_rad_s=-0.1), 1.0),
                            (moving(), 0.1)):  # fmt: skip
        clock.update(moving(), 1.0, 0.1)
        assert clock.update(state, fraction, 0.1) == 0.0
    assert clock.update(moving(0.019, 0.079), 0.2, 0.1) == pytest.approx(0.1)
    clock.reset()
    assert clock.stalled_s == 0.0


def test_heading_error_sign_is_left_positive() -> None:
    assert heading_error(rover(yaw=0.0), (0.0, 1.0)) == pytest.approx(math.pi / 2)
    assert heading_error(rover(yaw=0.0), (0.0, -1.0)) == pytest.approx(-math.pi / 2)
    assert heading_error(rover(yaw=3.0), (-1.0, -0.2)) == pytest.approx(
        math.atan2(-0.2, -1.0) - 3.0 + 2 * math.pi
    )


def test_action_mapping_left_then_right_clipped() -> None:
    mapping = ActionMapping(2.0)
    assert mapping.to_wheel_speeds([-1.0, 1.0]) == (-2.0, 2.0)  # counter-clockwise
    assert mapping.to_wheel_speeds([0.5, 3.0]) == (1.0, 2.0)
    with pytest.raises(ValueError):
        ActionMapping(0.0)


def test_metadata_round_trip_and_refusals() -> None:
    contract = PolicyContract()
    meta = contract.to_metadata()
    assert PolicyContract.from_metadata(meta) == contract
    assert PolicyContract.from_metadata(PolicyContract(layout_name="paper-29").to_metadata())
    with pytest.raises(ValueError, match="not a PPMC policy"):
        PolicyContract.from_metadata({})
    with pytest.raises(ValueError, match="unknown observation layout"):
        PolicyContract.from_metadata({**meta, "ppmc.layout": "paper-31"})
    with pytest.raises(ValueError, match="version 7 is not supported"):
        PolicyContract.from_metadata({**meta, "ppmc.layout_version": "7"})
    with pytest.raises(ValueError, match="expects 29 observation values"):
        PolicyContract.from_metadata({**meta, "ppmc.obs_size": "29"})
    with pytest.raises(ValueError, match="scales differ"):
        PolicyContract.from_metadata({**meta, "ppmc.obs_scales": "1,2"})
    with pytest.raises(ValueError, match="unknown observation layout"):
        get_layout("x")


def test_layout_tables_list_every_index() -> None:
    for layout in LAYOUTS.values():
        table = layout.table()
        assert table.count("\n") == layout.size + 1
        assert f"| {layout.size - 1} | {layout.fields[-1].name} |" in table
