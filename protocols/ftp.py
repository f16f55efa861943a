"""MAVLink FTP (FILE_TRANSFER_PROTOCOL) for a vehicle without files: every request answered at once.

Ground stations try MAVLink FTP before the slower protocols: QGroundControl and MAVProxy open
``@PARAM/param.pck`` to fetch the parameters and fall back to PARAM_REQUEST_LIST only when
that fails, and a vehicle that stays silent makes them wait out their FTP timeouts (seconds,
with retries) on every connect. This vehicle has no file system to offer, so each request gets
its answer in the same period: a NAK with the error that tells the client to stop trying.

The payload (MAVLink FTP header, little-endian): seq (uint16), session, opcode, size,
req_opcode, burst_complete, padding (uint8 each), offset (uint32), then up to 239 data bytes.
A reply carries seq + 1, the request's session, opcode NAK (or ACK), ``req_opcode`` = the
request's opcode and, in a NAK, the error code as its one data byte.

Which error: opening, listing or checksumming a path is FILENOTFOUND (there are no files);
anything on a session (read, burst read, write, terminate) is INVALIDSESSION (none is ever
open); creating, removing, renaming or truncating is FILEPROTECTED (the vehicle's store is
read-only); an opcode the protocol does not define is UNKNOWNCOMMAND. RESETSESSIONS is ACKed:
there is nothing to reset, and a client resets before it starts. ACK and NAK are replies, not
requests, and are never answered (two vehicles would otherwise answer each other for ever).
"""

from __future__ import annotations

import struct
from typing import Any

from protocols.mavlink import mavlink2

__all__ = ["FTP_PAYLOAD_BYTES", "ftp_header", "ftp_reply", "ftp_request"]

FTP_PAYLOAD_BYTES = 251
"""FILE_TRANSFER_PROTOCOL.payload's length."""
_HEADER = struct.Struct("<HBBBBBBI")

_NOT_FOUND = frozenset(
    {
        mavlink2.MAV_FTP_OPCODE_OPENFILERO,
        mavlink2.MAV_FTP_OPCODE_LISTDIRECTORY,
        mavlink2.MAV_FTP_OPCODE_CALCFILECRC,
    }
)
_NO_SESSION = frozenset(
    {
        mavlink2.MAV_FTP_OPCODE_READFILE,
        mavlink2.MAV_FTP_OPCODE_BURSTREADFILE,
        mavlink2.MAV_FTP_OPCODE_WRITEFILE,
        mavlink2.MAV_FTP_OPCODE_TERMINATESESSION,
    }
)
_READ_ONLY = frozenset(
    {
        mavlink2.MAV_FTP_OPCODE_CREATEFILE,
        mavlink2.MAV_FTP_OPCODE_OPENFILEWO,
        mavlink2.MAV_FTP_OPCODE_CREATEDIRECTORY,
        mavlink2.MAV_FTP_OPCODE_REMOVEFILE,
        mavlink2.MAV_FTP_OPCODE_REMOVEDIRECTORY,
        mavlink2.MAV_FTP_OPCODE_TRUNCATEFILE,
        mavlink2.MAV_FTP_OPCODE_RENAME,
    }
)
_REPLIES = frozenset({mavlink2.MAV_FTP_OPCODE_ACK, mavlink2.MAV_FTP_OPCODE_NAK})


def ftp_header(payload: Any) -> tuple[int, int, int, int, int, int, int, int]:
    """(seq, session, opcode, size, req_opcode, burst_complete, padding, offset) of a payload
    (a sequence of byte values, as pymavlink decodes it; shorter ones read as zero-padded)."""
    raw = bytes(int(b) & 0xFF for b in list(payload)[: _HEADER.size])
    return _HEADER.unpack(raw.ljust(_HEADER.size, b"\x00"))


def ftp_request(
    seq: int, session: int, opcode: int, data: bytes = b"", offset: int = 0
) -> list[int]:
    """A request payload (what a client sends), for tests and tools."""
    head = _HEADER.pack(seq & 0xFFFF, session, opcode, len(data), 0, 0, 0, offset)
    return list((head + data).ljust(FTP_PAYLOAD_BYTES, b"\x00")[:FTP_PAYLOAD_BYTES])


def _error_for(opcode: int) -> int | None:
    """The NAK's error for a request opcode, None for RESETSESSIONS (ACKed)."""
    if opcode == mavlink2.MAV_FTP_OPCODE_RESETSESSION:
        return None
    if opcode in _NOT_FOUND:
        return int(mavlink2.MAV_FTP_ERR_FILENOTFOUND)
    if opcode in _NO_SESSION:
        return int(mavlink2.MAV_FTP_ERR_INVALIDSESSION)
    if opcode in _READ_ONLY:
        return int(mavlink2.MAV_FTP_ERR_FILEPROTECTED)
    return int(mavlink2.MAV_FTP_ERR_UNKNOWNCOMMAND)


def ftp_reply(request: Any) -> Any | None:
    """The FILE_TRANSFER_PROTOCOL reply to a request, addressed to its sender; None for an ACK
    or NAK (a reply is never answered). See the module docstring for the error chosen."""
    seq, session, opcode, *_ = ftp_header(request.payload)
    if opcode in _REPLIES:
        return None
    error = _error_for(opcode)
    if error is None:
        head = _HEADER.pack((seq + 1) & 0xFFFF, session, mavlink2.MAV_FTP_OPCODE_ACK, 0, opcode,
                            0, 0, 0)  # fmt: skip
        body = head
    else:
        head = _HEADER.pack((seq + 1) & 0xFFFF, session, mavlink2.MAV_FTP_OPCODE_NAK, 1, opcode,
                            0, 0, 0)  # fmt: skip
        body = head + bytes([error])
    payload = list(body.ljust(FTP_PAYLOAD_BYTES, b"\x00"))
    return mavlink2.MAVLink_file_transfer_protocol_message(
        0, request.get_srcSystem(), request.get_srcComponent(), payload
    )
