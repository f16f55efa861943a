"""``ppmc-runtime``: the onboard process. ONNX policy + mission executor + MAVLink vehicle.

Usage::

    ppmc-runtime --model policy.onnx [--gcs udpout:127.0.0.1:14550 ...] [--vehicle 127.0.0.1:9002]
                 [--home LAT,LON[,ALT]] [--realtime] [--state-dir DIR] [--signing-key FILE]
                 [--state-source sensors|truth] [--start-yaw RAD] [--estimator KEY=VALUE ...]

``--gcs`` is a pymavlink connection string: ``udpout:HOST:PORT`` sends to a ground station
listening there (MAVProxy ``--master=udpin:0.0.0.0:14550``, QGC's default) and takes its
replies on the same socket; ``udpin:HOST:PORT`` waits for a GCS to send first. Repeat it for
several ground stations: each link gets the telemetry and may command, and a request is
answered to the one who sent it (``runtime.links``).

The loop, once per control period (the model's ``control_period_s``, 0.1 s):
send the wheel commands of the last decision as one servo frame (frame rate 1/period, so the
simulator takes exactly one control step per frame, as the trainer's env does), receive the
period's sensor readings, make the state from them (``protocols.onboard``: the estimator, as
the env does; or the simulator's exact state with ``--state-source truth``), feed the
ground-station messages and the state to ``RoverVehicle``, send what it returns, and decide the
next wheel commands: the policy's while a mission is active, zero otherwise.

Clock. In lockstep (the default) the runtime's ``now`` is the simulator's timestamp, made
monotonic across simulator restarts, and the loop runs as fast as the simulator answers while
the policy drives; while nothing drives (disarmed, HOLD, no mission) it paces itself at one
frame per control period of wall time, so an idle stack costs no CPU and telemetry stays at
its nominal wall-clock rates for the GCS. With ``--realtime`` every frame is paced by the wall
clock and ``now`` is wall time since start. While the vehicle link is silent ``now`` advances
with the wall clock, so heartbeats keep flowing, and after FS_LINK_TIMEOUT the vehicle HOLDs.
One exchange waits at most FS_LINK_TIMEOUT / 2 for a state, so the failsafe fires within
1.5 x FS_LINK_TIMEOUT of the last state. The GCS-heartbeat failsafe gets the wall clock
separately (``RoverVehicle.handle/poll(wall_s=...)``): ground stations beat in real time.

State. The accepted mission, the rally points, the fence, the parameters and the signing
timestamp live in ``--state-dir`` (``runtime.persist``: atomic writes), are loaded at start and
saved before the MISSION_ACK or PARAM_VALUE that reports them goes out, so an acknowledged
change survives a SIGKILL.
Signing: ``runtime.signing``. Onboard logs, one per arming in ``--log-dir``: ``runtime.logs``.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import signal
import socket
import sys
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from protocols.contract import ActionMapping, observe
from protocols.estimator import EstimatorSettings
from protocols.geo import DEFAULT_ORIGIN, GeoOrigin, parse_home
from protocols.mavlink import (  # sets MAVLINK20 first
    VEHICLE_COMPONENT_ID,
    VEHICLE_SYSTEM_ID,
    frame_header,
    mavlink2,
    parse_datagram,
    read_signing_key,
    statustext,
)
from protocols.mission import MissionItem, MissionResult
from protocols.onboard import GroundHold, OnboardState
from protocols.recovery import StallRecovery
from protocols.sitl_json import LEFT_CHANNEL_INDEX, RIGHT_CHANNEL_INDEX, command_to_pwm
from protocols.state import StallClock, VehicleState
from runtime.budget import ReplyBudget
from runtime.links import GcsLinks, Origin, to_everyone
from runtime.logs import LogServer, LogStore, LogStoreSettings
from runtime.persist import StateFileError, StateStore, default_state_dir
from runtime.policy import Policy, PolicyError
from runtime.signing import LinkSigning
from runtime.vehicle import RoverVehicle, VehicleSettings
from runtime.vehicle_link import LinkFrame, SitlLink, SitlLinkSettings, VehicleLink

from pymavlink import mavutil  # isort: skip  (after protocols.mavlink chose MAVLink 2)


STATE_SOURCES = ("sensors", "truth")
DEFAULT_GCS_URL = "udpout:127.0.0.1:14550"
_MISSION, _RALLY = mavlink2.MAV_MISSION_TYPE_MISSION, mavlink2.MAV_MISSION_TYPE_RALLY
_FENCE = mavlink2.MAV_MISSION_TYPE_FENCE
_LOG_REQUESTS = frozenset({"LOG_REQUEST_LIST", "LOG_REQUEST_DATA", "LOG_REQUEST_END", "LOG_ERASE"})
_NOT_LOGGED = frozenset({"LOG_DATA"})
"""Sent but not written to the open log: a download of that log would otherwise grow it as
fast as it is read."""
STEP_TIMES_KEPT = 100_000
"""Driving periods whose onboard step time is kept for the figures printed at exit (2.8 h)."""


def parse_estimator_settings(items: list[str]) -> EstimatorSettings:
    """``["gravity_m_s2=1.62", "fix_expected=false"]`` on top of the estimator's defaults;
    ValueError of one line naming a bad or unknown key."""
    names = {f.name: f for f in fields(EstimatorSettings)}
    defaults = EstimatorSettings()
    changes: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or key not in names:
            raise ValueError(
                f"--estimator {item!r}: expected KEY=VALUE with KEY one of {', '.join(names)}"
            )
        kind = type(getattr(defaults, key))
        try:
            if kind is bool:
                if text.lower() not in ("true", "false", "1", "0"):
                    raise ValueError
                changes[key] = text.lower() in ("true", "1")
            else:
                changes[key] = kind(text)
        except ValueError:
            raise ValueError(f"--estimator {key}={text!r}: must be a {kind.__name__}") from None
    return replace(defaults, **changes)


@dataclass(frozen=True)
class RuntimeSettings:
    model_path: Path
    gcs_urls: tuple[str, ...] = (DEFAULT_GCS_URL,)
    """The ground-station links (``--gcs``, repeatable), pymavlink connection strings."""
    vehicle_host: str = "127.0.0.1"
    vehicle_port: int = 9002
    home: GeoOrigin = DEFAULT_ORIGIN
    realtime: bool = False
    state_dir: Path | None = None
    """Where the mission, parameters and signing state persist; None: ``default_state_dir``."""
    signing_key_file: Path | None = None
    """MAVLink 2 signing key file (``protocols.mavlink.parse_signing_key``); None: signing off
    until a SETUP_SIGNING sets a key (or one saved in the state directory is used)."""
    accept_signing_setup: bool = False
    """Let an unsigned SETUP_SIGNING set the first key while none is set (provisioning, e.g.
    MAVProxy's ``signing setup``); off, only a SETUP_SIGNING signed with the current key is
    taken (``runtime.signing``)."""
    state_source: str = "sensors"
    """"sensors": the onboard estimator's state from the vehicle's readings
    (``protocols.onboard``); "truth": the exact state a simulator sends (debugging, and the
    ``paper`` profile, which has no sensors)."""
    start_yaw_rad: float | None = None
    """The surveyed heading the rover starts at (ENU); None: unknown, found by the estimator."""
    estimator: EstimatorSettings = field(default_factory=EstimatorSettings)
    log_dir: Path | None = None
    """Where the onboard logs live (``runtime.logs``); None: ``STATE_DIR/logs``."""
    log_max_bytes: int = LogStoreSettings.max_total_bytes
    log_max_count: int = LogStoreSettings.max_logs

    def __post_init__(self) -> None:
        if self.state_source not in STATE_SOURCES:
            raise ValueError(
                f"state source must be one of {', '.join(STATE_SOURCES)}, got {self.state_source!r}"
            )
        if self.start_yaw_rad is not None and not math.isfinite(self.start_yaw_rad):
            raise ValueError(f"--start-yaw must be finite, got {self.start_yaw_rad!r}")
        if not 1 <= self.vehicle_port <= 65535:
            raise ValueError(f"vehicle port must be in [1, 65535], got {self.vehicle_port}")
        if not self.gcs_urls:
            raise ValueError("at least one --gcs link is needed")
        for url in self.gcs_urls:
            if not url.startswith(("udpout:", "udpin:", "udp:", "tcp:", "tcpin:")):
                raise ValueError(
                    f"--gcs must be a pymavlink URL like udpout:HOST:PORT, got {url!r}"
                )
        if len(set(self.gcs_urls)) != len(self.gcs_urls):
            raise ValueError(f"--gcs given the same link twice: {', '.join(self.gcs_urls)}")


class RuntimeClock:
    """The runtime's ``now``: simulator time in lockstep, wall time with ``realtime``.

    Always non-decreasing: a simulator restart (its timestamp drops) continues from the last
    ``now``, and time without vehicle states advances with the wall clock.
    """

    def __init__(self, realtime: bool, wall_s: float) -> None:
        self.realtime = realtime
        self._wall0 = wall_s
        self._offset_s = 0.0
        self._last_sim_s: float | None = None
        self.now = 0.0
        self._last_wall_s = wall_s

    def on_state(self, sim_time_s: float, wall_s: float) -> float:
        if self.realtime:
            return self.on_silence(wall_s)
        candidate = self._offset_s + sim_time_s
        if candidate < self.now:
            self._offset_s += self.now - candidate
            candidate = self.now
        self.now, self._last_sim_s, self._last_wall_s = candidate, sim_time_s, wall_s
        return self.now

    def on_silence(self, wall_s: float) -> float:
        if self.realtime:
            self.now = max(self.now, wall_s - self._wall0)
        else:
            self.now += max(0.0, wall_s - self._last_wall_s)
        self._last_wall_s = wall_s
        return self.now


class _Stop(Exception):
    pass


def wheel_command(action: Any, mapping: ActionMapping) -> tuple[float, float] | None:
    """The wheel speeds for a policy action, or None when the action is not two finite numbers
    (the caller then stops the wheels and trips ``RoverVehicle.policy_fault``). A NaN passes
    ``np.clip`` and every comparison unchanged, so it has to be caught here, explicitly."""
    values = np.asarray(action, dtype=np.float64).reshape(-1)
    if values.shape != (2,) or not np.all(np.isfinite(values)):
        return None
    left, right = mapping.to_wheel_speeds(values)
    if not (math.isfinite(left) and math.isfinite(right)):
        return None
    return (left, right)


def capped(
    command: tuple[float, float], speed_cap_m_s: float | None, wheel_radius_m: float
) -> tuple[float, float]:
    """A mission's DO_CHANGE_SPEED as a wheel-speed cap: when the faster wheel would turn
    faster than the cap (over the wheel radius), both wheels slow by the same factor, so the
    rover drives the arc the policy chose, only slower. None: no cap."""
    if speed_cap_m_s is None:
        return command
    cap_rad_s = speed_cap_m_s / wheel_radius_m
    fastest = max(abs(command[0]), abs(command[1]))
    if fastest <= cap_rad_s:
        return command
    scale = cap_rad_s / fastest
    return (command[0] * scale, command[1] * scale)


MAX_GCS_DATAGRAMS_PER_PERIOD = 1000
"""Bounded, so a flood cannot starve the control loop; above the 500 datagrams that 5 000 a
second bring in a 0.1 s period, so such a flood is drained each period rather than left to fill
the socket's buffer, where the operator's datagrams would be dropped with the flooder's."""


class _DoublingReport:
    """A stderr line when a running count reaches 1, 2, 4, 8, ...: visible without flooding
    the log."""

    def __init__(self) -> None:
        self._reported = 0

    def update(self, count: int, text: str) -> None:
        if count > self._reported and (self._reported == 0 or count >= 2 * self._reported):
            self._reported = count
            print(f"ppmc-runtime: {text.format(count)}", file=sys.stderr, flush=True)


class Runtime:
    """The process loop; ``step`` is one control period."""

    def __init__(
        self,
        settings: RuntimeSettings,
        policy: Policy,
        link: VehicleLink,
        gcs: Any | Sequence[Any],
        store: StateStore,
        signing: LinkSigning,
        logs: LogStore | None = None,
    ):
        self.settings = settings
        self.policy = policy
        self.link = link
        self.links = GcsLinks(list(gcs) if isinstance(gcs, list | tuple) else [gcs])
        """The ground-station links (``runtime.links``): telemetry to all, replies to the asker."""
        self.store = store
        self.signing = signing
        self.vehicle = RoverVehicle(VehicleSettings(home=settings.home), unix_clock_s=time.time)
        self.period_s = policy.contract.control_period_s
        # Paced frames follow a fixed schedule (start + n x period), so oversleeping one frame
        # does not delay all later ones; after a stall longer than a period it restarts.
        self._deadline_s: float | None = None
        self.mapping = policy.contract.action
        self.layout = policy.contract.layout
        wall = time.monotonic()
        self.clock = RuntimeClock(settings.realtime, wall)
        self.command: tuple[float, float] = (0.0, 0.0)
        # The policy's StallClock (ego-21 observes it), on the simulator's or sensors' clock.
        self.stall = StallClock()
        recovery = policy.contract.recovery
        self.recovery = StallRecovery(recovery) if recovery else None
        # The newest ground scan, for a layout that observes one (NaN while none is fresh: the
        # observation's check then holds the rover).
        points = self.layout.ground_size
        self.ground = GroundHold(points) if points else None
        self._state_time_s: float | None = None
        self._startup_notes = self._restore()
        self._saved = self._versions()
        self.budget = ReplyBudget()
        self._report_rejected = _DoublingReport()
        self._report_refused = _DoublingReport()
        self.onboard: OnboardState | None = None
        if settings.state_source == "sensors":
            self.onboard = OnboardState(settings.estimator)
            self.onboard.reset(settings.start_yaw_rad)
        self._frame_time_s: float | None = None
        self.step_times_us: deque[float] = deque(maxlen=STEP_TIMES_KEPT)
        """The newest driving periods' onboard step times: the state from the readings, the
        GCS messages, the vehicle's checks and telemetry, the observation, the policy, the
        recovery and the onboard log (everything but the wait for the vehicle link and the
        pacing)."""
        self.dropped_parts = 0
        self._report_dropped = _DoublingReport()
        self._report_no_source = _DoublingReport()
        self._no_source = 0
        self.logs = logs
        """The onboard logs (None: none kept); one per arming (``runtime.logs``)."""
        self.log_server = LogServer(logs) if logs is not None else None
        self._log_armed = False
        """A log was started for the present arming (it may have stopped: full or failed)."""
        self._log_packer = mavlink2.MAVLink(
            None, srcSystem=self.vehicle.settings.system_id, srcComponent=mavlink2.MAV_COMP_ID_LOG
        )
        self._log_reported: set[str] = set()
        self._log_origin: Origin | None = None
        """Where the log download under way goes: to whoever asked for it."""
        self.vehicle.logging = None if logs is None else logs.enabled

    def _restore(self) -> list[Any]:
        """Parameters first, then the uploaded fence (both judge the mission and the rally
        points), then the mission and the rally points, each validated as an upload."""
        notes = []
        for warning in self.vehicle.load_params(self.store.load_params()):
            notes.append(statustext(mavlink2.MAV_SEVERITY_WARNING, f"Saved params: {warning}"))
        saved: tuple[tuple[str, Path, list[MissionItem] | None, int], ...] = (
            ("fence", self.store.fence_path, self.store.load_fence(), _FENCE),
            ("mission", self.store.mission_path, self.store.load_mission(), _MISSION),
            ("rally points", self.store.rally_path, self.store.load_rally(), _RALLY),
        )
        for what, path, items, mission_type in saved:
            if not items:
                continue
            result = self.vehicle.mission_server.load(items, mission_type)
            if result != MissionResult.ACCEPTED:
                raise StateFileError(
                    f"{path}: saved {what} refused ({result.name}); "
                    "move it away or fix the parameters"
                )
            self.vehicle.handle_mission_events(0.0)
            notes.append(
                statustext(mavlink2.MAV_SEVERITY_INFO, f"Restored {what}: {len(items)} items")
            )
        return notes

    def _versions(self) -> tuple[int, int, int, int]:
        server = self.vehicle.mission_server
        return (
            server.mission_id,
            server.items_id(_RALLY),
            self.vehicle.params_version,
            server.items_id(_FENCE),
        )

    def _persist(self) -> None:
        """Save what changed, before the messages that acknowledge it are sent. A write that
        fails (here, in the signing timestamp's save or at start) turns persistence off
        without stopping the rover (``runtime.persist``); the GCS and stderr hear of it once."""
        v = self.vehicle
        versions = self._versions()
        if versions[0] != self._saved[0]:
            self.store.save_mission(v.mission_server.mission)
        if versions[1] != self._saved[1]:
            self.store.save_rally(v.mission_server.items(_RALLY))
        if versions[2] != self._saved[2]:
            self.store.save_params(v.params)
        if versions[3] != self._saved[3]:
            self.store.save_fence(v.mission_server.items(_FENCE))
        self._saved = versions
        failure = self.store.take_write_failure()
        if failure is not None:
            print(
                f"ppmc-runtime: state: {failure}; persistence is off until a restart "
                "(missions and parameters changed from now on are not saved)",
                file=sys.stderr,
                flush=True,
            )
            self.links.send_all(
                statustext(mavlink2.MAV_SEVERITY_WARNING, f"Persistence off: {failure.reason}")
            )

    def _send(
        self, messages: list[Any], origin: Origin | None = None, request_kind: str = ""
    ) -> None:
        """Send to every link, or, with ``origin``, the replies to a ``request_kind`` message
        to the one who sent it (those every station must see to all: ``runtime.links``)."""
        self._persist()
        for msg in messages:
            kind = msg.get_type()
            if kind == "STATUSTEXT":
                text = msg.text
                if isinstance(text, bytes):
                    text = text.decode("ascii", "replace")
                print(f"ppmc-runtime: {text.rstrip(chr(0))}", file=sys.stderr, flush=True)
            if origin is None or to_everyone(request_kind, msg):
                self.links.send_all(msg)
            else:
                self.links.send_to(origin, msg)
            if kind not in _NOT_LOGGED:
                self._log(msg.get_msgbuf())

    # --- onboard logs (runtime.logs) --------------------------------------------------------

    def _log(self, packet: bytes) -> None:
        """One packet into the open log; the first while armed starts this arming's log."""
        logs = self.logs
        if logs is None:
            return
        if self.vehicle.armed and not self._log_armed:
            self._log_armed = True
            logs.start()
        if logs.open_id is not None:
            logs.write(time.time(), bytes(packet))

    def _log_period(self, now: float) -> None:
        """Once per control period: the state acted on and the wheel command into the open
        log; the log closed once disarmed; a full or failing store reported once; the next
        burst of a log download sent."""
        logs = self.logs
        if logs is None or self.log_server is None:
            return
        if self.vehicle.armed and self.vehicle.state is not None:
            records = self.vehicle.log_snapshot(now)
            max_rad_s = self.mapping.max_wheel_speed_rad_s
            pwm = [0] * 16
            pwm[LEFT_CHANNEL_INDEX] = command_to_pwm(self.command[0] / max_rad_s)
            pwm[RIGHT_CHANNEL_INDEX] = command_to_pwm(self.command[1] / max_rad_s)
            t_us = round(now * 1e6) & 0xFFFFFFFF
            records.append(mavlink2.MAVLink_servo_output_raw_message(t_us, 0, *pwm))
            for record in records:
                self._log(record.pack(self._log_packer))
        if not self.vehicle.armed and self._log_armed:
            self._log_armed = False
            logs.close()
        else:
            logs.flush()
        self.vehicle.logging = logs.enabled
        notes = []
        if logs.write_failure is not None and "failure" not in self._log_reported:
            self._log_reported.add("failure")
            print(f"ppmc-runtime: logs: {logs.write_failure}; logging is off until a restart",
                  file=sys.stderr, flush=True)  # fmt: skip
            notes.append(statustext(mavlink2.MAV_SEVERITY_WARNING, "Logging off: write failed"))
        if logs.full and "full" not in self._log_reported:
            self._log_reported.add("full")
            notes.append(statustext(mavlink2.MAV_SEVERITY_WARNING, "Log full: not growing"))
        self._send(notes)
        _, data = self.log_server.pump()  # to whoever asked (_log_origin), not by system id
        if data:
            self._send(data, self._log_origin, "LOG_REQUEST_DATA")

    def _gcs_messages(self, wall: float) -> list[tuple[Any, Origin]]:
        """What the ground-station link brought since the last period. A UDP link's datagrams
        are parsed one at a time (``protocols.mavlink.parse_datagram``), and one from a sender
        over its reply budget is dropped on its header before it is parsed (its heartbeats
        excepted), so a flood costs a read and a header check per datagram and the socket is
        drained each period instead of overflowing with the operator's datagrams in it. A
        stream link (TCP, serial) keeps pymavlink's stream parser. Each message comes with
        where it came from (the link, and the sender's address on a UDP link)."""
        out: list[tuple[Any, Origin]] = []
        for index in range(len(self.links)):
            for _ in range(MAX_GCS_DATAGRAMS_PER_PERIOD):
                received = self._receive_gcs(index, wall)
                if received is None:
                    break
                messages, origin = received
                for msg in messages:
                    if msg.get_type() == "BAD_DATA":
                        self.signing.count_rejected(msg)
                    else:
                        out.append((msg, origin))
        return out

    def _receive_gcs(self, index: int, wall: float) -> tuple[list[Any], Origin] | None:
        """One datagram's messages, or one stream message; None when nothing is waiting."""
        conn = self.links.conns[index]
        if not self.links.is_datagram(index):
            msg = conn.recv_msg()
            return None if msg is None else ([msg], Origin(index))
        received = self.links.receive(index)
        if received is None:
            return None
        data, address = received
        origin = Origin(index, address)
        header = frame_header(data)
        if not (
            header is None
            or header[2] == mavlink2.MAVLINK_MSG_ID_HEARTBEAT
            or self.budget.allow(header[:2], wall)
        ):
            return [], origin
        messages = parse_datagram(conn.mav, data)
        for msg in messages:
            conn.post_message(msg)  # pymavlink's bookkeeping, as its own recv_msg does
        return messages, origin

    def _handle_gcs(self, now: float, wall: float) -> None:
        """Every ground-station message of the period, each answered to its sender."""
        for msg, origin in self._gcs_messages(wall):
            kind = msg.get_type()
            sender = (msg.get_srcSystem(), msg.get_srcComponent())
            if kind != "HEARTBEAT" and not self.budget.allow(sender, wall):
                continue  # this sender's replies are over budget (runtime.budget)
            if kind == "SETUP_SIGNING":
                replies = self._setup_signing(msg)
            elif kind in _LOG_REQUESTS and self.log_server is not None:
                replies = (
                    self.log_server.handle(msg, self.vehicle.armed)
                    if self.vehicle.addressed(msg)
                    else []
                )
            else:
                replies = self.vehicle.handle(msg, now, wall)
            if kind != "SETUP_SIGNING":  # the key is never logged
                self._log(msg.get_msgbuf())
            if kind == "LOG_REQUEST_DATA":
                self._log_origin = origin
            self.budget.spend(sender, len(replies))
            self._send(replies, origin, kind)
        self._report_rejected.update(
            self.signing.rejected, "signing: {} unsigned or badly signed messages rejected"
        )
        self._report_refused.update(
            self.budget.refused, "{} requests not answered: their sender was over its budget"
        )
        self.signing.tick(wall)

    def _setup_signing(self, msg: Any) -> list[Any]:
        """Apply or refuse a SETUP_SIGNING (``runtime.signing``); refusals come back as a
        STATUSTEXT only at the first of a burst and then every few seconds."""
        s = self.vehicle.settings
        try:
            decision, report = self.signing.handle_setup(
                msg, s.system_id, s.component_id, self.vehicle.armed, time.monotonic()
            )
        except OSError as error:
            return [
                statustext(
                    mavlink2.MAV_SEVERITY_WARNING, f"Signing: cannot save key: {error.strerror}"
                )
            ]
        if report is None:
            return []
        severity = mavlink2.MAV_SEVERITY_INFO if decision.accept else mavlink2.MAV_SEVERITY_WARNING
        return [statustext(severity, report)]

    def step(self) -> None:
        frame_wall_s = time.monotonic()
        if self._startup_notes:
            self._send(self._startup_notes)
            self._startup_notes = []
        timeout_s = self.vehicle.link_timeout_s / 2
        frame = self.link.exchange(*self.command, timeout_s=timeout_s)
        wall = time.monotonic()
        compute_start_s = time.perf_counter()
        state = self._state_of(frame) if frame is not None else None
        if state is None:
            now = self.clock.on_silence(wall)
            self._handle_gcs(now, wall)
            self._send(self.vehicle.poll(now, wall))
            self.command = (0.0, 0.0)
            self._log_period(now)
            return
        now = self.clock.on_state(state.time_s, wall)
        self._handle_gcs(now, wall)
        throttle = max(abs(c) for c in self.command) / self.mapping.max_wheel_speed_rad_s
        onboard = self.onboard
        health, fix = (onboard.health, onboard.last_fix) if onboard is not None else (None, None)
        out = self.vehicle.update(state, now, throttle, health, fix)
        out += self.vehicle.poll(now, wall)
        self._send(out)
        guidance = self.vehicle.guidance(now)
        self.command = (0.0, 0.0)
        dt_s = 0.0 if self._state_time_s is None else max(0.0, state.time_s - self._state_time_s)
        self._state_time_s = state.time_s
        if guidance is None:
            self.stall.reset()
            if self.recovery:
                self.recovery.reset()
        else:
            stalled_s = self.stall.update(state, throttle, dt_s)
            ground = self.ground.heights(state.time_s) if self.ground is not None else ()
            obs = observe(
                self.layout,
                state,
                guidance.goal_xy_m,
                guidance.next_goal_xy_m,
                guidance.elapsed_s,
                stalled_s,
                ground,
            )
            if not np.all(np.isfinite(obs)):
                stale = not all(math.isfinite(h) for h in ground)
                self._send(self.vehicle.policy_fault("ground scan" if stale else "input", now))
            else:
                action = self.policy.act(obs)
                command = wheel_command(action, self.mapping)
                if command is None:
                    self._send(self.vehicle.policy_fault("output", now))
                else:
                    command = self._recover(state, action, command, guidance.goal_xy_m)
                    wheel_radius_m = self.settings.estimator.wheel_radius_m
                    self.command = capped(command, guidance.speed_cap_m_s, wheel_radius_m)
        self._log_period(now)
        if guidance is not None:  # the onboard step's own cost, without the link's wait
            self.step_times_us.append((time.perf_counter() - compute_start_s) * 1e6)
        if self.settings.realtime or guidance is None:
            start = frame_wall_s if self._deadline_s is None else self._deadline_s
            self._deadline_s = max(start + self.period_s, time.monotonic() - self.period_s)
            delay = self._deadline_s - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        else:
            self._deadline_s = None

    def _state_of(self, frame: LinkFrame) -> VehicleState | None:
        """The state of one frame from the chosen source: the estimate from its readings, or
        the exact state (None, reported, when a truth-only runtime gets no truth: the link
        failsafe then holds the rover as for a silent vehicle)."""
        restarted = self._frame_time_s is not None and frame.time_s < self._frame_time_s
        self._frame_time_s = frame.time_s
        if frame.dropped_parts:
            self.dropped_parts += frame.dropped_parts
            self._report_dropped.update(
                self.dropped_parts, "vehicle: {} malformed sensor parts dropped"
            )
        if self.ground is not None:
            if restarted:
                self.ground.reset()
            self.ground.update(frame.readings)
        if self.onboard is None:
            if frame.truth is None:
                self._no_source += 1
                self._report_no_source.update(
                    self._no_source,
                    "vehicle: {} frames without the exact state --state-source truth needs "
                    "(ppmc-sim sends it with --send-truth)",
                )
            return frame.truth
        if restarted:  # the simulator restarted: the rover is back at its start pose
            first = min((r.time_s for r in frame.readings if math.isfinite(r.time_s)), default=0.0)
            self.onboard.reset(self.settings.start_yaw_rad, min(first, frame.time_s))
        if all(r.imu is None and r.encoders is None for r in frame.readings):
            self._no_source += 1
            self._report_no_source.update(
                self._no_source,
                "vehicle: {} frames without IMU or encoder readings (ppmc-sim --sim-profile "
                "paper has none: use --state-source truth)",
            )
        return self.onboard.update(frame.readings, frame.time_s)

    def _recover(
        self,
        state: VehicleState,
        action: Any,
        command: tuple[float, float],
        goal_xy_m: tuple[float, float],
    ) -> tuple[float, float]:
        """The wheel command after the contract's stall recovery, which may replace the
        policy's (finite) action with its maneuver; the ground station hears of each one."""
        if self.recovery is None:
            return command
        r = self.recovery
        started, drives, mirrors, pivots = r.started, r.drives, r.mirrors, r.pivots
        left, right = r.act(state, (float(action[0]), float(action[1])), goal_xy_m)
        texts = []
        if r.started > started:
            why = " (pivot not turning)" if r.pivots > pivots else ""
            texts.append(f"Stalled: recovery maneuver {r.started}{why}")
        if r.drives > drives:
            texts.append(f"No progress: driving toward the waypoint ({r.drives})")
        if r.mirrors > mirrors:
            texts.append(f"Maneuver stalled: trying it mirrored ({r.mirrors})")
        if texts:
            self._send([statustext(mavlink2.MAV_SEVERITY_INFO, text) for text in texts])
        return self.mapping.to_wheel_speeds((left, right))

    def run(self) -> None:
        try:
            while True:
                self.step()
        finally:
            with contextlib.suppress(_Stop):  # leave the motors stopped
                self.link.exchange(0.0, 0.0)
            with contextlib.suppress(_Stop, OSError):
                self.signing.tick(time.monotonic(), force=True)
            if self.signing.rejected:
                print(
                    f"ppmc-runtime: signing: {self.signing.rejected} messages rejected in all",
                    file=sys.stderr,
                )
            if self.signing.refusals.count:
                print(
                    f"ppmc-runtime: signing: {self.signing.refusals.count} SETUP_SIGNING "
                    "refused in all",
                    file=sys.stderr,
                )
            if self.step_times_us:
                times = sorted(self.step_times_us)
                p50, p99 = (
                    times[len(times) // 2],
                    times[min(len(times) - 1, len(times) * 99 // 100)],
                )
                print(
                    f"ppmc-runtime: onboard step p50 {p50:.0f} us, p99 {p99:.0f} us, max "
                    f"{times[-1]:.0f} us over the last {len(times)} driving periods",
                    file=sys.stderr,
                )
            if self.onboard is not None:
                counts = self.onboard.health.counts
                summary = ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
                print(f"ppmc-runtime: estimator: {summary or 'nothing counted'}", file=sys.stderr)
            if self.ground is not None:
                print(f"ppmc-runtime: ground scans refused {self.ground.refused}", file=sys.stderr)
            if self.logs is not None:
                self.logs.close()
            self.link.close()
            self.links.close()


GCS_RECEIVE_BUFFER_BYTES = 4 * 1024 * 1024
"""Asked of the kernel for a UDP ground-station link. The runtime reads the link once per
control period; a default buffer (about 200 KB) holds only a few hundred datagrams, so under a
flood it overflows between two reads and drops the operator's datagrams with the flooder's.
Linux caps the size at ``net.core.rmem_max``."""


def _enlarge_receive_buffer(gcs: Any) -> None:
    port = getattr(gcs, "port", None)
    if not (isinstance(port, socket.socket) and port.type == socket.SOCK_DGRAM):
        return
    with contextlib.suppress(OSError):
        port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, GCS_RECEIVE_BUFFER_BYTES)
    granted = port.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    if granted < GCS_RECEIVE_BUFFER_BYTES:  # Linux reports twice what it was asked for
        print(
            f"ppmc-runtime: the ground-station socket got a {granted // 1024} KB receive buffer "
            "(net.core.rmem_max); a flood may crowd out the operator's datagrams",
            file=sys.stderr,
        )


def _log_bytes(mib: float) -> int:
    if not (math.isfinite(mib) and mib > 0):
        raise ValueError(f"--log-max-mb must be a positive number, got {mib!r}")
    return round(mib * 2**20)


def _parse_host_port(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ValueError(f"--vehicle must be HOST:PORT, got {text!r}")
    return host, int(port)


class _Repeated(argparse.Action):
    """A repeatable option whose first use replaces its default (argparse's ``append`` would
    add to it, so the default link would always be there too)."""

    def __call__(
        self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
        option_string: str | None = None,
    ) -> None:  # fmt: skip
        current = getattr(namespace, self.dest)
        setattr(namespace, self.dest, [*([] if current is self.default else current), values])


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ppmc-runtime",
        description="Onboard PPMC runtime: runs an exported ONNX policy as a MAVLink 2 rover "
        "(missions, arming, modes, failsafes) over a JSON-SITL vehicle link.",
        epilog="Failsafes, signing and persistence: docs/reliability.md. Exit status: 0 stopped "
        "by a signal, 2 bad arguments, model, key or state file (one line on stderr).",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument(
        "--model",
        required=True,
        type=Path,
        help="exported PPMC ONNX policy; refused before arming if its contract, version or "
        "input shape is not one this runtime knows. A stall recovery its contract names "
        "(protocols/recovery.py) runs between the policy and the wheels",
    )
    parser.add_argument(
        "--gcs",
        action=_Repeated,
        default=[DEFAULT_GCS_URL],
        metavar="URL",
        help="ground-station link as a pymavlink URL: udpout:HOST:PORT sends to a GCS "
        "listening there, udpin:HOST:PORT waits for one (or several). Repeat for several "
        "links: each gets the telemetry and may command; replies go to the asker",
    )
    parser.add_argument(
        "--vehicle",
        default="127.0.0.1:9002",
        help="HOST:PORT of the JSON-SITL physics backend (ppmc-sim) that stands for the motors",
    )
    parser.add_argument(
        "--home",
        default=f"{DEFAULT_ORIGIN.lat_deg},{DEFAULT_ORIGIN.lon_deg},{DEFAULT_ORIGIN.alt_m}",
        help="LAT,LON[,ALT] of the local origin (the rover's start) that lat/lon missions are "
        "projected around",
    )
    parser.add_argument(
        "--realtime",
        action="store_true",
        help="pace every frame by the wall clock instead of running in lockstep with the simulator",
    )
    parser.add_argument(
        "--state-source",
        choices=STATE_SOURCES,
        default="sensors",
        help="sensors: the onboard estimator's state from the vehicle's IMU, encoders and "
        "position fixes; truth: the exact state a simulator sends (ppmc-sim --send-truth, "
        "or --sim-profile paper), for debugging and the paper's simulation",
    )
    parser.add_argument(
        "--start-yaw",
        type=float,
        default=None,
        metavar="RAD",
        help="the heading the rover starts at (rad, ENU: 0 east, counter-clockwise), as "
        "surveyed; the position comes from the first fix. Default: unknown: the estimator "
        "finds it from the course over ground (drive straight in MANUAL) or a heading sensor, "
        "and AUTO is refused until it has",
    )
    parser.add_argument(
        "--estimator",
        nargs="+",
        default=[],
        metavar="KEY=VALUE",
        help="estimator settings (protocols/estimator.py EstimatorSettings) on top of its "
        "defaults, e.g. gravity_m_s2=1.62 max_fix_gap_s=75 for a lunar rover",
    )
    parser.add_argument(
        "--state-dir",
        type=Path,
        default=None,
        help="directory for the persisted mission, rally points, fence, parameters and "
        "signing state "
        f"(default: {default_state_dir()})",
    )
    parser.add_argument(
        "--log-dir",
        type=Path,
        default=None,
        help="directory for the onboard logs, one MAVLink telemetry log per arming (what was "
        "sent and received, the state acted on, the wheel commands), served by "
        "LOG_REQUEST_LIST / LOG_REQUEST_DATA (ppmc-gcs logs) (default: STATE_DIR/logs)",
    )
    parser.add_argument(
        "--log-max-mb",
        type=float,
        default=LogStoreSettings.max_total_bytes / 2**20,
        help="the logs together stay under this many MiB; the oldest go first",
    )
    parser.add_argument(
        "--log-max-count",
        type=int,
        default=LogStoreSettings.max_logs,
        help="at most this many logs are kept; the oldest go first",
    )
    parser.add_argument(
        "--signing-key",
        type=Path,
        default=None,
        metavar="FILE",
        help="turn MAVLink 2 signing on with the key in FILE (64 hex digits, or a passphrase "
        "as for MAVProxy's `signing setup`); FILE must not be readable by group or others "
        "(default: off, or the key a SETUP_SIGNING left in the state directory)",
    )
    parser.add_argument(
        "--accept-signing-setup",
        action="store_true",
        help="while no signing key is set, let an unsigned SETUP_SIGNING set one (to provision "
        "a key, e.g. with MAVProxy's `signing setup`; then restart without this option). "
        "Without it only a SETUP_SIGNING signed with the current key is accepted; never while "
        "armed",
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        host, port = _parse_host_port(args.vehicle)
        settings = RuntimeSettings(
            model_path=args.model,
            gcs_urls=tuple(args.gcs),
            vehicle_host=host,
            vehicle_port=port,
            home=parse_home(args.home),
            realtime=args.realtime,
            state_dir=args.state_dir,
            signing_key_file=args.signing_key,
            accept_signing_setup=args.accept_signing_setup,
            state_source=args.state_source,
            start_yaw_rad=args.start_yaw,
            estimator=parse_estimator_settings(args.estimator),
            log_dir=args.log_dir,
            log_max_bytes=_log_bytes(args.log_max_mb),
            log_max_count=args.log_max_count,
        )
        store = StateStore(settings.state_dir or default_state_dir())
        store.prepare()
        logs = LogStore(
            LogStoreSettings(
                settings.log_dir or store.directory / "logs",
                settings.log_max_bytes,
                settings.log_max_count,
            )
        )
        key = None
        if settings.signing_key_file is not None:
            key = read_signing_key(settings.signing_key_file)
        elif store.key_path.exists():
            key = read_signing_key(store.key_path)
        policy = Policy(settings.model_path)
    except (PolicyError, ValueError) as error:  # SigningKeyError, StateFileError included
        print(f"ppmc-runtime: {error}", file=sys.stderr)
        return 2
    contract = policy.contract
    frame_rate = round(1.0 / contract.control_period_s)
    try:
        link = SitlLink(
            SitlLinkSettings(
                host=settings.vehicle_host,
                port=settings.vehicle_port,
                frame_rate_hz=frame_rate,
                max_wheel_speed_rad_s=contract.action.max_wheel_speed_rad_s,
            )
        )
        gcs = []
        for url in settings.gcs_urls:
            conn = mavutil.mavlink_connection(
                url,
                source_system=VEHICLE_SYSTEM_ID,
                source_component=VEHICLE_COMPONENT_ID,
                dialect="common",
            )
            _enlarge_receive_buffer(conn)
            gcs.append(conn)
        signing = LinkSigning(
            gcs, store, key, settings.signing_key_file, settings.accept_signing_setup
        )
        runtime = Runtime(settings, policy, link, gcs, store, signing, logs)
    except (ValueError, OSError) as error:
        print(f"ppmc-runtime: {error}", file=sys.stderr)
        return 2

    def stop(signum: int, frame: object) -> None:
        raise _Stop

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    print(
        f"ppmc-runtime: model {settings.model_path.name} ({contract.layout_name} "
        f"v{contract.layout_version}), vehicle {host}:{port} at {frame_rate} Hz, "
        f"gcs {' '.join(settings.gcs_urls)}, {'realtime' if settings.realtime else 'lockstep'}, "
        f"state from {settings.state_source}, "
        f"state {store.directory}, logs {logs.directory}, "
        f"signing {'on' if signing.enabled else 'off'}",
        flush=True,
    )
    with contextlib.suppress(_Stop):
        runtime.run()
    return 0


if __name__ == "__main__":
    sys.exit(main())
