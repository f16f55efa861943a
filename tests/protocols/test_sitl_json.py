"""ArduPilot SITL JSON backend codec."""

from __future__ import annotations

import contextlib
import json
import math
import struct
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from protocols.sitl_json import (
    SERVO_MAGIC_16,
    SERVO_MAGIC_32,
    ServoPacket,
    SitlProtocolError,
    StateReply,
    command_to_pwm,
    pwm_to_command,
)

# --- servo packets --------------------------------------------------------------------------


def test_servo_packet_matches_ardupilot_layout() -> None:
    pwm = tuple(range(1000, 1016))
    data = ServoPacket(50, 7, pwm).encode()
    assert data == struct.pack("<HHI16H", 18458, 50, 7, *pwm)
    assert len(data) == 40
    assert ServoPacket.decode(data) == ServoPacket(50, 7, pwm)


@given(
    st.integers(0, 0xFFFF),
    st.integers(0, 0xFFFFFFFF),
    st.sampled_from([16, 32]).flatmap(
        lambda n: st.lists(st.integers(0, 0xFFFF), min_size=n, max_size=n)
    ),
)
def test_servo_round_trip(rate: int, frame: int, pwm: list[int]) -> None:
    packet = ServoPacket(rate, frame, tuple(pwm))
    data = packet.encode()
    assert struct.unpack_from("<H", data)[0] == (
        SERVO_MAGIC_16 if len(pwm) == 16 else SERVO_MAGIC_32
    )
    assert ServoPacket.decode(data) == packet


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (b"", "too short"),
        (b"\x1a", "too short"),
        (struct.pack("<HHI16H", 1234, 50, 0, *[1500] * 16), "magic 1234"),
        (
            struct.pack("<HHI16H", SERVO_MAGIC_16, 50, 0, *[1500] * 16)[:-1],
            "must be 40 bytes, got 39",
        ),
        (struct.pack("<HHI16H", SERVO_MAGIC_16, 50, 0, *[1500] * 16) + b"\0", "got 41"),
        (struct.pack("<HHI16H", SERVO_MAGIC_32, 50, 0, *[1500] * 16), "must be 72 bytes"),
    ],
)
def test_bad_servo_packets(data: bytes, message: str) -> None:
    with pytest.raises(SitlProtocolError, match=message):
        ServoPacket.decode(data)
    assert issubclass(SitlProtocolError, ValueError)


@given(
    st.one_of(
        st.binary(max_size=80),
        st.tuples(st.sampled_from([SERVO_MAGIC_16, SERVO_MAGIC_32]), st.binary(max_size=80)).map(
            lambda mb: struct.pack("<H", mb[0]) + mb[1]
        ),
    )
)
def test_servo_decoder_fails_only_with_protocol_error(data: bytes) -> None:
    with contextlib.suppress(SitlProtocolError):
        assert ServoPacket.decode(data).encode() == data


def test_servo_packet_validation() -> None:
    with pytest.raises(ValueError, match="16 or 32"):
        ServoPacket(50, 0, (1500,) * 8)
    with pytest.raises(ValueError, match=r"pwm_us\[3\]"):
        ServoPacket(50, 0, (1500, 1500, 1500, 70000, *([1500] * 12)))
    with pytest.raises(ValueError, match="frame_count"):
        ServoPacket(50, -1, (1500,) * 16)


@pytest.mark.parametrize(
    ("pwm", "command"),
    [(1000, -1.0), (1250, -0.5), (1500, 0.0), (2000, 1.0), (2300, 1.0), (900, -1.0), (0, 0.0)],
)
def test_pwm_to_command(pwm: int, command: float) -> None:
    assert pwm_to_command(pwm) == command


def test_command_to_pwm_clips_and_rejects_nan() -> None:
    assert [command_to_pwm(c) for c in (-2.0, -1.0, 0.0, 0.25, 1.0, 5.0)] == [
        1000,
        1000,
        1500,
        1625,
        2000,
        2000,
    ]
    with pytest.raises(ValueError, match="nan"):
        command_to_pwm(math.nan)


def test_left_is_channel_1_right_is_channel_3() -> None:
    packet = ServoPacket.from_commands(-0.5, 1.0, 50, 3)
    assert packet.pwm_us[0] == 1250 and packet.pwm_us[2] == 2000 and packet.pwm_us[1] == 1500
    assert (packet.left_command, packet.right_command) == (-0.5, 1.0)


# --- state replies --------------------------------------------------------------------------

ARDUPILOT_EXAMPLE = {
    "timestamp": 2500.0,
    "imu": {"gyro": [0, 0, 0], "accel_body": [0, 0, -9.81]},
    "position": [0, 0, 0],
    "attitude": [0, 0, 0],
    "velocity": [0, 0, 0],
}


def reply(**changes: Any) -> StateReply:
    base: dict[str, Any] = dict(
        timestamp_s=1.5,
        gyro_rad_s=(0.1, -0.2, 0.3),
        accel_body_m_s2=(0.0, 0.0, -9.81),
        position_ned_m=(1.0, 2.0, -0.1),
        velocity_ned_m_s=(0.2, 0.0, 0.0),
        attitude_rad=(0.01, -0.02, 1.0),
        wheel_speeds_rad_s=(1.0, 1.0, 2.0, 2.0),
        wheel_torques_nm=(0.5, 0.5, -0.5, -0.5),
    )
    base.update(changes)
    return StateReply(**base)


def test_encoding_is_a_newline_framed_json_object() -> None:
    data = reply().encode()
    assert data.startswith(b"\n{") and data.endswith(b"}\n") and data.count(b"\n") == 2
    obj = json.loads(data)
    assert obj["imu"] == {"gyro": [0.1, -0.2, 0.3], "accel_body": [0.0, 0.0, -9.81]}
    assert obj["wheel_speeds_rad_s"] == [1.0, 1.0, 2.0, 2.0]
    assert "quaternion" not in obj


def test_decodes_ardupilots_example_and_keeps_extra_keys() -> None:
    text = "\n" + json.dumps({**ARDUPILOT_EXAMPLE, "rng_1": 3.5, "battery": {"voltage": 12}}) + "\n"
    state = StateReply.decode(text)
    assert state.timestamp_s == 2500.0 and state.accel_body_m_s2 == (0.0, 0.0, -9.81)
    assert state.wheel_speeds_rad_s is None
    assert dict(state.extra) == {"rng_1": 3.5, "battery": {"voltage": 12}}
    assert StateReply.decode(state.encode()) == state


vec = st.tuples(*[st.floats(allow_nan=False, allow_infinity=False)] * 3)
vec4 = st.tuples(*[st.floats(-10, 10)] * 4)


@given(st.floats(0, 1e9), vec, vec, vec, vec, st.one_of(st.none(), vec), vec4, vec4)
def test_state_round_trip(
    t: float, g: Any, a: Any, p: Any, v: Any, att: Any, w: Any, tq: Any
) -> None:
    quat = (1.0, 0.0, 0.0, 0.0) if att is None else None
    state = StateReply(t, g, a, p, v, att, quat, w, tq)
    assert StateReply.decode(state.encode()) == state


@pytest.mark.parametrize("missing", ["timestamp", "imu"])
def test_missing_mandatory_field_is_named(missing: str) -> None:
    obj = {k: v for k, v in ARDUPILOT_EXAMPLE.items() if k != missing}
    with pytest.raises(SitlProtocolError, match=missing):
        StateReply.decode(json.dumps(obj))


@pytest.mark.parametrize(
    ("obj", "message"),
    [
        ({**ARDUPILOT_EXAMPLE, "attitude": None}, "come together"),
        ({**ARDUPILOT_EXAMPLE, "attitude": [0, 0]}, "attitude_rad"),
        ({k: v for k, v in ARDUPILOT_EXAMPLE.items() if k != "attitude"}, "come together"),
        ({k: v for k, v in ARDUPILOT_EXAMPLE.items() if k != "position"}, "come together"),
        ({**ARDUPILOT_EXAMPLE, "imu": {"gyro": [0, 0, 0]}}, "imu.accel_body"),
        ({**ARDUPILOT_EXAMPLE, "imu": [1, 2]}, "imu must be an object"),
        ({**ARDUPILOT_EXAMPLE, "position": [0, 0]}, "position_ned_m must be a list of 3"),
        ({**ARDUPILOT_EXAMPLE, "velocity": [0, 0, True]}, "velocity_ned_m_s"),
        ({**ARDUPILOT_EXAMPLE, "velocity": "abc"}, "velocity_ned_m_s"),
        ({**ARDUPILOT_EXAMPLE, "wheel_speeds_rad_s": [1, 2, 3]}, "wheel_speeds_rad_s"),
        ({**ARDUPILOT_EXAMPLE, "timestamp": "1"}, "timestamp must be a number"),
        ({**ARDUPILOT_EXAMPLE, "timestamp": -1}, "timestamp_s must be finite and >= 0"),
        ({**ARDUPILOT_EXAMPLE, "quaternion": [0, 0, 0, 0]}, "quaternion must not be zero"),
    ],
)
def test_bad_fields_are_rejected(obj: dict[str, Any], message: str) -> None:
    with pytest.raises(SitlProtocolError, match=message):
        StateReply.decode(json.dumps(obj).encode())


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('{"timestamp": NaN}', "non-finite number: NaN"),
        ('{"timestamp": Infinity}', "non-finite"),
        (json.dumps(ARDUPILOT_EXAMPLE).replace("2500.0", "1e400"), "non-finite number: 1e400"),
        (json.dumps({**ARDUPILOT_EXAMPLE, "other": [1.5e999]}), "non-finite"),
        ("[1, 2]", "must be a JSON object"),
        ("{", "not JSON"),
        (b"\xff\xfe", "not JSON"),
    ],
)
def test_bad_json_is_rejected(text: str | bytes, message: str) -> None:
    with pytest.raises(SitlProtocolError, match=message):
        StateReply.decode(text)


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=3),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=3), inner),
    max_leaves=8,
)


@given(
    st.sampled_from([*ARDUPILOT_EXAMPLE, "quaternion", "wheel_torques_nm"]),
    json_values,
    st.binary(max_size=40),
)
def test_state_decoder_fails_only_with_protocol_error(key: str, value: Any, junk: bytes) -> None:
    for data in (json.dumps({**ARDUPILOT_EXAMPLE, key: value}).encode(), junk):
        with contextlib.suppress(SitlProtocolError):
            state = StateReply.decode(data)
            assert StateReply.decode(state.encode()) == state


def test_quaternion_wins_over_attitude() -> None:
    roll, pitch, yaw = 0.1, -0.2, 2.5
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    quat = (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )
    state = reply(attitude_rad=(0.0, 0.0, 0.0), quaternion=quat)
    assert state.euler_rad == pytest.approx((roll, pitch, yaw))
    assert reply().euler_rad == (0.01, -0.02, 1.0)
    only_quat = StateReply.decode(reply(attitude_rad=None, quaternion=quat).encode())
    assert only_quat.attitude_rad is None and only_quat.euler_rad == pytest.approx(
        (roll, pitch, yaw)
    )


def test_extra_may_not_shadow_protocol_keys() -> None:
    with pytest.raises(ValueError, match="position"):
        reply(extra={"position": [0, 0, 0]})


def test_exact_state_round_trips_through_json_and_refuses_malformed() -> None:
    from protocols.sitl_json import exact_state_from_json, exact_state_to_json
    from protocols.state import VehicleState

    state = VehicleState(
        0.1, (1.0, -2.0, 0.3), (0.1, 0.2, 0.0), (0.2, -0.1, 0.0), (0.0, 0.01, -0.5),
        0.05, -0.02, 3.1, (1.0, 1.1, -1.0, -0.9), (2.0, 2.5, -1.0, 0.0),
    )  # fmt: skip
    assert exact_state_from_json(json.loads(json.dumps(exact_state_to_json(state)))) == state
    broken = exact_state_to_json(state)
    del broken["yaw_rad"]
    with pytest.raises(ValueError, match="ppmc_state is malformed"):
        exact_state_from_json(broken)
    with pytest.raises(ValueError, match="wheel_speeds_rad_s"):
        exact_state_from_json(exact_state_to_json(state) | {"wheel_speeds_rad_s": [1.0, 2.0]})


def test_a_reply_without_the_truth_is_valid_and_says_so() -> None:
    sensors_only = {"timestamp": 1.0, "imu": {"gyro": [0, 0, 0], "accel_body": [0, 0, -9.8]}}
    state = StateReply.decode(json.dumps(sensors_only))
    assert not state.has_truth and state.position_ned_m is None
    assert StateReply.decode(state.encode()) == state
    assert StateReply.decode(json.dumps(ARDUPILOT_EXAMPLE)).has_truth


def _readings() -> list[Any]:
    from protocols.sensors import (
        EncoderReading,
        GroundScan,
        HeadingFix,
        ImuReading,
        PositionFix,
        SensorReading,
    )

    return [
        SensorReading(
            0.01,
            imu=ImuReading(0.01, (0.001, -0.002, 0.1 / 3), (0.1, 0.0, 9.81)),
            encoders=EncoderReading(0.01, (1.0, 1.1, 0.9, 2 / 3)),
            wheel_torques_nm=(0.5, 0.4, -0.3, 1e-17),
        ),
        SensorReading(0.02, fix=PositionFix(-0.13, (1.0, 2.0, 0.3), 0.015)),
        SensorReading(0.03, heading=HeadingFix(-0.07, 3.1, 0.0087)),
        SensorReading(0.04, ground=GroundScan(-0.06, tuple(0.01 * i - 1 / 3 for i in range(15)))),
    ]


def test_sensor_readings_round_trip_exactly_through_a_reply() -> None:
    from protocols.sitl_json import SENSORS_KEY, readings_from_json, readings_to_json

    readings = _readings()
    wire = reply(extra={SENSORS_KEY: readings_to_json(readings)}).encode()
    back, dropped = readings_from_json(StateReply.decode(wire).extra[SENSORS_KEY])
    assert back == readings and dropped == 0


def test_malformed_sensor_parts_are_dropped_and_counted_not_fatal() -> None:
    from protocols.sitl_json import readings_from_json, readings_to_json

    good = readings_to_json(_readings())
    bad = [
        good[0] | {"imu": {"time_s": 0.01, "gyro_rad_s": [0, 0], "accel_m_s2": [0, 0, 9.8]}},
        good[1] | {"fix": "here"},
        {"time_s": None, "encoders": {"time_s": 0.04, "wheel_speeds_rad_s": [1, None, 1, "x"]}},
        "not a reading",
        good[2] | {"wheel_torques_nm": [1, 2]},
        good[3] | {"ground": {"time_s": 0.0, "heights_m": [0.0] * 14}},
        good[3] | {"ground": {"time_s": 0.0, "heights_m": [0.0] * 14 + [None]}},
    ]
    readings, dropped = readings_from_json(bad)
    # dropped: the short gyro, the string fix, the string reading, the short torques and the
    # short scan; the encoders and the scan keep their shape: null and "x" become NaN for the
    # estimator and the ground hold to refuse
    assert dropped == 5
    assert len(readings) == 6
    assert readings[4].ground is None
    assert math.isnan(readings[5].ground.heights_m[-1])  # type: ignore[union-attr]
    assert readings[0].imu is None and readings[0].encoders is not None
    assert readings[1].fix is None
    assert math.isnan(readings[2].time_s)
    speeds = readings[2].encoders.wheel_speeds_rad_s  # type: ignore[union-attr]
    assert speeds[0] == 1.0 and math.isnan(speeds[1]) and math.isnan(speeds[3])
    assert readings[3].wheel_torques_nm is None and readings[3].heading is not None
    with pytest.raises(ValueError, match="must be a list"):
        readings_from_json({"imu": 1})
