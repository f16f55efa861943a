"""Stall recovery: a scripted way out of the stalls the policy drives into and cannot leave.

A deterministic policy can stall until its time runs out: a pivot on two wheels that do not
grip, or an action that chatters from one step to the next so the rover rocks in place at a
few cm/s. :class:`~protocols.state.StallClock` measures instantaneous speed, so it misses the
rocking, and a policy that backs up for one step moves the rover just enough to reset it.

This watches net displacement instead. When the rover is driven but has moved less than
``min_travel_m`` and turned less than ``min_turn_rad`` over the last ``window_s``, for
``trigger_s``, it replaces the policy's action with a fixed maneuver: by default it backs up
for 1 s, then pivots counter-clockwise for 0.5 s, and then the policy drives again. Real rover
stacks do the same (the "recovery behaviours" of a navigation stack). The thresholds are tight
(2 cm and 0.03 rad in 1 s) because looser ones (5 cm, 0.1 rad) also catch slow pivots that the
policy finishes by itself, which the maneuver then undoes over and over.

A second, optional trigger watches progress instead of motion (``progress_window_s`` > 0):
when the distance to the goal has shrunk by less than ``min_progress_m`` over that window, a
heading follower drives the rover toward the goal for ``progress_drive_s``. It catches what the
stall trigger cannot see: a rover that moves but gets nowhere, such as one that rocks 0.4 m back
and forth on a slope while it tries to turn.

Two more options, off by default, close gaps between this trigger and the stuck criterion
(``StallClock``, which fails a trial after 2 s): ``stuck_trigger_s`` starts the maneuver when
``StallClock``'s own stall has lasted that long, so a pivot too slow for StallClock (< 0.08
rad/s) but fast enough to pass as motion here (> 0.03 rad/s) is met before it fails; and
``mirror_stalled_s`` starts the maneuver again mirrored when it stalls itself: a rover stuck
reversing up a slope does not get out by backing up further, but does by driving forward.
``stuck_window_s`` makes that speed trigger also wait for the displacement test over a window
shorter than ``window_s``: the clock alone also starts on a pivot or creep the policy may
finish by itself (slower than StallClock's thresholds, but still moving), while the position
over half a second tells a rover pinned since then nearly as soon.

``pivot_trigger_s`` (off by default) catches a pivot that does not turn. With the two sides
commanded in opposite directions a skid-steer rover's encoders say nothing of its ground speed
(their mean reads a few cm/s while it stands), so on an estimate neither the stall clock nor
the displacement test sees it pinned, and the stuck criterion fails it after 2 s; the gyro's
yaw rate, which is what a pivot is for, reads true. So the maneuver also starts when the sides
have been commanded that way for this long while the rover turned slower than StallClock's
``STALL_YAW_RATE_RAD_S``.

``turn_toward_goal`` (off by default) turns the maneuver's pivots (legs whose sides are commanded
in opposite directions) toward the goal's side, mirroring them where the goal is to the right:
a policy that stalls turning toward its goal with the inner side nearly stopped (a rigid chassis
that cannot skid) backs up and then, with a fixed counter-clockwise pivot, is turned further
from the goal, drives back to the same spot and stalls again.

How each setting was chosen, and on which trials: docs/experiments/shipped-policy.md,
docs/experiments/from-scratch.md and docs/experiments/robust-policy.md.

The recovery is part of the policy's contract (``ppmc.recovery`` in the ONNX metadata), so the
trainer's env, the evaluation and the onboard runtime all run this same code. It is sans-IO:
it takes the vehicle state, whose ``time_s`` is its clock, and the policy's action, and returns
the action to command.
"""

from __future__ import annotations

import json
import math
from collections import deque
from dataclasses import asdict, dataclass
from typing import Any

from protocols.state import STALL_YAW_RATE_RAD_S, StallClock, VehicleState

Step = tuple[float, float, float]
"""One leg of the maneuver: (left action, right action, duration in s)."""

_EPS_S = 1e-6


@dataclass(frozen=True)
class RecoverySettings:
    """When a stall counts as one, and what to do about it. The rover is *still* when over the
    last ``window_s`` it moved less than ``min_travel_m`` and turned less than
    ``min_turn_rad``; a stall is ``trigger_s`` of still while a wheel is commanded at
    ``command_fraction`` of top speed or more. Actions are in the contract's [-1, 1] units
    (``ActionMapping``)."""

    window_s: float = 1.0
    min_travel_m: float = 0.02
    min_turn_rad: float = 0.03
    trigger_s: float = 0.5
    command_fraction: float = 0.2
    # Tried in turn, one per stall, then from the first again: where one maneuver leaves the
    # rover stuck, the next may not.
    maneuvers: tuple[tuple[Step, ...], ...] = (((-1.0, -1.0, 1.0), (-1.0, 1.0, 0.5)),)
    # The progress watch; 0: off (metadata written before it existed means off too).
    progress_window_s: float = 0.0
    min_progress_m: float = 0.3
    progress_drive_s: float = 4.0
    # A second stall trigger: the stuck criterion's own stall (StallClock) this long; 0: off.
    stuck_trigger_s: float = 0.0
    # With it, also less than min_travel_m and min_turn_rad over this window (<= window_s);
    # 0: the stall clock alone.
    stuck_window_s: float = 0.0
    # A maneuver that has itself stalled this long starts again mirrored (every wheel command
    # negated: forward out of a slope it cannot back up); 0: off.
    mirror_stalled_s: float = 0.0
    # A third stall trigger: the sides commanded in opposite directions (a pivot) this long
    # while the yaw rate stays under StallClock's; 0: off.
    pivot_trigger_s: float = 0.0
    # Whether the maneuvers' pivots turn toward the goal's side (as given where it is to the
    # left or unknown) rather than as given.
    turn_toward_goal: bool = False

    def __post_init__(self) -> None:
        for name in (
            "window_s",
            "min_travel_m",
            "min_turn_rad",
            "trigger_s",
            "min_progress_m",
            "progress_drive_s",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"recovery {name} must be > 0, got {value!r}")
        for name in (
            "progress_window_s",
            "stuck_trigger_s",
            "stuck_window_s",
            "mirror_stalled_s",
            "pivot_trigger_s",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"recovery {name} must be >= 0 (0: off), got {value!r}")
        if self.stuck_window_s and not self.stuck_trigger_s:
            raise ValueError("recovery stuck_window_s needs stuck_trigger_s (> 0) to act on")
        if self.stuck_window_s > self.window_s:
            raise ValueError(
                f"recovery stuck_window_s must be <= window_s ({self.window_s!r}), "
                f"got {self.stuck_window_s!r}"
            )
        if not isinstance(self.turn_toward_goal, bool):
            raise ValueError(
                f"recovery turn_toward_goal must be true or false, got {self.turn_toward_goal!r}"
            )
        if not 0 < self.command_fraction <= 1:
            raise ValueError(
                f"recovery command_fraction must be in (0, 1], got {self.command_fraction!r}"
            )
        if not self.maneuvers or not all(self.maneuvers):
            raise ValueError("recovery maneuvers must be at least one, each of at least one step")
        for step in (step for maneuver in self.maneuvers for step in maneuver):
            if not (
                len(step) == 3
                and all(math.isfinite(v) for v in step)
                and all(-1.0 <= v <= 1.0 for v in step[:2])
                and step[2] > 0
            ):
                raise ValueError(
                    "recovery maneuvers' steps must be (left, right, seconds) with left and right "
                    f"in [-1, 1] and seconds > 0, got {step!r}"
                )

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RecoverySettings:
        """From a config mapping or the metadata's JSON; ValueError naming what is wrong."""
        if not isinstance(d, dict):
            raise ValueError(f"recovery must be a mapping, got {d!r}")
        known = set(cls.__dataclass_fields__)
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown recovery setting(s): {', '.join(sorted(unknown))}")
        kwargs = dict(d)
        try:
            if "maneuvers" in kwargs:
                kwargs["maneuvers"] = tuple(
                    tuple(tuple(float(v) for v in step) for step in maneuver)
                    for maneuver in kwargs["maneuvers"]
                )
            for name in known - {"maneuvers", "turn_toward_goal"}:
                if name in kwargs:
                    kwargs[name] = float(kwargs[name])
        except (TypeError, ValueError):
            raise ValueError(f"recovery settings must be numbers, got {d!r}") from None
        return cls(**kwargs)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["maneuvers"] = [[list(step) for step in maneuver] for maneuver in self.maneuvers]
        return d

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> RecoverySettings:
        try:
            d = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"recovery metadata is not JSON: {exc}") from None
        return cls.from_dict(d)


def _heading_error(state: VehicleState, goal: tuple[float, float]) -> float:
    """The goal's bearing off the nose, rad in [-pi, pi]: positive to the left."""
    x, y, _ = state.position_m
    return math.remainder(math.atan2(goal[1] - y, goal[0] - x) - state.yaw_rad, math.tau)


def _is_pivot(left: float, right: float) -> bool:
    """Whether a command drives the two sides in opposite directions: a turn in place."""
    return left * right < 0


def heading_error_action(err_rad: float, turn_in_place_rad: float = 0.6) -> tuple[float, float]:
    """A heading follower's action for a goal ``err_rad`` to the left (negative: right). Far off
    the nose it turns in place with both sides driven in opposite directions: a pivot on one
    locked side tends to stall a rigid four-wheel chassis resting on a diagonal wheel pair.
    Otherwise full speed with proportional steering."""
    if abs(err_rad) > turn_in_place_rad:
        side = math.copysign(1.0, err_rad)
        return (-side, side)
    left, right = 1.0 - err_rad, 1.0 + err_rad
    top = max(left, right)
    return (left / top, right / top)


class StallRecovery:
    """One per vehicle (or env). Call :meth:`act` once per control step with the state the
    policy's observation was made from and the goal it was given; :meth:`reset` when a new
    mission or episode starts. ``started`` counts the stall maneuvers, ``drives`` the progress
    watch's drives toward the goal, ``mirrors`` the maneuvers started again mirrored,
    ``pivots`` those started while the pivot trigger held."""

    def __init__(self, settings: RecoverySettings | None = None) -> None:
        self.settings = settings or RecoverySettings()
        self._poses: deque[tuple[float, float, float, float]] = deque()
        self._progress: deque[tuple[float, float]] = deque()  # (time, distance to the goal)
        self._stall = StallClock()
        self.reset()

    def reset(self) -> None:
        self._poses.clear()
        self._progress.clear()
        self._last_command = (0.0, 0.0)
        self._last_time_s: float | None = None
        self._maneuver_start_s: float | None = None
        self._mirrored = False
        self._goal_right = False
        self._stall.reset()
        self._goal: tuple[float, float] | None = None
        self._drive_until_s: float | None = None
        self.still_s = 0.0
        self.pivot_s = 0.0
        self.started = 0
        self.drives = 0
        self.mirrors = 0
        self.pivots = 0

    @property
    def active(self) -> bool:
        """Whether the last :meth:`act` returned the maneuver rather than the policy's action."""
        return self._maneuver_start_s is not None

    def act(
        self,
        state: VehicleState,
        action: tuple[float, float],
        goal_xy_m: tuple[float, float] | None = None,
    ) -> tuple[float, float]:
        """The action to command now: a stall maneuver's while one runs, else the progress
        watch's drive toward ``goal_xy_m`` while one runs, else the policy's."""
        s, now = self.settings, state.time_s
        drive = self._drive_action(state, goal_xy_m)
        x, y, _ = state.position_m
        self._poses.append((now, x, y, state.yaw_rad))
        while len(self._poses) > 1 and self._poses[1][0] <= now - s.window_s + _EPS_S:
            self._poses.popleft()
        dt_s = 0.0 if self._last_time_s is None else max(0.0, now - self._last_time_s)
        self._last_time_s = now
        fraction = max(abs(min(max(v, -1.0), 1.0)) for v in self._last_command)
        stalled_s = self._stall.update(state, fraction, dt_s)
        if self.active and s.mirror_stalled_s and stalled_s >= s.mirror_stalled_s - _EPS_S:
            self._stall.reset()
            self._mirrored = not self._mirrored
            self._maneuver_start_s = now
            self.mirrors += 1

        out = self._maneuver_action(now)
        if out is None:
            driven = fraction >= s.command_fraction
            still = driven and self._still_over(state, s.window_s)
            self.still_s = self.still_s + dt_s if still else 0.0
            stuck = bool(s.stuck_trigger_s) and stalled_s >= s.stuck_trigger_s - _EPS_S
            if stuck and s.stuck_window_s:
                stuck = self._still_over(state, s.stuck_window_s)
            pinned_pivot = (
                bool(s.pivot_trigger_s)
                and driven
                and _is_pivot(*self._last_command)
                and abs(state.angular_velocity_body_rad_s[2]) < STALL_YAW_RATE_RAD_S
            )
            self.pivot_s = self.pivot_s + dt_s if pinned_pivot else 0.0
            pivot = pinned_pivot and self.pivot_s >= s.pivot_trigger_s - _EPS_S
            if stuck or pivot or self.still_s >= s.trigger_s - _EPS_S:
                self.pivots += pivot
                self.still_s = self.pivot_s = 0.0
                self._stall.reset()
                self.started += 1
                self._maneuver_start_s = now
                self._mirrored = False
                self._goal_right = (
                    s.turn_toward_goal
                    and goal_xy_m is not None
                    and _heading_error(state, goal_xy_m) < 0
                )
                out = self._maneuver_action(now)
        if out is None:
            out = drive
        result = out if out is not None else (float(action[0]), float(action[1]))
        self._last_command = result
        return result

    def _still_over(self, state: VehicleState, window_s: float) -> bool:
        """Whether since ``window_s`` ago (the newest pose at least that old; False before
        there is one) the rover moved less than ``min_travel_m`` and turned less than
        ``min_turn_rad``."""
        s, (x, y, _) = self.settings, state.position_m
        for t0, x0, y0, yaw0 in reversed(self._poses):
            if t0 <= state.time_s - window_s + _EPS_S:
                return (
                    math.hypot(x - x0, y - y0) < s.min_travel_m
                    and abs(math.remainder(state.yaw_rad - yaw0, math.tau)) < s.min_turn_rad
                )
        return False

    def _drive_action(
        self, state: VehicleState, goal: tuple[float, float] | None
    ) -> tuple[float, float] | None:
        """The progress watch: the heading follower's action while a drive runs, else None. The
        window restarts at each drive and each new goal. A drive ends ``progress_drive_s`` after it
        began, whatever ran meanwhile: a stall maneuver during one takes the wheels and its
        time, and the drive goes on after it only if time is left."""
        s, now = self.settings, state.time_s
        if not s.progress_window_s or goal is None:
            return None
        goal = (float(goal[0]), float(goal[1]))
        if goal != self._goal:
            self._goal = goal
            self._progress.clear()
        x, y, _ = state.position_m
        dist = math.hypot(goal[0] - x, goal[1] - y)
        self._progress.append((now, dist))
        horizon_s = now - s.progress_window_s + _EPS_S
        while len(self._progress) > 1 and self._progress[1][0] <= horizon_s:
            self._progress.popleft()
        if self._drive_until_s is not None and now >= self._drive_until_s - _EPS_S:
            self._drive_until_s = None
        if self._drive_until_s is None:
            t0, d0 = self._progress[0]
            if now - t0 < s.progress_window_s - _EPS_S or d0 - dist >= s.min_progress_m:
                return None
            self.drives += 1
            self._drive_until_s = now + s.progress_drive_s
            self._progress.clear()
        return heading_error_action(_heading_error(state, goal))

    def _maneuver_action(self, now: float) -> tuple[float, float] | None:
        if self._maneuver_start_s is None:
            return None
        elapsed = now - self._maneuver_start_s
        maneuvers = self.settings.maneuvers
        for left, right, duration_s in maneuvers[(self.started - 1) % len(maneuvers)]:
            if elapsed < duration_s - _EPS_S:
                if self._goal_right and _is_pivot(left, right):
                    left, right = right, left
                return (-left, -right) if self._mirrored else (left, right)
            elapsed -= duration_s
        self._maneuver_start_s = None
        return None
