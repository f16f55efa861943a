"""Under a flood from another system, the operator keeps control of the vehicle.

    python benchmarks/flood.py [--rate 5000] [--seconds 30] [--baseline-seconds 5]
                               [--gcs-mode both] [--flood-sockets 1] [--frames-per-datagram 1]
                               [--map 1] [--model models/clover_ppmc.onnx] [--json figures.json]

A bounded, loopback-only load that stops by itself. For each ``--gcs-mode`` in turn:

* ``ppmc-sim --realtime`` and ``ppmc-runtime --realtime`` on free ports, with a timestamping UDP
  relay between them (as in ``benchmarks/sitl_speed.py``) that records every new servo frame;
* an **operator** ground station (system 255, component 190) connected as usual: it beats at
  1 Hz, sends PARAM_REQUEST_READ every ``--param-interval`` s and a COMMAND_LONG
  REQUEST_MESSAGE(AUTOPILOT_VERSION) every ``--command-interval`` s, and during the flood it
  uploads a mission, arms, sets AUTO, then HOLD and disarms (each with retries every 1 s);
* after ``--baseline-seconds`` alone, a **flooder** (a child process, system 200) sends
  ``--rate`` datagrams/s for ``--seconds`` to the runtime's own UDP socket: valid requests that
  make the vehicle reply (PARAM_REQUEST_LIST, PARAM_REQUEST_READ, MISSION_REQUEST_LIST,
  COMMAND_LONG REQUEST_MESSAGE for AUTOPILOT_VERSION and HOME_POSITION), and garbage (random
  bytes, truncated frames, frames with a bad CRC). Nothing it sends changes the vehicle.

Where the flooder sends. ``udpout`` (the runtime's default, ``--gcs udpout:127.0.0.1:PORT``):
the runtime's socket is bound to an ephemeral port by its first send; the operator learns it
from the source address of the vehicle's datagrams and the flooder sends there. With udpout the
runtime sends everything, replies to the flooder included, to the one operator address.
``udpin`` (``--gcs udpin:127.0.0.1:PORT``): the runtime listens on a known port; the operator
and the flooder both send there. pymavlink's udpin socket then sends every message to *every*
address it has ever heard from (``mavudp.clients``, with no expiry), so the flooder gets the
vehicle's telemetry and the operator the replies meant for the flooder; ``--flood-sockets N``
makes the flooder send from N source ports, and the runtime then sends each message N + 1 times.

Figures (flood window = the ``--seconds`` of flooding; baseline = the seconds before):

* longest gap between the vehicle's HEARTBEATs at the operator, from the first heartbeat of the
  baseline to the end of the flood. Target <= 1.5 s.
* operator PARAM_REQUEST_READ round trip p50/p95 and the share answered (a request unanswered
  after 5 s is lost). The reply is the first PARAM_VALUE of the requested name after the
  request: PARAM_VALUE names no recipient, so when the flooder's PARAM_VALUEs reach the
  operator too (both modes, today) one of them may answer first, and the figure is then a
  lower bound and is printed as such, unjudged; the leak itself is counted (``foreign
  PARAM_VALUEs``, ``leaked to operator``). Target p95 <= 1 s and >= 90 % answered.
* operator COMMAND_LONG round trip p50/p95 (three harmless commands in turn: REQUEST_MESSAGE,
  GET_HOME_POSITION, REQUEST_AUTOPILOT_CAPABILITIES): a COMMAND_ACK names the command and is
  addressed to system 255, so it is unambiguous. Target p95 <= 1 s and >= 90 % answered.
* the operator's mission upload, ARM, AUTO, HOLD, DISARM during the flood: every one
  acknowledged as accepted within 10 tries of 1 s (``ok:TRIES``). An ACK that comes later than
  its try is taken by the next try of the same command (AUTO's by HOLD: both DO_SET_MODE).
* the share of the flood's datagrams the kernel dropped at the runtime's socket (its receive
  buffer full: the ``drops`` column of /proc/net/udp): what the runtime did not read in time,
  the operator's datagrams dropped in the same proportion.
* control-loop period: |inter-arrival of new servo frames - nominal period| at the relay, p99,
  in the flood window (and the baseline). Target <= 2 ms.
* telemetry at the operator (SYS_STATUS, GLOBAL_POSITION_INT, LOCAL_POSITION_NED, ATTITUDE,
  NAV_CONTROLLER_OUTPUT, MISSION_CURRENT, VFR_HUD) in msgs/s, baseline against flood. Target:
  flood >= 90 % of baseline.
* replies/s received by the flooder, and the messages the operator got that were not its own
  (PARAM_VALUEs beyond one per request, COMMAND_ACK / MISSION_COUNT addressed to others): what
  a per-sender reply limit should bound.
* the runtime's VmRSS (``/proc/PID/status``) at the flood's start and 2 s after its end.
  Target growth < 20 MB. And whether the runtime is still running at the end.

Prints a table per mode (figure, value, target, pass); ``--json`` also writes the figures.
Exit status 0 when it ran (whatever passed), 2 on bad arguments, 1 when the stack did not start.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import random
import select
import socket
import struct
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from protocols.mavlink import RoverMode, mavlink2  # noqa: E402
from sim_vehicle.stack import (  # noqa: E402
    GCS_COMPONENT_ID,
    GCS_SYSTEM_ID,
    Figure,
    free_udp_port,
    print_figures,
    rss_mb,
    start_runtime,
    start_sim,
    stop,
    to_e7,
)

from pymavlink import mavutil  # noqa: E402  # isort: skip  (after protocols.mavlink chose MAVLink 2)

DEFAULT_MODEL = Path("models/clover_ppmc.onnx")
FLOODER_SYSTEM_ID, FLOODER_COMPONENT_ID = 200, 190
OPERATOR_PARAMS = ("WP_BOX_M", "FS_GCS_ENABLE", "FS_GCS_TIMEOUT", "FS_LINK_TIMEOUT",
                   "FS_CRASH_ANGLE", "FS_STUCK_TIME", "FS_STUCK_SPEED", "FENCE_ENABLE",
                   "FENCE_MAP_HALF", "FENCE_RADIUS")  # fmt: skip
"""The operator reads these in turn, so a lost request never makes a later reply look late."""
OPERATOR_COMMANDS = (
    (mavlink2.MAV_CMD_REQUEST_MESSAGE, mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION),
    (mavlink2.MAV_CMD_GET_HOME_POSITION, 0),
    (mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1),
)
"""Harmless commands the operator sends in turn: their COMMAND_ACKs name the command and the
requester, so each matches its own probe."""
WAYPOINT = (12.0, 7.0)
"""The paper's test case 1 on map 1: ~200 s of driving at 0.2 m/s, so the rover drives through
the whole flood unless a failsafe holds it."""
TELEMETRY = frozenset(
    {"SYS_STATUS", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "ATTITUDE",
     "NAV_CONTROLLER_OUTPUT", "MISSION_CURRENT", "VFR_HUD"}
)  # fmt: skip
LOST_AFTER_S = 5.0

TARGET_HEARTBEAT_GAP_S = 1.5
TARGET_RTT_P95_S = 1.0
TARGET_ANSWERED = 0.90
TARGET_PERIOD_P99_MS = 2.0
TARGET_TELEMETRY_RATIO = 0.90
TARGET_RSS_GROWTH_MB = 20.0

FLOOD_MIX: tuple[tuple[str, float], ...] = (
    ("PARAM_REQUEST_LIST", 0.10),
    ("PARAM_REQUEST_READ", 0.10),
    ("MISSION_REQUEST_LIST", 0.10),
    ("REQUEST_MESSAGE AUTOPILOT_VERSION", 0.10),
    ("REQUEST_MESSAGE HOME_POSITION", 0.10),
    ("random bytes", 0.20),
    ("truncated frame", 0.15),
    ("bad CRC", 0.15),
)
"""What the flooder sends, by share of frames."""


def udp_drops(port: int) -> int | None:
    """The kernel's count of datagrams dropped at the UDP socket bound to ``port`` (its receive
    buffer was full): the last column of /proc/net/udp. None when no such socket is found."""
    try:
        lines = Path("/proc/net/udp").read_text().splitlines()[1:]
    except OSError:
        return None
    for line in lines:
        fields = line.split()
        if int(fields[1].rsplit(":", 1)[1], 16) == port:
            return int(fields[-1])
    return None


def percentile(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


# -- the flooder ---------------------------------------------------------------------------------


VALID_KINDS = tuple(kind for kind, _ in FLOOD_MIX[:5])


def mix_of(name: str) -> tuple[tuple[str, float], ...]:
    """FLOOD_MIX, or only its valid requests or only its garbage (``--mix``)."""
    if name == "valid":
        return tuple((k, w) for k, w in FLOOD_MIX if k in VALID_KINDS)
    if name == "garbage":
        return tuple((k, w) for k, w in FLOOD_MIX if k not in VALID_KINDS)
    return FLOOD_MIX


def flood_pool(seed: int, mix: str = "all", size: int = 4000) -> list[tuple[str, bytes]]:
    """``size`` frames in the proportions of the mix, built once so sending costs no packing."""
    rng = random.Random(seed)
    mav = mavlink2.MAVLink(None, srcSystem=FLOODER_SYSTEM_ID, srcComponent=FLOODER_COMPONENT_ID)

    def valid(kind: str) -> bytes:
        if kind == "PARAM_REQUEST_LIST":
            msg = mavlink2.MAVLink_param_request_list_message(1, 1)
        elif kind == "PARAM_REQUEST_READ":
            msg = mavlink2.MAVLink_param_request_read_message(1, 1, b"", rng.randrange(10))
        elif kind == "MISSION_REQUEST_LIST":
            msg = mavlink2.MAVLink_mission_request_list_message(1, 1, 0)
        else:
            msg_id = (
                mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION
                if kind.endswith("AUTOPILOT_VERSION")
                else mavlink2.MAVLINK_MSG_ID_HOME_POSITION
            )
            msg = mavlink2.MAVLink_command_long_message(
                1, 1, mavlink2.MAV_CMD_REQUEST_MESSAGE, 0, msg_id, 0, 0, 0, 0, 0, 0
            )
        return bytes(msg.pack(mav))

    kinds = [k for k, _ in mix_of(mix)]
    weights = [w for _, w in mix_of(mix)]
    pool = []
    for _ in range(size):
        kind = rng.choices(kinds, weights)[0]
        if kind == "random bytes":
            frame = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 281)))
        elif kind == "truncated frame":
            whole = valid(rng.choice(VALID_KINDS))
            frame = whole[: rng.randrange(1, len(whole))]
        elif kind == "bad CRC":
            corrupted = bytearray(valid(rng.choice(VALID_KINDS)))
            corrupted[-1 - rng.randrange(2)] ^= 1 + rng.randrange(255)
            frame = bytes(corrupted)
        else:
            frame = valid(kind)
        pool.append((kind, frame))
    return pool


def _flooder(
    target: tuple[str, int], rate: float, seconds: float, sockets: int, per_datagram: int,
    seed: int, mix: str, conn: Any,
) -> None:  # fmt: skip
    """Send ``rate`` frames/s for ``seconds``; count what comes back, by MAVLink message id."""
    pool = flood_pool(seed, mix)
    socks = []
    for _ in range(sockets):
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        sock.setblocking(False)
        socks.append(sock)
    sent = errors = received = 0
    received_ids: dict[int, int] = {}
    sent_kinds: dict[str, int] = {}
    i = 0
    start = time.perf_counter()
    end = start + seconds
    conn.send(("started", time.monotonic()))
    while True:
        now = time.perf_counter()
        if now >= end:
            break
        due = min(int((now - start) * rate), sent + 2000)  # catch up, never in one huge burst
        while sent < due:
            frames = [pool[(i + j) % len(pool)] for j in range(per_datagram)]
            i += per_datagram
            try:
                socks[(i // per_datagram) % sockets].sendto(b"".join(f for _, f in frames), target)
            except OSError:
                errors += 1
            for kind, _ in frames:
                sent_kinds[kind] = sent_kinds.get(kind, 0) + 1
            sent += per_datagram
        ready, _, _ = select.select(socks, [], [], 0.001)
        for sock in ready:
            for _ in range(1000):
                try:
                    data = sock.recv(65536)
                except OSError:
                    break
                received += 1
                if len(data) >= 10 and data[0] == 0xFD:
                    msg_id = data[7] | data[8] << 8 | data[9] << 16
                    received_ids[msg_id] = received_ids.get(msg_id, 0) + 1
    elapsed = time.perf_counter() - start
    conn.send(
        {
            "sent_frames": sent,
            "send_errors": errors,
            "elapsed_s": elapsed,
            "sent_rate": sent / elapsed,
            "sent_kinds": sent_kinds,
            "received_datagrams": received,
            "received_by_id": {
                mavlink2.mavlink_map[k].msgname if k in mavlink2.mavlink_map else str(k): v
                for k, v in received_ids.items()
            },
        }
    )
    for sock in socks:
        sock.close()


# -- the timestamping relay between runtime and simulator ---------------------------------------


def _relay(sim_port: int, conn: Any) -> None:
    """Forward runtime -> sim and back; timestamp each NEW servo frame (frame rate, counter)."""
    front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    front.bind(("127.0.0.1", 0))
    back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    back.bind(("127.0.0.1", 0))
    conn.send(front.getsockname()[1])
    sim_address = ("127.0.0.1", sim_port)
    runtime_address = None
    records: list[tuple[float, int]] = []
    last_count = None
    while not conn.poll():
        ready, _, _ = select.select([front, back], [], [], 0.05)
        for sock in ready:
            try:
                data, sender = sock.recvfrom(65536)
                if sock is front:
                    stamp = time.monotonic()
                    if len(data) >= 8:
                        _, rate_hz, count = struct.unpack_from("<HHI", data)
                        if count != last_count:
                            records.append((stamp, rate_hz))
                            last_count = count
                    runtime_address = sender
                    back.sendto(data, sim_address)
                elif runtime_address is not None:
                    front.sendto(data, runtime_address)
            except OSError:
                pass  # e.g. ECONNREFUSED while the sim is not up; the runtime resends
    conn.send(records)
    front.close()
    back.close()


def period_jitter(records: list[tuple[float, int]], t0: float, t1: float) -> dict[str, Any]:
    stamps = np.array([t for t, _ in records if t0 <= t <= t1])
    rates = {r for t, r in records if t0 <= t <= t1}
    if len(stamps) < 3 or len(rates) != 1:
        return {"periods": max(0, len(stamps) - 1), "p50_ms": None, "p99_ms": None, "max_ms": None}
    nominal_s = 1.0 / rates.pop()
    jitter_ms = np.abs(np.diff(stamps) - nominal_s) * 1e3
    return {
        "periods": len(jitter_ms),
        "nominal_ms": nominal_s * 1e3,
        "mean_period_ms": float(np.diff(stamps).mean() * 1e3),
        "p50_ms": float(np.percentile(jitter_ms, 50)),
        "p99_ms": float(np.percentile(jitter_ms, 99)),
        "max_ms": float(jitter_ms.max()),
    }


# -- the operator --------------------------------------------------------------------------------


class Operator:
    """A ground station that keeps its background traffic going while it waits for replies."""

    def __init__(self, conn: Any, param_interval_s: float, command_interval_s: float) -> None:
        self.conn = conn
        self.mav = conn.mav
        self.param_interval_s = param_interval_s
        self.command_interval_s = command_interval_s
        self.heartbeats: list[float] = []
        self.telemetry: list[float] = []
        self.counts: dict[str, int] = {}
        self.leaked: list[float] = []
        self.foreign_params: list[float] = []
        """PARAM_VALUEs that answered no pending request of the operator's."""
        """Times of messages meant for someone else (see the module docstring)."""
        self.param_probes: list[tuple[float, float | None]] = []  # (sent, round trip)
        self.command_probes: list[tuple[float, float | None]] = []
        self._param_pending: dict[str, int] = {}  # name -> index in param_probes
        self._command_pending: dict[int, int] = {}  # command -> index in command_probes
        self._next_beat = self._next_param = self._next_command = 0.0
        self.probing = False
        self.statustexts: list[tuple[float, str]] = []

    def pump(self, timeout_s: float = 0.01) -> list[Any]:
        now = time.monotonic()
        if now >= self._next_beat:
            self._next_beat = now + 1.0
            self.mav.heartbeat_send(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        if self.probing and now >= self._next_param:
            self._next_param = now + self.param_interval_s
            name = OPERATOR_PARAMS[len(self.param_probes) % len(OPERATOR_PARAMS)]
            self.mav.param_request_read_send(1, 1, name.encode(), -1)
            self._param_pending[name] = len(self.param_probes)  # an older one is lost
            self.param_probes.append((now, None))
        if self.probing and now >= self._next_command:
            self._next_command = now + self.command_interval_s
            command, param1 = OPERATOR_COMMANDS[len(self.command_probes) % len(OPERATOR_COMMANDS)]
            self.mav.command_long_send(1, 1, command, 0, param1, 0, 0, 0, 0, 0, 0)
            self._command_pending[command] = len(self.command_probes)
            self.command_probes.append((now, None))
        got = []
        msg = self.conn.recv_match(blocking=True, timeout=timeout_s)
        while msg is not None:
            if msg.get_type() != "BAD_DATA" and msg.get_srcSystem() == 1:
                got.append(msg)
                self._account(msg, time.monotonic())
            msg = self.conn.recv_match(blocking=False)
        return got

    def _account(self, msg: Any, t: float) -> None:
        kind = msg.get_type()
        self.counts[kind] = self.counts.get(kind, 0) + 1
        if kind == "HEARTBEAT":
            self.heartbeats.append(t)
        elif kind in TELEMETRY:
            self.telemetry.append(t)
        elif kind == "STATUSTEXT":
            text = msg.text.decode("ascii", "replace") if isinstance(msg.text, bytes) else msg.text
            self.statustexts.append((t, text.rstrip("\0")))
        elif kind == "PARAM_VALUE":
            name = msg.param_id.decode() if isinstance(msg.param_id, bytes) else msg.param_id
            i = self._param_pending.pop(name.rstrip("\0"), None)
            if i is not None and t - self.param_probes[i][0] <= LOST_AFTER_S:
                self.param_probes[i] = (self.param_probes[i][0], t - self.param_probes[i][0])
            else:
                self.leaked.append(t)
                self.foreign_params.append(t)
        elif kind in ("COMMAND_ACK", "MISSION_COUNT", "MISSION_ACK", "MISSION_REQUEST_INT"):
            if (msg.target_system, msg.target_component) != (GCS_SYSTEM_ID, GCS_COMPONENT_ID):
                self.leaked.append(t)
            elif kind == "COMMAND_ACK" and msg.command in self._command_pending:
                i = self._command_pending.pop(msg.command)
                if t - self.command_probes[i][0] <= LOST_AFTER_S:
                    self.command_probes[i] = (
                        self.command_probes[i][0],
                        t - self.command_probes[i][0],
                    )

    def wait_for(self, kind: str, condition: Any, timeout_s: float) -> Any:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for msg in self.pump():
                if msg.get_type() == kind and condition(msg):
                    return msg
        return None

    def transact(self, send: Any, kind: str, condition: Any, tries: int = 10) -> dict[str, Any]:
        """``send()``, then wait 1 s for a matching reply; again up to ``tries`` times."""
        start = time.monotonic()
        for attempt in range(1, tries + 1):
            send()
            reply = self.wait_for(kind, condition, 1.0)
            if reply is not None:
                return {"reply": reply, "tries": attempt, "s": time.monotonic() - start}
        return {"reply": None, "tries": tries, "s": time.monotonic() - start}

    def command(self, command: int, *params: float) -> dict[str, Any]:
        p = [*params, 0, 0, 0, 0, 0, 0, 0][:7]
        result = self.transact(
            lambda: self.mav.command_long_send(1, 1, command, 0, *p),
            "COMMAND_ACK",
            lambda m: m.command == command and m.target_system == GCS_SYSTEM_ID,
        )
        reply = result.pop("reply")
        result["ok"] = reply is not None and reply.result == mavlink2.MAV_RESULT_ACCEPTED
        return result

    def upload(self, xy_m: tuple[float, float]) -> dict[str, Any]:
        """One NAV_WAYPOINT: COUNT (retried) -> REQUEST_INT 0 -> ITEM_INT 0 (retried) -> ACK."""
        lat, lon = to_e7(*xy_m)
        ours = (GCS_SYSTEM_ID, GCS_COMPONENT_ID)
        start = time.monotonic()
        first = self.transact(
            lambda: self.mav.mission_count_send(1, 1, 1, 0),
            "MISSION_REQUEST_INT",
            lambda m: (m.target_system, m.target_component) == ours and m.seq == 0,
        )
        if first["reply"] is None:
            return {"ok": False, "tries": first["tries"], "s": time.monotonic() - start}
        second = self.transact(
            lambda: self.mav.mission_item_int_send(
                1, 1, 0, 3, 16, 1, 1, 0, 0, 0, 0, lat, lon, 0, 0
            ),
            "MISSION_ACK",
            lambda m: (m.target_system, m.target_component) == ours,
        )
        reply = second["reply"]
        return {
            "ok": reply is not None and reply.type == mavlink2.MAV_MISSION_ACCEPTED,
            "tries": first["tries"] + second["tries"],
            "s": time.monotonic() - start,
        }

    def idle(self, until: float) -> None:
        while time.monotonic() < until:
            self.pump()


# -- one mode ------------------------------------------------------------------------------------


def run_mode(args: argparse.Namespace, mode: str) -> dict[str, Any]:
    ctx = mp.get_context("fork")
    relay_parent, relay_child = ctx.Pipe()
    sim, sim_port = start_sim("--map", args.map, "--realtime")
    relay = ctx.Process(target=_relay, args=(sim_port, relay_child), daemon=True)
    relay.start()
    relay_port = relay_parent.recv()
    if mode == "udpout":
        conn = mavutil.mavlink_connection(
            "udpin:127.0.0.1:0", source_system=GCS_SYSTEM_ID,
            source_component=GCS_COMPONENT_ID, dialect="common",
        )  # fmt: skip
        gcs_port = conn.port.getsockname()[1]
        runtime = start_runtime(args.model, relay_port, gcs_port, "--realtime")
    else:
        runtime_port = free_udp_port()
        runtime = start_runtime(
            args.model, relay_port, 0, "--realtime", "--gcs", f"udpin:127.0.0.1:{runtime_port}"
        )
        conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{runtime_port}", source_system=GCS_SYSTEM_ID,
            source_component=GCS_COMPONENT_ID, dialect="common",
        )  # fmt: skip
    op = Operator(conn, args.param_interval, args.command_interval)
    flood_parent, flood_child = ctx.Pipe()
    flooder = None
    figures: dict[str, Any] = {"mode": mode}
    try:
        if op.wait_for("HEARTBEAT", lambda m: True, 60) is None:
            code = runtime.poll()
            raise RuntimeError(f"no vehicle heartbeat (runtime exit code {code})")
        if mode == "udpout":
            # The operator's udpin socket learned the runtime's ephemeral address.
            target: tuple[str, int] = next(iter(conn.clients))
        else:
            target = ("127.0.0.1", runtime_port)
        figures["flood_target"] = f"{target[0]}:{target[1]}"
        op.idle(time.monotonic() + 1.0)  # settle
        op.probing = True
        base0 = time.monotonic()
        op.idle(base0 + args.baseline_seconds)
        base1 = time.monotonic()
        figures["rss_start_mb"] = rss_mb(runtime.pid)
        drops0 = udp_drops(target[1])
        flooder = ctx.Process(
            target=_flooder,
            args=(target, args.rate, args.seconds, args.flood_sockets,
                  args.frames_per_datagram, args.seed, args.mix, flood_child),
            daemon=True,
        )  # fmt: skip
        flooder.start()
        _, flood0 = flood_parent.recv()
        flood_end = flood0 + args.seconds
        # The operator flies while flooded: upload, arm, AUTO ... HOLD, disarm.
        control: dict[str, Any] = {}
        op.idle(flood0 + min(1.0, args.seconds / 10))
        control["upload"] = op.upload(WAYPOINT)
        control["arm"] = op.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        control["auto"] = op.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, RoverMode.AUTO)
        op.idle(flood_end - min(2.0, args.seconds / 5))
        control["hold"] = op.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, RoverMode.HOLD)
        control["disarm"] = op.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0)
        op.idle(flood_end)
        flood_stats = flood_parent.recv() if flood_parent.poll(30) else {}
        drops1 = udp_drops(target[1])
        figures["kernel_drops"] = None if None in (drops0, drops1) else drops1 - drops0  # type: ignore[operator]
        flood1 = time.monotonic()
        op.probing = False
        op.idle(flood1 + 2.0)
        figures["rss_end_mb"] = rss_mb(runtime.pid)
        figures["runtime_alive"] = runtime.poll() is None
    finally:
        if flooder is not None:
            flooder.join(5)
            if flooder.is_alive():
                flooder.kill()
        relay_parent.send("stop")
        records = relay_parent.recv() if relay_parent.poll(10) else []
        relay.join(5)
        runtime_result = stop(runtime)
        stop(sim)
        conn.close()
    figures["runtime_exit"] = runtime_result[0]
    figures["runtime_stderr_tail"] = runtime_result[2].strip().splitlines()[-5:]
    figures["control"] = control
    figures["flooder"] = flood_stats
    beats = [t for t in op.heartbeats if base0 - 1.0 <= t <= flood1]
    beats_edges = [base0, *beats, flood1]
    figures["heartbeat_gap_max_s"] = float(np.diff(beats_edges).max())

    def probes(items: list[tuple[float, float | None]], t0: float, t1: float) -> dict[str, Any]:
        sent = [(s, rtt) for s, rtt in items if t0 <= s < t1]
        rtts = [rtt for _, rtt in sent if rtt is not None]
        return {
            "sent": len(sent),
            "answered": len(rtts),
            "answered_share": len(rtts) / len(sent) if sent else None,
            "p50_s": percentile(rtts, 50),
            "p95_s": percentile(rtts, 95),
            "max_s": max(rtts) if rtts else None,
        }

    def rate(stamps: list[float], t0: float, t1: float) -> float:
        return sum(1 for t in stamps if t0 <= t < t1) / (t1 - t0)

    for phase, (t0, t1) in {"baseline": (base0, base1), "flood": (flood0, flood1)}.items():
        figures[phase] = {
            "seconds": t1 - t0,
            "param": probes(op.param_probes, t0, t1),
            "command": probes(op.command_probes, t0, t1),
            "telemetry_per_s": rate(op.telemetry, t0, t1),
            "heartbeats_per_s": rate(op.heartbeats, t0, t1),
            "leaked_to_operator_per_s": rate(op.leaked, t0, t1),
            "foreign_param_values": sum(1 for t in op.foreign_params if t0 <= t < t1),
            "period": period_jitter(records, t0, t1),
        }
    figures["operator_counts"] = op.counts
    figures["statustexts"] = [text for t, text in op.statustexts if t >= base0][-20:]
    return figures


def _fmt(value: float | None, spec: str, unit: str = "") -> str:
    return "n/a" if value is None else f"{value:{spec}}{unit}"


def report(f: dict[str, Any], args: argparse.Namespace) -> list[Figure]:
    base, flood, fl = f["baseline"], f["flood"], f["flooder"]
    control = f["control"]
    rss_growth = (
        None if f["rss_end_mb"] is None or f["rss_start_mb"] is None
        else f["rss_end_mb"] - f["rss_start_mb"]
    )  # fmt: skip
    ratio = flood["telemetry_per_s"] / base["telemetry_per_s"] if base["telemetry_per_s"] else None
    replies = fl.get("received_datagrams", 0) / fl["elapsed_s"] if fl else None
    p95, fp = flood["param"]["p95_s"], flood["param"]
    cp95 = flood["command"]["p95_s"]
    jit, bjit = flood["period"]["p99_ms"], base["period"]["p99_ms"]
    all_control = all(c["ok"] for c in control.values())
    # With foreign PARAM_VALUEs arriving, the first one of a name may answer the operator's
    # request for it: the figures are then lower bounds, not judged; the command probes are.
    ambiguous = flood["foreign_param_values"] > 0
    note = " (lower bound)" if ambiguous else ""
    rows: list[Figure] = [
        ("flood sent", _fmt(fl.get("sent_rate"), ".0f", " frames/s") if fl else "n/a",
         f"{args.rate:g} frames/s", None),
        ("heartbeat gap max", _fmt(f["heartbeat_gap_max_s"], ".2f", " s"),
         f"<= {TARGET_HEARTBEAT_GAP_S:g} s", f["heartbeat_gap_max_s"] <= TARGET_HEARTBEAT_GAP_S),
        ("param RTT p50 (flood)", _fmt(fp["p50_s"], ".3f", " s"), "-", None),
        ("param RTT p95 (flood)", _fmt(p95, ".3f", " s") + note, f"<= {TARGET_RTT_P95_S:g} s",
         None if ambiguous else p95 is not None and p95 <= TARGET_RTT_P95_S),
        ("param answered (flood)",
         f"{fp['answered']}/{fp['sent']}" + note, f">= {TARGET_ANSWERED:.0%}",
         None if ambiguous else
         fp["answered_share"] is not None and fp["answered_share"] >= TARGET_ANSWERED),
        ("foreign PARAM_VALUEs at operator", str(flood["foreign_param_values"]), "-", None),
        ("param RTT p95 (baseline)", _fmt(base["param"]["p95_s"], ".3f", " s"), "-", None),
        ("command RTT p95 (flood)", _fmt(cp95, ".3f", " s"), f"<= {TARGET_RTT_P95_S:g} s",
         cp95 is not None and cp95 <= TARGET_RTT_P95_S),
        ("command answered (flood)",
         f"{flood['command']['answered']}/{flood['command']['sent']}", f">= {TARGET_ANSWERED:.0%}",
         flood["command"]["answered_share"] is not None
         and flood["command"]["answered_share"] >= TARGET_ANSWERED),
        ("upload/arm/AUTO/HOLD/disarm",
         " ".join(f"{'ok' if c['ok'] else 'FAIL'}:{c['tries']}" for c in control.values()),
         "all ok", all_control),
        ("period jitter p99 (baseline)", _fmt(bjit, ".3f", " ms"), "-", None),
        ("period jitter p99 (flood)", _fmt(jit, ".3f", " ms"), f"<= {TARGET_PERIOD_P99_MS:g} ms",
         jit is not None and jit <= TARGET_PERIOD_P99_MS),
        ("telemetry baseline", _fmt(base["telemetry_per_s"], ".1f", " msg/s"), "-", None),
        ("telemetry flood", _fmt(flood["telemetry_per_s"], ".1f", " msg/s"),
         f">= {TARGET_TELEMETRY_RATIO:.0%} of base",
         ratio is not None and ratio >= TARGET_TELEMETRY_RATIO),
        ("dropped by the kernel", "n/a" if f["kernel_drops"] is None or not fl
         else f"{f['kernel_drops'] / max(1, fl['sent_frames'] // args.frames_per_datagram):.0%}"
         " of datagrams", "-", None),
        ("replies to the flooder", _fmt(replies, ".0f", " msg/s"), "-", None),
        ("leaked to operator (flood)", _fmt(flood["leaked_to_operator_per_s"], ".0f", " msg/s"),
         "-", None),
        ("runtime RSS start -> end",
         f"{_fmt(f['rss_start_mb'], '.1f')} -> {_fmt(f['rss_end_mb'], '.1f')} MB", "-", None),
        ("runtime RSS growth", _fmt(rss_growth, "+.1f", " MB"), f"< {TARGET_RSS_GROWTH_MB:g} MB",
         rss_growth is not None and rss_growth < TARGET_RSS_GROWTH_MB),
        ("runtime still running", str(f["runtime_alive"]), "True", f["runtime_alive"]),
    ]  # fmt: skip
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        epilog="What each figure means and how the flooder reaches the runtime: the module "
        "docstring (benchmarks/flood.py) and docs/reliability.md, 'Load and soak'.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL, help="exported ONNX policy")
    parser.add_argument("--map", default="1", help="terrain map for the simulator")
    parser.add_argument("--rate", type=float, default=5000.0, help="flood frames per second")
    parser.add_argument("--seconds", type=float, default=30.0, help="flood duration (s)")
    parser.add_argument(
        "--baseline-seconds", type=float, default=5.0, help="operator alone before the flood (s)"
    )
    parser.add_argument(
        "--gcs-mode",
        choices=("udpout", "udpin", "both"),
        default="both",
        help="the runtime's --gcs: udpout (its default; the flooder sends to its ephemeral "
        "port) or udpin (a known port both senders use); both: one after the other",
    )
    parser.add_argument(
        "--flood-sockets", type=int, default=1, help="source ports the flooder sends from"
    )
    parser.add_argument(
        "--frames-per-datagram",
        type=int,
        default=1,
        help="flood frames glued into each datagram (MAVLink over UDP allows several)",
    )
    parser.add_argument(
        "--param-interval", type=float, default=0.2, help="operator PARAM_REQUEST_READ period (s)"
    )
    parser.add_argument(
        "--command-interval", type=float, default=1.0, help="operator COMMAND_LONG period (s)"
    )
    parser.add_argument(
        "--mix",
        choices=("all", "valid", "garbage"),
        default="all",
        help="what the flooder sends: the whole mix, only its valid requests, only its garbage",
    )
    parser.add_argument("--seed", type=int, default=1, help="seed of the flood's content")
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args(argv)
    if not args.model.is_file():
        parser.error(f"model {args.model} does not exist")
    for name in ("rate", "seconds", "param_interval", "command_interval"):
        if not getattr(args, name) > 0:
            parser.error(f"--{name.replace('_', '-')} must be > 0")
    if args.baseline_seconds < 1:
        parser.error("--baseline-seconds must be at least 1")
    if args.seconds < 3:
        parser.error("--seconds must be at least 3 (the operator flies a mission in the flood)")
    if not 1 <= args.flood_sockets <= 1000:
        parser.error("--flood-sockets must be in [1, 1000]")
    if not 1 <= args.frames_per_datagram <= 32:
        parser.error("--frames-per-datagram must be in [1, 32]")
    if args.rate > 100_000:
        parser.error("--rate above 100000 frames/s is not a bounded load")

    modes = ["udpout", "udpin"] if args.gcs_mode == "both" else [args.gcs_mode]
    results = []
    for mode in modes:
        print(
            f"{mode}: {args.baseline_seconds:g} s baseline, then {args.rate:g} frames/s for "
            f"{args.seconds:g} s from {args.flood_sockets} socket(s), "
            f"{args.frames_per_datagram} frame(s) per datagram ...",
            flush=True,
        )
        try:
            figures = run_mode(args, mode)
        except RuntimeError as error:
            print(f"flood.py: {mode}: {error}", file=sys.stderr)
            return 1
        results.append(figures)
        print()
        print(f"--gcs {mode}, flooder -> {figures['flood_target']}; mix: "
              + ", ".join(f"{k} {w:.0%}" for k, w in mix_of(args.mix)))  # fmt: skip
        fl = figures["flooder"]
        if fl:
            top = sorted(fl["received_by_id"].items(), key=lambda kv: -kv[1])[:6]
            print("flooder received: " + (", ".join(f"{k} {v}" for k, v in top) or "nothing"))
        top = sorted(figures["operator_counts"].items(), key=lambda kv: -kv[1])[:8]
        print("operator received: " + ", ".join(f"{k} {v}" for k, v in top))
        print(f"runtime exit {figures['runtime_exit']}; stderr tail: "
              + " | ".join(figures["runtime_stderr_tail"][-3:]))  # fmt: skip
        print_figures(report(figures, args))
        print(flush=True)
    if args.json is not None:
        record = {"args": {k: str(v) for k, v in vars(args).items()}, "modes": results}
        args.json.write_text(json.dumps(record, indent=2, default=str) + "\n")
    return 0


if __name__ == "__main__":
    os.environ.setdefault("MAVLINK20", "1")
    sys.exit(main())
