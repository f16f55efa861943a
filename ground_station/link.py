"""The ground station's one socket: pymavlink connection, GCS heartbeat, tlog, retried commands.

Protocol logic stays in ``protocols`` (sans-IO state machines); this module only moves their
messages over the wire and owns the wall clock. Everything that leaves or arrives goes through
``send`` and ``recv``, so the telemetry log sees all traffic in both directions, the 1 Hz GCS
heartbeat keeps flowing during long waits (a vehicle with a GCS failsafe would otherwise stop),
and errors surface as one exception type with a message fit to print.
"""

from __future__ import annotations

import collections
import struct
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any, BinaryIO

from pymavlink import mavutil  # MAVLink 2: ground_station/__init__.py set MAVLINK20

from ground_station.settings import GcsSettings
from protocols.mavlink import allow_unsigned, mavlink2, parse_datagram
from protocols.mission import GroundMissionClient, TransferResult

_HEARTBEAT_PERIOD_S = 1.0


class GcsError(RuntimeError):
    """A failure to report to the user as one line; ``exit_code`` is what the CLI returns."""

    def __init__(self, message: str, exit_code: int = 1) -> None:
        super().__init__(message)
        self.exit_code = exit_code


EXIT_FAILED = 1
"""The vehicle said no (rejected command or upload) or the mission failed."""
EXIT_USAGE = 2
"""Bad arguments or a bad mission file; nothing was sent."""
EXIT_TIMEOUT = 3
"""No vehicle heard, no reply after all retries, or ``watch --timeout`` ran out."""


def result_name(code: int) -> str:
    """``MAV_RESULT`` name of a COMMAND_ACK result, e.g. 2 -> ``MAV_RESULT_DENIED``."""
    entry = mavlink2.enums["MAV_RESULT"].get(code)
    if entry is None or entry.name.endswith("ENUM_END"):
        return f"MAV_RESULT({code})"
    return str(entry.name)


def command_label(command: int) -> str:
    entry = mavlink2.enums["MAV_CMD"].get(command)
    return str(entry.name) if entry is not None else f"MAV_CMD({command})"


class TlogWriter:
    """MAVProxy's .tlog: each packet as an 8-byte big-endian microsecond UNIX time + raw bytes.

    pymavlink's own ``setup_logfile`` records only received packets, and not at all on UDP
    links, so the link writes both directions itself; ``mavlogdump.py`` and MAVExplorer read it.
    """

    def __init__(self, stream: BinaryIO) -> None:
        self._stream = stream

    def write(self, packet: bytes, unix_time_s: float) -> None:
        usec = int(unix_time_s * 1e6) & ~3  # MAVProxy clears the low bits too
        self._stream.write(struct.pack(">Q", usec) + bytes(packet))

    def close(self) -> None:
        self._stream.close()


@dataclass(frozen=True)
class Vehicle:
    """Who answered: the ids to address, and its first HEARTBEAT."""

    system_id: int
    component_id: int
    heartbeat: Any


class VehicleLink:
    """A connection to one vehicle. Use as a context manager; ``connect`` waits for it."""

    def __init__(
        self,
        settings: GcsSettings,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.settings = settings
        self._clock = clock
        self._conn: Any = None
        self._pending: collections.deque[Any] = collections.deque()
        self._tlog: TlogWriter | None = None
        self._next_heartbeat_s = 0.0
        self.vehicle: Vehicle | None = None
        self.last_heartbeat: Any = None
        self.last_heartbeat_s = 0.0

    # --- lifetime --------------------------------------------------------------------------

    def __enter__(self) -> VehicleLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def open(self) -> None:
        s = self.settings
        try:
            self._conn = mavutil.mavlink_connection(
                s.connect,
                source_system=s.system_id,
                source_component=s.component_id,
                dialect="common",
                autoreconnect=True,
            )
        except OSError as error:
            raise GcsError(
                f"cannot open {s.connect}: {error.strerror or error}", EXIT_USAGE
            ) from None
        except ValueError as error:
            raise GcsError(f"cannot open {s.connect}: {error}", EXIT_USAGE) from None
        if s.signing_key is not None:
            # Timestamps from the wall clock: each run starts above the last one's, which the
            # vehicle requires per (link, system, component).
            self._conn.setup_signing(
                s.signing_key, sign_outgoing=True, allow_unsigned_callback=allow_unsigned
            )
        if s.tlog is not None:
            try:
                self._tlog = TlogWriter(open(s.tlog, "wb"))  # noqa: SIM115 (closed in close())
            except OSError as error:
                raise GcsError(
                    f"cannot write --tlog {s.tlog}: {error.strerror}", EXIT_USAGE
                ) from None

    def close(self) -> None:
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        if self._tlog is not None:
            self._tlog.close()
            self._tlog = None

    def connect(self) -> Vehicle:
        """Open the link and wait for a vehicle's HEARTBEAT (other ground stations ignored)."""
        if self._conn is None:
            self.open()
        s = self.settings
        deadline = self._clock() + s.heartbeat_timeout_s
        while (remaining := deadline - self._clock()) > 0:
            msg = self.recv(remaining)
            if msg is None or msg.get_type() != "HEARTBEAT" or msg.type == mavlink2.MAV_TYPE_GCS:
                continue
            if msg.get_srcSystem() == s.system_id:
                continue  # our own heartbeat echoed back by a router
            self.vehicle = Vehicle(msg.get_srcSystem(), msg.get_srcComponent(), msg)
            return self.vehicle
        hint = "(is ppmc-runtime running with --gcs pointing here?)"
        rejected = self.rejected_by_signing
        if rejected:
            hint = f"({rejected} messages failed the signature check: is the key the vehicle's?)"
        raise GcsError(
            f"no vehicle heard on {s.connect} within {s.heartbeat_timeout_s:g} s {hint}",
            EXIT_TIMEOUT,
        )

    @property
    def rejected_by_signing(self) -> int:
        """Messages dropped because they were unsigned or failed the signature check."""
        if self._conn is None or self.settings.signing_key is None:
            return 0
        return int(self._conn.mav.signing.reject_count)

    # --- traffic ---------------------------------------------------------------------------

    def send(self, msgs: Iterable[Any]) -> None:
        for msg in msgs:
            self._conn.mav.send(msg)
            if self._tlog is not None:
                self._tlog.write(msg.get_msgbuf(), time.time())

    def recv(self, timeout_s: float) -> Any:
        """The next valid message within ``timeout_s``, or None; keeps the heartbeat going."""
        deadline = self._clock() + timeout_s
        while True:
            self._heartbeat_tick()
            msg = self._next_message()
            if msg is not None:
                if msg.get_type() == "BAD_DATA":
                    continue
                if self._tlog is not None:
                    self._tlog.write(msg.get_msgbuf(), time.time())
                if self.from_vehicle(msg) and msg.get_type() == "HEARTBEAT":
                    self.last_heartbeat, self.last_heartbeat_s = msg, self._clock()
                return msg
            remaining = deadline - self._clock()
            if remaining <= 0:
                return None
            self._conn.select(min(remaining, 0.05))

    def _next_message(self) -> Any:
        """One message, or None. A UDP datagram's messages are parsed together, on their own
        (``protocols.mavlink.parse_datagram``), and handed out one at a time; a stream link
        (TCP, serial) keeps pymavlink's stream parser."""
        if not isinstance(self._conn, mavutil.mavudp):
            return self._conn.recv_msg()
        while not self._pending:
            data = self._conn.recv()
            if not data:
                return None
            for msg in parse_datagram(self._conn.mav, data):
                self._conn.post_message(msg)  # pymavlink's bookkeeping, as in its recv_msg
                self._pending.append(msg)
        return self._pending.popleft()

    def from_vehicle(self, msg: Any) -> bool:
        """Whether ``msg`` came from the connected vehicle (any of its components)."""
        v = self.vehicle
        return v is not None and msg.get_srcSystem() == v.system_id

    def _heartbeat_tick(self) -> None:
        now = self._clock()
        if now < self._next_heartbeat_s:
            return
        self._next_heartbeat_s = now + _HEARTBEAT_PERIOD_S
        self.send(
            [
                mavlink2.MAVLink_heartbeat_message(
                    mavlink2.MAV_TYPE_GCS,
                    mavlink2.MAV_AUTOPILOT_INVALID,
                    0,
                    0,
                    mavlink2.MAV_STATE_ACTIVE,
                    3,
                )
            ]
        )

    # --- operations ------------------------------------------------------------------------

    def _require_vehicle(self) -> Vehicle:
        if self.vehicle is None:
            raise RuntimeError("connect() first")
        return self.vehicle

    def run_transfer(
        self,
        client: GroundMissionClient,
        first: list[Any],
        on_progress: Callable[[int, int], None] | None = None,
        on_message: Callable[[Any], None] | None = None,
    ) -> TransferResult:
        """Pump one mission transfer until the state machine ends it (it owns the retries).

        ``on_message`` sees every other message meanwhile, so ``watch`` can fetch a replaced
        mission without missing a MISSION_ITEM_REACHED.
        """
        self.send(first)
        shown = (-1, -1)
        while client.busy:
            msg = self.recv(0.05)
            if msg is not None:
                self.send(client.handle(msg, self._clock()))
                if on_message is not None:
                    on_message(msg)
            self.send(client.poll(self._clock()))
            if on_progress is not None and client.progress != shown:
                shown = client.progress
                on_progress(*shown)
        assert client.result is not None  # the client sets it whenever it leaves busy
        return client.result

    def command(self, command: int, *params: float, accept_in_progress: bool = False) -> int:
        """COMMAND_LONG until its COMMAND_ACK; returns the MAV_RESULT.

        Resent ``retries`` times with an increasing ``confirmation`` (the spec's way of telling
        the vehicle it is a resend); an IN_PROGRESS ack extends the wait. Raises GcsError when
        no ack arrives at all.
        """
        v = self._require_vehicle()
        padded = [float(p) for p in params] + [0.0] * (7 - len(params))

        def build(confirmation: int) -> Any:
            return mavlink2.MAVLink_command_long_message(
                v.system_id, v.component_id, command, min(confirmation, 255), *padded
            )

        return self._until_acked(command, build, accept_in_progress)

    def command_int(
        self, command: int, frame: int, params: Sequence[float], x: int, y: int, z: float
    ) -> int:
        """COMMAND_INT (positions as degE7 integers, e.g. MAV_CMD_DO_REPOSITION) until its
        COMMAND_ACK; returns the MAV_RESULT. COMMAND_INT has no confirmation field: a resend
        is the same message."""
        v = self._require_vehicle()
        p1, p2, p3, p4 = ([float(p) for p in params] + [0.0] * 4)[:4]
        msg = mavlink2.MAVLink_command_int_message(
            v.system_id, v.component_id, frame, command, 0, 0, p1, p2, p3, p4, x, y, z
        )
        return self._until_acked(command, lambda confirmation: msg, False)

    def _until_acked(
        self, command: int, build: Callable[[int], Any], accept_in_progress: bool
    ) -> int:
        s = self.settings
        for confirmation in range(s.retries + 1):
            self.send([build(confirmation)])
            deadline = self._clock() + s.reply_timeout_s
            while (remaining := deadline - self._clock()) > 0:
                msg = self.recv(remaining)
                if msg is None or msg.get_type() != "COMMAND_ACK" or msg.command != command:
                    continue
                if not self.from_vehicle(msg) or msg.target_system not in (0, s.system_id):
                    continue
                if msg.result == mavlink2.MAV_RESULT_IN_PROGRESS and not accept_in_progress:
                    deadline = self._clock() + s.reply_timeout_s
                    continue
                return int(msg.result)
        raise GcsError(
            f"no COMMAND_ACK for {command_label(command)} after {s.retries + 1} tries "
            f"({s.reply_timeout_s:g} s each)",
            EXIT_TIMEOUT,
        )
