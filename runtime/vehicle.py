"""The MAVLink vehicle endpoint: what ground stations talk to, as sans-IO logic.

``RoverVehicle`` owns identity (HEARTBEAT, AUTOPILOT_VERSION), arming, modes, parameters,
commands, the mission protocol (``protocols.mission.VehicleMissionServer``), the executor and
telemetry. It takes decoded messages, vehicle states and ``now`` and returns the messages to
send; the process (``runtime.cli``) owns sockets and the clock. What each part does, and why, is
set by what unmodified ground stations (MAVProxy, QGroundControl, MAVSDK) need.

Modes (ArduPilot Rover numbers, which MAVProxy and QGC pick for MAV_TYPE_GROUND_ROVER):

* MANUAL (0): no autonomy; with no RC input here, the wheels are held at zero.
* HOLD (4): stopped. Entered on mission completion and on failsafes.
* AUTO (10): drive the mission with the policy while armed. Entering AUTO needs a mission;
  a PAUSED mission resumes, a COMPLETE one starts over.
* GUIDED (15): drive to a target the ground station gives: MAV_CMD_DO_REPOSITION
  (COMMAND_INT, degE7; with MAV_DO_REPOSITION_FLAGS_CHANGE_MODE it also enters GUIDED, as in
  ArduPilot), SET_POSITION_TARGET_GLOBAL_INT / SET_POSITION_TARGET_LOCAL_NED (position fields;
  these have no acknowledgement in MAVLink, so a refusal is a STATUSTEXT), or MISSION_ITEM(_INT)
  with ``current`` = 2 (MAVProxy's ``guided``; MISSION_ACK). A new target replaces the old at
  once; on arrival the rover stops there, still in GUIDED. Entering GUIDED from another mode
  stops the rover until a target arrives.
* RTL (11): drive to the nearest rally point (mission type RALLY), or home if there is none,
  then HOLD.

GUIDED and RTL targets are driven as a one-waypoint route of their own ``MissionExecutor``
(``target``), so the policy sees the same (goal, next goal) window and the same reach box as on
a mission (the final waypoint doubles as the next goal). Every target is judged by the rule of
mission waypoints (``RoverMissionValidator.check_point``: finite, on the map, inside the fence)
before anything changes; a refused one leaves mode and target as they were.

The mission is ACTIVE (and the policy drives) exactly while the vehicle is armed and in AUTO;
disarming or leaving AUTO pauses it. The policy's episode clock starts when it first becomes
active (a GUIDED or RTL target's when it does). A mission uploaded while driving takes over at
once, from its first item.

Failsafes (parameters, defaults and measured reaction times: ``docs/reliability.md``):

* vehicle link (FS_LINK_TIMEOUT, 0.5 s): no vehicle state for that long -> HOLD (the process
  sends neutral wheel commands whenever no state arrives);
* GCS heartbeat (FS_GCS_ENABLE off, FS_GCS_TIMEOUT 5 s) -> FS_ACTION: HOLD (2, the default) or
  RTL (1) while armed, ArduPilot's numbers;
* roll-over (FS_CRASH_ANGLE, 60 deg of ``protocols.state.tilt_rad``, training's fail criterion)
  -> neutral and disarm;
* stuck (FS_STUCK_TIME 2 s at FS_STUCK_SPEED 0.02 m/s on ``protocols.state.StallClock``, training's
  stuck criterion): driving but not moving -> HOLD;
* geofence (FENCE_ENABLE on, FENCE_MAP_HALF 20 m, FENCE_RADIUS 25 m, and the zones of an uploaded
  FENCE list, ``runtime.fence``) -> FENCE_ACTION: HOLD (2), or RTL (1: to the fence's return
  point, else the nearest rally point or home), and missions
  that leave it are refused at upload;
* a non-finite policy input or output (``policy_fault``) -> neutral and HOLD, always on: no
  setting makes a NaN wheel command safe;
* estimate (FS_EKF_ACTION 1, FS_EKF_POS 0.5 m): the onboard estimator's state is unusable (no
  IMU, heading unknown or too uncertain, no fix for longer than its profile allows, or its
  horizontal position std beyond FS_EKF_POS) -> HOLD while driving (AUTO, GUIDED, RTL), and
  those modes are refused until it is usable again.

The state ``update`` takes is the runtime's: the estimate from the rover's sensors
(``protocols.onboard``), or the simulator's exact state with ``--state-source truth``. With an
estimate, ``update`` also gets its health and the newest raw position fix, which GPS_RAW_INT
and ESTIMATOR_STATUS report.

Clocks: everything here runs on the injected ``now``. In lockstep that is the simulator's time,
which runs faster than the wall clock; vehicle-side checks (stuck, link) belong on that clock.
The GCS heartbeat is a wall-clock event (a person's ground station sends it at 1 Hz of real
time), so ``handle`` and ``poll`` also take ``wall_s``, the process's monotonic wall clock, and
the GCS failsafe measures its gaps there only: in lockstep it would otherwise trip as soon as
simulated time ran five seconds ahead of the last heartbeat. Without ``wall_s`` (unit tests,
real time) ``now`` is used for both.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from protocols.estimator import EstimatorHealth
from protocols.ftp import ftp_reply
from protocols.geo import DEFAULT_ORIGIN, GeoOrigin, deg_to_e7, enu_to_ned, enu_yaw_to_ned_heading
from protocols.mavlink import (
    ARM_FORCE_MAGIC,
    MAVPROXY_ARM_FORCE,
    VEHICLE_CAPABILITIES,
    VEHICLE_COMPONENT_ID,
    VEHICLE_SYSTEM_ID,
    MavState,
    RoverMode,
    available_modes,
    command_ack,
    current_mode,
    decode_do_set_mode,
    heartbeat,
    mavlink2,
    mavlink_dev,
    statustext,
)
from protocols.mission import (
    GLOBAL_FRAMES,
    MissionItem,
    MissionResult,
    MissionServerSettings,
    VehicleMissionServer,
)
from protocols.sensors import PositionFix
from protocols.state import StallClock, VehicleState, tilt_rad
from runtime.battery import Battery, BatterySettings
from runtime.executor import (
    Completed,
    ExecutorSettings,
    MissionExecutor,
    MissionState,
    Reached,
    RoverFenceValidator,
    RoverMissionValidator,
    RoverRallyValidator,
    Waypoint,
    mission_steps,
    nearest,
    rally_points,
)
from runtime.fence import Fence, fence_from_items

DEFAULT_STREAM_INTERVALS_S: tuple[tuple[int, float], ...] = (
    (mavlink2.MAVLINK_MSG_ID_SYS_STATUS, 1.0),
    (mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 0.25),
    (mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 0.25),
    (mavlink2.MAVLINK_MSG_ID_ATTITUDE, 0.25),
    (mavlink2.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT, 0.5),
    (mavlink2.MAVLINK_MSG_ID_MISSION_CURRENT, 1.0),
    (mavlink2.MAVLINK_MSG_ID_VFR_HUD, 1.0),
    (mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT, 0.5),
    (mavlink2.MAVLINK_MSG_ID_ESTIMATOR_STATUS, 1.0),
    (mavlink2.MAVLINK_MSG_ID_BATTERY_STATUS, 1.0),
    (mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME, 1.0),
    (mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 1.0),
)
RTK_FIXED_STD_M = 0.05
"""A fix this accurate is reported as an RTK fixed solution in GPS_RAW_INT."""
FIX_STALE_S = 2.0
"""GPS_RAW_INT reports no fix when the newest one is older than this."""

ARM_FORCE_VALUES = (ARM_FORCE_MAGIC, MAVPROXY_ARM_FORCE)

_DRIVING_MODES = frozenset({RoverMode.AUTO, RoverMode.GUIDED, RoverMode.RTL})
"""The modes in which the policy drives (while armed)."""
_IMPLEMENTED_MODES = _DRIVING_MODES | {RoverMode.MANUAL, RoverMode.HOLD}
_TARGET_MODES = frozenset({RoverMode.GUIDED, RoverMode.RTL})
_RALLY = mavlink2.MAV_MISSION_TYPE_RALLY
_FENCE = mavlink2.MAV_MISSION_TYPE_FENCE
SAME_TARGET_M = 0.01
"""A target this close to the one being driven to is the same target: a GCS that streams
SET_POSITION_TARGET_* at 10 Hz must not restart the route (and its clock) every message."""
FS_ACTION_RTL, FS_ACTION_HOLD = 1.0, 2.0
"""FS_ACTION values (ArduPilot Rover's numbers)."""
_LOCAL_NED_FRAMES = frozenset(
    {
        mavlink2.MAV_FRAME_LOCAL_NED,
        mavlink2.MAV_FRAME_LOCAL_OFFSET_NED,
        mavlink2.MAV_FRAME_BODY_NED,
        mavlink2.MAV_FRAME_BODY_OFFSET_NED,
    }
)
"""SET_POSITION_TARGET_LOCAL_NED frames taken: LOCAL_NED from home; LOCAL_OFFSET_NED from the
rover, north/east; BODY_NED and BODY_OFFSET_NED from the rover, forward/right (ArduPilot reads
both body frames as offsets rotated by the heading)."""
_POSITION_IGNORED = (
    mavlink2.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink2.POSITION_TARGET_TYPEMASK_Y_IGNORE
)


@dataclass(frozen=True)
class Parameter:
    """One vehicle parameter: a REAL32 with a default and an inclusive valid range."""

    name: str
    default: float
    low: float
    high: float
    description: str
    integer: bool = False
    """Only whole numbers are valid (an enumeration such as FS_ACTION)."""

    def __post_init__(self) -> None:
        if not 1 <= len(self.name) <= 16:
            raise ValueError(f"parameter names are 1..16 characters, got {self.name!r}")
        if not self.low <= self.default <= self.high:
            raise ValueError(
                f"{self.name}: default {self.default} outside [{self.low}, {self.high}]"
            )


PARAMETERS: tuple[Parameter, ...] = (
    Parameter("WP_BOX_M", 0.5, 0.05, 10.0, "half-width of the waypoint reach box (m)"),
    Parameter("FS_GCS_ENABLE", 0.0, 0.0, 1.0, "1: HOLD when the GCS heartbeat stops"),
    Parameter("FS_GCS_TIMEOUT", 5.0, 2.0, 120.0, "GCS heartbeat gap that trips the failsafe (s)"),
    Parameter(
        "FS_ACTION",
        FS_ACTION_HOLD,
        FS_ACTION_RTL,
        FS_ACTION_HOLD,
        "GCS failsafe action while armed: 1 RTL, 2 HOLD",
        integer=True,
    ),
    Parameter(
        "FS_LINK_TIMEOUT", 0.5, 0.2, 30.0, "vehicle-state gap that trips the link failsafe (s)"
    ),
    Parameter("FS_CRASH_ANGLE", 60.0, 0.0, 90.0, "tilt that disarms (deg); 0: off"),
    Parameter(
        "FS_STUCK_TIME", 2.0, 0.0, 60.0, "driving but not moving this long: HOLD (s); 0: off"
    ),
    Parameter(
        "FS_STUCK_SPEED", 0.02, 0.0, 1.0, "ground speed below which the rover is stuck (m/s)"
    ),
    Parameter(
        "FENCE_ENABLE", 1.0, 0.0, 1.0, "1: HOLD outside the fence, refuse missions beyond it"
    ),
    Parameter("FENCE_MAP_HALF", 20.0, 1.0, 10000.0, "half-width of the square map around home (m)"),
    Parameter("FENCE_RADIUS", 25.0, 1.0, 10000.0, "distance from home that trips the fence (m)"),
    Parameter(
        "FENCE_ACTION",
        FS_ACTION_HOLD,
        FS_ACTION_RTL,
        FS_ACTION_HOLD,
        "geofence breach while armed: 1 RTL (return point, rally, home), 2 HOLD",
        integer=True,
    ),
    Parameter("FS_EKF_ACTION", 1.0, 0.0, 1.0, "1: HOLD while the estimate is unusable; 0: off"),
    Parameter(
        "FS_EKF_POS", 0.5, 0.001, 100.0, "horizontal position std that makes it unusable (m)"
    ),
    Parameter("BATT_CAPACITY", 5000.0, 100.0, 1e6, "battery pack capacity (mAh)"),
    Parameter(
        "BATT_LOW_MAH",
        500.0,
        0.0,
        1e6,
        "remaining charge that trips the battery failsafe (mAh); 0: off",
    ),
    Parameter(
        "BATT_FS_LOW_ACT",
        FS_ACTION_HOLD,
        0.0,
        FS_ACTION_HOLD,
        "low battery while armed: 0 warn only, 1 RTL, 2 HOLD",
        integer=True,
    ),
)

_FENCE_PARAMS = frozenset({"FENCE_ENABLE", "FENCE_MAP_HALF", "FENCE_RADIUS"})


@dataclass(frozen=True)
class VehicleSettings:
    """The vehicle endpoint's identity and timing."""

    home: GeoOrigin = DEFAULT_ORIGIN
    """Where the local ENU origin (the rover's start) lies on Earth, for lat/lon missions."""
    system_id: int = VEHICLE_SYSTEM_ID
    component_id: int = VEHICLE_COMPONENT_ID
    heartbeat_interval_s: float = 1.0
    stream_intervals_s: tuple[tuple[int, float], ...] = DEFAULT_STREAM_INTERVALS_S
    parameters: tuple[Parameter, ...] = PARAMETERS
    battery: BatterySettings = field(default_factory=BatterySettings)
    """The pack model's cells and loads; its capacity is the BATT_CAPACITY parameter."""

    def __post_init__(self) -> None:
        for name in ("system_id", "component_id"):
            value = getattr(self, name)
            if not 1 <= value <= 255:
                raise ValueError(f"{name} must be in [1, 255], got {value}")
        if not (math.isfinite(self.heartbeat_interval_s) and self.heartbeat_interval_s > 0):
            raise ValueError(f"heartbeat_interval_s must be > 0, got {self.heartbeat_interval_s}")
        for msg_id, interval in self.stream_intervals_s:
            if not (math.isfinite(interval) and interval > 0):
                raise ValueError(f"stream interval of message {msg_id} must be > 0, got {interval}")
        names = {p.name for p in self.parameters}
        for required in ("WP_BOX_M", "BATT_CAPACITY", "BATT_LOW_MAH", "BATT_FS_LOW_ACT"):
            if required not in names:
                raise ValueError(f"parameters must include {required}")


@dataclass(frozen=True)
class Guidance:
    """What the policy needs besides the state: the goal window and the episode time; and the
    ground speed a mission's DO_CHANGE_SPEED caps the wheels at (None: no cap)."""

    goal_xy_m: tuple[float, float]
    next_goal_xy_m: tuple[float, float]
    elapsed_s: float
    speed_cap_m_s: float | None = None


@dataclass
class _Stream:
    interval_s: float | None
    next_s: float = 0.0


@dataclass
class _Failsafes:
    gcs: bool = False
    link: bool = False
    tilt: bool = False
    fence: bool = False
    estimate: bool = False
    battery: bool = False
    """Latched: a pack does not recharge while the runtime runs."""
    last_gcs_heartbeat_s: float | None = None
    """Wall-clock time of the last GCS heartbeat (see the module docstring on clocks)."""
    last_state_s: float = 0.0
    """``now`` of the last vehicle state (or of start-up, before the first)."""
    stall: StallClock = field(default_factory=StallClock)
    """The stuck failsafe's clock: the env's stuck criterion, on ``now``."""
    last_stall_update_s: float | None = None
    fired: list[str] = field(default_factory=list)
    """Names of the failsafes that fired, oldest first (for tests and logs)."""


class RoverVehicle:
    """See the module docstring. ``handle`` / ``update`` / ``poll`` return messages to send."""

    def __init__(
        self,
        settings: VehicleSettings | None = None,
        unix_clock_s: Callable[[], float] | None = None,
    ) -> None:
        """``unix_clock_s``: the wall clock SYSTEM_TIME reports (the process passes
        ``time.time``); None: unknown, reported as 0."""
        self.settings = s = settings or VehicleSettings()
        self.params: dict[str, float] = {p.name: p.default for p in s.parameters}
        self.unix_clock_s = unix_clock_s
        self.logging: bool | None = None
        """Whether onboard logs are written (None: no log store; False: writing failed), for
        SYS_STATUS; the process that keeps the logs sets it."""
        self.battery = Battery(self.params["BATT_CAPACITY"], s.battery)
        self.fence = Fence()
        """The uploaded FENCE list's zones (empty: none), added to the map and radius fence."""
        self.params_version = 0
        """Incremented on every accepted parameter change, so the process knows when to save."""
        self.mission_server = VehicleMissionServer(
            MissionServerSettings(system_id=s.system_id, component_id=s.component_id),
            validator=self._validator(),
            type_validators={_RALLY: self._rally_validator(), _FENCE: self._fence_validator()},
        )
        self._param_specs = {p.name: p for p in s.parameters}
        self._param_index = {p.name: i for i, p in enumerate(s.parameters)}
        box = self.params["WP_BOX_M"]
        self.executor = MissionExecutor(ExecutorSettings((box, box)))
        self.target = MissionExecutor(ExecutorSettings((box, box)))
        """The GUIDED or RTL target as a one-waypoint route (see the module docstring)."""
        self.rally: tuple[Waypoint, ...] = ()
        """The stored rally points in local ENU, where RTL goes (the nearest one)."""
        self.mode = RoverMode.HOLD
        self.armed = False
        self.state: VehicleState | None = None
        self.health: EstimatorHealth | None = None
        self.fix: PositionFix | None = None
        self._fs = _Failsafes()
        self._next_heartbeat_s = 0.0
        defaults = dict(s.stream_intervals_s)
        streamable = (
            mavlink2.MAVLINK_MSG_ID_SYS_STATUS,
            mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
            mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
            mavlink2.MAVLINK_MSG_ID_ATTITUDE,
            mavlink2.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT,
            mavlink2.MAVLINK_MSG_ID_MISSION_CURRENT,
            mavlink2.MAVLINK_MSG_ID_VFR_HUD,
            mavlink2.MAVLINK_MSG_ID_HOME_POSITION,
            mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT,
            mavlink2.MAVLINK_MSG_ID_ESTIMATOR_STATUS,
            mavlink2.MAVLINK_MSG_ID_BATTERY_STATUS,
            mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME,
            mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
            mavlink_dev.MAVLINK_MSG_ID_CURRENT_MODE,  # off unless asked for: a newer dialect
        )
        self._default_intervals: dict[int, float | None] = {m: defaults.get(m) for m in streamable}
        self._streams = {m: _Stream(i) for m, i in self._default_intervals.items()}
        self._commands: dict[int, Callable[[Any, tuple[float, ...], float], list[Any]]] = {
            mavlink2.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm,
            mavlink2.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            mavlink2.MAV_CMD_MISSION_START: self._cmd_mission_start,
            mavlink2.MAV_CMD_DO_SET_MISSION_CURRENT: self._cmd_set_current,
            mavlink2.MAV_CMD_GET_HOME_POSITION: self._cmd_home,
            mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_message_interval,
            mavlink2.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_capabilities,
        }

    # --- public -----------------------------------------------------------------------------

    @property
    def system_status(self) -> MavState:
        if self._fs.tilt:
            return MavState.EMERGENCY
        fs = self._fs
        if fs.gcs or fs.link or fs.fence or fs.estimate or fs.battery:
            return MavState.CRITICAL
        return MavState.ACTIVE if self.armed else MavState.STANDBY

    @property
    def mission_state(self) -> MissionState:
        return self.executor.state

    def heartbeat(self) -> Any:
        return heartbeat(self.mode, self.armed, self.system_status)

    def _route(self) -> MissionExecutor | None:
        """The route the mode drives: the mission in AUTO, the target in GUIDED and RTL."""
        if self.mode is RoverMode.AUTO:
            return self.executor
        if self.mode in _TARGET_MODES:
            return self.target
        return None

    def guidance(self, now: float) -> Guidance | None:
        """The goal window while the policy should drive, None while the wheels must stop."""
        route = self._route()
        if not self.armed or route is None or route.state is not MissionState.ACTIVE:
            return None
        if route.holding:  # a waypoint's hold time: stopped
            return None
        goal, next_goal = route.goals()
        return Guidance(goal, next_goal, route.elapsed_s(now), route.speed_cap_m_s)

    @property
    def failsafes_fired(self) -> list[str]:
        """Names of the failsafes that fired so far ("link", "gcs", "tilt", "stuck", ...)."""
        return list(self._fs.fired)

    def handle(self, msg: Any, now: float, wall_s: float | None = None) -> list[Any]:
        """One message from a ground station; ``wall_s``: see the module docstring on clocks."""
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            if msg.type == mavlink2.MAV_TYPE_GCS and msg.get_srcSystem() != self.settings.system_id:
                return self._gcs_heartbeat(now if wall_s is None else wall_s)
            return []
        if kind in ("MISSION_ITEM_INT", "MISSION_ITEM") and self._guided_item(msg):
            return self._guided_request(msg, now)
        out = self.mission_server.handle(msg, now)
        out += self._mission_events(now)
        if out or (kind.startswith("MISSION_") and kind != "MISSION_SET_CURRENT"):
            return out
        if not self.addressed(msg):
            return []
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            return self._command(msg, now)
        if kind == "SET_MODE":
            return self._set_mode_message(msg, now)
        if kind == "MISSION_SET_CURRENT":
            return self._set_current(int(msg.seq), now)
        if kind == "PARAM_REQUEST_LIST":
            return [self._param_value(name) for name in self.params]
        if kind == "PARAM_REQUEST_READ":
            return self._param_read(msg)
        if kind == "PARAM_SET":
            return self._param_set(msg)
        if kind == "SET_POSITION_TARGET_GLOBAL_INT":
            return self._position_target_global(msg, now)
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            return self._position_target_local(msg, now)
        if kind == "FILE_TRANSFER_PROTOCOL":
            reply = ftp_reply(msg)  # no files here: a NAK at once (protocols.ftp)
            return [] if reply is None else [reply]
        return []

    def update(
        self,
        state: VehicleState,
        now: float,
        throttle: float = 0.0,
        health: EstimatorHealth | None = None,
        fix: PositionFix | None = None,
    ) -> list[Any]:
        """A new vehicle state: failsafe checks, reach checks, progress messages.

        ``throttle``: the wheel command that led to this state, as a fraction of the maximum
        wheel speed (the larger of the two sides); the stuck check needs to know the rover was
        asked to move. ``health`` and ``fix``: the estimator's, when ``state`` is an estimate.
        """
        self.state = state
        self.health, self.fix = health, fix
        self._fs.last_state_s = now
        out: list[Any] = []
        if self._fs.link:
            self._fs.link = False
            out.append(statustext(mavlink2.MAV_SEVERITY_NOTICE, "Failsafe cleared: vehicle link"))
        out += self._check_estimate()
        out += self._check_tilt(state)
        out += self._check_fence(state, now)
        out += self._check_stuck(state, now, throttle)
        self.battery.update(state, now)
        out += self._check_battery(now)
        for event in self.executor.update(state, now):
            if isinstance(event, Reached):
                out.append(mavlink2.MAVLink_mission_item_reached_message(event.seq))
                out.append(statustext(mavlink2.MAV_SEVERITY_INFO, f"Reached waypoint #{event.seq}"))
            elif isinstance(event, Completed):
                out.append(statustext(mavlink2.MAV_SEVERITY_INFO, "Mission complete"))
                self.mode = RoverMode.HOLD
                out.append(self.heartbeat())
        for event in self.target.update(state, now):
            if not isinstance(event, Completed):
                continue
            if self.mode is RoverMode.RTL:
                out.append(statustext(mavlink2.MAV_SEVERITY_INFO, "RTL: arrived, HOLD"))
                self.mode = RoverMode.HOLD
                out.append(self.heartbeat())
            else:
                out.append(statustext(mavlink2.MAV_SEVERITY_INFO, "Guided: arrived, holding"))
        if out:
            out.append(self._mission_current())
        return out

    def link_lost(self, now: float) -> list[Any]:
        """The vehicle link stopped answering (FS_LINK_TIMEOUT): stop and HOLD."""
        if self._fs.link:
            return []
        self._fs.link = True
        self._fs.fired.append("link")
        return [
            statustext(mavlink2.MAV_SEVERITY_CRITICAL, "Failsafe: vehicle link lost, HOLD"),
            *self._enter_hold(),
        ]

    def policy_fault(self, what: str, now: float) -> list[Any]:
        """The policy's input or output was not finite: the wheels stop (the process sends
        neutral) and the vehicle HOLDs until someone looks. ``what`` names the bad value."""
        self._fs.fired.append("policy")
        return [
            statustext(mavlink2.MAV_SEVERITY_CRITICAL, f"Failsafe: policy {what} not finite, HOLD"),
            *self._enter_hold(),
        ]

    @property
    def link_timeout_s(self) -> float:
        return self.params["FS_LINK_TIMEOUT"]

    def load_params(self, values: dict[str, float]) -> list[str]:
        """Restore saved parameters; returns one warning per value that was not taken (unknown
        name, out of range), so a stale file cannot smuggle in a value PARAM_SET would refuse."""
        warnings = []
        for name, value in values.items():
            spec = self._param_specs.get(name)
            if spec is None:
                warnings.append(f"unknown parameter {name} ignored")
            elif not (isinstance(value, int | float) and _param_valid(spec, value)):
                warnings.append(f"{name}={value!r} not {_param_range(spec)}, ignored")
            else:
                self._apply_param(name, float(value))
        return warnings

    def poll(self, now: float, wall_s: float | None = None) -> list[Any]:
        """Timers: heartbeat, telemetry streams, mission retries, the link and GCS failsafes."""
        out = self.mission_server.poll(now)
        if self.state is not None and now - self._fs.last_state_s > self.params["FS_LINK_TIMEOUT"]:
            out += self.link_lost(now)
        out += self._check_gcs_failsafe(now, now if wall_s is None else wall_s)
        if now >= self._next_heartbeat_s:
            interval_s = self.settings.heartbeat_interval_s
            self._next_heartbeat_s = _next_due(self._next_heartbeat_s, now, interval_s)
            out.append(self.heartbeat())
        for msg_id, stream in self._streams.items():
            if stream.interval_s is None or now < stream.next_s:
                continue
            stream.next_s = _next_due(stream.next_s, now, stream.interval_s)
            msg = self._telemetry(msg_id, now)
            if msg is not None:
                out.append(msg)
        return out

    # --- modes and arming -------------------------------------------------------------------

    def _enter_hold(self) -> list[Any]:
        if self.mode is RoverMode.HOLD:
            return []
        self.mode = RoverMode.HOLD
        self.executor.pause()
        self.target.pause()
        return [self.heartbeat(), self._mission_current()]

    def _set_mode(self, mode: RoverMode | None, now: float) -> tuple[int, list[Any]]:
        if mode is None or mode not in _IMPLEMENTED_MODES:
            return mavlink2.MAV_RESULT_UNSUPPORTED, []
        if mode is RoverMode.AUTO and not self.executor.waypoints:
            return mavlink2.MAV_RESULT_FAILED, [
                statustext(mavlink2.MAV_SEVERITY_WARNING, "AUTO refused: no mission")
            ]
        unusable = self._estimate_unusable()
        if mode in _DRIVING_MODES and unusable:
            return mavlink2.MAV_RESULT_TEMPORARILY_REJECTED, [
                statustext(
                    mavlink2.MAV_SEVERITY_WARNING,
                    f"{mode.name} refused: estimate unusable ({', '.join(unusable)})",
                )
            ]
        out: list[Any] = []
        if mode is RoverMode.RTL:
            destination = self._rtl_destination()
            self.target.load((destination,))
            where = "home" if destination.seq < 0 else f"rally point #{destination.seq}"
            out.append(statustext(mavlink2.MAV_SEVERITY_INFO, f"RTL to {where}"))
        elif mode is RoverMode.GUIDED and self.mode is not RoverMode.GUIDED:
            self.target.load(())  # stopped until a target arrives
        if mode is not RoverMode.AUTO:
            self.executor.pause()
        elif self.executor.state is MissionState.COMPLETE:
            self.executor.restart()
        self.mode = mode
        self._activate(now)
        return mavlink2.MAV_RESULT_ACCEPTED, [*out, self.heartbeat(), self._mission_current()]

    def _rtl_destination(self) -> Waypoint:
        """The rally point nearest the rover (home while it has no state), else home (seq -1)."""
        x, y = (0.0, 0.0) if self.state is None else self.state.position_m[:2]
        return nearest(self.rally, x, y) or Waypoint(-1, 0.0, 0.0)

    def _activate(self, now: float) -> None:
        """Start or resume the route of the mode whenever armed, pause the others."""
        for route in (self.executor, self.target):
            if self.armed and route is self._route():
                route.start(now)
            else:
                route.pause()

    def _cmd_arm(self, msg: Any, p: tuple[float, ...], now: float) -> list[Any]:
        if p[0] == 0.0:
            self.armed = False
            self._activate(now)
            return [
                command_ack(msg, mavlink2.MAV_RESULT_ACCEPTED),
                statustext(mavlink2.MAV_SEVERITY_INFO, "Disarmed"),
            ]
        if p[0] != 1.0:
            return [command_ack(msg, mavlink2.MAV_RESULT_DENIED)]
        if p[1] not in ARM_FORCE_VALUES:
            refusal = self._prearm_refusal()
            if refusal is not None:
                return [
                    command_ack(msg, mavlink2.MAV_RESULT_TEMPORARILY_REJECTED),
                    statustext(mavlink2.MAV_SEVERITY_WARNING, f"PreArm: {refusal}"),
                ]
        self._fs.tilt = False
        self.armed = True
        self._activate(now)
        return [
            command_ack(msg, mavlink2.MAV_RESULT_ACCEPTED),
            statustext(mavlink2.MAV_SEVERITY_INFO, "Armed"),
            self.heartbeat(),
        ]

    def _prearm_refusal(self) -> str | None:
        if self.state is None:
            return "no vehicle state yet"
        limit = self.params["FS_CRASH_ANGLE"]
        if limit > 0 and math.degrees(tilt_rad(self.state)) > limit:
            return f"tilted beyond FS_CRASH_ANGLE {limit:g} deg"
        return None

    def _cmd_set_mode(self, msg: Any, p: tuple[float, ...], now: float) -> list[Any]:
        result, out = self._set_mode(decode_do_set_mode(p[0], p[1], p[2]), now)
        return [command_ack(msg, result), *out]

    def _set_mode_message(self, msg: Any, now: float) -> list[Any]:
        mode: RoverMode | None = None
        if msg.base_mode & 1:
            try:
                mode = RoverMode(msg.custom_mode)
            except ValueError:
                mode = None
        result, out = self._set_mode(mode, now)
        ack = mavlink2.MAVLink_command_ack_message(
            mavlink2.MAVLINK_MSG_ID_SET_MODE,
            result,
            0,
            0,
            msg.get_srcSystem(),
            msg.get_srcComponent(),
        )
        return [ack, *out]

    # --- mission ----------------------------------------------------------------------------

    def handle_mission_events(self, now: float) -> list[Any]:
        """Take over mission changes made directly on ``mission_server`` (a restored mission)."""
        return self._mission_events(now)

    def _mission_events(self, now: float) -> list[Any]:
        out: list[Any] = []
        for event in self.mission_server.pop_events():
            if event.mission_type == _FENCE:
                self.fence = fence_from_items(event.items, self.settings.home)
                self._refresh_validators()
                zones = len(self.fence.inclusions) + len(self.fence.exclusions)
                text = f"Fence: {zones} zones" if event.items else "Fence cleared"
                out.append(statustext(mavlink2.MAV_SEVERITY_INFO, text))
                continue
            if event.mission_type == _RALLY:
                self.rally = rally_points(event.items, self.settings.home)
                text = f"Rally points: {len(self.rally)}" if self.rally else "Rally points cleared"
                out.append(statustext(mavlink2.MAV_SEVERITY_INFO, text))
                continue
            self.executor.load(mission_steps(event.items, self.settings.home, self.rally))
            waypoints = self.executor.waypoints
            if waypoints:
                out.append(
                    statustext(
                        mavlink2.MAV_SEVERITY_INFO, f"New mission: {len(waypoints)} waypoints"
                    )
                )
                self._activate(now)
            else:
                out.append(statustext(mavlink2.MAV_SEVERITY_INFO, "Mission cleared"))
                if self.mode is RoverMode.AUTO:
                    out += self._enter_hold()
            out.append(self._mission_current())
        return out

    def _cmd_mission_start(self, msg: Any, p: tuple[float, ...], now: float) -> list[Any]:
        first = int(p[0]) if math.isfinite(p[0]) else 0
        if not self.executor.waypoints:
            return [
                command_ack(msg, mavlink2.MAV_RESULT_FAILED),
                statustext(mavlink2.MAV_SEVERITY_WARNING, "No mission"),
            ]
        if not self.executor.restart(first):
            return [command_ack(msg, mavlink2.MAV_RESULT_DENIED)]
        self.mode = RoverMode.AUTO
        self._activate(now)
        return [
            command_ack(msg, mavlink2.MAV_RESULT_ACCEPTED),
            self.heartbeat(),
            self._mission_current(),
        ]

    def _cmd_set_current(self, msg: Any, p: tuple[float, ...], now: float) -> list[Any]:
        if not math.isfinite(p[0]):
            return [command_ack(msg, mavlink2.MAV_RESULT_DENIED)]
        out = self._set_current(int(p[0]), now)
        if not out:
            return [command_ack(msg, mavlink2.MAV_RESULT_FAILED)]
        return [command_ack(msg, mavlink2.MAV_RESULT_ACCEPTED), *out]

    def _set_current(self, seq: int, now: float) -> list[Any]:
        if seq < 0 or seq >= len(self.mission_server.mission):
            return []
        if not self.executor.set_current(seq):
            return []
        self._activate(now)
        return [self._mission_current()]

    # --- GUIDED targets ---------------------------------------------------------------------

    def _set_target(self, x_m: float, y_m: float, now: float) -> MissionResult:
        """Drive to (x, y) ENU in GUIDED, replacing any target, if the fence rule allows it
        (``RoverMissionValidator.check_point``); a refused target changes nothing."""
        result = self._validator().check_point(x_m, y_m)
        if result != MissionResult.ACCEPTED:
            return result
        current = self.target.current
        if current is None or math.hypot(current.x_m - x_m, current.y_m - y_m) > SAME_TARGET_M:
            self.target.load((Waypoint(0, x_m, y_m),))
            self._activate(now)
        return MissionResult.ACCEPTED

    def _target_refused(self, what: str, why: str) -> Any:
        return statustext(mavlink2.MAV_SEVERITY_WARNING, f"{what} refused: {why}")

    def _cmd_reposition(self, msg: Any, now: float) -> list[Any]:
        """MAV_CMD_DO_REPOSITION as ArduPilot Rover takes it: COMMAND_INT only, lat/lon degE7
        in a global frame; outside GUIDED only with MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, which
        enters GUIDED. Invalid fields and targets the fence forbids are DENIED; a mode the
        estimate cannot drive is TEMPORARILY_REJECTED. Nothing changes unless ACCEPTED."""
        if msg.get_type() != "COMMAND_INT":
            return [command_ack(msg, mavlink2.MAV_RESULT_COMMAND_INT_ONLY)]
        flags = msg.param2
        change_mode = math.isfinite(flags) and (
            int(flags) & mavlink2.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
        )
        denied = [command_ack(msg, mavlink2.MAV_RESULT_DENIED)]
        if self.mode is not RoverMode.GUIDED and not change_mode:
            return [*denied, self._target_refused("Reposition", "not in GUIDED")]
        if msg.frame not in GLOBAL_FRAMES:
            return [*denied, self._target_refused("Reposition", f"frame {msg.frame}")]
        if abs(msg.x) > 90 * 10**7 or abs(msg.y) > 180 * 10**7:
            return [*denied, self._target_refused("Reposition", "lat/lon out of range")]
        x, y, _ = self.settings.home.to_enu(msg.x / 1e7, msg.y / 1e7, self.settings.home.alt_m)
        check = self._validator().check_point(x, y)
        if check != MissionResult.ACCEPTED:
            return [*denied, self._target_refused("Reposition", "outside the fence")]
        out: list[Any] = []
        if self.mode is not RoverMode.GUIDED:
            result, out = self._set_mode(RoverMode.GUIDED, now)
            if result != mavlink2.MAV_RESULT_ACCEPTED:
                return [command_ack(msg, result), *out]
        self._set_target(x, y, now)
        return [command_ack(msg, mavlink2.MAV_RESULT_ACCEPTED), *out]

    @staticmethod
    def _guided_item(msg: Any) -> bool:
        """MISSION_ITEM(_INT) with current = 2: ArduPilot's GUIDED target, not an upload."""
        return bool(msg.current == 2 and msg.mission_type == mavlink2.MAV_MISSION_TYPE_MISSION)

    def _guided_request(self, msg: Any, now: float) -> list[Any]:
        """MAVProxy's ``guided`` (with ``guided_use_reposition`` off): a NAV_WAYPOINT item with
        current = 2, answered with a MISSION_ACK as ArduPilot does: ERROR outside GUIDED, the
        mission validator's codes for a bad item or a forbidden target."""
        if not self.addressed(msg):
            return []
        result = self._guided_item_result(msg, now)
        ack = mavlink2.MAVLink_mission_ack_message(
            msg.get_srcSystem(), msg.get_srcComponent(), int(result), msg.mission_type
        )
        if result == MissionResult.ACCEPTED:
            return [ack]
        return [ack, self._target_refused("Guided target", result.name)]

    def _guided_item_result(self, msg: Any, now: float) -> MissionResult:
        if self.mode is not RoverMode.GUIDED:
            return MissionResult.ERROR
        if msg.command != mavlink2.MAV_CMD_NAV_WAYPOINT:
            return MissionResult.UNSUPPORTED
        if msg.frame not in GLOBAL_FRAMES:
            return MissionResult.UNSUPPORTED_FRAME
        scale = 1e7 if msg.get_type() == "MISSION_ITEM" else 1.0
        lat_e7, lon_e7 = msg.x * scale, msg.y * scale
        if not (math.isfinite(lat_e7) and abs(lat_e7) <= 90 * 10**7):
            return MissionResult.INVALID_PARAM5_X
        if not (math.isfinite(lon_e7) and abs(lon_e7) <= 180 * 10**7):
            return MissionResult.INVALID_PARAM6_Y
        item = MissionItem.from_message(msg)
        home = self.settings.home
        x, y, _ = home.to_enu(item.lat_deg, item.lon_deg, home.alt_m)
        return self._set_target(x, y, now)

    def _position_target(self, msg: Any, what: str) -> Any | None:
        """Why a SET_POSITION_TARGET_* is refused (a STATUSTEXT: the message has no ack), or
        None when it may set the target."""
        if self.mode is not RoverMode.GUIDED:
            return self._target_refused(what, "not in GUIDED")
        if msg.type_mask & _POSITION_IGNORED:
            return self._target_refused(what, "position ignored in type_mask")
        return None

    def _position_target_global(self, msg: Any, now: float) -> list[Any]:
        what = "Position target"
        refusal = self._position_target(msg, what)
        if refusal is not None:
            return [refusal]
        if msg.coordinate_frame not in GLOBAL_FRAMES:
            return [self._target_refused(what, f"frame {msg.coordinate_frame}")]
        if abs(msg.lat_int) > 90 * 10**7 or abs(msg.lon_int) > 180 * 10**7:
            return [self._target_refused(what, "lat/lon out of range")]
        home = self.settings.home
        x, y, _ = home.to_enu(msg.lat_int / 1e7, msg.lon_int / 1e7, home.alt_m)
        result = self._set_target(x, y, now)
        return [] if result == MissionResult.ACCEPTED else [self._target_refused(what, result.name)]

    def _position_target_local(self, msg: Any, now: float) -> list[Any]:
        what = "Position target"
        refusal = self._position_target(msg, what)
        if refusal is not None:
            return [refusal]
        frame, north, east = msg.coordinate_frame, float(msg.x), float(msg.y)
        if frame not in _LOCAL_NED_FRAMES:
            return [self._target_refused(what, f"frame {frame}")]
        if not (math.isfinite(north) and math.isfinite(east)):
            return [self._target_refused(what, "x/y not finite")]
        x, y = east, north
        if frame != mavlink2.MAV_FRAME_LOCAL_NED:
            if self.state is None:
                return [self._target_refused(what, "no vehicle state yet")]
            px, py = self.state.position_m[0], self.state.position_m[1]
            if frame == mavlink2.MAV_FRAME_LOCAL_OFFSET_NED:
                x, y = px + east, py + north
            else:  # body frames: x forward, y right
                yaw = self.state.yaw_rad
                forward, right = north, east
                x = px + forward * math.cos(yaw) + right * math.sin(yaw)
                y = py + forward * math.sin(yaw) - right * math.cos(yaw)
        result = self._set_target(x, y, now)
        return [] if result == MissionResult.ACCEPTED else [self._target_refused(what, result.name)]

    # --- parameters -------------------------------------------------------------------------

    def _param_value(self, name: str) -> Any:
        return mavlink2.MAVLink_param_value_message(
            name.encode("ascii"),
            self.params[name],
            mavlink2.MAV_PARAM_TYPE_REAL32,
            len(self.params),
            self._param_index[name],
        )

    def _param_read(self, msg: Any) -> list[Any]:
        if msg.param_index >= 0:
            names = list(self.params)
            if msg.param_index >= len(names):
                return []
            return [self._param_value(names[msg.param_index])]
        name = _param_name(msg.param_id)
        return [self._param_value(name)] if name in self.params else []

    def _param_set(self, msg: Any) -> list[Any]:
        name = _param_name(msg.param_id)
        spec = self._param_specs.get(name)
        if spec is None:
            return [statustext(mavlink2.MAV_SEVERITY_WARNING, f"Unknown parameter {name}")]
        value = float(msg.param_value)
        if not _param_valid(spec, value):
            # Answered with the unchanged value, as ArduPilot does, so the GCS sees the refusal.
            return [
                statustext(mavlink2.MAV_SEVERITY_WARNING, f"{name} must be {_param_range(spec)}"),
                self._param_value(name),
            ]
        self._apply_param(name, value)
        return [self._param_value(name)]

    def _apply_param(self, name: str, value: float) -> None:
        self.params[name] = value
        self.params_version += 1
        if name == "WP_BOX_M":
            self.executor.settings = ExecutorSettings((value, value))
            self.target.settings = ExecutorSettings((value, value))
        if name in _FENCE_PARAMS:
            self._refresh_validators()
        if name == "BATT_CAPACITY":
            self.battery.capacity_mah = value

    def _refresh_validators(self) -> None:
        server = self.mission_server
        server.validator = self._validator()
        server.type_validators[_RALLY] = self._rally_validator()
        server.type_validators[_FENCE] = self._fence_validator()

    def _validator(self) -> RoverMissionValidator:
        """Missions (and targets) are checked against the fence as it is when they arrive."""
        p = self.params
        enabled = p["FENCE_ENABLE"] >= 0.5
        return RoverMissionValidator(
            home=self.settings.home,
            map_half_m=p["FENCE_MAP_HALF"] if enabled else None,
            fence_radius_m=p["FENCE_RADIUS"] if enabled else None,
            fence=self.fence if enabled and not self.fence.empty else None,
        )

    def _rally_validator(self) -> RoverRallyValidator:
        """Rally points by the same fence rule: RTL must be able to reach every one."""
        v = self._validator()
        return RoverRallyValidator(v.home, v.map_half_m, v.fence_radius_m, v.fence)

    def _fence_validator(self) -> RoverFenceValidator:
        """A FENCE list's return point by the map and radius rule and its own zones."""
        v = self._validator()
        return RoverFenceValidator(v.home, v.map_half_m, v.fence_radius_m)

    # --- commands ---------------------------------------------------------------------------

    def addressed(self, msg: Any) -> bool:
        """Whether ``msg`` is for this vehicle (target ids ours or 0, or none at all)."""
        target_system = getattr(msg, "target_system", 0)
        target_component = getattr(msg, "target_component", 0)
        return target_system in (0, self.settings.system_id) and target_component in (
            0,
            self.settings.component_id,
        )

    def _command(self, msg: Any, now: float) -> list[Any]:
        if msg.get_type() == "COMMAND_INT":
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
        else:
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                      msg.param7)  # fmt: skip
        if msg.command == mavlink2.MAV_CMD_DO_REPOSITION:
            return self._cmd_reposition(msg, now)  # needs the frame and the degE7 integers
        handler = self._commands.get(msg.command)
        if handler is None:
            return [command_ack(msg, mavlink2.MAV_RESULT_UNSUPPORTED)]
        return handler(msg, tuple(float(v) for v in params), now)

    def _cmd_home(self, msg: Any, p: tuple[float, ...], now: float) -> list[Any]:
        return [command_ack(msg, mavlink2.MAV_RESULT_ACCEPTED), self._home_position(now)]

    def _cmd_message_interval(self, msg: Any, p: tuple[float, ...], now: float) -> list[Any]:
        msg_id, interval_us = int(p[0]) if math.isfinite(p[0]) else -1, p[1]
        if msg_id not in self._streams or not math.isfinite(interval_us):
            return [command_ack(msg, mavlink2.MAV_RESULT_FAILED)]
        stream = self._streams[msg_id]
        if interval_us < 0:
            stream.interval_s = None
        elif interval_us == 0:
            stream.interval_s = self._default_intervals[msg_id]
        else:
            stream.interval_s = interval_us / 1e6
        stream.next_s = now
        return [command_ack(msg, mavlink2.MAV_RESULT_ACCEPTED)]

    def _cmd_request_message(self, msg: Any, p: tuple[float, ...], now: float) -> list[Any]:
        """One message now: AUTOPILOT_VERSION, HEARTBEAT, AVAILABLE_MODES (param2: 0 all,
        else the 1-based index), CURRENT_MODE, or any telemetry stream. A message id that is
        not finite, not whole or outside MAVLink's 24 bits, or a mode index beyond the count,
        is DENIED; a message this vehicle does not have (PROTOCOL_VERSION among them: not in
        pymavlink's dialects) or cannot fill yet (no state) FAILED, at once either way."""
        if not (math.isfinite(p[0]) and p[0].is_integer() and 0 <= p[0] <= 0xFFFFFF):
            return [command_ack(msg, mavlink2.MAV_RESULT_DENIED)]
        msg_id = int(p[0])
        replies: list[Any] = []
        if msg_id == mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            replies = [self._autopilot_version()]
        elif msg_id == mavlink2.MAVLINK_MSG_ID_HEARTBEAT:
            replies = [self.heartbeat()]
        elif msg_id == mavlink_dev.MAVLINK_MSG_ID_AVAILABLE_MODES:
            index = p[1]
            if not (math.isfinite(index) and index.is_integer()):
                return [command_ack(msg, mavlink2.MAV_RESULT_DENIED)]
            try:
                replies = available_modes(int(index))
            except ValueError:
                return [command_ack(msg, mavlink2.MAV_RESULT_DENIED)]
        elif msg_id == mavlink_dev.MAVLINK_MSG_ID_CURRENT_MODE:
            replies = [current_mode(self.mode)]
        elif msg_id in self._streams:
            reply = self._telemetry(msg_id, now)
            replies = [] if reply is None else [reply]
        if not replies:
            return [command_ack(msg, mavlink2.MAV_RESULT_FAILED)]
        return [command_ack(msg, mavlink2.MAV_RESULT_ACCEPTED), *replies]

    def _cmd_capabilities(self, msg: Any, p: tuple[float, ...], now: float) -> list[Any]:
        return [command_ack(msg, mavlink2.MAV_RESULT_ACCEPTED), self._autopilot_version()]

    # --- failsafes --------------------------------------------------------------------------

    def _gcs_heartbeat(self, now: float) -> list[Any]:
        self._fs.last_gcs_heartbeat_s = now
        if self._fs.gcs:
            self._fs.gcs = False
            return [statustext(mavlink2.MAV_SEVERITY_NOTICE, "Failsafe cleared: GCS heartbeat")]
        return []

    def _check_gcs_failsafe(self, now: float, wall_s: float) -> list[Any]:
        """FS_ACTION once the GCS heartbeat has been gone FS_GCS_TIMEOUT: RTL while armed and
        not holding (HOLD when RTL is refused: the estimate cannot drive it), HOLD otherwise."""
        last = self._fs.last_gcs_heartbeat_s
        if self._fs.gcs or last is None or self.params["FS_GCS_ENABLE"] < 0.5:
            return []
        if wall_s - last <= self.params["FS_GCS_TIMEOUT"]:
            return []
        self._fs.gcs = True
        self._fs.fired.append("gcs")
        rtl = self.params["FS_ACTION"] == FS_ACTION_RTL and self.armed
        if rtl and self.mode is not RoverMode.HOLD:
            text = "Failsafe: GCS heartbeat lost, RTL"
            result, out = self._set_mode(RoverMode.RTL, now)
            if result == mavlink2.MAV_RESULT_ACCEPTED:
                return [statustext(mavlink2.MAV_SEVERITY_CRITICAL, text), *out]
        return [statustext(mavlink2.MAV_SEVERITY_CRITICAL, "Failsafe: GCS heartbeat lost, HOLD"),
                *self._enter_hold()]  # fmt: skip

    def _estimate_unusable(self) -> list[str]:
        """Why the estimate is unusable (empty: usable, or no estimator, or the failsafe off):
        the estimator's reasons, with FS_EKF_POS as the position limit."""
        if self.params["FS_EKF_ACTION"] < 0.5:
            return []
        return self._estimate_reasons()

    def _estimate_reasons(self) -> list[str]:
        """The estimator's reasons against the estimate, with FS_EKF_POS as the position limit
        (empty without an estimator)."""
        h = self.health
        if h is None:
            return []
        reasons = [r for r in h.reasons if r != "position_std"]
        if h.position_std_m > self.params["FS_EKF_POS"]:
            reasons.append("position_std")
        return reasons

    def _check_estimate(self) -> list[Any]:
        """HOLD when the estimate is unusable while the policy would drive on it; the flag
        (CRITICAL in the heartbeat) clears, with a note, once it is usable again."""
        unusable = self._estimate_unusable()
        fs = self._fs
        if not unusable:
            if fs.estimate:
                fs.estimate = False
                return [statustext(mavlink2.MAV_SEVERITY_NOTICE, "Failsafe cleared: estimate")]
            return []
        if fs.estimate or not (self.armed and self.mode in _DRIVING_MODES):
            return []
        fs.estimate = True
        fs.fired.append("estimate")
        text = f"Failsafe: estimate unusable ({', '.join(unusable)}), HOLD"
        return [statustext(mavlink2.MAV_SEVERITY_CRITICAL, text), *self._enter_hold()]

    def _check_tilt(self, state: VehicleState) -> list[Any]:
        """Roll-over: a rover on its side cannot be driven out by the policy, and spinning
        wheels on a tipped chassis only do damage, so the motors stop and it disarms."""
        limit = self.params["FS_CRASH_ANGLE"]
        if not self.armed or limit <= 0 or math.degrees(tilt_rad(state)) <= limit:
            return []
        self._fs.tilt = True
        self._fs.fired.append("tilt")
        self.armed = False
        out = [
            statustext(
                mavlink2.MAV_SEVERITY_CRITICAL, f"Failsafe: tilt beyond {limit:g} deg, disarmed"
            )
        ]
        out += self._enter_hold()
        self.executor.pause()
        return [*out, self.heartbeat()]

    def _check_fence(self, state: VehicleState, now: float) -> list[Any]:
        """The geofence failsafe: the map and radius fence and the uploaded zones, answered by
        FENCE_ACTION: HOLD, or RTL (to the fence's return point, else as the RTL mode) while
        armed and not holding; RTL may drive back in from outside, nothing else may drive."""
        p = self.params
        x, y = state.position_m[0], state.position_m[1]
        half, radius = p["FENCE_MAP_HALF"], p["FENCE_RADIUS"]
        outside = p["FENCE_ENABLE"] >= 0.5 and (
            max(abs(x), abs(y)) > half
            or math.hypot(x, y) > radius
            or self.fence.breach(x, y) is not None
        )
        if not outside:
            if self._fs.fence:
                self._fs.fence = False
                return [
                    statustext(
                        mavlink2.MAV_SEVERITY_NOTICE, "Failsafe cleared: back inside the fence"
                    )
                ]
            return []
        rtl = p["FENCE_ACTION"] == FS_ACTION_RTL
        if self._fs.fence:
            # Already tripped: stay stopped if someone switches back to driving outside the
            # fence, unless it is the RTL that brings the rover back.
            driving = self.mode in _DRIVING_MODES and not (rtl and self.mode is RoverMode.RTL)
            return self._enter_hold() if driving else []
        self._fs.fence = True
        self._fs.fired.append("fence")
        if rtl and self.armed and self.mode is not RoverMode.HOLD:
            result, out = self._set_mode(RoverMode.RTL, now)
            if result == mavlink2.MAV_RESULT_ACCEPTED:
                if self.fence.return_point is not None:
                    self.target.load((Waypoint(-2, *self.fence.return_point),))
                    self._activate(now)
                    out.append(statustext(mavlink2.MAV_SEVERITY_INFO, "RTL to the return point"))
                text = "Failsafe: outside the geofence, RTL"
                return [statustext(mavlink2.MAV_SEVERITY_CRITICAL, text), *out]
        return [statustext(mavlink2.MAV_SEVERITY_CRITICAL, "Failsafe: outside the geofence, HOLD"),
                *self._enter_hold()]  # fmt: skip

    def _check_stuck(self, state: VehicleState, now: float, throttle: float) -> list[Any]:
        """ArduPilot's crash check, rover-sized: asked to drive, barely moving, not turning.
        The same :class:`StallClock` as training's stuck criterion, on ``now``."""
        p = self.params
        fs = self._fs
        dt_s = 0.0 if fs.last_stall_update_s is None else now - fs.last_stall_update_s
        fs.last_stall_update_s = now
        driven = throttle if self.guidance(now) is not None else 0.0
        fs.stall.speed_m_s = p["FS_STUCK_SPEED"]
        stalled_s = fs.stall.update(state, driven, dt_s)
        if p["FS_STUCK_TIME"] <= 0 or stalled_s < p["FS_STUCK_TIME"] - 1e-9:
            return []
        fs.stall.reset()
        fs.fired.append("stuck")
        return [
            statustext(mavlink2.MAV_SEVERITY_CRITICAL, "Failsafe: stuck, HOLD"),
            *self._enter_hold(),
        ]

    def _check_battery(self, now: float) -> list[Any]:
        """The low-battery failsafe, once per pack (latched): the remaining charge of the
        battery model at or below BATT_LOW_MAH -> BATT_FS_LOW_ACT: 0 a warning only, 1 RTL
        while armed and not holding (HOLD when RTL is refused), 2 HOLD."""
        low = self.params["BATT_LOW_MAH"]
        remaining = self.battery.remaining_mah
        if self._fs.battery or low <= 0 or remaining > low:
            return []
        self._fs.battery = True
        self._fs.fired.append("battery")
        action = self.params["BATT_FS_LOW_ACT"]
        text = f"Failsafe: battery low, {remaining:.0f} mAh"
        if action == 0:
            return [statustext(mavlink2.MAV_SEVERITY_CRITICAL, text)]
        if action == FS_ACTION_RTL and self.armed and self.mode is not RoverMode.HOLD:
            result, out = self._set_mode(RoverMode.RTL, now)
            if result == mavlink2.MAV_RESULT_ACCEPTED:
                return [statustext(mavlink2.MAV_SEVERITY_CRITICAL, f"{text}, RTL"), *out]
        return [statustext(mavlink2.MAV_SEVERITY_CRITICAL, f"{text}, HOLD"), *self._enter_hold()]

    # --- telemetry --------------------------------------------------------------------------

    def _mission_current(self) -> Any:
        current = self.executor.current
        return mavlink2.MAVLink_mission_current_message(
            current.seq if current is not None else 0,
            len(self.mission_server.mission),
            int(self.executor.state),
            1 if self.mode is RoverMode.AUTO else 0,
        )

    def _autopilot_version(self) -> Any:
        zero8 = [0] * 8
        return mavlink2.MAVLink_autopilot_version_message(
            VEHICLE_CAPABILITIES, 1, 0, 0, 0, zero8, zero8, zero8, 0, 0, 0, [0] * 18
        )

    def _home_position(self, now: float) -> Any:
        home = self.settings.home
        return mavlink2.MAVLink_home_position_message(
            deg_to_e7(home.lat_deg), deg_to_e7(home.lon_deg), round(home.alt_m * 1000),
            0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, round(now * 1e6),
        )  # fmt: skip

    def _telemetry(self, msg_id: int, now: float) -> Any:
        if msg_id == mavlink2.MAVLINK_MSG_ID_MISSION_CURRENT:
            return self._mission_current()
        if msg_id == mavlink2.MAVLINK_MSG_ID_HOME_POSITION:
            return self._home_position(now)
        if msg_id == mavlink2.MAVLINK_MSG_ID_SYS_STATUS:
            return self._sys_status()
        if msg_id == mavlink2.MAVLINK_MSG_ID_BATTERY_STATUS:
            return self._battery_status()
        if msg_id == mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME:
            unix_us = 0 if self.unix_clock_s is None else round(self.unix_clock_s() * 1e6)
            return mavlink2.MAVLink_system_time_message(unix_us, round(now * 1000) & 0xFFFFFFFF)
        if msg_id == mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return mavlink2.MAVLink_extended_sys_state_message(
                mavlink2.MAV_VTOL_STATE_UNDEFINED, mavlink2.MAV_LANDED_STATE_ON_GROUND
            )
        if msg_id == mavlink_dev.MAVLINK_MSG_ID_CURRENT_MODE:
            return current_mode(self.mode)
        if msg_id == mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT:
            return self._gps_raw_int(now)
        if msg_id == mavlink2.MAVLINK_MSG_ID_ESTIMATOR_STATUS:
            return self._estimator_status(now)
        state = self.state
        if state is None:
            return None
        boot_ms = round(now * 1000) & 0xFFFFFFFF
        north, east, down = enu_to_ned(*state.position_m)
        vn, ve, vd = enu_to_ned(*state.velocity_world_m_s)
        heading = enu_yaw_to_ned_heading(state.yaw_rad)
        if msg_id == mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return mavlink2.MAVLink_local_position_ned_message(
                boot_ms, north, east, down, vn, ve, vd
            )
        if msg_id == mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            lat, lon, alt = self.settings.home.from_enu(*state.position_m)
            return mavlink2.MAVLink_global_position_int_message(
                boot_ms, deg_to_e7(lat), deg_to_e7(lon), round(alt * 1000),
                round(state.position_m[2] * 1000), _cm(vn), _cm(ve), _cm(vd),
                round(math.degrees(heading) % 360 * 100) % 36000,
            )  # fmt: skip
        if msg_id == mavlink2.MAVLINK_MSG_ID_ATTITUDE:
            wx, wy, wz = state.angular_velocity_body_rad_s
            return mavlink2.MAVLink_attitude_message(
                boot_ms, state.roll_rad, -state.pitch_rad, heading, wx, -wy, -wz
            )
        if msg_id == mavlink2.MAVLINK_MSG_ID_VFR_HUD:
            speed = math.hypot(vn, ve)
            return mavlink2.MAVLink_vfr_hud_message(
                speed, speed, round(math.degrees(heading)) % 360, 0, -down, -vd
            )
        if msg_id == mavlink2.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT:
            current = (self._route() or self.executor).current
            bearing, dist = 0, 0.0
            if current is not None:
                dx, dy = current.x_m - state.position_m[0], current.y_m - state.position_m[1]
                bearing = round(math.degrees(enu_yaw_to_ned_heading(math.atan2(dy, dx))))
                dist = math.hypot(dx, dy)
            return mavlink2.MAVLink_nav_controller_output_message(
                0.0, 0.0, bearing, bearing, min(65535, round(dist)), 0.0, 0.0, 0.0
            )
        return None

    def _gps_raw_int(self, now: float) -> Any:
        """The newest raw position fix (not the estimate): RTK fixed when it is as accurate as
        RTK_FIXED_STD_M, a 3D fix otherwise, no fix when it is older than FIX_STALE_S. HDOP and
        the satellites are not known (UINT16_MAX, 255); ``h_acc``/``v_acc`` carry the fix's
        std. None without an estimator (``--state-source truth``)."""
        if self.health is None:
            return None
        fix, t_us = self.fix, round(now * 1e6)
        if fix is None or not (now - fix.time_s <= FIX_STALE_S and math.isfinite(fix.std_m)):
            return mavlink2.MAVLink_gps_raw_int_message(
                t_us, mavlink2.GPS_FIX_TYPE_NO_FIX, 0, 0, 0, 65535, 65535, 65535, 65535, 255
            )
        fix_type = (
            mavlink2.GPS_FIX_TYPE_RTK_FIXED
            if fix.std_m <= RTK_FIXED_STD_M
            else mavlink2.GPS_FIX_TYPE_3D_FIX
        )
        lat, lon, alt = self.settings.home.from_enu(*fix.position_m)
        acc_mm = min(2**32 - 1, round(fix.std_m * 1000))
        return mavlink2.MAVLink_gps_raw_int_message(
            t_us, fix_type, deg_to_e7(lat), deg_to_e7(lon), round(alt * 1000),
            65535, 65535, 65535, 65535, 255, 0, acc_mm, acc_mm,
        )  # fmt: skip

    def _estimator_status(self, now: float) -> Any:
        """The estimator's health as ESTIMATOR_STATUS: flags for what it provides, its stds
        over their limits as the "test ratios" (under 1 passes: position over FS_EKF_POS,
        heading over its 10 deg, speed over the 0.2 m/s top speed) and the horizontal position
        std as the accuracy. None without an estimator (``--state-source truth``)."""
        h = self.health
        if h is None:
            return None
        flags = 0
        if not {"not_started", "no_imu"} & set(h.reasons):
            flags |= mavlink2.ESTIMATOR_ATTITUDE | mavlink2.ESTIMATOR_VELOCITY_HORIZ
            if not self._estimate_unusable():
                flags |= (
                    mavlink2.ESTIMATOR_POS_HORIZ_REL
                    | mavlink2.ESTIMATOR_POS_HORIZ_ABS
                    | mavlink2.ESTIMATOR_PRED_POS_HORIZ_REL
                    | mavlink2.ESTIMATOR_PRED_POS_HORIZ_ABS
                )
        cap = 1e6  # an unknown heading or position has an enormous std; keep it readable
        return mavlink2.MAVLink_estimator_status_message(
            round(now * 1e6), flags, min(h.speed_std_m_s / 0.2, cap),
            min(h.position_std_m / self.params["FS_EKF_POS"], cap), 0.0,
            min(math.degrees(h.heading_std_rad) / 10.0, cap), 0.0, 0.0,
            min(h.position_std_m, cap), 0.0,
        )  # fmt: skip

    def log_snapshot(self, now: float) -> list[Any]:
        """The state the vehicle acts on, for the onboard log once per control period:
        LOCAL_POSITION_NED and ATTITUDE (the estimate, or the exact state), ESTIMATOR_STATUS
        with an estimator. Empty before the first state."""
        out = []
        for msg_id in (
            mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
            mavlink2.MAVLINK_MSG_ID_ATTITUDE,
            mavlink2.MAVLINK_MSG_ID_ESTIMATOR_STATUS,
        ):
            msg = self._telemetry(msg_id, now)
            if msg is not None:
                out.append(msg)
        return out

    def sensor_bits(self) -> tuple[int, int, int]:
        """SYS_STATUS's (present, enabled, healthy) bits, from what the vehicle knows:

        * gyro and accelerometer: present with an estimator; healthy while it has IMU samples;
        * GPS: present with an estimator; healthy while the newest fix is fresh (as
          GPS_RAW_INT reports it);
        * AHRS (the estimator): healthy while the estimate is usable (its reasons, with
          FS_EKF_POS, whether or not FS_EKF_ACTION acts on them); with ``--state-source
          truth`` the exact state stands in (EXTERNAL_GROUND_TRUTH), healthy while it comes;
        * motor outputs: enabled while armed; unhealthy on a vehicle-link loss or roll-over;
        * geofence: enabled with FENCE_ENABLE; unhealthy while outside;
        * battery: unhealthy once the low-battery failsafe tripped;
        * logging: present when the process keeps onboard logs (``logging``), unhealthy once
          writing failed;
        * pre-arm check: healthy when arming would be allowed.
        """
        present = enabled = healthy = 0

        def put(bit: int, is_present: bool, is_enabled: bool, is_healthy: bool) -> None:
            nonlocal present, enabled, healthy
            if is_present:
                present |= bit
                enabled |= bit if is_enabled else 0
                healthy |= bit if is_healthy else 0

        h, fs = self.health, self._fs
        imu = h is not None and not {"not_started", "no_imu"} & set(h.reasons)
        put(mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO, h is not None, True, imu)
        put(mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL, h is not None, True, imu)
        fix = self.fix
        fresh = (
            fix is not None
            and self.state is not None
            and math.isfinite(fix.std_m)
            and (self.state.time_s - fix.time_s <= FIX_STALE_S)
        )
        put(mavlink2.MAV_SYS_STATUS_SENSOR_GPS, h is not None, True, fresh)
        if h is not None:
            put(mavlink2.MAV_SYS_STATUS_AHRS, True, True, not self._estimate_reasons())
        else:
            truth = self.state is not None and not fs.link
            put(mavlink2.MAV_SYS_STATUS_SENSOR_EXTERNAL_GROUND_TRUTH, True, True, truth)
            put(mavlink2.MAV_SYS_STATUS_AHRS, True, True, truth)
        put(mavlink2.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS, True, self.armed,
            not (fs.link or fs.tilt))  # fmt: skip
        put(mavlink2.MAV_SYS_STATUS_GEOFENCE, True, self.params["FENCE_ENABLE"] >= 0.5,
            not fs.fence)  # fmt: skip
        put(mavlink2.MAV_SYS_STATUS_SENSOR_BATTERY, True, True, not fs.battery)
        if self.logging is not None:
            put(mavlink2.MAV_SYS_STATUS_LOGGING, True, True, self.logging)
        put(mavlink2.MAV_SYS_STATUS_PREARM_CHECK, True, True, self._prearm_refusal() is None)
        return present, enabled, healthy

    def _sys_status(self) -> Any:
        present, enabled, healthy = self.sensor_bits()
        b = self.battery
        return mavlink2.MAVLink_sys_status_message(
            present, enabled, healthy, 0, min(65534, round(b.voltage_v * 1000)),
            min(32767, round(b.current_a * 100)), b.remaining_pct, 0, 0, 0, 0, 0, 0, 0, 0, 0,
        )  # fmt: skip

    def _battery_status(self) -> Any:
        """BATTERY_STATUS of the battery model: the pack's voltage as its first cell entry
        (MAVLink's rule for a pack without cell readings), the others unused (UINT16_MAX)."""
        b = self.battery
        voltages = [min(65534, round(b.voltage_v * 1000))] + [65535] * 9
        charge = (
            mavlink2.MAV_BATTERY_CHARGE_STATE_LOW
            if self._fs.battery
            else mavlink2.MAV_BATTERY_CHARGE_STATE_OK
        )
        return mavlink2.MAVLink_battery_status_message(
            0, mavlink2.MAV_BATTERY_FUNCTION_ALL, mavlink2.MAV_BATTERY_TYPE_LIPO, 32767,
            voltages, min(32767, round(b.current_a * 100)), round(b.consumed_mah),
            round(b.energy_j / 100), b.remaining_pct, b.time_remaining_s(), charge,
            [0, 0, 0, 0], 0, 0,
        )  # fmt: skip


def _next_due(due_s: float, now: float, interval_s: float) -> float:
    """When a periodic message is next due: on its own schedule, so that it goes out at
    1 / interval on average whatever the polling period (``now + interval`` would round every
    interval up to the next poll); restarted from ``now`` after a gap of more than one interval.
    """
    due_s += interval_s
    return due_s if due_s > now else now + interval_s


def _param_valid(spec: Parameter, value: float) -> bool:
    """In range, finite, and whole where the parameter is an enumeration."""
    if not (math.isfinite(value) and spec.low <= value <= spec.high):
        return False
    return not spec.integer or float(value).is_integer()


def _param_range(spec: Parameter) -> str:
    kind = "a whole number" if spec.integer else "a number"
    return f"{kind} in [{spec.low:g}, {spec.high:g}]"


def _cm(v_m_s: float) -> int:
    return max(-32768, min(32767, round(v_m_s * 100)))


def _param_name(raw: Any) -> str:
    text = raw.decode("ascii", "replace") if isinstance(raw, bytes) else str(raw)
    return text.split("\x00", 1)[0]
