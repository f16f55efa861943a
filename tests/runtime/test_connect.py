"""What ground stations ask for on connect, and the status telemetry they show, as pure logic:
AUTOPILOT_VERSION, PROTOCOL_VERSION (not in pymavlink's dialects), AVAILABLE_MODES and
CURRENT_MODE (development dialect), MAVLink FTP's immediate NAKs, MAV_CMD_REQUEST_MESSAGE's
result codes, SYS_STATUS's sensor bits, the battery model and its failsafe, SYSTEM_TIME and
EXTENDED_SYS_STATE."""

from __future__ import annotations

import math
from typing import Any

import pytest

from protocols.estimator import EstimatorHealth
from protocols.ftp import ftp_header, ftp_request
from protocols.mavlink import RoverMode, mavlink2, mavlink_dev
from protocols.sensors import PositionFix
from protocols.state import VehicleState
from runtime.battery import MAX_STEP_S, Battery, BatterySettings, wheel_power_w
from runtime.vehicle import RoverVehicle
from tests.runtime.test_vehicle import GCS, ack, cmd, driving, of, state, wire

_dev_packer = mavlink_dev.MAVLink(None, srcSystem=GCS[0], srcComponent=GCS[1])
_dev_parser = mavlink_dev.MAVLink(None)

GYRO, ACCEL = mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO, mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL
GPS, AHRS = mavlink2.MAV_SYS_STATUS_SENSOR_GPS, mavlink2.MAV_SYS_STATUS_AHRS
MOTORS = mavlink2.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
FENCE, PREARM = mavlink2.MAV_SYS_STATUS_GEOFENCE, mavlink2.MAV_SYS_STATUS_PREARM_CHECK
BATTERY = mavlink2.MAV_SYS_STATUS_SENSOR_BATTERY
TRUTH = mavlink2.MAV_SYS_STATUS_SENSOR_EXTERNAL_GROUND_TRUTH


def dev_wire(msg: Any) -> Any:
    """A development-dialect message as a ground station that knows the dialect decodes it."""
    return _dev_parser.decode(bytearray(msg.pack(_dev_packer)))


def healthy(reasons: tuple[str, ...] = ()) -> EstimatorHealth:
    return EstimatorHealth(
        counts={}, position_std_m=0.02, heading_std_rad=0.01, speed_std_m_s=0.01,
        gyro_bias_rad_s=0.0, since_fix_s=0.1, since_imu_s=0.01, usable=not reasons,
        reasons=reasons,
    )  # fmt: skip


def snapshot(v: RoverVehicle) -> tuple[Any, ...]:
    return (v.mode, v.armed, dict(v.params), v.executor.state, v.battery.consumed_mah)


# --- identity and the connect sequence ------------------------------------------------------


def test_autopilot_version_claims_no_ftp() -> None:
    """QGC tries FTP for parameters only when the bit is set; this vehicle has no files."""
    out = RoverVehicle().handle(cmd(mavlink2.MAV_CMD_REQUEST_MESSAGE, 148), 0.0)
    (version,) = of(out, "AUTOPILOT_VERSION")
    assert not version.capabilities & mavlink2.MAV_PROTOCOL_CAPABILITY_FTP
    assert version.capabilities & mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_INT


def test_protocol_version_is_answered_unsupported_at_once() -> None:
    """pymavlink's dialects have no PROTOCOL_VERSION message, so there is nothing to send."""
    assert not hasattr(mavlink2, "MAVLINK_MSG_ID_PROTOCOL_VERSION")
    assert not hasattr(mavlink_dev, "MAVLINK_MSG_ID_PROTOCOL_VERSION")
    v = RoverVehicle()
    out = v.handle(cmd(mavlink2.MAV_CMD_REQUEST_PROTOCOL_VERSION, 1), 0.0)
    assert ack(out).result == mavlink2.MAV_RESULT_UNSUPPORTED and len(out) == 1
    out = v.handle(cmd(mavlink2.MAV_CMD_REQUEST_MESSAGE, 300), 0.0)
    assert ack(out).result == mavlink2.MAV_RESULT_FAILED and len(out) == 1


def test_available_modes_lists_the_implemented_modes() -> None:
    v = RoverVehicle()
    out = v.handle(cmd(mavlink2.MAV_CMD_REQUEST_MESSAGE, 435, 0), 0.0)
    assert ack(out).result == mavlink2.MAV_RESULT_ACCEPTED
    modes = [dev_wire(m) for m in of(out, "AVAILABLE_MODES")]
    assert [m.mode_index for m in modes] == [1, 2, 3, 4, 5]
    assert {m.number_modes for m in modes} == {5}
    by_name = {m.mode_name: m for m in modes}
    assert {name: m.custom_mode for name, m in by_name.items()} == {
        "MANUAL": 0, "HOLD": 4, "AUTO": 10, "RTL": 11, "GUIDED": 15,
    }  # fmt: skip
    assert by_name["AUTO"].standard_mode == mavlink_dev.MAV_STANDARD_MODE_MISSION
    assert by_name["RTL"].standard_mode == mavlink_dev.MAV_STANDARD_MODE_SAFE_RECOVERY
    out = v.handle(cmd(mavlink2.MAV_CMD_REQUEST_MESSAGE, 435, 3), 0.0)
    (one,) = of(out, "AVAILABLE_MODES")
    assert one.mode_index == 3 and one.custom_mode == int(RoverMode.AUTO)


@pytest.mark.parametrize("index", [6, -1, 2.5, math.nan, math.inf])
def test_available_modes_with_a_bad_index_is_denied(index: float) -> None:
    v = RoverVehicle()
    out = v.handle(cmd(mavlink2.MAV_CMD_REQUEST_MESSAGE, 435, index), 0.0)
    assert ack(out).result == mavlink2.MAV_RESULT_DENIED and len(out) == 1


def test_current_mode_follows_the_mode() -> None:
    v = RoverVehicle()
    (mode,) = of(v.handle(cmd(mavlink2.MAV_CMD_REQUEST_MESSAGE, 436), 0.0), "CURRENT_MODE")
    mode = dev_wire(mode)
    assert mode.custom_mode == int(RoverMode.HOLD)
    assert mode.standard_mode == mavlink_dev.MAV_STANDARD_MODE_POSITION_HOLD
    v.update(state(), 0.0)
    assert ack(v.handle(cmd(176, 1, 15), 0.0)).result == 0
    (mode,) = of(v.handle(cmd(mavlink2.MAV_CMD_REQUEST_MESSAGE, 436), 0.0), "CURRENT_MODE")
    assert (mode.custom_mode, mode.intended_custom_mode) == (15, 15)
    # Not streamed unless asked (ground stations on the common dialect cannot decode it) ...
    assert of(v.poll(10.0), "CURRENT_MODE") == []
    # ... and SET_MESSAGE_INTERVAL turns it on.
    out = v.handle(cmd(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 436, 2e6), 10.0)
    assert ack(out).result == 0
    assert len(of(v.poll(10.0), "CURRENT_MODE")) == 1
    assert of(v.poll(11.0), "CURRENT_MODE") == [] and len(of(v.poll(12.0), "CURRENT_MODE")) == 1


@pytest.mark.parametrize("msg_id", [math.nan, math.inf, -1, 2**24, 148.5])
def test_request_message_with_a_bad_id_is_denied_and_changes_nothing(msg_id: float) -> None:
    v = RoverVehicle()
    v.update(state(), 0.0)
    before = snapshot(v)
    out = v.handle(cmd(mavlink2.MAV_CMD_REQUEST_MESSAGE, msg_id), 0.0)
    assert ack(out).result == mavlink2.MAV_RESULT_DENIED and len(out) == 1
    assert snapshot(v) == before


@pytest.mark.parametrize(
    "name",
    ["AUTOPILOT_VERSION", "HEARTBEAT", "SYS_STATUS", "BATTERY_STATUS", "SYSTEM_TIME",
     "EXTENDED_SYS_STATE", "HOME_POSITION", "GPS_RAW_INT", "GLOBAL_POSITION_INT",
     "MISSION_CURRENT", "ESTIMATOR_STATUS"],
)  # fmt: skip
def test_request_message_answers_every_message_the_vehicle_has(name: str) -> None:
    v = RoverVehicle()
    v.update(state(), 0.0, health=healthy())
    msg_id = getattr(mavlink2, f"MAVLINK_MSG_ID_{name}")
    out = v.handle(cmd(mavlink2.MAV_CMD_REQUEST_MESSAGE, msg_id), 0.0)
    assert ack(out).result == mavlink2.MAV_RESULT_ACCEPTED
    assert [m.get_type() for m in out[1:]] == [name]


# --- MAVLink FTP ----------------------------------------------------------------------------


def ftp(v: RoverVehicle, opcode: int, seq: int = 7, data: bytes = b"", target: int = 1) -> Any:
    msg = mavlink2.MAVLink_file_transfer_protocol_message(
        0, target, 1, ftp_request(seq, 3, opcode, data)
    )
    return v.handle(wire(msg), 0.0)


@pytest.mark.parametrize(
    ("opcode", "reply", "error"),
    [
        (mavlink2.MAV_FTP_OPCODE_OPENFILERO, mavlink2.MAV_FTP_OPCODE_NAK,
         mavlink2.MAV_FTP_ERR_FILENOTFOUND),
        (mavlink2.MAV_FTP_OPCODE_LISTDIRECTORY, mavlink2.MAV_FTP_OPCODE_NAK,
         mavlink2.MAV_FTP_ERR_FILENOTFOUND),
        (mavlink2.MAV_FTP_OPCODE_READFILE, mavlink2.MAV_FTP_OPCODE_NAK,
         mavlink2.MAV_FTP_ERR_INVALIDSESSION),
        (mavlink2.MAV_FTP_OPCODE_BURSTREADFILE, mavlink2.MAV_FTP_OPCODE_NAK,
         mavlink2.MAV_FTP_ERR_INVALIDSESSION),
        (mavlink2.MAV_FTP_OPCODE_TERMINATESESSION, mavlink2.MAV_FTP_OPCODE_NAK,
         mavlink2.MAV_FTP_ERR_INVALIDSESSION),
        (mavlink2.MAV_FTP_OPCODE_CREATEFILE, mavlink2.MAV_FTP_OPCODE_NAK,
         mavlink2.MAV_FTP_ERR_FILEPROTECTED),
        (mavlink2.MAV_FTP_OPCODE_REMOVEFILE, mavlink2.MAV_FTP_OPCODE_NAK,
         mavlink2.MAV_FTP_ERR_FILEPROTECTED),
        (77, mavlink2.MAV_FTP_OPCODE_NAK, mavlink2.MAV_FTP_ERR_UNKNOWNCOMMAND),
        (mavlink2.MAV_FTP_OPCODE_RESETSESSION, mavlink2.MAV_FTP_OPCODE_ACK, None),
    ],
)  # fmt: skip
def test_ftp_requests_are_answered_at_once(opcode: int, reply: int, error: int | None) -> None:
    v = RoverVehicle()
    before = snapshot(v)
    (answer,) = ftp(v, opcode, seq=65535, data=b"@PARAM/param.pck")
    assert (answer.target_system, answer.target_component) == GCS
    seq, session, op, size, req_opcode, *_ = ftp_header(answer.payload)
    assert (seq, session, op, req_opcode) == (0, 3, reply, opcode)  # seq + 1 wraps
    if error is None:
        assert size == 0
    else:
        assert size == 1 and answer.payload[12] == error
    assert snapshot(v) == before


def test_ftp_replies_and_requests_for_others_get_no_answer() -> None:
    v = RoverVehicle()
    assert ftp(v, mavlink2.MAV_FTP_OPCODE_NAK) == []
    assert ftp(v, mavlink2.MAV_FTP_OPCODE_ACK) == []
    assert ftp(v, mavlink2.MAV_FTP_OPCODE_OPENFILERO, target=7) == []


# --- SYS_STATUS -----------------------------------------------------------------------------


def bits(v: RoverVehicle) -> tuple[int, int, int]:
    (status,) = of(v.handle(cmd(mavlink2.MAV_CMD_REQUEST_MESSAGE, 1), 0.0), "SYS_STATUS")
    return (
        status.onboard_control_sensors_present,
        status.onboard_control_sensors_enabled,
        status.onboard_control_sensors_health,
    )


def test_sys_status_reports_the_estimators_sensors_and_their_health() -> None:
    v = RoverVehicle()
    fix = PositionFix(0.9, (0.0, 0.0, 0.1), 0.015)
    v.update(state(t=1.0), 1.0, health=healthy(), fix=fix)
    present, enabled, health = bits(v)
    for bit in (GYRO, ACCEL, GPS, AHRS, MOTORS, FENCE, BATTERY, PREARM):
        assert present & bit and health & bit, bit
    assert not present & TRUTH
    assert not enabled & MOTORS  # disarmed
    # The fix goes stale, the IMU stops: GPS, gyro, accel and AHRS turn unhealthy.
    v.update(state(t=5.0), 5.0, health=healthy(("no_imu", "no_fix")), fix=fix)
    present, enabled, health = bits(v)
    for bit in (GYRO, ACCEL, GPS, AHRS):
        assert present & bit and enabled & bit and not health & bit, bit
    assert health & MOTORS


def test_sys_status_without_an_estimator_and_after_failsafes() -> None:
    v = RoverVehicle()
    present, _, health = bits(v)
    assert not present & (GYRO | GPS) and present & TRUTH
    assert not health & TRUTH and not health & PREARM  # no state yet: arming refused
    driving(v)
    present, enabled, health = bits(v)
    assert health & TRUTH and health & AHRS and health & PREARM and enabled & MOTORS
    v.update(state(x=30.0), 1.0)  # beyond FENCE_RADIUS
    assert not bits(v)[2] & FENCE
    v.poll(5.0)  # no state for longer than FS_LINK_TIMEOUT
    assert not bits(v)[2] & MOTORS and not bits(v)[2] & TRUTH
    v.params["FENCE_ENABLE"] = 0.0
    assert not bits(v)[1] & FENCE


# --- the battery model and its failsafe -----------------------------------------------------


def wheels(torque_nm: float, speed_rad_s: float, t: float = 0.0) -> VehicleState:
    """A state 3 m east of home (so RTL has somewhere to drive) with all wheels alike."""
    z3 = (0.0, 0.0, 0.0)
    return VehicleState(
        t, (3.0, 0.0, 0.1), z3, z3, z3, 0.0, 0.0, 0.0, (speed_rad_s,) * 4, (torque_nm,) * 4
    )


def test_the_battery_is_drawn_down_by_the_wheel_power() -> None:
    s = BatterySettings()
    b = Battery(5000.0, s)
    assert wheel_power_w(wheels(-2.0, 1.5)) == pytest.approx(12.0)  # braking counts too
    assert wheel_power_w(wheels(math.nan, 1.0)) == 0.0
    b.update(wheels(2.0, 1.5), 0.0)
    assert b.consumed_mah == 0.0 and b.voltage_v == pytest.approx(16.8)
    b.update(wheels(2.0, 1.5), 0.5)
    power_w = s.idle_power_w + 12.0 / s.drive_efficiency
    assert b.energy_j == pytest.approx(power_w * 0.5)
    assert b.current_a == pytest.approx(power_w / 16.8)
    assert b.consumed_mah == pytest.approx(b.current_a * 0.5 / 3.6)
    idle = Battery(5000.0, s)
    idle.update(wheels(0.0, 0.0), 0.0)
    idle.update(wheels(0.0, 0.0), 0.5)
    assert idle.consumed_mah < b.consumed_mah  # driving costs more than standing
    before = b.voltage_v
    b.update(wheels(2.0, 1.5), 100.0)  # a gap integrates at most MAX_STEP_S
    assert b.energy_j == pytest.approx(power_w * (0.5 + MAX_STEP_S))
    assert b.voltage_v < before and 0 <= b.remaining_pct <= 100
    assert b.time_remaining_s() > 0


@pytest.mark.parametrize(
    "changes",
    [{"cells": 0}, {"cell_empty_v": 4.5}, {"cell_full_v": math.nan}, {"idle_power_w": -1.0},
     {"drive_efficiency": 0.0}, {"drive_efficiency": 1.5}],
)  # fmt: skip
def test_battery_settings_refuse_bad_values(changes: dict[str, Any]) -> None:
    with pytest.raises(ValueError, match=next(iter(changes)).split("_")[0]):
        BatterySettings(**changes)


def low_battery(v: RoverVehicle, action: float) -> list[Any]:
    """Set a 100 mAh pack with a failsafe at 99.5 mAh left, then drive until it trips."""
    for name, value in (("BATT_CAPACITY", 100.0), ("BATT_LOW_MAH", 99.5),
                        ("BATT_FS_LOW_ACT", action)):  # fmt: skip
        msg = mavlink2.MAVLink_param_set_message(1, 1, name.encode(), value, 9)
        assert of(v.handle(wire(msg), 0.0), "PARAM_VALUE")[0].param_value == value
        assert v.params[name] == value
    out: list[Any] = []
    for k in range(1, 40):
        out += v.update(wheels(1.0, 2.0, t=k * 0.1), k * 0.1)
        if "battery" in v.failsafes_fired:
            return out
    raise AssertionError("the battery failsafe never tripped")


@pytest.mark.parametrize(
    ("action", "mode"), [(2.0, RoverMode.HOLD), (1.0, RoverMode.RTL), (0.0, RoverMode.AUTO)]
)
def test_the_low_battery_failsafe_acts_by_batt_fs_low_act(action: float, mode: RoverMode) -> None:
    v = driving(RoverVehicle())
    out = low_battery(v, action)
    texts = [m.text for m in of(out, "STATUSTEXT")]
    assert any(t.startswith("Failsafe: battery low") for t in texts), texts
    assert v.mode is mode
    assert v.heartbeat().system_status == mavlink2.MAV_STATE_CRITICAL
    (status,) = of(v.handle(cmd(mavlink2.MAV_CMD_REQUEST_MESSAGE, 147), 1.0), "BATTERY_STATUS")
    assert status.charge_state == mavlink2.MAV_BATTERY_CHARGE_STATE_LOW
    assert status.current_consumed >= 0 and status.voltages[0] < 16800
    assert not bits(v)[2] & BATTERY
    # Latched: it fires once per pack.
    more = v.update(wheels(1.0, 2.0, t=9.0), 9.0)
    assert v.failsafes_fired.count("battery") == 1 and of(more, "STATUSTEXT") == []


@pytest.mark.parametrize(
    ("name", "value"),
    [("BATT_FS_LOW_ACT", 1.5), ("BATT_FS_LOW_ACT", 3.0), ("BATT_CAPACITY", 0.0),
     ("BATT_LOW_MAH", math.nan), ("BATT_LOW_MAH", -1.0)],
)  # fmt: skip
def test_bad_battery_parameters_are_refused(name: str, value: float) -> None:
    v = RoverVehicle()
    before = v.params[name]
    msg = mavlink2.MAVLink_param_set_message(1, 1, name.encode(), value, 9)
    out = v.handle(wire(msg), 0.0)
    assert of(out, "PARAM_VALUE")[0].param_value == before == v.params[name]


def test_batt_capacity_resizes_the_pack() -> None:
    v = RoverVehicle()
    msg = mavlink2.MAVLink_param_set_message(1, 1, b"BATT_CAPACITY", 2500.0, 9)
    v.handle(wire(msg), 0.0)
    assert v.battery.capacity_mah == 2500.0


# --- SYSTEM_TIME, EXTENDED_SYS_STATE and the streams ----------------------------------------


def test_system_time_and_extended_sys_state() -> None:
    v = RoverVehicle(unix_clock_s=lambda: 1_800_000_000.25)
    out = v.poll(12.5)
    (clock,) = of(out, "SYSTEM_TIME")
    assert (clock.time_unix_usec, clock.time_boot_ms) == (1_800_000_000_250_000, 12500)
    (ext,) = of(out, "EXTENDED_SYS_STATE")
    assert ext.landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND
    assert of(RoverVehicle().poll(1.0), "SYSTEM_TIME")[0].time_unix_usec == 0  # unknown
    polled = [m for k in range(1, 101) for m in v.poll(12.5 + 0.1 * k)]  # 10 s
    for name in ("BATTERY_STATUS", "SYSTEM_TIME", "EXTENDED_SYS_STATE", "SYS_STATUS"):
        assert len(of(polled, name)) == 10, name  # 1 Hz
