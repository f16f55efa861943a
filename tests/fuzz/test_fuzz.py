"""Fuzzed input against the runtime's parsers and state machines.

* ``test_100k_mutated_inputs``: the loop of ``tests/fuzz/fuzz_inputs.py`` over 100 000 mutated
  MAVLink frames (plain and signed, frames glued in one datagram and cut across two), JSON
  state replies and servo packets.
* hypothesis: well-formed MAVLink messages with arbitrary field values (what survives the CRC
  and reaches the state machines), SETUP_SIGNINGs with arbitrary fields, unsigned or signed
  with the key or another one, against the signing policy, and invalid mission items, each of
  which must get its MAV_MISSION_RESULT and leave the stored mission as it was, and GUIDED
  targets with bad fields (NaN, out-of-range lat/lon, unknown frames), each refused with its
  MAV_RESULT, MAV_MISSION_RESULT or STATUSTEXT and nothing changed.
"""

from __future__ import annotations

import math
import time
from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st

from protocols.geo import DEFAULT_ORIGIN
from protocols.mavlink import mavlink2, signing_timestamp
from runtime.signing import allow_unsigned_or_setup, setup_signing_decision
from runtime.vehicle import RoverVehicle
from tests.fuzz.fuzz_inputs import KEY, run
from tests.runtime.test_vehicle import of, state, upload, wire

FUZZ_COUNT = 100_000


def test_100k_mutated_inputs() -> None:
    report = run(FUZZ_COUNT, seed=1)
    print(f"\n{report}")
    assert report.inputs == FUZZ_COUNT
    # The mutations reach past the parsers, and the parsers refuse most of them.
    assert report.mavlink_messages > 1000 and report.mavlink_rejected > 10 * 1000
    assert report.states_accepted > 100 and report.states_rejected > 1000
    assert report.servo_accepted > 100 and report.servo_rejected > 1000
    assert report.split_datagrams > 1000  # frames cut across two datagrams, parsed apart
    # SETUP_SIGNINGs reach the policy; it accepts some (run() checks each was allowed to be).
    assert report.setup_accepted > 10 and report.setup_refused > 100
    # One per simulated second, each up to one 0.05 s step late (the vehicle polls per input).
    assert report.heartbeats >= FUZZ_COUNT * 0.05 / 1.05


f32 = st.floats(width=32, allow_nan=True, allow_infinity=True)
u8, u16 = st.integers(0, 255), st.integers(0, 65535)
i32 = st.integers(-(2**31), 2**31 - 1)
TARGET = st.sampled_from([0, 1, 2, 255])

MESSAGES = st.one_of(
    st.builds(
        mavlink2.MAVLink_command_long_message, TARGET, TARGET,
        st.sampled_from([176, 192, 224, 300, 400, 410, 511, 512, 519, 520, 0, 65535]), u8,
        f32, f32, f32, f32, f32, f32, f32,
    ),
    st.builds(
        mavlink2.MAVLink_command_int_message, TARGET, TARGET, u8,
        st.sampled_from([176, 192, 224, 300, 400, 512]), u8, u8, f32, f32, f32, f32, i32, i32,
        f32,
    ),
    st.builds(
        mavlink2.MAVLink_mission_item_message, TARGET, TARGET, u16, u8, u16, u8, u8,
        f32, f32, f32, f32, f32, f32, f32, u8,
    ),
    st.builds(
        mavlink2.MAVLink_set_position_target_global_int_message, u16, TARGET, TARGET, u8, u16,
        i32, i32, f32, f32, f32, f32, f32, f32, f32, f32, f32,
    ),
    st.builds(
        mavlink2.MAVLink_set_position_target_local_ned_message, u16, TARGET, TARGET, u8, u16,
        f32, f32, f32, f32, f32, f32, f32, f32, f32, f32, f32,
    ),
    st.builds(mavlink2.MAVLink_set_mode_message, TARGET, u8, st.integers(0, 2**32 - 1)),
    st.builds(mavlink2.MAVLink_mission_count_message, TARGET, TARGET, u16, u8),
    st.builds(
        mavlink2.MAVLink_mission_item_int_message, TARGET, TARGET, u16, u8, u16, u8, u8,
        f32, f32, f32, f32, i32, i32, f32, u8,
    ),
    st.builds(mavlink2.MAVLink_mission_request_int_message, TARGET, TARGET, u16, u8),
    st.builds(mavlink2.MAVLink_mission_ack_message, TARGET, TARGET, u8, u8),
    st.builds(mavlink2.MAVLink_mission_set_current_message, TARGET, TARGET, u16),
    st.builds(
        mavlink2.MAVLink_param_set_message, TARGET, TARGET,
        st.sampled_from(
            [b"WP_BOX_M", b"FS_LINK_TIMEOUT", b"FENCE_RADIUS", b"FS_ACTION", b"X" * 16, b"",
             b"BATT_CAPACITY", b"BATT_LOW_MAH", b"BATT_FS_LOW_ACT"]
        ),
        f32, u8,
    ),
    st.builds(mavlink2.MAVLink_param_request_read_message, TARGET, TARGET, st.just(b""),
              st.integers(-1, 100)),
    st.builds(mavlink2.MAVLink_heartbeat_message, u8, u8, u8, st.integers(0, 2**32 - 1), u8, u8),
    st.builds(mavlink2.MAVLink_file_transfer_protocol_message, u8, TARGET, TARGET,
              st.lists(u8, min_size=251, max_size=251)),
)  # fmt: skip


@settings(max_examples=400, deadline=None)
@given(st.lists(MESSAGES, min_size=1, max_size=8))
def test_arbitrary_well_formed_messages_never_break_the_vehicle(msgs: list[Any]) -> None:
    v = RoverVehicle()
    v.update(state(), 0.0)
    now = 0.0
    for msg in msgs:
        now += 0.3
        v.handle(wire(msg), now)
        v.update(state(t=now), now)
    assert of(v.poll(now + 1.0), "HEARTBEAT")
    for name, value in v.params.items():  # nothing out of range got in
        spec = next(p for p in v.settings.parameters if p.name == name)
        assert spec.low <= value <= spec.high and math.isfinite(value)
        assert value.is_integer() or not spec.integer


SIGNERS = st.sampled_from([None, "key", "other"])


@settings(max_examples=300, deadline=None)
@given(
    TARGET, TARGET, st.binary(min_size=32, max_size=32) | st.just(bytes(32)),
    st.integers(0, 2**64 - 1), SIGNERS, st.booleans(), st.booleans(),
)  # fmt: skip
def test_setup_signing_gets_in_only_signed_or_when_allowed(
    target: int, component: int, new_key: bytes, stamp: int, signer: str | None,
    armed: bool, accept_setup: bool,
) -> None:  # fmt: skip
    """Any SETUP_SIGNING, through the runtime's parser and policy: with a key it is taken
    only when signed with that key, without one only with --accept-signing-setup, never while
    armed or addressed elsewhere, and the all-zero key only turns an existing key off."""
    sender = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    if signer is not None:
        sender.signing.secret_key = KEY if signer == "key" else bytes(32 * [0x5A])
        sender.signing.sign_outgoing = True
        sender.signing.timestamp = signing_timestamp(time.time())
    frame = bytes(mavlink2.MAVLink_setup_signing_message(target, component, new_key, stamp)
                  .pack(sender))  # fmt: skip
    for key_set in (False, True):
        parser = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        if key_set:
            parser.signing.secret_key = KEY
            parser.signing.allow_unsigned_callback = allow_unsigned_or_setup
            parser.signing.timestamp = signing_timestamp(time.time())
        (msg,) = parser.parse_buffer(bytearray(frame)) or []
        assert msg.get_type() == "SETUP_SIGNING"  # whatever its signature: the policy judges
        decision = setup_signing_decision(msg, 1, 1, armed, key_set, accept_setup=accept_setup)
        allowed = (signer == "key") if key_set else accept_setup
        expected = (
            allowed and not armed and target == 1 and component in (0, 1)
            and (key_set or new_key != bytes(32))
        )  # fmt: skip
        assert decision.accept == expected, (decision, key_set)
        if decision.accept:
            assert decision.key == (None if new_key == bytes(32) else new_key)


def item(seq: int, frame: int = 3, command: int = 16, x: int | None = None, y: int | None = None,
         z: float = 0.0, p1: float = 0.0, p2: float = 0.0) -> Any:  # fmt: skip
    lat, lon, _ = DEFAULT_ORIGIN.from_enu(1.0, 1.0)
    x = round(lat * 1e7) if x is None else x
    y = round(lon * 1e7) if y is None else y
    return mavlink2.MAVLink_mission_item_int_message(
        1, 1, seq, frame, command, 0, 1, p1, p2, 0, 0, x, y, z, 0
    )


def lat_e7(north_m: float) -> int:
    return round(DEFAULT_ORIGIN.from_enu(0.0, north_m)[0] * 1e7)


def lon_e7(east_m: float) -> int:
    return round(DEFAULT_ORIGIN.from_enu(east_m, 0.0)[1] * 1e7)


INVALID = st.one_of(
    st.tuples(st.just(2), st.builds(item, st.just(1), frame=st.sampled_from([1, 2, 4, 7, 12, 99]))),
    st.tuples(
        st.just(3), st.builds(item, st.just(1), command=st.sampled_from([17, 21, 22, 31, 999]))
    ),
    # hold and delay times < 0; DO_JUMP to itself, past the end, to a fraction, repeat < 0
    st.tuples(st.just(6), st.builds(item, st.just(1), command=st.sampled_from([16, 19, 112]),
                                    p1=st.floats(-1e9, -1e-3))),
    st.tuples(st.just(6), st.builds(item, st.just(1), command=st.just(177),
                                    p1=st.sampled_from([1.0, 2.0, 7.0, 0.5, -1.0, math.nan]))),
    st.tuples(st.just(7), st.builds(item, st.just(1), command=st.just(177), p1=st.just(0.0),
                                    p2=st.sampled_from([-1.0, 0.5, 10_001.0, math.nan]))),
    st.tuples(st.just(6), st.builds(item, st.just(1), p1=st.sampled_from([math.inf, -math.inf]))),
    st.tuples(st.just(12), st.builds(item, st.just(1), z=st.sampled_from([math.nan, math.inf]))),
    st.tuples(st.just(10), st.builds(item, st.just(1), x=st.integers(900_000_001, 2**31 - 1))),
    st.tuples(st.just(11), st.builds(item, st.just(1), y=st.integers(-(2**31), -1_800_000_001))),
    st.tuples(st.just(10), st.builds(item, st.just(1), x=st.floats(20.5, 5000).map(lat_e7))),
    st.tuples(st.just(11), st.builds(item, st.just(1), y=st.floats(-5000, -20.5).map(lon_e7))),
)  # fmt: skip


@settings(max_examples=300, deadline=None)
@given(INVALID)
def test_invalid_mission_items_get_their_result_and_change_nothing(case: tuple[int, Any]) -> None:
    expected, bad = case
    v = RoverVehicle()
    assert upload(v, [(3.0, 0.0)]) == 0
    before, before_id = v.mission_server.mission, v.mission_server.mission_id
    out = v.handle(wire(mavlink2.MAVLink_mission_count_message(1, 1, 2, 0)), 1.0)
    out = v.handle(wire(item(0)), 1.0)
    assert of(out, "MISSION_REQUEST_INT")[0].seq == 1
    (ack,) = of(v.handle(wire(bad), 1.1), "MISSION_ACK")
    assert ack.type == expected
    assert v.mission_server.mission == before and v.mission_server.mission_id == before_id
    assert [w.seq for w in v.executor.waypoints] == [0]


def _guided_snapshot(v: RoverVehicle) -> tuple[Any, ...]:
    return (v.mode, v.armed, v.target.state, v.target.waypoints, v.executor.state,
            v.mission_server.mission)  # fmt: skip


def _guided_vehicle() -> RoverVehicle:
    """Armed, in GUIDED, driving to a target at (1, 1) that a refusal must leave alone."""
    v = RoverVehicle()
    v.update(state(), 0.0)
    lat, lon, _ = DEFAULT_ORIGIN.from_enu(1.0, 1.0)
    v.handle(wire(mavlink2.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)), 0.0)
    reposition = mavlink2.MAVLink_command_int_message(
        1, 1, 6, 192, 0, 0, -1, 1, 0, 0, round(lat * 1e7), round(lon * 1e7), 0
    )
    assert of(v.handle(wire(reposition), 0.0), "COMMAND_ACK")[0].result == 0
    assert v.guidance(0.0) is not None
    return v


GLOBAL = frozenset({0, 3, 5, 6, 10, 11})
BAD_FRAME = st.integers(0, 255).filter(lambda f: f not in GLOBAL)
BAD_LAT = st.one_of(st.integers(900_000_001, 2**31 - 1), st.integers(-(2**31), -900_000_001))
BAD_LON = st.one_of(st.integers(1_800_000_001, 2**31 - 1), st.integers(-(2**31), -1_800_000_001))
OK_LAT, OK_LON = st.just(lat_e7(1.0)), st.just(lon_e7(1.0))
BAD_GLOBAL = st.one_of(
    st.tuples(BAD_FRAME, OK_LAT, OK_LON),
    st.tuples(st.sampled_from(sorted(GLOBAL)), BAD_LAT, OK_LON | BAD_LON),
    st.tuples(st.sampled_from(sorted(GLOBAL)), OK_LAT, BAD_LON),
    st.tuples(st.just(6), st.floats(20.5, 5000).map(lat_e7), OK_LON),  # off the map
)


@settings(max_examples=200, deadline=None)
@given(BAD_GLOBAL)
def test_bad_global_targets_are_refused_and_change_nothing(case: tuple[int, int, int]) -> None:
    """The same bad (frame, lat, lon) as DO_REPOSITION (DENIED), as SET_POSITION_TARGET_GLOBAL_INT
    (a STATUSTEXT: it has no ack) and as a MISSION_ITEM_INT current = 2 (a MISSION_ACK error)."""
    frame, lat, lon = case
    v = _guided_vehicle()
    before = _guided_snapshot(v)
    reposition = mavlink2.MAVLink_command_int_message(
        1, 1, frame, 192, 0, 0, -1, 1, 0, 0, lat, lon, 0
    )
    assert of(v.handle(wire(reposition), 0.1), "COMMAND_ACK")[0].result == 2  # DENIED
    target = mavlink2.MAVLink_set_position_target_global_int_message(
        0, 1, 1, frame, 0xDF8, lat, lon, 0, 0, 0, 0, 0, 0, 0, 0, 0
    )
    assert [m.get_type() for m in v.handle(wire(target), 0.1)] == ["STATUSTEXT"]
    guided = mavlink2.MAVLink_mission_item_int_message(
        1, 1, 0, frame, 16, 2, 0, 0, 0, 0, 0, lat, lon, 0, 0
    )
    (ack,) = of(v.handle(wire(guided), 0.1), "MISSION_ACK")
    assert ack.type in (2, 10, 11, 14)  # UNSUPPORTED_FRAME, INVALID_PARAM5_X / 6_Y, DENIED
    assert _guided_snapshot(v) == before


BAD_XY = st.floats(allow_nan=True, allow_infinity=True, width=32).filter(
    lambda f: not math.isfinite(f) or abs(f) > 21
)


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 255), BAD_XY, st.floats(-5, 5, width=32), st.booleans())
def test_bad_local_targets_are_refused_and_change_nothing(
    frame: int, bad: float, good: float, swap: bool
) -> None:
    """SET_POSITION_TARGET_LOCAL_NED with a NaN, infinite or off-the-map x or y, in any frame."""
    v = _guided_vehicle()
    before = _guided_snapshot(v)
    x, y = (good, bad) if swap else (bad, good)
    msg = mavlink2.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, frame, 0xDF8, x, y, 0, 0, 0, 0, 0, 0, 0, 0, 0
    )
    assert [m.get_type() for m in v.handle(wire(msg), 0.1)] == ["STATUSTEXT"]
    assert _guided_snapshot(v) == before
