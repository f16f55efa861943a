"""The mission executor: which two waypoints the policy sees, when one counts as reached, and
the mission commands a rover honours between them.

Training shows the policy a window of (current goal, next goal) over its waypoint list and
advances it when the rover is inside the reach box (|x - gx| <= BX and |y - gy| <= BY). The
executor does the same over a mission of any length M >= 1: on the last leg the final waypoint
is both goals, as in the env. It is sans-IO: states in, events out, the clock passed as ``now``.

Mission items become steps here (``mission_steps``), one per item, so a step's index is its
item's seq. Navigation (the policy drives to them; lat/lon items in the global frames, degE7,
projected into local ENU around home by ``protocols.geo``):

* NAV_WAYPOINT: param1 is a hold time: once reached, the rover stops that long, then goes on.
* NAV_LOITER_TIME: drive there and stay param1 seconds (a rover loiters by stopping).
* NAV_RETURN_TO_LAUNCH: drive to the rally point nearest the previous waypoint (home without
  rally points, or when it is the first item), and the mission ends there, as ArduPilot ends a
  mission with the RTL it flies.

Commands, which take no time to drive (ArduPilot's AP_Mission rules): the DO and CONDITION items
after a navigation item run while that item is current (on the way to it), in order; those
before the first navigation item run when the mission starts; a DO_JUMP or the next navigation
item ends the run, and what has not run when the item completes is skipped.

* DO_CHANGE_SPEED: param2 > 0 m/s caps the wheel speed (``speed_cap_m_s``) from then on; -2
  lifts the cap; anything else (-1, 0, NaN) leaves it, as in ArduPilot Rover. The cap lives
  until changed or the mission restarts.
* CONDITION_DELAY: the commands after it wait param1 seconds (it does not delay driving).
* DO_JUMP: when the walk to the next navigation item reaches it, go back (or ahead) to item
  param1, param2 times; then walk on past it. Counters reset when the mission restarts.

The window's next goal is the navigation item the walk would reach next, jumps included (a
look-ahead on copied counters). Seq 0 is the first mission item, not a home position (the rule
of ``protocols.mission``): a file whose row 0 is home makes home the first waypoint.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum

from protocols.geo import GeoOrigin
from protocols.mavlink import mavlink2
from protocols.mission import BasicMissionValidator, MissionItem, MissionResult
from protocols.state import VehicleState
from runtime.fence import Fence, check_fence_items, fence_from_items


class MissionState(IntEnum):
    """MISSION_CURRENT.mission_state (MISSION_STATE)."""

    NO_MISSION = mavlink2.MISSION_STATE_NO_MISSION
    NOT_STARTED = mavlink2.MISSION_STATE_NOT_STARTED
    ACTIVE = mavlink2.MISSION_STATE_ACTIVE
    PAUSED = mavlink2.MISSION_STATE_PAUSED
    COMPLETE = mavlink2.MISSION_STATE_COMPLETE


@dataclass(frozen=True)
class Waypoint:
    """A target in local ENU, with the seq of the mission item it came from."""

    seq: int
    x_m: float
    y_m: float
    hold_s: float = 0.0
    """Stop this long once reached, then go on (NAV_WAYPOINT and NAV_LOITER_TIME param1)."""
    final: bool = False
    """The mission ends once this is reached (NAV_RETURN_TO_LAUNCH)."""


@dataclass(frozen=True)
class Jump:
    """DO_JUMP: to the item ``target_seq`` (in a mission, also its step's index: one step per
    item), ``repeat`` times."""

    seq: int
    target_seq: int
    repeat: int


@dataclass(frozen=True)
class SpeedChange:
    """DO_CHANGE_SPEED: cap the wheel speed at ``speed_m_s`` (None: lift the cap)."""

    seq: int
    speed_m_s: float | None


@dataclass(frozen=True)
class Delay:
    """CONDITION_DELAY: the commands after it wait this long."""

    seq: int
    delay_s: float


@dataclass(frozen=True)
class Skip:
    """An item that does nothing (DO_CHANGE_SPEED that leaves the speed), kept for the seq."""

    seq: int


Step = Waypoint | Jump | SpeedChange | Delay | Skip


@dataclass(frozen=True)
class Reached:
    """The rover entered the reach box of the waypoint from item ``seq``."""

    seq: int


@dataclass(frozen=True)
class Completed:
    """The last waypoint was reached."""

    seq: int


ExecutorEvent = Reached | Completed

POSITION_COMMANDS = frozenset({mavlink2.MAV_CMD_NAV_WAYPOINT, mavlink2.MAV_CMD_NAV_LOITER_TIME})
"""Navigation items with a latitude/longitude of their own."""
NAV_COMMANDS = POSITION_COMMANDS | {mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH}
SUPPORTED_COMMANDS = NAV_COMMANDS | {
    mavlink2.MAV_CMD_DO_CHANGE_SPEED,
    mavlink2.MAV_CMD_DO_JUMP,
    mavlink2.MAV_CMD_CONDITION_DELAY,
}
SPEED_UNCHANGED, SPEED_DEFAULT = -1.0, -2.0
"""DO_CHANGE_SPEED param2 values: keep the speed; back to the default (no cap)."""


def _hold(value: float) -> float:
    """A hold or delay time; NaN is MAVLink's "default", which is none."""
    return 0.0 if math.isnan(value) else value


def mission_steps(
    items: Sequence[MissionItem], home: GeoOrigin, rally: Sequence[Waypoint] = ()
) -> tuple[Step, ...]:
    """The steps of an accepted mission, one per item (see the module docstring)."""
    out: list[Step] = []
    last = (0.0, 0.0)
    for item in items:
        command = item.command
        if command in POSITION_COMMANDS:
            x, y, _ = home.to_enu(item.lat_deg, item.lon_deg, home.alt_m)
            out.append(Waypoint(item.seq, x, y, hold_s=_hold(item.param1)))
            last = (x, y)
        elif command == mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            point = nearest(rally, *last)
            x, y = (point.x_m, point.y_m) if point is not None else (0.0, 0.0)
            out.append(Waypoint(item.seq, x, y, final=True))
            last = (x, y)
        elif command == mavlink2.MAV_CMD_DO_JUMP:
            out.append(Jump(item.seq, int(item.param1), int(item.param2)))
        elif command == mavlink2.MAV_CMD_CONDITION_DELAY:
            out.append(Delay(item.seq, _hold(item.param1)))
        elif command == mavlink2.MAV_CMD_DO_CHANGE_SPEED and item.param2 > 0:
            out.append(SpeedChange(item.seq, item.param2))
        elif command == mavlink2.MAV_CMD_DO_CHANGE_SPEED and item.param2 == SPEED_DEFAULT:
            out.append(SpeedChange(item.seq, None))
        else:
            out.append(Skip(item.seq))
    return tuple(out)


def mission_waypoints(
    items: Sequence[MissionItem], home: GeoOrigin, rally: Sequence[Waypoint] = ()
) -> tuple[Waypoint, ...]:
    """The navigation items of an accepted mission, in item order (jumps not followed)."""
    return tuple(s for s in mission_steps(items, home, rally) if isinstance(s, Waypoint))


def rally_points(items: Sequence[MissionItem], home: GeoOrigin) -> tuple[Waypoint, ...]:
    """The rally points of an accepted RALLY list, in local ENU."""
    out = []
    for item in items:
        if item.command == mavlink2.MAV_CMD_NAV_RALLY_POINT:
            x, y, _ = home.to_enu(item.lat_deg, item.lon_deg, home.alt_m)
            out.append(Waypoint(item.seq, x, y))
    return tuple(out)


def nearest(points: Sequence[Waypoint], x_m: float, y_m: float) -> Waypoint | None:
    """The point closest to (x, y); the first of equals; None for no points."""
    return min(points, key=lambda p: math.hypot(p.x_m - x_m, p.y_m - y_m), default=None)


def _check_command(item: MissionItem, items: Sequence[MissionItem]) -> MissionResult:
    """The parameters of one item that the executor reads, each refused with its
    INVALID_PARAMn: hold and delay times (>= 0, NaN is none) and DO_JUMP's target (another
    item; a loop back must hold a navigation item, or the jump would spin without driving)
    and repeat count (a whole number >= 0, at most MAX_JUMP_REPEAT)."""
    command, p1, p2 = item.command, item.param1, item.param2
    if command in (*POSITION_COMMANDS, mavlink2.MAV_CMD_CONDITION_DELAY):
        if not (math.isnan(p1) or p1 >= 0):
            return MissionResult.INVALID_PARAM1
    elif command == mavlink2.MAV_CMD_DO_JUMP:
        if not (p1.is_integer() and 0 <= p1 < len(items) and p1 != item.seq):
            return MissionResult.INVALID_PARAM1
        target = int(p1)
        if target < item.seq and not any(
            it.command in NAV_COMMANDS for it in items[target : item.seq]
        ):
            return MissionResult.INVALID_PARAM1
        if not (p2.is_integer() and 0 <= p2 <= MAX_JUMP_REPEAT):
            return MissionResult.INVALID_PARAM2
    return MissionResult.ACCEPTED


MAX_JUMP_REPEAT = 10_000
"""The most repeats a DO_JUMP may ask for (MAVLink's repeat count has no "forever")."""


@dataclass(frozen=True)
class RoverMissionValidator:
    """Accepts only missions the executor can fly: at least one navigation item, global frames,
    the commands' parameters (``_check_command``), and (when the fence is on) every waypoint on
    the map and inside the fence radius.

    A waypoint off the map is refused with the result naming the axis that is out: north
    (latitude, MISSION_ITEM_INT x) -> INVALID_PARAM5_X, east (longitude, y) ->
    INVALID_PARAM6_Y; one on the map but beyond ``fence_radius_m`` of home -> DENIED (the item
    is well-formed, the vehicle's fence forbids it). Refusing at upload is better than tripping
    the fence failsafe halfway through the mission. ``check_point`` is the same rule for one
    point: GUIDED targets and rally points are judged by it too.
    """

    home: GeoOrigin | None = None
    """Where lat/lon waypoints are projected for the map and fence checks; None skips them."""
    map_half_m: float | None = None
    """Half-width of the square map centred on home; None: no map check."""
    fence_radius_m: float | None = None
    """Largest allowed distance from home; None: no radius check."""
    fence: Fence | None = None
    """The uploaded fence's zones (``runtime.fence``); a point that breaks them is DENIED."""

    def __call__(self, items: Sequence[MissionItem]) -> MissionResult:
        result = BasicMissionValidator(supported_commands=SUPPORTED_COMMANDS)(items)
        if result != MissionResult.ACCEPTED:
            return result
        for item in items:
            if item.command in POSITION_COMMANDS and not item.is_global:
                return MissionResult.UNSUPPORTED_FRAME
            result = _check_command(item, items)
            if result != MissionResult.ACCEPTED:
                return result
        if not any(item.command in NAV_COMMANDS for item in items):
            return MissionResult.INVALID
        if self.home is not None:
            return self._check_points(mission_waypoints(items, self.home))
        return MissionResult.ACCEPTED

    def check_point(self, x_m: float, y_m: float) -> MissionResult:
        """Whether a local ENU point may be driven to: finite, on the map, inside the fence."""
        if not math.isfinite(y_m) or (self.map_half_m is not None and abs(y_m) > self.map_half_m):
            return MissionResult.INVALID_PARAM5_X
        if not math.isfinite(x_m) or (self.map_half_m is not None and abs(x_m) > self.map_half_m):
            return MissionResult.INVALID_PARAM6_Y
        if self.fence_radius_m is not None and math.hypot(x_m, y_m) > self.fence_radius_m:
            return MissionResult.DENIED
        if self.fence is not None and self.fence.breach(x_m, y_m) is not None:
            return MissionResult.DENIED
        return MissionResult.ACCEPTED

    def _check_points(self, points: Sequence[Waypoint]) -> MissionResult:
        for wp in points:
            result = self.check_point(wp.x_m, wp.y_m)
            if result != MissionResult.ACCEPTED:
                return result
        return MissionResult.ACCEPTED


@dataclass(frozen=True)
class RoverRallyValidator(RoverMissionValidator):
    """Accepts RALLY lists RTL can drive to: NAV_RALLY_POINT items in global frames, each on
    the map and inside the fence (the mission rule, ``check_point``); an empty list clears."""

    def __call__(self, items: Sequence[MissionItem]) -> MissionResult:
        supported = frozenset({mavlink2.MAV_CMD_NAV_RALLY_POINT})
        result = BasicMissionValidator(supported_commands=supported)(items)
        if result != MissionResult.ACCEPTED:
            return result
        if not all(item.is_global for item in items):
            return MissionResult.UNSUPPORTED_FRAME
        if self.home is not None:
            return self._check_points(rally_points(items, self.home))
        return MissionResult.ACCEPTED


@dataclass(frozen=True)
class RoverFenceValidator(RoverMissionValidator):
    """Accepts FENCE lists of the structure ``runtime.fence.check_fence_items`` describes whose
    return point (if any) is on the map, inside the radius fence and allowed by the new zones
    (DENIED otherwise): FENCE_ACTION RTL must be able to drive there. ``fence`` is ignored: the
    list replaces it."""

    def __call__(self, items: Sequence[MissionItem]) -> MissionResult:
        result = check_fence_items(items)
        if result != MissionResult.ACCEPTED or self.home is None:
            return result
        new = fence_from_items(items, self.home)
        if new.return_point is None:
            return MissionResult.ACCEPTED
        judge = RoverMissionValidator(self.home, self.map_half_m, self.fence_radius_m, new)
        return judge.check_point(*new.return_point)


@dataclass(frozen=True)
class ExecutorSettings:
    reach_box_m: tuple[float, float] = (0.5, 0.5)
    """Half-widths (BX, BY) of the reach box; training's default is 0.5 m each."""

    def __post_init__(self) -> None:
        if len(self.reach_box_m) != 2 or not all(
            math.isfinite(v) and v > 0 for v in self.reach_box_m
        ):
            raise ValueError(f"reach_box_m must be two positive numbers, got {self.reach_box_m}")


_MAX_WALK = 1_000_000
"""Steps one walk to the next navigation item may take; the validator's rules (loops hold a
navigation item, repeats are finite) end every walk long before."""


class MissionExecutor:
    """Progress through the steps; ``update`` with each new state while ACTIVE."""

    def __init__(self, settings: ExecutorSettings | None = None) -> None:
        self.settings = settings or ExecutorSettings()
        self._steps: tuple[Step, ...] = ()
        self._waypoints: tuple[Waypoint, ...] = ()
        self._pc = 0  # index of the current navigation step
        self._jumps: dict[int, int] = {}  # step index of a DO_JUMP -> jumps left
        self._state = MissionState.NO_MISSION
        self._start_s = 0.0
        self._hold_until_s: float | None = None
        self._commands: deque[Step] = deque()  # the current item's commands still to run
        self._commands_ready_s: float | None = None  # when the next may run; None: at once
        self._speed_cap_m_s: float | None = None

    @property
    def state(self) -> MissionState:
        return self._state

    @property
    def waypoints(self) -> tuple[Waypoint, ...]:
        """The navigation steps, in item order."""
        return self._waypoints

    @property
    def steps(self) -> tuple[Step, ...]:
        return self._steps

    @property
    def current(self) -> Waypoint | None:
        """The waypoint being driven to (the last one once complete); None without a mission."""
        if not self._waypoints:
            return None
        step = self._steps[self._pc]
        assert isinstance(step, Waypoint)
        return step

    @property
    def holding(self) -> bool:
        """Stopped at a reached waypoint for its hold time (the wheels must stand still)."""
        return self._hold_until_s is not None

    @property
    def speed_cap_m_s(self) -> float | None:
        """The ground speed DO_CHANGE_SPEED capped the wheels at; None: no cap."""
        return self._speed_cap_m_s

    def goals(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """(current goal, next goal) in ENU metres; the final waypoint doubles on the last leg."""
        cur = self.current
        if cur is None:
            raise RuntimeError("no mission loaded")
        nxt = None if cur.final else self._walk(self._pc, dict(self._jumps))[0]
        after = cur if nxt is None else self._steps[nxt]
        assert isinstance(after, Waypoint)
        return (cur.x_m, cur.y_m), (after.x_m, after.y_m)

    def elapsed_s(self, now: float) -> float:
        """Time since the mission started (the policy's episode time)."""
        return max(0.0, now - self._start_s)

    def load(self, steps: Sequence[Step]) -> None:
        """Replace the mission; it waits (NOT_STARTED) until ``start``."""
        self._steps = tuple(steps)
        self._waypoints = tuple(s for s in self._steps if isinstance(s, Waypoint))
        self._state = MissionState.NOT_STARTED if self._waypoints else MissionState.NO_MISSION
        self._reset()
        if self._waypoints:
            self._pc = self._index_of(self._waypoints[0])

    def set_current(self, seq: int) -> bool:
        """Continue from the first waypoint at or after mission item ``seq``; False if none."""
        for wp in self._waypoints:
            if wp.seq >= seq:
                self._go_to(self._index_of(wp), None)
                if self._state is MissionState.COMPLETE:
                    self._state = MissionState.PAUSED
                return True
        return False

    def start(self, now: float) -> None:
        """Begin (or resume) driving; the episode clock starts on the first start only, and
        the commands before the first navigation item run then."""
        if self._state is MissionState.NOT_STARTED:
            self._start_s = now
            self._state = MissionState.ACTIVE
            first = self._index_of(self._waypoints[0])
            self._commands = deque([*self._commands_before(first), *self._commands_after(self._pc)])
            self._commands_ready_s = now
            self._run_commands(now)
        elif self._state is MissionState.PAUSED:
            self._state = MissionState.ACTIVE

    def restart(self, seq: int = 0) -> bool:
        """Back to NOT_STARTED at item ``seq`` (MAV_CMD_MISSION_START, AUTO after COMPLETE):
        the next ``start`` begins a fresh episode clock, jump counters and speed. False if no
        waypoint is at/after it."""
        if not self._waypoints:
            return False
        previous = (self._pc, self._state)
        self._reset()
        self._state = MissionState.NOT_STARTED
        if not self.set_current(seq):
            self._pc, self._state = previous
            return False
        return True

    def pause(self) -> None:
        if self._state is MissionState.ACTIVE:
            self._state = MissionState.PAUSED

    def update(self, state: VehicleState, now: float | None = None) -> list[ExecutorEvent]:
        """Check the reach box against a new state, run the current item's commands and end
        holds; at most one waypoint per state, as in training (the next goal is only looked
        at on the following control step). ``now``: the vehicle's clock (the state's time by
        default), which hold times and delays count on."""
        if self._state is not MissionState.ACTIVE:
            return []
        now = state.time_s if now is None else now
        self._run_commands(now)
        if self._hold_until_s is not None:
            if now < self._hold_until_s:
                return []
            self._hold_until_s = None
            return self._advance(now)
        goal = self.current
        assert goal is not None
        bx, by = self.settings.reach_box_m
        x, y = state.position_m[0], state.position_m[1]
        if abs(x - goal.x_m) > bx or abs(y - goal.y_m) > by:
            return []
        events: list[ExecutorEvent] = [Reached(goal.seq)]
        if goal.hold_s > 0 and not goal.final:
            self._hold_until_s = now + goal.hold_s
            return events
        return events + self._advance(now)

    # --- internals -------------------------------------------------------------------------

    def _reset(self) -> None:
        self._jumps = {i: s.repeat for i, s in enumerate(self._steps) if isinstance(s, Jump)}
        self._hold_until_s = None
        self._commands = deque()
        self._speed_cap_m_s = None
        self._pc = 0 if not self._waypoints else self._index_of(self._waypoints[0])

    def _index_of(self, step: Step) -> int:
        return self._steps.index(step)

    def _advance(self, now: float) -> list[ExecutorEvent]:
        """The current waypoint is done (reached, held): on to the next, or complete."""
        cur = self.current
        assert cur is not None
        nxt = None if cur.final else self._walk(self._pc, self._jumps)[0]
        if nxt is None:
            self._state = MissionState.COMPLETE
            self._commands.clear()
            return [Completed(cur.seq)]
        self._go_to(nxt, now)
        return []

    def _go_to(self, index: int, now: float | None) -> None:
        """Make step ``index`` current; its commands run from ``now`` (None: the next update)."""
        self._pc, self._hold_until_s = index, None
        self._commands = deque(self._commands_after(index))
        self._commands_ready_s = now
        if self._state is MissionState.ACTIVE and now is not None:
            self._run_commands(now)

    def _walk(self, index: int, jumps: dict[int, int]) -> tuple[int | None, int]:
        """The navigation step after ``index`` (None: the mission ends), following DO_JUMPs
        and spending their counters in ``jumps``; with the number of steps walked."""
        i, walked = index + 1, 0
        while i < len(self._steps) and walked < _MAX_WALK:
            walked += 1
            step = self._steps[i]
            if isinstance(step, Waypoint):
                return i, walked
            if isinstance(step, Jump) and jumps.get(i, 0) > 0:
                jumps[i] -= 1
                i = step.target_seq
                continue
            i += 1
        return None, walked

    def _commands_after(self, index: int) -> list[Step]:
        out: list[Step] = []
        for step in self._steps[index + 1 :]:
            if isinstance(step, Waypoint | Jump):
                break
            out.append(step)
        return out

    def _commands_before(self, index: int) -> list[Step]:
        """The commands ahead of the first navigation item (run when the mission starts)."""
        return [s for s in self._steps[:index] if isinstance(s, SpeedChange | Delay)]

    def _run_commands(self, now: float) -> None:
        if self._commands_ready_s is None:
            self._commands_ready_s = now
        while self._commands and now >= self._commands_ready_s:
            step = self._commands.popleft()
            if isinstance(step, Delay):
                self._commands_ready_s += step.delay_s
            elif isinstance(step, SpeedChange):
                self._speed_cap_m_s = step.speed_m_s
