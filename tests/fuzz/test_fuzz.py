"""Fuzzed input against the runtime's parsers and state machines.

* ``test_100k_mutated_inputs``: the loop of ``tests/fuzz/fuzz_inputs.py`` over 100 000 mutated
  MAVLink frames (plain and signed, frames glued in one datagram and cut across two), JSON
  state replies and servo packets.
* hypothesis: well-formed MAVLink messages with arbitrary field values (what survives the CRC
  and reaches the state machines), SETUP_SIGNINGs with arbitrary fields, unsigned or signed
  with the key or another one, against the signing policy, and invalid mission items, each of
  which must get its MAV_MISSION_RESULT and leave the stored mission as it was.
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
        st.sampled_from([176, 224, 300, 400, 410, 511, 512, 520, 0, 65535]), u8,
        f32, f32, f32, f32, f32, f32, f32,
    ),
    st.builds(
        mavlink2.MAVLink_command_int_message, TARGET, TARGET, u8,
        st.sampled_from([176, 224, 300, 400, 512]), u8, u8, f32, f32, f32, f32, i32, i32, f32,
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
        st.sampled_from([b"WP_BOX_M", b"FS_LINK_TIMEOUT", b"FENCE_RADIUS", b"X" * 16, b""]),
        f32, u8,
    ),
    st.builds(mavlink2.MAVLink_param_request_read_message, TARGET, TARGET, st.just(b""),
              st.integers(-1, 100)),
    st.builds(mavlink2.MAVLink_heartbeat_message, u8, u8, u8, st.integers(0, 2**32 - 1), u8, u8),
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
         z: float = 0.0, p1: float = 0.0) -> Any:  # fmt: skip
    lat, lon, _ = DEFAULT_ORIGIN.from_enu(1.0, 1.0)
    x = round(lat * 1e7) if x is None else x
    y = round(lon * 1e7) if y is None else y
    return mavlink2.MAVLink_mission_item_int_message(
        1, 1, seq, frame, command, 0, 1, p1, 0, 0, 0, x, y, z, 0
    )


def lat_e7(north_m: float) -> int:
    return round(DEFAULT_ORIGIN.from_enu(0.0, north_m)[0] * 1e7)


def lon_e7(east_m: float) -> int:
    return round(DEFAULT_ORIGIN.from_enu(east_m, 0.0)[1] * 1e7)


INVALID = st.one_of(
    st.tuples(st.just(2), st.builds(item, st.just(1), frame=st.sampled_from([1, 2, 4, 7, 12, 99]))),
    st.tuples(
        st.just(3), st.builds(item, st.just(1), command=st.sampled_from([17, 21, 22, 177, 999]))
    ),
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
