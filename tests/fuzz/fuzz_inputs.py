"""Mutation fuzzing of everything the runtime parses, through the runtime's own code paths.

``python -m tests.fuzz.fuzz_inputs --count 100000 [--seed N]`` feeds COUNT mutated inputs
(bit flips, byte changes, insertions, deletions, truncation, splices and random bytes, from a
corpus of valid frames) through:

* MAVLink: pymavlink's parser, as the runtime's GCS link uses it (unsigned and with a signing
  key, and then with the runtime's ``allow_unsigned_or_setup``), then ``RoverVehicle.handle``
  for whatever parses, except SETUP_SIGNING, which goes where the runtime sends it: to
  ``setup_signing_decision``, with and without ``--accept-signing-setup``. The corpus holds
  SETUP_SIGNINGs unsigned, signed with the link's key and with another one, addressed
  elsewhere, with the all-zero key and with random bytes for key and timestamp;
  ``poll`` runs after every input;
* JSON-SITL state replies: ``StateReply.decode`` + ``state_from_reply`` (what ``SitlLink``
  does), then ``RoverVehicle.update`` for whatever decodes;
* servo packets: ``ServoPacket.decode`` (what ``ppmc-sim`` does).

Checked after every input: no exception other than the parsers' documented ones; an input
the parser refuses leaves the vehicle exactly as it was; the heartbeat keeps flowing (one per
simulated second); a SETUP_SIGNING is accepted only when addressed to the vehicle, disarmed,
and either signed with the link's key (pymavlink's ``get_signed()``) or, with no key, with
``--accept-signing-setup``. The vehicle is reset every 2000 inputs so a lucky arm or mode
change does not mask later ones. The pytest wrapper (``tests/fuzz/test_fuzz.py``) runs the
same loop.
"""

from __future__ import annotations

import argparse
import math
import random
import sys
import time
from dataclasses import dataclass, field
from typing import Any

from protocols.ftp import ftp_request
from protocols.geo import DEFAULT_ORIGIN
from protocols.mavlink import allow_unsigned, mavlink2, parse_datagram, signing_timestamp
from protocols.sitl_json import ServoPacket, SitlProtocolError, StateReply
from protocols.state import VehicleState
from runtime.signing import allow_unsigned_or_setup, setup_signing_decision
from runtime.vehicle import RoverVehicle
from runtime.vehicle_link import state_from_reply

GCS = (255, 190)
KEY = bytes(range(32))
OTHER_KEY = bytes(32 * [0x5A])


def _setup_corpus() -> list[bytes]:
    """SETUP_SIGNINGs a stranger or the operator might send: unsigned, signed with the link's
    key, signed with another key; a new key, the all-zero key (signing off), random bytes
    (key and timestamp), and one addressed to another vehicle."""
    rng = random.Random(7)
    m = mavlink2
    msgs = [
        m.MAVLink_setup_signing_message(1, 1, bytes(32 * [3]), signing_timestamp(time.time())),
        m.MAVLink_setup_signing_message(1, 0, bytes(32), 0),
        m.MAVLink_setup_signing_message(1, 1, rng.randbytes(32), rng.randrange(2**64)),
        m.MAVLink_setup_signing_message(2, 1, bytes(32 * [3]), 0),
    ]
    frames = []
    for sign_with in (None, KEY, OTHER_KEY):
        packer = mavlink2.MAVLink(None, srcSystem=GCS[0], srcComponent=GCS[1])
        if sign_with is not None:
            packer.signing.secret_key, packer.signing.sign_outgoing = sign_with, True
            packer.signing.timestamp = signing_timestamp(time.time())
        frames += [bytes(msg.pack(packer)) for msg in msgs]
    return frames


def _mavlink_corpus(signed: bool) -> list[bytes]:
    packer = mavlink2.MAVLink(None, srcSystem=GCS[0], srcComponent=GCS[1])
    if signed:
        packer.signing.secret_key, packer.signing.sign_outgoing = KEY, True
        packer.signing.timestamp = signing_timestamp(time.time())
    lat, lon, _ = DEFAULT_ORIGIN.from_enu(2.0, 1.0)
    m = mavlink2
    msgs = [
        m.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3),
        m.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
        m.MAVLink_command_long_message(1, 1, 176, 0, 1, 10, 0, 0, 0, 0, 0),
        m.MAVLink_command_long_message(1, 1, 511, 0, 33, 1e5, 0, 0, 0, 0, 0),
        m.MAVLink_command_long_message(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0),
        m.MAVLink_command_int_message(1, 1, 0, 300, 0, 0, 0, 0, 0, 0, 0, 0, 0),
        m.MAVLink_set_mode_message(1, 1, 10),
        m.MAVLink_mission_count_message(1, 1, 2, 0),
        m.MAVLink_mission_item_int_message(
            1, 1, 0, 3, 16, 0, 1, 0, 0, 0, 0, round(lat * 1e7), round(lon * 1e7), 0, 0
        ),
        m.MAVLink_mission_item_message(1, 1, 1, 3, 16, 0, 1, 0, 0, 0, 0, lat, lon, 0, 0),
        m.MAVLink_mission_request_list_message(1, 1, 0),
        m.MAVLink_mission_request_int_message(1, 1, 0, 0),
        m.MAVLink_mission_ack_message(1, 1, 0, 0),
        m.MAVLink_mission_clear_all_message(1, 1, 0),
        m.MAVLink_mission_set_current_message(1, 1, 0),
        m.MAVLink_param_request_list_message(1, 1),
        m.MAVLink_param_request_read_message(1, 1, b"WP_BOX_M", -1),
        m.MAVLink_param_set_message(1, 1, b"WP_BOX_M", 0.7, 9),
        m.MAVLink_param_set_message(1, 1, b"FS_ACTION", 1, 9),
        # GUIDED and RTL: modes, the four ways a target arrives, rally points
        m.MAVLink_command_long_message(1, 1, 176, 0, 1, 15, 0, 0, 0, 0, 0),
        m.MAVLink_command_long_message(1, 1, 176, 0, 1, 11, 0, 0, 0, 0, 0),
        m.MAVLink_command_int_message(
            1, 1, 6, 192, 0, 0, -1, 1, 0, 0, round(lat * 1e7), round(lon * 1e7), 0
        ),
        m.MAVLink_command_long_message(1, 1, 192, 0, -1, 1, 0, 0, lat, lon, 0),
        m.MAVLink_mission_item_int_message(
            1, 1, 0, 3, 16, 2, 0, 0, 0, 0, 0, round(lat * 1e7), round(lon * 1e7), 0, 0
        ),
        m.MAVLink_mission_item_message(1, 1, 0, 3, 16, 2, 0, 0, 0, 0, 0, lat, lon, 0, 0),
        m.MAVLink_set_position_target_global_int_message(
            0, 1, 1, 6, 0xDF8, round(lat * 1e7), round(lon * 1e7), 0, 0, 0, 0, 0, 0, 0, 0, 0
        ),
        m.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, 1, 0xDF8, 1.0, 2.0, 0, 0, 0, 0, 0, 0, 0, 0, 0
        ),
        m.MAVLink_mission_count_message(1, 1, 1, 2),
        m.MAVLink_mission_item_int_message(
            1, 1, 0, 3, 5100, 0, 0, 0, 0, 0, 0, round(lat * 1e7), round(lon * 1e7), 0, 2
        ),
        m.MAVLink_mission_request_list_message(1, 1, 2),
        m.MAVLink_mission_clear_all_message(1, 1, 2),
        # FENCE: a circle and a return point, FENCE_ACTION
        m.MAVLink_mission_count_message(1, 1, 2, 1),
        m.MAVLink_mission_item_int_message(
            1, 1, 0, 3, 5003, 0, 0, 5.0, 0, 0, 0, round(lat * 1e7), round(lon * 1e7), 0, 1
        ),
        m.MAVLink_mission_item_int_message(
            1, 1, 1, 3, 5000, 0, 0, 0, 0, 0, 0, round(lat * 1e7), round(lon * 1e7), 0, 1
        ),
        m.MAVLink_mission_request_list_message(1, 1, 1),
        m.MAVLink_mission_clear_all_message(1, 1, 1),
        m.MAVLink_param_set_message(1, 1, b"FENCE_ACTION", 1, 9),
        # What ground stations ask on connect: modes, protocol version, MAVLink FTP; battery
        m.MAVLink_command_long_message(1, 1, 512, 0, 435, 0, 0, 0, 0, 0, 0),
        m.MAVLink_command_long_message(1, 1, 512, 0, 435, 3, 0, 0, 0, 0, 0),
        m.MAVLink_command_long_message(1, 1, 512, 0, 436, 0, 0, 0, 0, 0, 0),
        m.MAVLink_command_long_message(1, 1, 512, 0, 147, 0, 0, 0, 0, 0, 0),
        m.MAVLink_command_long_message(1, 1, 519, 0, 1, 0, 0, 0, 0, 0, 0),
        m.MAVLink_file_transfer_protocol_message(
            0, 1, 1, ftp_request(1, 0, m.MAV_FTP_OPCODE_OPENFILERO, b"@PARAM/param.pck")
        ),
        m.MAVLink_file_transfer_protocol_message(
            0, 1, 1, ftp_request(2, 0, m.MAV_FTP_OPCODE_TERMINATESESSION)
        ),
        m.MAVLink_file_transfer_protocol_message(
            0, 1, 1, ftp_request(3, 0, m.MAV_FTP_OPCODE_BURSTREADFILE, offset=239)
        ),
        m.MAVLink_param_set_message(1, 1, b"BATT_LOW_MAH", 4999, 9),
        m.MAVLink_param_set_message(1, 1, b"BATT_FS_LOW_ACT", 1, 9),
        m.MAVLink_setup_signing_message(1, 1, KEY, 0),
        m.MAVLink_radio_status_message(200, 190, 100, 10, 20, 0, 0),
    ]
    return [bytes(msg.pack(packer)) for msg in msgs] + _setup_corpus()


def _state(t: float) -> VehicleState:
    z3, z4 = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0)
    return VehicleState(t, (0.0, 0.0, 0.1), z3, z3, z3, 0.0, 0.0, 0.0, z4, z4)


def _json_corpus() -> list[bytes]:
    from sim_vehicle.cli import state_reply  # test-only: the simulator's real encoder

    return [
        state_reply(_state(0.1), None, 9.81).encode(),
        StateReply(0.2, (0.0, 0, 0), (0, 0, -9.8), (1, 2, 0), (0, 0, 0), (0, 0, 0.3)).encode(),
    ]


def _servo_corpus() -> list[bytes]:
    return [
        ServoPacket.from_commands(0.5, -0.5, 10, 7).encode(),
        ServoPacket(10, 1, tuple([1500] * 32)).encode(),
    ]


def mutate(rng: random.Random, data: bytes, corpus: list[bytes]) -> bytes:
    """One of a handful of classic mutations (AFL's havoc stage, much simplified)."""
    b = bytearray(data)
    for _ in range(rng.choice((1, 1, 1, 2, 4))):
        op = rng.randrange(9)
        if op == 0 and b:
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
        elif op == 1 and b:
            b[rng.randrange(len(b))] = rng.choice((0, 0xFF, 0x7F, 0x80, rng.randrange(256)))
        elif op == 2:
            b.insert(rng.randrange(len(b) + 1), rng.randrange(256))
        elif op == 3 and b:
            del b[rng.randrange(len(b))]
        elif op == 4 and b:
            del b[rng.randrange(len(b)) :]
        elif op == 5:
            other = rng.choice(corpus)
            cut = rng.randrange(len(other) + 1)
            b = b[: rng.randrange(len(b) + 1)] + bytearray(other[cut:])
        elif op == 6:
            b = bytearray(rng.randbytes(rng.randrange(1, 300)))
        elif op == 7 and len(b) > 4:
            i = rng.randrange(len(b) - 4)
            b[i : i + 4] = rng.choice((b"\xff\xff\xff\x7f", b"\x00\x00\xc0\x7f", b"NaN,"))
        elif op == 8:  # whole frames glued into one datagram
            b += b"".join(rng.choice(corpus) for _ in range(rng.choice((1, 1, 2))))
    return bytes(b)


@dataclass
class FuzzReport:
    inputs: int = 0
    mavlink_messages: int = 0
    mavlink_rejected: int = 0
    states_accepted: int = 0
    states_rejected: int = 0
    servo_accepted: int = 0
    servo_rejected: int = 0
    heartbeats: int = 0
    split_datagrams: int = 0
    setup_accepted: int = 0
    setup_refused: int = 0
    seconds: float = 0.0
    by_target: dict[str, int] = field(default_factory=dict)


def _snapshot(v: RoverVehicle) -> tuple[Any, ...]:
    return (v.mode, v.armed, v.mission_server.mission, dict(v.params), v.executor.state,
            v.mission_server.state, v.state, v.target.state, v.target.waypoints, v.rally,
            v.mission_server.items(mavlink2.MAV_MISSION_TYPE_RALLY), v.fence,
            v.mission_server.items(mavlink2.MAV_MISSION_TYPE_FENCE), v.battery.capacity_mah,
            v.battery.consumed_mah)  # fmt: skip


def _judge_setup(
    msg: Any, armed: bool, key_set: bool, accept_setup: bool, report: FuzzReport
) -> None:
    """The runtime's SETUP_SIGNING policy on one fuzzed message, and what it may accept."""
    decision = setup_signing_decision(msg, 1, 1, armed, key_set, accept_setup=accept_setup)
    if not decision.accept:
        report.setup_refused += 1
        return
    report.setup_accepted += 1
    assert not armed and msg.target_system == 1 and msg.target_component in (0, 1)
    assert msg.get_signed() if key_set else accept_setup, "a SETUP_SIGNING got in unchecked"


def run(count: int, seed: int = 0) -> FuzzReport:
    rng = random.Random(seed)
    plain, signed = _mavlink_corpus(False), _mavlink_corpus(True)
    json_corpus, servo_corpus = _json_corpus(), _servo_corpus()
    report = FuzzReport()
    started = time.perf_counter()
    now = 0.0
    vehicle = RoverVehicle()
    parser: Any = None
    next_beat = 0.0
    for i in range(count):
        if i % 2000 == 0:
            vehicle = RoverVehicle()
            use_key = (i // 2000) % 2 == 1
            accept_setup = (i // 4000) % 2 == 1  # --accept-signing-setup, with and without a key
            parser = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
            parser.robust_parsing = True  # as mavutil's connections, the runtime's, set it
            if use_key:
                parser.signing.secret_key = KEY
                # Every other keyed block as the runtime's link: SETUP_SIGNING let through.
                runtime_link = (i // 8000) % 2 == 1
                callback = allow_unsigned_or_setup if runtime_link else allow_unsigned
                parser.signing.allow_unsigned_callback = callback
                parser.signing.timestamp = signing_timestamp(time.time())
            corpus = signed if use_key else plain
            next_beat = now
        now += 0.05
        target = rng.choices(("mavlink", "json", "servo"), (6, 3, 1))[0]
        report.by_target[target] = report.by_target.get(target, 0) + 1
        before = _snapshot(vehicle)
        if target == "mavlink":
            data = mutate(rng, rng.choice(corpus), corpus)
            datagrams = [data]
            if len(data) > 1 and rng.random() < 0.1:  # one frame split across two datagrams
                cut = rng.randrange(1, len(data))
                datagrams = [data[:cut], data[cut:]]
                report.split_datagrams += 1
            msgs = []
            for datagram in datagrams:
                parsed = parse_datagram(parser, datagram)  # as the runtime's link parses them
                for msg in parsed:
                    if msg.get_type() != "BAD_DATA":
                        assert bytes(msg.get_msgbuf()) in datagram, "a frame spanned datagrams"
                msgs += parsed
            good = [m for m in msgs if m.get_type() != "BAD_DATA"]
            report.mavlink_rejected += len(msgs) - len(good)
            if not good:
                assert _snapshot(vehicle) == before, "a refused frame changed the vehicle"
            for msg in good:
                report.mavlink_messages += 1
                if msg.get_type() == "SETUP_SIGNING":
                    _judge_setup(msg, vehicle.armed, use_key, accept_setup, report)
                else:
                    vehicle.handle(msg, now)
        elif target == "json":
            data = mutate(rng, rng.choice(json_corpus), json_corpus)
            try:
                state = state_from_reply(StateReply.decode(data))
            except (SitlProtocolError, ValueError):
                report.states_rejected += 1
                assert _snapshot(vehicle) == before
            else:
                report.states_accepted += 1
                if state is not None:  # a reply of sensors only carries no state
                    assert all(math.isfinite(v) for v in state.position_m)
                    vehicle.update(state, now)
        else:
            data = mutate(rng, rng.choice(servo_corpus), servo_corpus)
            try:
                packet = ServoPacket.decode(data)
            except (SitlProtocolError, ValueError):
                report.servo_rejected += 1
            else:
                report.servo_accepted += 1
                assert -1.0 <= packet.left_command <= 1.0 and -1.0 <= packet.right_command <= 1.0
        beats = [m for m in vehicle.poll(now) if m.get_type() == "HEARTBEAT"]
        report.heartbeats += len(beats)
        if beats:
            next_beat = now + vehicle.settings.heartbeat_interval_s
        assert now < next_beat + vehicle.settings.heartbeat_interval_s + 0.1, "heartbeat stopped"
        report.inputs += 1
    report.seconds = time.perf_counter() - started
    return report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    parser.add_argument("--count", type=int, default=100_000, help="inputs to feed")
    parser.add_argument("--seed", type=int, default=0, help="random seed")
    args = parser.parse_args(argv)
    report = run(args.count, args.seed)
    print(report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
