"""Onboard logs: one MAVLink telemetry log per arming, kept bounded, served over MAVLink.

After a run the operator wants to see what the rover did and why: what it was told, what it
answered, what it believed about itself and what it commanded the wheels. The runtime writes
that as a telemetry log (``.tlog``), the format MAVProxy, QGC and pymavlink write and read:
each record an 8-byte big-endian Unix timestamp in microseconds, then one MAVLink packet as it
was on the wire. ``mavlogdump.py FILE`` and ``mavutil.mavlink_connection(FILE)`` read it as
it is. What a log holds (``runtime.cli`` feeds it):

* every MAVLink message the vehicle received from a ground station and every one it sent,
  with their own source ids;
* once per control period, under component id MAV_COMP_ID_LOG (so a reader tells them from
  the telemetry sent, ``mavlogdump.py --source-component 155``): the state the vehicle acted on
  (LOCAL_POSITION_NED, ATTITUDE, and ESTIMATOR_STATUS with an estimator) and the wheel command
  (SERVO_OUTPUT_RAW: servo 1 left, servo 3 right, the PWM sent to the motors).

A log starts when the vehicle arms and ends when it disarms. Logs live in their own directory
(``--log-dir``, default ``STATE_DIR/logs``) as ``NNNNN.tlog``, numbered from 1, the MAVLink log
id; the start time is the first record's timestamp. The store is bounded
(``LogStoreSettings``): at each new log, and whenever the total would pass the limit, the
oldest finished logs are deleted; a log that alone fills the limit stops growing (the operator
hears it once). Writing that fails turns logging off until a restart, as persistence does: the
rover keeps running (``write_failure``).

The MAVLink log protocol (``LogServer``, no acknowledgements exist in it, so every answer is a
message): LOG_REQUEST_LIST -> one LOG_ENTRY per log in the range (a range with none: one
LOG_ENTRY of id 0 that still carries the real count, so the ground station knows at once);
LOG_REQUEST_DATA -> LOG_DATA packets of 90 bytes, sent a burst per period by ``pump`` to the
one who asked, and a LOG_DATA of count 0 at the end when the request reached past it (an
unknown log id gets that count-0 packet at once, and a STATUSTEXT); LOG_REQUEST_END stops a
transfer; LOG_ERASE deletes every log, refused while armed (the open log is being written).
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from protocols.mavlink import mavlink2, statustext

LOG_DATA_BYTES = 90
"""LOG_DATA.data's length."""
LOG_ID_MAX = 0xFFFF
"""LOG_ENTRY.id is a uint16."""
_NAME = re.compile(r"(\d{5})\.tlog")
_STAMP = struct.Struct(">Q")


@dataclass(frozen=True)
class LogStoreSettings:
    """Where the logs live and how much of them is kept."""

    directory: Path
    max_total_bytes: int = 256 * 1024 * 1024
    """All logs together, the open one included: at the 3 KB/s a drive writes, 24 hours."""
    max_logs: int = 100
    packets_per_period: int = 100
    """LOG_DATA packets ``pump`` sends per call (one call per control period, 0.1 s):
    90 KB/s, so a 1 MB log comes down in about 12 s."""

    def __post_init__(self) -> None:
        if self.max_total_bytes < 64 * 1024:
            raise ValueError(f"log size limit must be >= 64 KiB, got {self.max_total_bytes} bytes")
        if not 1 <= self.max_logs <= LOG_ID_MAX:
            raise ValueError(f"max_logs must be in [1, {LOG_ID_MAX}], got {self.max_logs}")
        if not 1 <= self.packets_per_period <= 10_000:
            raise ValueError(
                f"packets_per_period must be in [1, 10000], got {self.packets_per_period}"
            )


@dataclass(frozen=True)
class LogInfo:
    """One stored log."""

    log_id: int
    path: Path
    size_bytes: int
    start_unix_s: float
    """The first record's time (0: unknown, an empty log)."""


class LogStore:
    """The logs on disk: the one being written and the finished ones."""

    def __init__(self, settings: LogStoreSettings) -> None:
        self.settings = settings
        self.directory = settings.directory
        self.write_failure: str | None = None
        """Why writing stopped (None: it has not); set once, reported once by the process."""
        self.full = False
        """The open log alone reached the size limit and stopped growing."""
        self._file: Any = None
        self._open_id: int | None = None
        self._open_size = 0
        self._closed_bytes = 0

    @property
    def enabled(self) -> bool:
        return self.write_failure is None

    @property
    def open_id(self) -> int | None:
        return self._open_id

    def entries(self) -> list[LogInfo]:
        """Every stored log, oldest first (the open one with its size so far)."""
        out = []
        with contextlib.suppress(OSError):
            for path in self.directory.iterdir():
                match = _NAME.fullmatch(path.name)
                if match is None:
                    continue
                try:
                    size = path.stat().st_size
                    with path.open("rb") as f:
                        head = f.read(_STAMP.size)
                except OSError:
                    continue
                start = _STAMP.unpack(head)[0] / 1e6 if len(head) == _STAMP.size else 0.0
                out.append(LogInfo(int(match.group(1)), path, size, start))
        return sorted(out, key=lambda info: info.log_id)

    def find(self, log_id: int) -> LogInfo | None:
        return next((e for e in self.entries() if e.log_id == log_id), None)

    def start(self) -> None:
        """Open a new log (closing one left open), after deleting the oldest logs that the
        count or size limit has no room for."""
        self.close()
        if not self.enabled:
            return
        try:  # made at the first arming, so a runtime never armed leaves nothing behind
            self.directory.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            self._fail(f"cannot create {self.directory}: {error.strerror or error}")
            return
        entries = self.entries()
        next_id = (entries[-1].log_id if entries else 0) + 1
        if next_id > LOG_ID_MAX:
            self._fail(f"log ids exhausted (last {LOG_ID_MAX}): erase the logs")
            return
        while len(entries) >= self.settings.max_logs:
            self._delete(entries.pop(0))
        self._closed_bytes = sum(e.size_bytes for e in entries)
        path = self.directory / f"{next_id:05d}.tlog"
        try:
            self._file = path.open("wb")
        except OSError as error:
            self._fail(f"cannot write {path}: {error.strerror or error}")
            return
        self._open_id, self._open_size, self.full = next_id, 0, False

    def write(self, unix_s: float, packet: bytes) -> None:
        """One record, if a log is open and has room; the oldest finished logs make room."""
        if self._file is None or self.full:
            return
        record = _STAMP.pack(max(0, round(unix_s * 1e6))) + packet
        limit = self.settings.max_total_bytes
        while self._closed_bytes + self._open_size + len(record) > limit:
            oldest = next((e for e in self.entries() if e.log_id != self._open_id), None)
            if oldest is None:
                self.full = True
                return
            self._delete(oldest)
            self._closed_bytes = max(0, self._closed_bytes - oldest.size_bytes)
        try:
            self._file.write(record)
        except OSError as error:
            self._fail(f"cannot write log {self._open_id}: {error.strerror or error}")
            return
        self._open_size += len(record)

    def flush(self) -> None:
        if self._file is not None:
            try:
                self._file.flush()
            except OSError as error:
                self._fail(f"cannot write log {self._open_id}: {error.strerror or error}")

    def close(self) -> None:
        """Finish the open log (durable: flushed and fsynced)."""
        f, self._file = self._file, None
        if f is None:
            return
        self._closed_bytes += self._open_size
        self._open_id, self._open_size = None, 0
        try:
            f.flush()
            os.fsync(f.fileno())
            f.close()
        except OSError as error:
            self._fail(f"cannot finish a log: {error.strerror or error}")

    def erase(self) -> int:
        """Delete every finished log; returns how many went."""
        gone = 0
        for entry in self.entries():
            if entry.log_id != self._open_id:
                self._delete(entry)
                gone += 1
        self._closed_bytes = 0
        return gone

    def read(self, info: LogInfo, offset: int, count: int) -> bytes:
        try:
            with info.path.open("rb") as f:
                f.seek(offset)
                return f.read(count)
        except OSError:
            return b""

    def _delete(self, info: LogInfo) -> None:
        with contextlib.suppress(FileNotFoundError):
            try:
                info.path.unlink()
            except OSError as error:
                self._fail(f"cannot delete {info.path}: {error.strerror or error}")

    def _fail(self, reason: str) -> None:
        if self.write_failure is None:
            self.write_failure = reason
        if self._file is not None:
            with contextlib.suppress(OSError):
                self._file.close()
            self._file, self._open_id = None, None


@dataclass
class _Transfer:
    requester: tuple[int, int]
    info: LogInfo
    offset: int
    end: int
    """One past the last byte asked for (may lie beyond the log's end)."""


class LogServer:
    """The MAVLink log protocol over a :class:`LogStore` (see the module docstring)."""

    def __init__(self, store: LogStore) -> None:
        self.store = store
        self.transfer: _Transfer | None = None

    def handle(self, msg: Any, armed: bool) -> list[Any]:
        """The answer to one LOG_* request (already checked to be addressed to us)."""
        kind = msg.get_type()
        if kind == "LOG_REQUEST_LIST":
            return self._list(int(msg.start), int(msg.end))
        if kind == "LOG_REQUEST_DATA":
            return self._request_data(msg)
        if kind == "LOG_REQUEST_END":
            self.transfer = None
            return []
        if kind == "LOG_ERASE":
            if armed:
                return [statustext(mavlink2.MAV_SEVERITY_WARNING, "Log erase refused: armed")]
            self.transfer = None
            gone = self.store.erase()
            return [statustext(mavlink2.MAV_SEVERITY_INFO, f"Logs erased: {gone}")]
        return []

    def _list(self, start: int, end: int) -> list[Any]:
        entries = self.store.entries()
        count, last = len(entries), (entries[-1].log_id if entries else 0)
        chosen = [e for e in entries if start <= e.log_id <= end]
        if not chosen:
            return [mavlink2.MAVLink_log_entry_message(0, count, last, 0, 0)]
        return [
            mavlink2.MAVLink_log_entry_message(
                e.log_id, count, last, math.floor(e.start_unix_s), e.size_bytes
            )
            for e in chosen
        ]

    def _request_data(self, msg: Any) -> list[Any]:
        log_id, offset, count = int(msg.id), int(msg.ofs), int(msg.count)
        info = self.store.find(log_id)
        if info is None:
            self.transfer = None
            return [
                statustext(mavlink2.MAV_SEVERITY_WARNING, f"Log {log_id}: no such log"),
                _log_data(log_id, offset, b""),
            ]
        requester = (msg.get_srcSystem(), msg.get_srcComponent())
        self.transfer = _Transfer(requester, info, offset, offset + count)
        return []

    def pump(self) -> tuple[tuple[int, int] | None, list[Any]]:
        """The next burst of LOG_DATA of the transfer under way and whom it is for."""
        t = self.transfer
        if t is None:
            return None, []
        out: list[Any] = []
        size = t.info.path.stat().st_size if t.info.path.exists() else 0
        for _ in range(self.store.settings.packets_per_period):
            want = min(LOG_DATA_BYTES, t.end - t.offset, max(0, size - t.offset))
            data = self.store.read(t.info, t.offset, want) if want > 0 else b""
            out.append(_log_data(t.info.log_id, t.offset, data))
            t.offset += len(data)
            if len(data) < LOG_DATA_BYTES or t.offset >= t.end:
                # Done: a short packet (count 0 when the log ended on a packet boundary)
                # tells the ground station it reached the end of the log or of its request.
                self.transfer = None
                break
        return t.requester, out


def _log_data(log_id: int, offset: int, data: bytes) -> Any:
    payload = list(data.ljust(LOG_DATA_BYTES, b"\x00"))
    return mavlink2.MAVLink_log_data_message(log_id, offset, len(data), payload)
