"""The runtime's ground-station links: several at once, telemetry to all, replies to the asker.

An operator's laptop, a second screen in the field and a companion computer all want the
vehicle at once (``ppmc-runtime --gcs URL --gcs URL ...``, each a pymavlink connection
string). Every link gets the heartbeat, the telemetry and the vehicle's events; a request is
answered on the link it came from and, on a UDP link, to the address it came from (a
``udpin`` link that several ground stations send to; or a stranger writing to a ``udpout``
link's port, whose answers then do not land on the operator's screen), so one station's
parameter list or mission download does not land on every other screen. Routing by where a
request came from, not by its system id, is what keeps two ground stations apart that both
call themselves 255 (ppmc-gcs, MAVProxy and QGC do by default).

What the vehicle says in answer that every station must know goes to all (``to_everyone``):
the heartbeat (the mode and arming changed), STATUSTEXT, the mission's progress, and the
PARAM_VALUE of a changed parameter (as ArduPilot broadcasts one).

A UDP link is read one datagram at a time (``protocols.mavlink.parse_datagram``, in the
runtime), with the sender's address; a ``udpin`` link learns its clients from what it reads,
as pymavlink's own ``mavudp.recv`` does, so its broadcasts reach each of them.
"""

from __future__ import annotations

import contextlib
import errno
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from pymavlink import mavutil  # isort: skip  (protocols.mavlink chose MAVLink 2 before)

Address = tuple[str, int]

BROADCAST_KINDS = frozenset({"HEARTBEAT", "STATUSTEXT", "MISSION_CURRENT", "MISSION_ITEM_REACHED"})
"""Messages that answer one station but tell every station something: the mode or arming
changed, a refusal or a failsafe, the mission's progress."""


@dataclass(frozen=True)
class Origin:
    """Where a message came from: the link's index, and on a UDP link the sender's address."""

    link: int
    address: Address | None = None


def to_everyone(request_kind: str, reply: Any) -> bool:
    """Whether a reply to a ``request_kind`` message goes to every link (else to the asker)."""
    kind = reply.get_type()
    return kind in BROADCAST_KINDS or (request_kind == "PARAM_SET" and kind == "PARAM_VALUE")


class GcsLinks:
    """The connections, in ``--gcs`` order; link 0 is the first."""

    def __init__(self, conns: Sequence[Any]) -> None:
        if not conns:
            raise ValueError("at least one ground-station link is needed")
        self.conns = list(conns)

    def __len__(self) -> int:
        return len(self.conns)

    def is_datagram(self, index: int) -> bool:
        return isinstance(self.conns[index], mavutil.mavudp)

    def receive(self, index: int) -> tuple[bytes, Address] | None:
        """The next datagram waiting on UDP link ``index`` and its sender, None if none."""
        conn = self.conns[index]
        try:
            data, address = conn.port.recvfrom(mavutil.UDP_MAX_PACKET_LEN)
        except OSError as error:
            if error.errno in (errno.EAGAIN, errno.EWOULDBLOCK, errno.ECONNREFUSED):
                return None
            raise
        if conn.udp_server:  # as mavudp.recv: a udpin link sends to whoever it heard
            conn.clients.add(address)
            conn.clients_last_alive[address] = time.time()
        return data, address

    def send_all(self, msg: Any) -> None:
        """To every link (every client of a udpin link)."""
        for conn in self.conns:
            conn.mav.send(msg)

    def send_to(self, origin: Origin, msg: Any) -> None:
        """To the one who asked: its link, and on a UDP link its address only."""
        conn = self.conns[origin.link]
        if origin.address is None or not isinstance(conn, mavutil.mavudp):
            conn.mav.send(msg)
            return
        mav = conn.mav
        buf = msg.pack(mav)  # numbered and signed as MAVLink.send would
        with contextlib.suppress(OSError):  # a vanished client, as mavudp.write ignores
            conn.port.sendto(buf, origin.address)
        mav.seq = (mav.seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(buf)

    def close(self) -> None:
        for conn in self.conns:
            conn.close()
