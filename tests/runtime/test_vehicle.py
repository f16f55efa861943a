"""The MAVLink vehicle endpoint as pure logic: messages and states in, messages out.

Inputs are packed and parsed by pymavlink as on a socket, so source ids and MAVLink 2
extension fields are real.
"""

from __future__ import annotations

from typing import Any

import pytest

from protocols.geo import DEFAULT_ORIGIN
from protocols.mavlink import VEHICLE_CAPABILITIES, mavlink2
from protocols.state import VehicleState
from runtime.executor import MissionState
from runtime.vehicle import RoverVehicle

GCS = (255, 190)
_packer = mavlink2.MAVLink(None, srcSystem=GCS[0], srcComponent=GCS[1])
_parser = mavlink2.MAVLink(None)


def wire(msg: Any) -> Any:
    """As the vehicle would receive it from the GCS: packed and parsed by pymavlink."""
    return _parser.decode(bytearray(msg.pack(_packer)))


def state(x: float = 0.0, y: float = 0.0, t: float = 0.0) -> VehicleState:
    z3, z4 = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0)
    return VehicleState(t, (x, y, 0.1), z3, z3, z3, 0.0, 0.0, 0.0, z4, z4)


def cmd(number: int, *params: float, target: tuple[int, int] = (1, 1)) -> Any:
    p = [*params, 0, 0, 0, 0, 0, 0, 0][:7]
    return wire(mavlink2.MAVLink_command_long_message(*target, number, 0, *p))


def of(out: list[Any], kind: str) -> list[Any]:
    return [m for m in out if m.get_type() == kind]


def ack(out: list[Any]) -> Any:
    (a,) = of(out, "COMMAND_ACK")
    assert (a.target_system, a.target_component) == GCS
    return a


def upload(v: RoverVehicle, waypoints: list[tuple[float, float]], now: float = 0.0) -> int:
    out = v.handle(wire(mavlink2.MAVLink_mission_count_message(1, 1, len(waypoints), 0)), now)
    for seq, (x, y) in enumerate(waypoints):
        assert of(out, "MISSION_REQUEST_INT")[0].seq == seq
        lat, lon, _ = DEFAULT_ORIGIN.from_enu(x, y)
        item = mavlink2.MAVLink_mission_item_int_message(
            1, 1, seq, 3, 16, 0, 1, 0, 0, 0, 0, round(lat * 1e7), round(lon * 1e7), 0, 0
        )
        out = v.handle(wire(item), now)
    return int(of(out, "MISSION_ACK")[0].type)


def driving(v: RoverVehicle) -> RoverVehicle:
    v.update(state(), 0.0)
    assert upload(v, [(2.0, 0.0), (2.0, 2.0)]) == 0
    assert ack(v.handle(cmd(400, 1), 0.0)).result == 0
    assert ack(v.handle(cmd(176, 1, 10), 0.0)).result == 0
    return v


def test_heartbeat_identifies_a_generic_ground_rover() -> None:
    v = RoverVehicle()
    (hb,) = of(v.poll(0.0), "HEARTBEAT")
    assert (hb.type, hb.autopilot, hb.custom_mode, hb.system_status) == (10, 0, 4, 3)
    assert hb.base_mode == 1  # custom mode enabled, disarmed
    assert of(v.poll(0.5), "HEARTBEAT") == [] and len(of(v.poll(1.0), "HEARTBEAT")) == 1
    driving(v)
    hb = v.heartbeat()
    assert hb.base_mode == 1 | 128 and hb.custom_mode == 10 and hb.system_status == 4


def test_autopilot_version_advertises_mission_int() -> None:
    out = RoverVehicle().handle(cmd(512, 148), 0.0)
    assert ack(out).result == 0
    (version,) = of(out, "AUTOPILOT_VERSION")
    assert version.capabilities == VEHICLE_CAPABILITIES and version.capabilities & 4


def test_commands_for_other_systems_are_ignored_and_unknown_ones_unsupported() -> None:
    v = RoverVehicle()
    assert v.handle(cmd(400, 1, target=(7, 1)), 0.0) == []
    assert ack(v.handle(cmd(400, 1, target=(1, 0)), 0.0)).command == 400  # component 0: ok
    assert ack(v.handle(cmd(31000), 0.0)).result == 3  # MAV_RESULT_UNSUPPORTED


def test_arming_waits_for_a_vehicle_state_unless_forced() -> None:
    v = RoverVehicle()
    assert ack(v.handle(cmd(400, 1), 0.0)).result == 1  # TEMPORARILY_REJECTED
    assert not v.armed
    assert ack(v.handle(cmd(400, 1, 21196), 0.0)).result == 0 and v.armed
    assert ack(v.handle(cmd(400, 0), 0.0)).result == 0 and not v.armed
    v.update(state(), 0.0)
    assert ack(v.handle(cmd(400, 1), 0.0)).result == 0 and v.armed
    assert ack(v.handle(cmd(400, 5), 0.0)).result == 2  # DENIED: neither arm nor disarm


def test_modes_by_both_do_set_mode_encodings_and_set_mode() -> None:
    v = RoverVehicle()
    assert ack(v.handle(cmd(176, 1, 10), 0.0)).result == 4  # AUTO without a mission: FAILED
    v.update(state(), 0.0)
    assert upload(v, [(1.0, 1.0)]) == 0
    assert ack(v.handle(cmd(176, 1, 10), 0.0)).result == 0 and v.mode == 10
    assert ack(v.handle(cmd(176, 1, 4, 3), 0.0)).result == 0 and v.mode == 4  # PX4 LOITER
    assert ack(v.handle(cmd(176, 1, 4, 4), 0.0)).result == 0 and v.mode == 10  # PX4 MISSION
    assert ack(v.handle(cmd(176, 1, 0), 0.0)).result == 0 and v.mode == 0  # MANUAL
    assert ack(v.handle(cmd(176, 1, 15), 0.0)).result == 0 and v.mode == 15  # GUIDED
    assert ack(v.handle(cmd(176, 1, 4, 5), 0.0)).result == 0 and v.mode == 11  # PX4 RTL
    assert ack(v.handle(cmd(176, 1, 1), 0.0)).result == 3 and v.mode == 11  # ACRO: no
    out = v.handle(wire(mavlink2.MAVLink_set_mode_message(1, 1, 10)), 0.0)
    assert ack(out).command == 11 and ack(out).result == 0 and v.mode == 10
    assert of(out, "HEARTBEAT")[0].custom_mode == 10


def test_parameters_list_read_and_set() -> None:
    v = RoverVehicle()
    values = v.handle(wire(mavlink2.MAVLink_param_request_list_message(1, 1)), 0.0)
    names = [m.param_id for m in values]
    assert "WP_BOX_M" in names and "FS_GCS_ENABLE" in names and "FS_LINK_TIMEOUT" in names
    assert {m.param_count for m in values} == {len(values)}
    assert [m.param_index for m in values] == list(range(len(values)))
    read = wire(mavlink2.MAVLink_param_request_read_message(1, 1, b"WP_BOX_M", -1))
    (value,) = v.handle(read, 0.0)
    assert value.param_value == pytest.approx(0.5)
    (by_index,) = v.handle(wire(mavlink2.MAVLink_param_request_read_message(1, 1, b"", 0)), 0.0)
    assert by_index.param_id == names[0]
    (changed,) = v.handle(wire(mavlink2.MAVLink_param_set_message(1, 1, b"WP_BOX_M", 0.3, 9)), 0.0)
    assert changed.param_value == pytest.approx(0.3)
    assert v.executor.settings.reach_box_m == pytest.approx((0.3, 0.3))
    out = v.handle(wire(mavlink2.MAVLink_param_set_message(1, 1, b"WP_BOX_M", 50.0, 9)), 0.0)
    assert of(out, "PARAM_VALUE")[0].param_value == pytest.approx(0.3)  # refused: unchanged
    assert of(out, "STATUSTEXT")


def test_a_mission_drives_only_while_armed_in_auto_and_ends_in_hold() -> None:
    v = RoverVehicle()
    v.update(state(), 0.0)
    assert upload(v, [(2.0, 0.0), (2.0, 2.0)]) == 0
    assert v.mission_state is MissionState.NOT_STARTED
    v.handle(cmd(176, 1, 10), 1.0)
    assert v.guidance(1.0) is None  # AUTO but disarmed
    v.handle(cmd(400, 1), 2.0)
    g = v.guidance(3.0)
    assert g is not None
    assert g.goal_xy_m == pytest.approx((2.0, 0.0), abs=0.01)
    assert g.next_goal_xy_m == pytest.approx((2.0, 2.0), abs=0.01)
    assert g.elapsed_s == pytest.approx(1.0)  # counted from when it became active
    out = v.update(state(2.1, 0.2), 4.0)
    assert [m.seq for m in of(out, "MISSION_ITEM_REACHED")] == [0]
    assert of(out, "MISSION_CURRENT")[0].seq == 1
    out = v.update(state(2.0, 1.8), 5.0)
    assert [m.seq for m in of(out, "MISSION_ITEM_REACHED")] == [1]
    assert of(out, "MISSION_CURRENT")[-1].mission_state == 5  # COMPLETE
    assert v.mode == 4 and v.guidance(5.0) is None
    assert v.handle(cmd(176, 1, 10), 6.0) and v.guidance(6.0) is not None  # AUTO starts over
    assert v.guidance(6.0).goal_xy_m == pytest.approx((2.0, 0.0), abs=0.01)  # type: ignore[union-attr]


def test_a_new_mission_while_driving_takes_over() -> None:
    v = driving(RoverVehicle())
    v.update(state(2.0, 0.0), 1.0)
    assert upload(v, [(-3.0, -3.0)], now=2.0) == 0
    g = v.guidance(2.0)
    assert g is not None and g.goal_xy_m == pytest.approx((-3.0, -3.0), abs=0.01)
    assert g.elapsed_s == 0.0
    v.handle(wire(mavlink2.MAVLink_mission_clear_all_message(1, 1, 0)), 3.0)
    assert v.mode == 4 and v.guidance(3.0) is None


def test_mission_start_and_set_current() -> None:
    v = driving(RoverVehicle())
    assert ack(v.handle(cmd(224, 1), 1.0)).result == 0
    assert v.guidance(1.0).goal_xy_m == pytest.approx((2.0, 2.0), abs=0.01)  # type: ignore[union-attr]
    assert ack(v.handle(cmd(224, 9), 1.0)).result == 4  # no such item
    out = v.handle(wire(mavlink2.MAVLink_mission_set_current_message(1, 1, 0)), 1.0)
    assert of(out, "MISSION_CURRENT")[0].seq == 0
    v.handle(cmd(176, 1, 4), 2.0)  # HOLD
    assert ack(v.handle(cmd(300, 1, 1), 3.0)).result == 0 and v.mode == 10
    g = v.guidance(4.0)
    assert g is not None and g.goal_xy_m == pytest.approx((2.0, 2.0), abs=0.01)
    assert g.elapsed_s == pytest.approx(1.0)  # MISSION_START restarts the episode clock


def test_home_position_and_message_intervals() -> None:
    v = RoverVehicle()
    out = v.handle(cmd(410), 0.0)
    assert ack(out).result == 0
    (home,) = of(out, "HOME_POSITION")
    assert home.latitude == round(DEFAULT_ORIGIN.lat_deg * 1e7)
    v.update(state(1.0, 2.0), 0.0)
    assert of(v.poll(0.0), "GLOBAL_POSITION_INT")
    assert ack(v.handle(cmd(511, 33, -1), 0.0)).result == 0  # disable
    assert of(v.poll(10.0), "GLOBAL_POSITION_INT") == []
    assert ack(v.handle(cmd(511, 33, 100_000), 10.0)).result == 0  # 10 Hz
    assert of(v.poll(10.0), "GLOBAL_POSITION_INT") and of(v.poll(10.1), "GLOBAL_POSITION_INT")
    (local,) = of(v.poll(20.0), "LOCAL_POSITION_NED")
    assert (local.x, local.y) == pytest.approx((2.0, 1.0))  # north, east
    assert ack(v.handle(cmd(511, 12345, 0), 0.0)).result == 4
    # a non-finite message id (found by the fuzz test: it raised) is refused the same way
    assert ack(v.handle(cmd(511, float("inf"), 0), 0.0)).result == 4
    assert ack(v.handle(cmd(511, float("nan"), 0), 0.0)).result == 4


def test_gcs_failsafe_holds_when_enabled() -> None:
    """Heartbeat gaps are measured on the wall clock (``wall_s``), while ``now`` (the vehicle's
    clock, fed by states) runs on independently."""
    v = driving(RoverVehicle())
    gcs_heartbeat = wire(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    v.handle(gcs_heartbeat, 0.0, wall_s=0.0)
    v.update(state(t=0.1), 0.1)
    v.poll(0.1, wall_s=10.0)
    assert v.mode == 10  # FS_GCS_ENABLE is off by default, as in ArduPilot
    v.handle(wire(mavlink2.MAVLink_param_set_message(1, 1, b"FS_GCS_ENABLE", 1, 9)), 0.1)
    v.handle(gcs_heartbeat, 0.1, wall_s=10.0)
    assert v.mode == 10 and not of(v.poll(0.2, wall_s=14.0), "STATUSTEXT")
    out = v.poll(0.2, wall_s=15.5)
    assert v.mode == 4 and v.guidance(0.2) is None
    assert "GCS" in of(out, "STATUSTEXT")[0].text
    assert v.heartbeat().system_status == 5  # CRITICAL
    v.handle(gcs_heartbeat, 0.2, wall_s=16.0)
    assert v.heartbeat().system_status == 4


def test_vehicle_link_loss_holds() -> None:
    v = driving(RoverVehicle())
    out = v.link_lost(1.0)
    assert v.mode == 4 and of(out, "STATUSTEXT") and v.link_lost(1.1) == []
    assert v.system_status == 5
    v.update(state(), 2.0)
    assert v.system_status == 4


def test_streams_keep_their_nominal_rates_whatever_the_polling_period() -> None:
    """Polled at 10 Hz for 20 s, the 4 Hz streams send 80 messages and the heartbeat 20: each
    stream runs on its own schedule instead of rounding its interval up to the next poll."""
    v = RoverVehicle()
    v.update(state(), 0.0)
    out: list[Any] = []
    for i in range(200):
        now = round(i * 0.1, 6)
        v.update(state(t=now), now)
        out += v.poll(now)
    assert len(of(out, "GLOBAL_POSITION_INT")) == 80
    assert len(of(out, "HEARTBEAT")) == 20


def test_a_hold_time_stops_the_wheels_and_change_speed_reaches_the_guidance() -> None:
    from runtime.cli import capped

    v = RoverVehicle()
    v.update(state(), 0.0)
    lat, lon, _ = DEFAULT_ORIGIN.from_enu(2.0, 0.0)
    items = [
        mavlink2.MAVLink_mission_item_int_message(1, 1, 0, 2, 178, 0, 1, 1, 0.1, -1, 0, 0, 0, 0, 0),
        mavlink2.MAVLink_mission_item_int_message(
            1, 1, 1, 3, 16, 0, 1, 1.5, 0, 0, 0, round(lat * 1e7), round(lon * 1e7), 0, 0
        ),
    ]
    out = v.handle(wire(mavlink2.MAVLink_mission_count_message(1, 1, 2, 0)), 0.0)
    for msg in items:
        out = v.handle(wire(msg), 0.0)
    assert of(out, "MISSION_ACK")[0].type == 0
    v.handle(cmd(400, 1), 0.0)
    v.handle(cmd(176, 1, 10), 0.0)
    g = v.guidance(0.0)
    assert g is not None and g.speed_cap_m_s == pytest.approx(0.1)
    v.update(state(2.0, 0.0, t=1.0), 1.0)  # reached: holds 1.5 s, wheels stopped
    assert v.guidance(1.0) is None and v.mode == 10
    out = v.update(state(2.0, 0.0, t=2.5), 2.5)
    assert v.mode == 4 and "Mission complete" in [m.text for m in of(out, "STATUSTEXT")]
    # the cap: the faster wheel at cap / radius, the other scaled with it (the same arc)
    assert capped((2.0, 1.0), 0.1, 0.1) == pytest.approx((1.0, 0.5))
    assert capped((-0.5, 0.4), 0.1, 0.1) == (-0.5, 0.4) and capped((2.0, 2.0), None, 0.1) == (2, 2)
