"""The ground station's side of the MAVLink log protocol, sans-IO: list, download, erase.

``LogList`` collects the LOG_ENTRY answers to a LOG_REQUEST_LIST; ``LogDownload`` fetches one
log with LOG_REQUEST_DATA and puts the 90-byte LOG_DATA packets back together by offset, so
lost, repeated and reordered packets cost only a re-request of what is missing: when nothing
new has come for ``timeout_s`` it asks for the first gap again, up to ``max_retries`` times
without progress. Both take messages and ``now`` and return what to send, as the mission
client (``protocols.mission``) does; ``ground_station.cli`` moves them over the link.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from protocols.mavlink import mavlink2

LOG_DATA_BYTES = 90
ALL_LOGS = 0xFFFF
"""LOG_REQUEST_LIST.end that means up to the last log."""


@dataclass(frozen=True)
class LogEntry:
    log_id: int
    size_bytes: int
    time_utc_s: int


@dataclass(frozen=True)
class LogClientSettings:
    """Who we are, whom we ask, and how patiently."""

    target_system: int
    target_component: int
    timeout_s: float = 1.0
    max_retries: int = 5

    def __post_init__(self) -> None:
        if not self.timeout_s > 0:
            raise ValueError(f"timeout_s must be > 0, got {self.timeout_s}")
        if self.max_retries < 0:
            raise ValueError(f"max_retries must be >= 0, got {self.max_retries}")


@dataclass
class LogList:
    """LOG_REQUEST_LIST -> LOG_ENTRY until all ``num_logs`` entries are in (or the one entry
    of id 0 that says there are none)."""

    settings: LogClientSettings
    entries: dict[int, LogEntry] = field(default_factory=dict)
    expected: int | None = None
    failed: bool = False
    _deadline_s: float = 0.0
    _tries: int = 0

    def start(self, now: float) -> list[Any]:
        self._deadline_s, self._tries = now + self.settings.timeout_s, 1
        return [self._request()]

    def _request(self) -> Any:
        s = self.settings
        return mavlink2.MAVLink_log_request_list_message(
            s.target_system, s.target_component, 0, ALL_LOGS
        )

    @property
    def done(self) -> bool:
        return self.failed or (self.expected is not None and len(self.entries) >= self.expected)

    def handle(self, msg: Any, now: float) -> list[Any]:
        if msg.get_type() != "LOG_ENTRY":
            return []
        self.expected = int(msg.num_logs)
        if msg.id != 0:
            self.entries[int(msg.id)] = LogEntry(int(msg.id), int(msg.size), int(msg.time_utc))
        self._deadline_s = now + self.settings.timeout_s
        return []

    def poll(self, now: float) -> list[Any]:
        if self.done or now < self._deadline_s:
            return []
        if self._tries > self.settings.max_retries:
            self.failed = True
            return []
        self._tries += 1
        self._deadline_s = now + self.settings.timeout_s
        return [self._request()]


class LogDownload:
    """One log's bytes, reassembled by offset (see the module docstring)."""

    def __init__(self, settings: LogClientSettings, log_id: int, size_bytes: int) -> None:
        self.settings = settings
        self.log_id = log_id
        self.size_bytes = size_bytes
        self.chunks: dict[int, bytes] = {}
        self.received = 0
        self.failed = False
        self.requests = 0
        self._deadline_s = 0.0
        self._idle_tries = 0

    @property
    def done(self) -> bool:
        return self.failed or self.received >= self.size_bytes

    def start(self, now: float) -> list[Any]:
        self._deadline_s = now + self.settings.timeout_s
        return [self._request(0, self.size_bytes)]

    def _request(self, offset: int, count: int) -> Any:
        s = self.settings
        self.requests += 1
        return mavlink2.MAVLink_log_request_data_message(
            s.target_system, s.target_component, self.log_id, offset, count
        )

    def handle(self, msg: Any, now: float) -> list[Any]:
        if msg.get_type() != "LOG_DATA" or msg.id != self.log_id:
            return []
        offset, count = int(msg.ofs), int(msg.count)
        if offset % LOG_DATA_BYTES or offset >= self.size_bytes or count > LOG_DATA_BYTES:
            return []
        if count and offset not in self.chunks:
            data = bytes(msg.data[:count])[: self.size_bytes - offset]
            self.chunks[offset] = data
            self.received += len(data)
            self._idle_tries = 0
            self._deadline_s = now + self.settings.timeout_s
        return []

    def _first_gap(self) -> tuple[int, int]:
        offset = 0
        while offset in self.chunks:
            offset += LOG_DATA_BYTES
        end = offset
        while end < self.size_bytes and end not in self.chunks:
            end += LOG_DATA_BYTES
        return offset, min(end, self.size_bytes) - offset

    def poll(self, now: float) -> list[Any]:
        if self.done or now < self._deadline_s:
            return []
        if self._idle_tries >= self.settings.max_retries:
            self.failed = True
            return []
        self._idle_tries += 1
        self._deadline_s = now + self.settings.timeout_s
        return [self._request(*self._first_gap())]

    def data(self) -> bytes:
        return b"".join(self.chunks[o] for o in sorted(self.chunks))

    def end(self) -> Any:
        s = self.settings
        return mavlink2.MAVLink_log_request_end_message(s.target_system, s.target_component)
