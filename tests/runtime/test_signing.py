"""MAVLink 2 signing: key files, the SETUP_SIGNING policy, and real processes with and without
the key (ppmc-runtime + ppmc-gcs; MAVProxy's ``signing setup`` is in tests/test_mavproxy.py)."""

from __future__ import annotations

import hashlib
import json
import os
import socket
import subprocess
import time
from pathlib import Path
from typing import Any

import pytest

import ground_station  # noqa: F401  (MAVLink 2 before pymavlink.mavutil loads)
from protocols.mavlink import (
    SigningKeyError,
    allow_unsigned,
    mavlink2,
    parse_signing_key,
    read_signing_key,
    signing_timestamp,
)
from runtime.persist import StateStore
from runtime.signing import (
    RESTART_MARGIN,
    LinkSigning,
    SetupRefusals,
    setup_signing_decision,
)
from sim_vehicle.stack import Gcs, free_udp_port, stack, start_runtime, stop
from tests.ground_station.helpers import run_gcs

from pymavlink import mavutil  # isort: skip

KEY = hashlib.sha256(b"correct horse").digest()
FAST = ("--timeout", "8", "--reply-timeout", "0.3", "--retries", "3", "--plain")


def key_file(path: Path, text: str, mode: int = 0o600) -> Path:
    path.write_text(text)
    path.chmod(mode)
    return path


def test_key_files_hex_or_passphrase(tmp_path: Path) -> None:
    assert read_signing_key(key_file(tmp_path / "p", "correct horse\n")) == KEY
    assert read_signing_key(key_file(tmp_path / "h", KEY.hex())) == KEY
    assert parse_signing_key(b"correct horse") == KEY  # MAVProxy's passphrase_to_key


@pytest.mark.parametrize(
    ("text", "mode", "why"),
    [
        ("correct horse", 0o644, "accessible by group/others"),
        ("correct horse", 0o640, "accessible by group/others"),
        ("", 0o600, "is empty"),
        ("0" * 64, 0o600, "all-zero key"),
        ("one\ntwo\n", 0o600, "one line"),
    ],
)
def test_bad_key_files_are_refused_without_showing_the_key(
    tmp_path: Path, text: str, mode: int, why: str
) -> None:
    with pytest.raises(SigningKeyError, match=why) as error:
        read_signing_key(key_file(tmp_path / "k", text, mode))
    assert "horse" not in str(error.value)


def test_missing_key_file(tmp_path: Path) -> None:
    with pytest.raises(SigningKeyError, match="No such file"):
        read_signing_key(tmp_path / "nope")


def parsed(msg: Any, key: bytes | None = None, timestamp: int | None = None) -> Any:
    sender = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    if key is not None:
        sender.signing.secret_key, sender.signing.sign_outgoing = key, True
        now = signing_timestamp(time.time())
        sender.signing.timestamp = now if timestamp is None else timestamp
    receiver = mavlink2.MAVLink(None)
    if key is not None:  # only a receiver holding the key can tell a message was signed
        receiver.signing.secret_key = key
    return receiver.decode(bytearray(msg.pack(sender)))


def setup_msg(key: bytes, signed_with: bytes | None = None) -> Any:
    return parsed(mavlink2.MAVLink_setup_signing_message(1, 1, key, 0), signed_with)


def test_setup_signing_policy() -> None:
    new = bytes(range(32))

    def decide(msg: Any, sysid: int = 1, *, armed: bool = False, key_set: bool = False,
               accept_setup: bool = False) -> Any:  # fmt: skip
        return setup_signing_decision(msg, sysid, 1, armed, key_set, accept_setup=accept_setup)

    first = decide(setup_msg(new), accept_setup=True)  # provisioning: --accept-signing-setup
    assert first.accept and first.key == new
    refused = [
        decide(setup_msg(new)),  # a stranger's unsigned key: off by default
        decide(setup_msg(new), armed=True, accept_setup=True),
        decide(setup_msg(new), key_set=True, accept_setup=True),  # not signed with the key
        decide(setup_msg(new, KEY), armed=True, key_set=True),  # signed, but armed
        decide(setup_msg(new), 2, accept_setup=True),
        decide(setup_msg(bytes(32)), accept_setup=True),
    ]
    assert [d.reason for d in refused] == [
        "no --accept-signing-setup", "vehicle armed", "not signed with our key",
        "vehicle armed", "not addressed to us", "signing already off",
    ]  # fmt: skip
    assert not any(d.accept for d in refused)
    rekey = decide(setup_msg(new, KEY), key_set=True)
    assert rekey.accept and rekey.key == new
    off = decide(setup_msg(bytes(32), KEY), key_set=True)
    assert off.accept and off.key is None


def test_refusals_are_reported_once_per_burst() -> None:
    """The first refusal at once, then at most one every REPORT_INTERVAL_S while they keep
    coming, each with the count so far; a new burst after a quiet spell is reported at once."""
    refusals = SetupRefusals()
    texts = [refusals.refuse("vehicle armed", 100.0 + 0.01 * i) for i in range(1000)]  # 10 s
    reported = [t for t in texts if t is not None]
    assert reported == [
        "Key setup refused: vehicle armed",
        "Key setup refused x501: vehicle armed",
    ]
    assert refusals.count == 1000
    assert refusals.refuse("vehicle armed", 200.0) == "Key setup refused x1001: vehicle armed"
    with pytest.raises(ValueError, match="got 0"):
        SetupRefusals(0)


def test_every_setup_signing_reaches_the_policy_and_only_a_signed_one_rekeys(
    tmp_path: Path,
) -> None:
    """On a signed link pymavlink lets SETUP_SIGNING through whatever its signature, so each
    refusal is counted; ``get_signed()`` is True only for one signed with the current key."""
    conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", dialect="common")
    try:
        store = StateStore(tmp_path)
        signing = LinkSigning(conn, store, KEY, None, accept_setup=True)
        new = bytes(range(32))
        sender = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        setup = mavlink2.MAVLink_setup_signing_message(1, 1, new, 0)

        def feed(data: bytes) -> tuple[Any, str | None]:
            (msg,) = conn.mav.parse_buffer(bytearray(data)) or []
            assert msg.get_type() == "SETUP_SIGNING"
            decision, text = signing.handle_setup(msg, 1, 1, False, 0.0)
            return decision, text

        unsigned, text = feed(bytes(setup.pack(sender)))
        assert not unsigned.accept and text == "Key setup refused: not signed with our key"
        sender.signing.secret_key, sender.signing.sign_outgoing = bytes(32 * [7]), True
        sender.signing.timestamp = signing_timestamp(time.time())
        wrong, text = feed(bytes(setup.pack(sender)))
        assert not wrong.accept and text is None  # inside the burst: counted, not reported
        assert signing.refusals.count == 2 and not store.key_path.exists()
        sender.signing.secret_key = KEY
        good = bytes(setup.pack(sender))
        rekey, text = feed(good)
        assert rekey.accept and text == "Signing key set" and signing.key == new
        assert store.key_path.read_text().strip() == new.hex()
        replay, _ = feed(good)  # signed with the old key, and old
        assert not replay.accept and signing.key == new
    finally:
        conn.close()


def test_link_rejects_unsigned_wrong_key_and_replays_but_not_radio_status(tmp_path: Path) -> None:
    conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", dialect="common")
    try:
        store = StateStore(tmp_path)
        signing = LinkSigning(conn, store, KEY, None)
        mav = conn.mav
        hb = mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)

        def feed(data: bytes) -> str:
            msgs = mav.parse_buffer(bytearray(data)) or []
            (msg,) = msgs
            signing.count_rejected(msg)
            return str(msg.get_type())

        sender = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        unsigned = bytes(hb.pack(sender))
        assert feed(unsigned) == "BAD_DATA"
        radio = mavlink2.MAVLink_radio_status_message(200, 190, 100, 10, 20, 0, 0)
        assert feed(bytes(radio.pack(sender))) == "RADIO_STATUS"
        sender.signing.secret_key, sender.signing.sign_outgoing = bytes(32 * [7]), True
        sender.signing.timestamp = signing_timestamp(time.time())
        assert feed(bytes(hb.pack(sender))) == "BAD_DATA"  # wrong key
        sender.signing.secret_key = KEY
        good = bytes(hb.pack(sender))
        assert feed(good) == "HEARTBEAT"
        assert feed(good) == "BAD_DATA"  # the same bytes again: a replay
        assert signing.rejected == 3
        assert allow_unsigned(mav, 109) and not allow_unsigned(mav, 0)
        signing.tick(0.0, force=True)
        saved = json.loads(store.signing_path.read_text())["timestamp"]
        assert saved >= signing_timestamp(time.time()) - 100_000  # within a second of now
    finally:
        conn.close()


def test_restart_continues_above_the_saved_timestamp(tmp_path: Path) -> None:
    store = StateStore(tmp_path)
    future = signing_timestamp(time.time()) + 100_000 * 86_400  # a clock that was a day ahead
    store.save_signing_timestamp(future)
    conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", dialect="common")
    try:
        LinkSigning(conn, store, KEY, None)
        assert conn.mav.signing.timestamp == future + RESTART_MARGIN
    finally:
        conn.close()


@pytest.mark.slow
def test_runtime_and_gcs_with_signing(p_controller_onnx: Path, tmp_path: Path) -> None:
    """Same key: commands work. No key, or another key: every request is rejected (and
    counted), so the GCS times out. A key file others can read: the runtime refuses to start."""
    key = key_file(tmp_path / "key", "correct horse\n")
    other = key_file(tmp_path / "other", "battery staple\n")
    state = tmp_path / "state"
    port = free_udp_port()
    proc = start_runtime(
        p_controller_onnx, free_udp_port(), port, "--state-dir", str(state), "--signing-key",
        str(key),
    )  # fmt: skip
    try:
        ok = run_gcs(port, *FAST, "--signing-key", str(key), "upload", "--local", "2,0 2,2")
        assert ok.returncode == 0, ok.stderr
        unsigned = run_gcs(port, *FAST, "download")
        assert unsigned.returncode == 3 and "download timed out" in unsigned.stderr
        wrong = run_gcs(port, *FAST, "--signing-key", str(other), "download")
        assert wrong.returncode == 3, wrong.stderr
        again = run_gcs(port, *FAST, "--signing-key", str(key), "download")
        assert again.returncode == 0 and "2 items" not in again.stderr, again.stderr
    finally:
        code, out, err = stop(proc)
    assert code == 0, err
    rejected = [line for line in err.splitlines() if "messages rejected in all" in line]
    assert rejected and int(rejected[0].split()[2]) >= 4, err
    assert "horse" not in out + err and KEY.hex() not in out + err
    assert json.loads((state / "signing.json").read_text())["timestamp"] > 0
    key.chmod(0o644)
    refused = subprocess.run(
        [*start_runtime_argv(p_controller_onnx, key, state)], capture_output=True, text=True,
        timeout=60, env=os.environ | {"MAVLINK20": "1"},
    )  # fmt: skip
    assert refused.returncode == 2 and len(refused.stderr.strip().splitlines()) == 1
    assert "chmod 600" in refused.stderr and "horse" not in refused.stderr


def start_runtime_argv(model: Path, key: Path, state: Path) -> list[str]:
    from tests.ground_station.helpers import BIN

    return [str(BIN / "ppmc-runtime"), "--model", str(model), "--signing-key", str(key),
            "--state-dir", str(state)]  # fmt: skip


@pytest.mark.slow
def test_a_replayed_command_is_refused_after_a_restart(
    p_controller_onnx: Path, tmp_path: Path
) -> None:
    """A signed MISSION_CLEAR_ALL is recorded as it goes to the runtime; after a restart the
    same bytes are refused (the saved timestamp puts them more than a minute in the past),
    whatever the wall clock says."""
    key = key_file(tmp_path / "key", KEY.hex())
    state = tmp_path / "state"
    store = StateStore(state)
    gcs = Gcs()
    gcs.conn.setup_signing(KEY, sign_outgoing=True, allow_unsigned_callback=allow_unsigned)
    args = ("--state-dir", str(state), "--signing-key", str(key))
    sim_port = free_udp_port()
    try:
        proc = start_runtime(p_controller_onnx, sim_port, gcs.port, *args)
        gcs.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 1, timeout_s=60)
        assert gcs.upload([(1.0, 0.0)]) == 0
        clear = bytes(mavlink2.MAVLink_mission_clear_all_message(1, 1, 0).pack(gcs.mav))
        gcs.conn.write(clear)
        gcs.wait("MISSION_ACK")
        assert store.load_mission() == []
        assert gcs.upload([(2.0, 0.0), (2.0, 2.0)]) == 0
        stop(proc)
        proc = start_runtime(p_controller_onnx, sim_port, gcs.port, *args)
        gcs.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 1, timeout_s=60)
        gcs.conn.write(clear)  # the replay
        with pytest.raises(AssertionError, match="no MISSION_ACK"):
            gcs.wait("MISSION_ACK", timeout_s=2)
        assert len(store.load_mission() or []) == 2
        code, _, err = stop(proc)
        assert code == 0 and "1 messages rejected in all" in err, err
    finally:
        gcs.close()


def send_as_stranger(address: tuple[str, int], msg: Any, key: bytes | None = None) -> None:
    """One SETUP_SIGNING (or any message) from another socket and system id than the GCS's,
    straight to the runtime's port: what anyone on the link can do."""
    sender = mavlink2.MAVLink(None, srcSystem=66, srcComponent=190)
    if key is not None:
        sender.signing.secret_key, sender.signing.sign_outgoing = key, True
        sender.signing.timestamp = signing_timestamp(time.time())
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.sendto(bytes(msg.pack(sender)), address)


def runtime_address(gcs: Gcs) -> tuple[str, int]:
    """The runtime's own UDP address, as the GCS's udpin socket saw it send."""
    (address,) = gcs.conn.clients
    return tuple(address)  # type: ignore[return-value]


def statustexts(gcs: Gcs, needle: str) -> list[str]:
    texts = [str(m.text) for m in gcs.seen if m.get_type() == "STATUSTEXT"]
    return [t for t in texts if needle in t]


@pytest.mark.slow
def test_a_strangers_setup_signing_is_refused(p_controller_onnx: Path, tmp_path: Path) -> None:
    """Without --accept-signing-setup, 20 unsigned SETUP_SIGNINGs from another sender change
    nothing: no key file, the runtime stays unsigned and the operator's unsigned GCS still
    commands it. The GCS hears of the burst once; the exit report counts all 20."""
    state = tmp_path / "state"
    gcs = Gcs()
    proc = start_runtime(p_controller_onnx, free_udp_port(), gcs.port, "--state-dir", str(state))
    try:
        gcs.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 1, timeout_s=60)
        setup = mavlink2.MAVLink_setup_signing_message(1, 1, KEY, signing_timestamp(time.time()))
        for _ in range(20):
            send_as_stranger(runtime_address(gcs), setup)
        gcs.wait("STATUSTEXT", lambda m: "Key setup refused" in m.text, timeout_s=10)
        assert gcs.upload([(2.0, 0.0)]) == 0  # the unsigned GCS still commands the vehicle
        beat = gcs.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 1, timeout_s=5)
        assert not beat.get_signed() and beat.get_header().incompat_flags & 1 == 0
    finally:
        code, _, err = stop(proc)
    assert code == 0, err
    assert statustexts(gcs, "Key setup refused") == ["Key setup refused: no --accept-signing-setup"]
    assert "20 SETUP_SIGNING refused in all" in err, err
    assert not (state / "signing.key").exists()


@pytest.mark.slow
def test_only_a_setup_signing_signed_with_the_key_rekeys(
    p_controller_onnx: Path, tmp_path: Path
) -> None:
    """With a key: a stranger's unsigned SETUP_SIGNING and one signed with another key are
    refused (even with --accept-signing-setup); the GCS's, signed with the key, re-keys, the
    new key is saved in the --signing-key file, and from then on only it works."""
    key = key_file(tmp_path / "key", KEY.hex())
    new = hashlib.sha256(b"battery staple").digest()
    gcs = Gcs()
    gcs.conn.setup_signing(KEY, sign_outgoing=True, allow_unsigned_callback=allow_unsigned)
    proc = start_runtime(
        p_controller_onnx, free_udp_port(), gcs.port, "--state-dir", str(tmp_path / "state"),
        "--signing-key", str(key), "--accept-signing-setup",
    )  # fmt: skip
    try:
        gcs.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 1, timeout_s=60)
        setup = mavlink2.MAVLink_setup_signing_message(1, 1, bytes(32 * [9]), 0)
        send_as_stranger(runtime_address(gcs), setup)
        send_as_stranger(runtime_address(gcs), setup, key=bytes(32 * [9]))
        gcs.wait("STATUSTEXT", lambda m: "not signed with our key" in m.text, timeout_s=10)
        assert key.read_text().strip() == KEY.hex()
        assert gcs.upload([(2.0, 0.0)]) == 0  # the key is unchanged
        stamp = signing_timestamp(time.time())
        gcs.mav.setup_signing_send(1, 1, new, stamp)
        gcs.conn.setup_signing(new, sign_outgoing=True, allow_unsigned_callback=allow_unsigned)
        gcs.wait("STATUSTEXT", lambda m: m.text == "Signing key set", timeout_s=10)
        assert key.read_text().strip() == new.hex()
        assert gcs.upload([(1.0, 1.0), (2.0, 2.0)]) == 0  # signed with the new key
        beat = gcs.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 1, timeout_s=5)
        assert beat.get_signed()  # the GCS's parser checked it with the new key
    finally:
        code, _, err = stop(proc)
    assert code == 0 and "2 SETUP_SIGNING refused in all" in err, err
    assert KEY.hex() not in err and new.hex() not in err


@pytest.mark.slow
@pytest.mark.sim
def test_setup_signing_is_refused_while_armed(p_controller_onnx: Path, tmp_path: Path) -> None:
    """Even with --accept-signing-setup, a SETUP_SIGNING while armed is refused; disarmed, the
    same one sets the key (the provisioning path) and it is saved in the state directory."""
    state = tmp_path / "state"
    runtime_args = ("--state-dir", str(state), "--accept-signing-setup")
    with stack(p_controller_onnx, ("--map", "flat"), runtime_args) as (gcs, results):
        assert gcs.upload([(3.0, 0.0)]) == 0
        assert gcs.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        gcs.mav.setup_signing_send(1, 1, KEY, signing_timestamp(time.time()))
        gcs.wait("STATUSTEXT", lambda m: m.text == "Key setup refused: vehicle armed")
        assert not (state / "signing.key").exists()
        assert gcs.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0) == 0
        gcs.mav.setup_signing_send(1, 1, KEY, signing_timestamp(time.time()))
        gcs.conn.setup_signing(KEY, sign_outgoing=True, allow_unsigned_callback=allow_unsigned)
        gcs.wait("STATUSTEXT", lambda m: m.text == "Signing key set")
    code, _, err = results["runtime"]
    assert code == 0 and "1 SETUP_SIGNING refused in all" in err, err
    assert (state / "signing.key").read_text().strip() == KEY.hex()
    assert (state / "signing.key").stat().st_mode & 0o777 == 0o600
