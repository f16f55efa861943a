"""The onboard log store and the MAVLink log protocol, on real files, without sockets: the
store's bounds, the server's answers to good and bad requests, and the ground station's
download client reassembling a log through loss, duplication and reordering."""

from __future__ import annotations

import random
import tempfile
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ground_station.logs import LogClientSettings, LogDownload, LogList
from protocols.mavlink import mavlink2
from runtime.logs import LOG_DATA_BYTES, LogServer, LogStore, LogStoreSettings
from tests.runtime.test_vehicle import GCS, of, wire

from pymavlink import mavutil  # isort: skip

_packer = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)


def packet(i: int) -> bytes:
    return bytes(mavlink2.MAVLink_named_value_int_message(i, b"N", i).pack(_packer))


def store(tmp_path: Path, **changes: Any) -> LogStore:
    return LogStore(LogStoreSettings(tmp_path / "logs", **changes))


def one_log(s: LogStore, records: int, t0: float = 1_800_000_000.0) -> None:
    s.start()
    for i in range(records):
        s.write(t0 + i * 0.1, packet(i))
    s.close()


def test_a_log_is_a_tlog_pymavlink_reads(tmp_path: Path) -> None:
    s = store(tmp_path)
    one_log(s, 50)
    (entry,) = s.entries()
    assert entry.log_id == 1 and entry.path.name == "00001.tlog"
    assert entry.start_unix_s == pytest.approx(1_800_000_000.0)
    log = mavutil.mavlogfile(str(entry.path))
    values = []
    while (msg := log.recv_match(type="NAMED_VALUE_INT")) is not None:
        values.append((msg.value, round(msg._timestamp, 1)))
    assert values == [(i, round(1_800_000_000.0 + i * 0.1, 1)) for i in range(50)]


def test_the_store_keeps_to_its_count_and_size(tmp_path: Path) -> None:
    s = store(tmp_path, max_logs=3)
    for _ in range(5):
        one_log(s, 10)
    assert [e.log_id for e in s.entries()] == [3, 4, 5]
    limit = 64 * 1024
    s = store(tmp_path / "b", max_total_bytes=limit)
    record = 8 + len(packet(0))
    for _ in range(3):
        one_log(s, limit // record // 2)  # half the limit each
    assert [e.log_id for e in s.entries()] == [2, 3]
    assert sum(e.size_bytes for e in s.entries()) <= limit
    s.start()  # a log that alone fills the store stops growing
    for i in range(limit // record + 10):
        s.write(1.0 + i, packet(i))
    assert s.full and [e.log_id for e in s.entries()] == [4]
    assert s.entries()[0].size_bytes <= limit


@pytest.mark.parametrize(
    "changes", [{"max_total_bytes": 1000}, {"max_logs": 0}, {"packets_per_period": 0}]
)
def test_store_settings_refuse_bad_values(tmp_path: Path, changes: dict[str, int]) -> None:
    with pytest.raises(ValueError, match="must be"):
        LogStoreSettings(tmp_path, **changes)


def test_a_store_that_cannot_write_turns_logging_off(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    s = LogStore(LogStoreSettings(blocker / "logs"))
    assert s.enabled and s.entries() == []  # nothing made before the first arming
    s.start()
    assert not s.enabled and "cannot create" in (s.write_failure or "")
    s.write(1.0, packet(1))
    assert s.open_id is None and s.entries() == []


def request(msg: Any) -> Any:
    return wire(msg)


def test_list_answers_every_log_and_an_empty_range_at_once(tmp_path: Path) -> None:
    s = store(tmp_path)
    server = LogServer(s)
    (none,) = server.handle(request(mavlink2.MAVLink_log_request_list_message(1, 1, 0, 0xFFFF)),
                            False)  # fmt: skip
    assert (none.id, none.num_logs, none.last_log_num) == (0, 0, 0)
    for _ in range(3):
        one_log(s, 5)
    out = server.handle(request(mavlink2.MAVLink_log_request_list_message(1, 1, 0, 0xFFFF)), False)
    assert [(e.id, e.num_logs, e.last_log_num) for e in out] == [(1, 3, 3), (2, 3, 3), (3, 3, 3)]
    assert {e.size for e in out} == {5 * (8 + len(packet(0)))}
    assert {e.time_utc for e in out} == {1_800_000_000}
    (two,) = server.handle(request(mavlink2.MAVLink_log_request_list_message(1, 1, 2, 2)), False)
    assert two.id == 2
    # A range with no log in it (start beyond end, or beyond the last): id 0, real count.
    for start, end in ((3, 1), (9, 20)):
        msg = mavlink2.MAVLink_log_request_list_message(1, 1, start, end)
        (e,) = server.handle(request(msg), False)
        assert (e.id, e.num_logs, e.last_log_num) == (0, 3, 3)


def download(server: LogServer, log_id: int, ofs: int, count: int) -> list[Any]:
    msg = mavlink2.MAVLink_log_request_data_message(1, 1, log_id, ofs, count)
    out = server.handle(request(msg), False)
    while server.transfer is not None:
        requester, burst = server.pump()
        assert requester == GCS
        out += burst
    return out


def test_data_comes_in_90_byte_packets_ending_short(tmp_path: Path) -> None:
    s = store(tmp_path)
    one_log(s, 40)
    info = s.entries()[0]
    raw = info.path.read_bytes()
    server = LogServer(s)
    out = download(server, 1, 0, 0xFFFFFFFF)
    assert all(m.get_type() == "LOG_DATA" for m in out)
    assert b"".join(bytes(m.data[: m.count]) for m in out) == raw
    assert [m.ofs for m in out] == list(range(0, len(raw) + 1, LOG_DATA_BYTES))[: len(out)]
    assert out[-1].count < LOG_DATA_BYTES  # the end is a short (or empty) packet
    # A part of it, ending inside the log, ends there.
    part = download(server, 1, 180, 100)
    assert [(m.ofs, m.count) for m in part] == [(180, 90), (270, 10)]
    # Past the end: one empty packet, so the ground station stops waiting.
    (past,) = download(server, 1, len(raw) + 900, 90)
    assert past.count == 0


def test_a_log_ending_on_a_packet_boundary_ends_with_an_empty_packet(tmp_path: Path) -> None:
    s = store(tmp_path)
    s.start()
    s.write(1.0, bytes(LOG_DATA_BYTES * 2 - 8))  # a record of 180 bytes in all
    s.close()
    out = download(LogServer(s), 1, 0, 0xFFFFFFFF)
    assert [m.count for m in out] == [90, 90, 0]


def test_bad_log_requests_are_answered_and_change_nothing(tmp_path: Path) -> None:
    s = store(tmp_path)
    one_log(s, 5)
    server = LogServer(s)
    msg = mavlink2.MAVLink_log_request_data_message(1, 1, 7, 0, 0xFFFFFFFF)
    out = server.handle(request(msg), False)
    (text,) = of(out, "STATUSTEXT")
    assert "no such log" in text.text
    (empty,) = of(out, "LOG_DATA")
    assert (empty.id, empty.count) == (7, 0) and server.transfer is None
    # LOG_ERASE while armed: refused, the logs stay.
    out = server.handle(request(mavlink2.MAVLink_log_erase_message(1, 1)), True)
    assert "refused" in out[0].text and len(s.entries()) == 1
    out = server.handle(request(mavlink2.MAVLink_log_erase_message(1, 1)), False)
    assert "erased: 1" in out[0].text and s.entries() == []


def test_log_request_end_stops_a_transfer(tmp_path: Path) -> None:
    s = store(tmp_path, packets_per_period=2)
    one_log(s, 100)
    server = LogServer(s)
    server.handle(request(mavlink2.MAVLink_log_request_data_message(1, 1, 1, 0, 0xFFFFFFFF)),
                  False)  # fmt: skip
    assert len(server.pump()[1]) == 2
    server.handle(request(mavlink2.MAVLink_log_request_end_message(1, 1)), False)
    assert server.pump() == (None, [])


def test_the_open_log_can_be_listed_and_is_not_erased(tmp_path: Path) -> None:
    s = store(tmp_path)
    one_log(s, 3)
    s.start()
    s.write(5.0, packet(1))
    s.flush()
    assert [e.log_id for e in s.entries()] == [1, 2] and s.open_id == 2
    assert s.erase() == 1 and [e.log_id for e in s.entries()] == [2]


@pytest.mark.parametrize("seed", range(5))
def test_the_ground_stations_download_survives_a_lossy_link(tmp_path: Path, seed: int) -> None:
    """30 % of the LOG_DATA lost, 10 % duplicated, every burst shuffled: the client asks for
    the gaps until it has the log, byte for byte."""
    rng = random.Random(seed)
    s = store(tmp_path, packets_per_period=20)
    one_log(s, 300)
    raw = s.entries()[0].path.read_bytes()
    server = LogServer(s)
    settings = LogClientSettings(1, 1, timeout_s=0.5, max_retries=5)
    listing = LogList(settings)
    (req,) = listing.start(0.0)
    for entry in server.handle(request(req), False):
        listing.handle(wire(entry), 0.0)
    assert listing.done and listing.entries[1].size_bytes == len(raw)
    client = LogDownload(settings, 1, len(raw))
    outbox = client.start(0.0)
    now = 0.0
    while not client.done and now < 120.0:
        for msg in outbox:
            server.handle(request(msg), False)
        outbox = []
        _, burst = server.pump()
        burst = [m for m in burst if rng.random() > 0.3]
        burst += [m for m in burst if rng.random() < 0.1]
        rng.shuffle(burst)
        for m in burst:
            client.handle(wire(m), now)
        now += 0.1
        outbox = client.poll(now)
    assert not client.failed and client.data() == raw
    assert client.requests > 1  # the gaps were asked for again


u8, u16, u32 = st.integers(0, 255), st.integers(0, 0xFFFF), st.integers(0, 2**32 - 1)
LOG_REQUESTS = st.one_of(
    st.builds(mavlink2.MAVLink_log_request_list_message, u8, u8, u16, u16),
    st.builds(mavlink2.MAVLink_log_request_data_message, u8, u8, u16, u32, u32),
    st.builds(mavlink2.MAVLink_log_request_end_message, u8, u8),
)


@settings(max_examples=200, deadline=None)
@given(st.lists(LOG_REQUESTS, min_size=1, max_size=6))
def test_arbitrary_log_requests_answer_within_bounds_and_change_no_log(msgs: list[Any]) -> None:
    """Any LOG_REQUEST_LIST / _DATA / _END: every LOG_DATA is of a stored log, inside it, at
    most 90 bytes, and the logs on disk are as they were (only LOG_ERASE deletes)."""
    with tempfile.TemporaryDirectory() as tmp:
        s = store(Path(tmp), packets_per_period=5)
        one_log(s, 30)
        one_log(s, 3)
        before = {e.log_id: e.path.read_bytes() for e in s.entries()}
        server = LogServer(s)
        for msg in msgs:
            out = server.handle(wire(msg), False)
            for _ in range(3):
                out += server.pump()[1]
            for m in out:
                if m.get_type() == "LOG_DATA" and m.count:
                    data = before[m.id][m.ofs : m.ofs + m.count]
                    assert bytes(m.data[: m.count]) == data and m.count <= LOG_DATA_BYTES
                elif m.get_type() == "LOG_ENTRY":
                    assert m.num_logs == 2 and (m.id == 0 or m.size == len(before[m.id]))
        assert {e.log_id: e.path.read_bytes() for e in s.entries()} == before
