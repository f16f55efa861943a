"""``ppmc/Clover-v0``: the PPMC training algorithm (paper, section III) as a Gymnasium env.

Each episode starts at the map origin (or a point drawn in ``start_area_half_m``) with a random
heading and M waypoints drawn uniformly in the training perimeter around it (or fixed ones from
``reset(options={"waypoints": ...})``). The policy sees the current and the next goal through the
observation layout of ``protocols.contract``; reaching a waypoint (|Px-Gx| <= BX and
|Py-Gy| <= BY) advances the goal array and extends the time limit.

Action: ``Box(-1, 1, (2,))``, left and right wheel pair (``protocols.contract.ActionMapping``).

Reward: eq. 2 of the paper, weights configurable, each term in ``info["reward_terms"]``:

| term    | value per control step                                  | default weight |
|---------|---------------------------------------------------------|----------------|
| V_G     | velocity toward the current waypoint (m/s)              | 12.5           |
| A       | alive bonus, 1                                          | 1/40           |
| Rv      | reversing: 1 while driving backwards (body x < -0.01 m/s)| -1/100        |
| T       | torque use: sum of the four |wheel torque| (N m)         | -1/500         |
| Tr      | turning: |yaw rate| (rad/s)                             | -1/18          |
| reach   | 1 on the step a waypoint is reached (not in the paper)  | 0              |
| fail    | -1 on the step a fail criterion ends the episode (not in the paper) | 0  |
| steep   | -(slope under the rover - ``steep_slope``), when positive (not in the paper) | 0 |

What the policy sees. The world is a profile (``sim_profile``, ``perturb``:
``sim_vehicle.profiles``): on ``field`` and ``lunar`` the world runs the motor model and samples
the rover's sensors, and the observation, the stall recovery and the reaching of waypoints use the
onboard estimate made from those readings (``protocols.onboard``, as the runtime makes it); on
``paper`` they use the exact state. Rewards and the fail criteria use the truth. ``info`` carries
both as ``truth`` and ``estimate`` (``VehicleState``), and ``reset`` gives ``sensor_seed`` (from
``options["sensor_seed"]``, else drawn from the episode's seed). Domain randomization
(``randomize``: a ``[low, high]`` range per perturbation key, ``RANDOMIZABLE``) draws the world
anew at each reset from the episode's seed; reset's ``info["randomization"]`` holds the draws.

``terminated`` on success (the final waypoint reached) and on the fail criteria: roll-over (the
chassis tilted beyond ``max_tilt_rad``: ``protocols.state.tilt_rad``, the runtime's roll-over
failsafe), excessive turning (net rotation since the last waypoint beyond
``max_turn_rad``: circling instead of driving), leaving the map, and being stuck (wheels
commanded at >= 20 % but ground speed < 2 cm/s and yaw rate < 0.08 rad/s for ``stuck_time_s``, the
runtime's stuck failsafe; ``protocols.state.StallClock``), and a missed goal (the rover believed
it had reached the final waypoint, and stopped, with the truth more than ``goal_tolerance_m``
outside the box). ``truncated`` when the time
limit runs out. ``info`` carries ``is_success``, ``failure`` (None or the criterion's name),
``goal_index``, ``position_m`` (x, y, z) and ``yaw_rad`` on every step, and after a step
``recovering``: whether the stall recovery (``recovery``, ``protocols.recovery``) drove it
instead of the action given, and ``recoveries``: its maneuvers (and progress
drives) so far this episode.

Time limits: random waypoints get ``time_limit_s`` plus ``time_extension_s`` per reached
intermediate waypoint (the paper's 100 s + 100 s). Fixed waypoints follow the evaluation protocol
(docs/design.md): each leg gets max(time_limit_s, 2 x leg length / top speed), so every test
case is feasible at the rover's 0.2 m/s.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

import gymnasium as gym
import numpy as np
import numpy.typing as npt

from protocols.contract import ActionMapping, ObservationLayout, get_layout, observe
from protocols.onboard import GroundHold, OnboardState
from protocols.recovery import RecoverySettings, StallRecovery
from protocols.state import StallClock, VehicleState, tilt_rad
from sim_vehicle.profiles import DEFAULT_PROFILE, PerturbationValue, Profile, get_profile
from sim_vehicle.sensors import SensorSuiteSettings
from sim_vehicle.settings import SimSettings
from sim_vehicle.terrain import Terrain, load_terrain, map_params
from sim_vehicle.world import CloverWorld

Waypoint = tuple[float, float]

RANDOMIZABLE = (
    "wheel_friction",
    "mass_scale",
    "com_offset_m",
    "motor_strength",
    "motor_lag_s",
    "latency_s",
    "sensor_noise_scale",
    "gravity_m_s2",
    "fix_outage_s",
)
"""The perturbation keys ``PpmcSettings.randomize`` draws from per episode
(``sim_vehicle.profiles``); ``fix_outage_s``'s range is the outage's length."""
FAILURES = ("roll_over", "excessive_turning", "left_map", "stuck", "missed_goal")
"""The fail criteria's names, as ``info["failure"]`` gives them."""


@dataclass(frozen=True)
class RewardWeights:
    """Weights of eq. 2; signs are applied in the env (penalties are subtracted)."""

    velocity: float = 12.5
    alive: float = 1.0 / 40.0
    reverse: float = 1.0 / 100.0
    torque: float = 1.0 / 500.0
    turn: float = 1.0 / 18.0
    reach: float = 0.0
    fail: float = 0.0
    steep: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(
                    f"reward weight {f.name} must be a finite number >= 0, got {value!r}"
                )


# How far from the map origin a random waypoint may lie (x and y): 3 m inside the 21 m maps.
MAX_WAYPOINT_REACH_M = 18.0


@dataclass(frozen=True)
class PpmcSettings:
    """The PPMC training algorithm's knobs (the paper's defaults; docs/design.md)."""

    map: str = "1"
    layout: str = "ego-20"
    num_waypoints: int = 2
    perimeter_half_m: float = 5.0
    reach_box_m: tuple[float, float] = (0.5, 0.5)
    time_limit_s: float = 100.0
    time_extension_s: float = 100.0
    reward: RewardWeights = field(default_factory=RewardWeights)
    physics: SimSettings = field(default_factory=SimSettings)
    max_tilt_rad: float = math.radians(60.0)
    max_turn_rad: float = 4.0 * math.pi
    stuck_time_s: float = 2.0
    map_margin_m: float = 1.0
    start_jitter_m: float = 0.0
    # Each episode starts at a point drawn uniformly in the square of this half-width around
    # the map origin, with its random waypoints in the perimeter around that point: the whole
    # map's ground in training instead of the 10 m square at its centre. 0: the origin.
    start_area_half_m: float = 0.0
    # (low, high): each episode draws the wheels' friction uniformly from it (domain
    # randomization, e.g. 0.5-1.25); empty: always physics.wheel_friction.
    wheel_friction_range: tuple[float, ...] = ()
    # The rover judges arrival on its estimate; the truth may then lie this far outside the
    # reach box (a localization error) before the episode counts as a missed goal.
    goal_tolerance_m: float = 0.25
    # The reward's ``steep`` term counts the ground's slope (``Terrain.slope``, rise per metre)
    # under the rover beyond this: a wheel of friction mu climbs a slope of at most mu.
    steep_slope: float = 0.4
    # The stall recovery (protocols.recovery) between the policy and the wheels; None: none.
    # A policy exported from this run carries it in its contract.
    recovery: RecoverySettings | None = None
    # The simulated world (sim_vehicle.profiles): what the rover senses, how its motors answer,
    # its gravity; "paper" observes the exact state. ``perturb`` moves single settings of it
    # (the keys of ``ppmc-sim --perturb``).
    sim_profile: str = DEFAULT_PROFILE
    perturb: Mapping[str, PerturbationValue] = field(default_factory=dict)
    # Domain randomization: perturbation key -> (low, high), one uniform draw per episode and
    # key, applied over ``perturb`` (``RANDOMIZABLE``; the draws are in reset's info).
    randomize: Mapping[str, tuple[float, float]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        map_params(self.map)  # raises for an unknown map
        get_layout(self.layout)
        object.__setattr__(self, "perturb", dict(self.profile.perturbations))
        self._check_randomize()
        nominal = SimSettings()
        for name in ("gravity_m_s2", "motors", "com_offset_m"):
            if getattr(self.physics, name) != getattr(nominal, name):
                raise ValueError(
                    f"physics.{name} is set by the profile: use sim_profile or perturb instead"
                )
        if self.num_waypoints < 1:
            raise ValueError(f"num_waypoints must be >= 1, got {self.num_waypoints}")
        reach = MAX_WAYPOINT_REACH_M
        if not 0 < self.perimeter_half_m <= reach:
            raise ValueError(
                f"perimeter_half_m must be in (0, {reach:g}], got {self.perimeter_half_m}"
            )
        if not 0 <= self.start_area_half_m <= reach - self.perimeter_half_m:
            raise ValueError(
                f"start_area_half_m + perimeter_half_m must be <= {reach:g} m (the map is 42 m "
                f"wide), got start_area_half_m {self.start_area_half_m}"
            )
        if len(self.reach_box_m) != 2 or min(self.reach_box_m) <= 0:
            raise ValueError(f"reach_box_m must be two positive numbers, got {self.reach_box_m}")
        for name in ("time_limit_s", "max_tilt_rad", "max_turn_rad"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in (
            "time_extension_s",
            "map_margin_m",
            "start_jitter_m",
            "stuck_time_s",
            "goal_tolerance_m",
            "steep_slope",
        ):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        r = self.wheel_friction_range
        if r and not (len(r) == 2 and all(math.isfinite(v) for v in r) and 0 < r[0] <= r[1]):
            raise ValueError(
                f"wheel_friction_range must be empty or (low, high) with 0 < low <= high, got {r}"
            )

    def _check_randomize(self) -> None:
        """Each key one of ``RANDOMIZABLE`` with finite low <= high whose ends the profile
        accepts as perturbations; ValueError naming the first that is not."""
        checked: dict[str, tuple[float, float]] = {}
        for key, bounds in self.randomize.items():
            if key not in RANDOMIZABLE:
                raise ValueError(
                    f"randomize: {key!r} is not randomizable; allowed: {', '.join(RANDOMIZABLE)}"
                )
            try:
                low, high = (float(v) for v in bounds)
            except (TypeError, ValueError):
                raise ValueError(f"randomize.{key} must be [low, high], got {bounds!r}") from None
            if not (math.isfinite(low) and math.isfinite(high) and low <= high):
                raise ValueError(f"randomize.{key} must be finite with low <= high, got {bounds!r}")
            if key == "wheel_friction" and self.wheel_friction_range:
                raise ValueError("randomize.wheel_friction and wheel_friction_range: set one")
            for end in (low, high):
                sample: PerturbationValue = end
                if key == "com_offset_m":
                    sample = (end, end)
                elif key == "fix_outage_s":
                    if end <= 0:
                        raise ValueError(f"randomize.{key}: outage lengths must be > 0, got {end}")
                    sample = (0.0, end)
                try:
                    self.profile.apply({key: sample})
                except ValueError as e:
                    raise ValueError(f"randomize.{key}: {e}") from None
            checked[key] = (low, high)
        object.__setattr__(self, "randomize", dict(sorted(checked.items())))

    @property
    def profile(self) -> Profile:
        """The named profile with the perturbations applied (ValueError naming a bad one)."""
        return get_profile(self.sim_profile).apply(self.perturb)

    def draw_world(self, rng: np.random.Generator, time_limit_s: float) -> dict[str, Any]:
        """One episode's draws of ``randomize``, in key order: ``com_offset_m`` draws x and y
        each from the range; ``fix_outage_s`` draws a length, then a start that ends the
        outage within ``time_limit_s`` (the first leg's budget); ``latency_s`` is rounded to
        whole physics steps (the motor model delays by steps)."""
        draws: dict[str, Any] = {}
        for key, (low, high) in self.randomize.items():
            if key == "com_offset_m":
                draws[key] = (float(rng.uniform(low, high)), float(rng.uniform(low, high)))
            elif key == "fix_outage_s":
                length = float(rng.uniform(low, high))
                start = float(rng.uniform(0.0, max(0.0, time_limit_s - length)))
                draws[key] = (start, start + length)
            elif key == "latency_s":
                dt = self.physics.physics_dt_s
                draws[key] = round(float(rng.uniform(low, high)) / dt) * dt
            else:
                draws[key] = float(rng.uniform(low, high))
        return draws

    @classmethod
    def from_kwargs(cls, **kwargs: Any) -> PpmcSettings:
        """Build from plain values (YAML configs, gym.make kwargs): nested dicts become records."""
        if isinstance(kwargs.get("reward"), dict):
            weights = sorted(set(kwargs["reward"]) - {f.name for f in fields(RewardWeights)})
            if weights:
                raise ValueError(f"unknown reward weight(s): {', '.join(weights)}")
            kwargs["reward"] = RewardWeights(**kwargs["reward"])
        if isinstance(kwargs.get("physics"), dict):
            kwargs["physics"] = SimSettings.from_dict(kwargs["physics"])
        if isinstance(kwargs.get("recovery"), dict):
            kwargs["recovery"] = RecoverySettings.from_dict(kwargs["recovery"])
        if "map" in kwargs:
            kwargs["map"] = str(kwargs["map"])
        for key in ("reach_box_m", "wheel_friction_range"):
            if key in kwargs:
                kwargs[key] = tuple(float(v) for v in kwargs[key])
        if isinstance(kwargs.get("randomize"), Mapping):
            kwargs["randomize"] = {k: tuple(v) for k, v in kwargs["randomize"].items()}
        unknown = set(kwargs) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"unknown PPMC setting(s): {', '.join(sorted(unknown))}")
        return cls(**kwargs)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["reach_box_m"] = list(self.reach_box_m)
        d["wheel_friction_range"] = list(self.wheel_friction_range)
        d["recovery"] = self.recovery.to_dict() if self.recovery else None
        d["perturb"] = {k: list(v) if isinstance(v, tuple) else v for k, v in self.perturb.items()}
        d["randomize"] = {k: list(v) for k, v in self.randomize.items()}
        return d


def leg_budgets_s(
    waypoints: Sequence[Waypoint], start: Waypoint, time_limit_s: float, top_speed_m_s: float
) -> list[float]:
    """The evaluation protocol's time per leg: max(limit, 2 x straight length / top speed)."""
    budgets, prev = [], start
    for wp in waypoints:
        length = math.dist(prev, wp)
        budgets.append(max(time_limit_s, 2.0 * length / top_speed_m_s))
        prev = wp
    return budgets


class CloverPpmcEnv(gym.Env[npt.NDArray[np.float32], npt.NDArray[np.float32]]):
    """See the module docstring. Keyword arguments are the fields of :class:`PpmcSettings`."""

    metadata = {"render_modes": []}  # noqa: RUF012 (Gymnasium declares it as an attribute)

    def __init__(self, settings: PpmcSettings | None = None, **kwargs: Any) -> None:
        if settings is not None and kwargs:
            raise TypeError("pass either settings or keyword arguments, not both")
        self.settings = settings or PpmcSettings.from_kwargs(**kwargs)
        s = self.settings
        self.layout: ObservationLayout = get_layout(s.layout)
        self.action_mapping = ActionMapping(s.physics.max_wheel_speed_rad_s)
        self.terrain: Terrain = load_terrain(s.map)
        self.profile = s.profile
        self.world = CloverWorld(self.terrain, self.profile.sim_settings(s.physics),
                                 self._sensors(self.profile))  # fmt: skip
        self._onboard: OnboardState | None = None
        self._ground: GroundHold | None = None
        self._set_onboard(self.profile)
        self.dt_s = s.physics.control_period_s
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (self.layout.size,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.waypoints: list[Waypoint] = []
        self._state: VehicleState | None = None  # the truth
        self._seen: VehicleState | None = None  # what the rover knows: the estimate, or truth
        self._stall = StallClock()
        self._missed: str | None = None
        self._seen_stall = StallClock() if self._onboard is not None else self._stall
        self._recovery = StallRecovery(s.recovery) if s.recovery else None
        self.randomization: dict[str, Any] = {}  # this episode's draws of ``randomize``

    # -- episode bookkeeping -------------------------------------------------------------------

    def _goals(self) -> tuple[Waypoint, Waypoint]:
        # After the last waypoint the final one stays the goal (it is reached; the episode ends).
        i = min(self.goal_index, len(self.waypoints) - 1)
        return self.waypoints[i], self.waypoints[min(i + 1, len(self.waypoints) - 1)]

    def _obs(self) -> npt.NDArray[np.float32]:
        assert self._seen is not None and self._state is not None
        goal, next_goal = self._goals()
        ground: Sequence[float] = ()
        if self._ground is not None:
            ground = self._ground.heights(self.world.time_s)
        elif self.layout.ground_scan:  # no ground sensor: the exact scan, as the truth
            ground = self.world.exact_ground_scan(self._state)
        return observe(
            self.layout, self._seen, goal, next_goal, self.elapsed_s,
            self._seen_stall.stalled_s, ground,
        )  # fmt: skip

    def _sense(self) -> VehicleState:
        """What the rover knows after the world moved: its estimate from the readings that
        arrived (``protocols.onboard``), or the exact state on a profile without sensors."""
        assert self._state is not None
        if self._onboard is None:
            return self._state
        readings = self.world.readings()
        if self._ground is not None:
            self._ground.update(readings)
        return self._onboard.update(readings, self.world.time_s)

    def _info(self) -> dict[str, Any]:
        assert self._state is not None and self._seen is not None
        return {
            "is_success": self.goal_index >= len(self.waypoints) and not self._missed,
            "goal_index": self.goal_index,
            "position_m": self._state.position_m,
            "yaw_rad": self._state.yaw_rad,
            "time_limit_s": self.time_limit_s,
            "truth": self._state,
            "estimate": self._seen,
            "stalled_s": self._stall.stalled_s,  # the fail criterion's clock, on the truth
            "seen_stalled_s": self._seen_stall.stalled_s,  # the observation's, on the estimate
        }

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[npt.NDArray[np.float32], dict[str, Any]]:
        """Options: ``waypoints`` (fixed list of (x, y) m), ``yaw_rad`` (start heading),
        ``start_xy_m`` (start position, default the origin, or a point drawn in
        ``start_area_half_m`` for random waypoints, plus ``start_jitter_m`` jitter; random
        waypoints lie around that default even when ``start_xy_m`` is given)."""
        super().reset(seed=seed)
        s, rng = self.settings, self.np_random
        options = options or {}
        if "waypoints" in options:
            wps = [(float(x), float(y)) for x, y in options["waypoints"]]
            if not wps:
                raise ValueError("waypoints must not be empty")
            for wp in wps:
                if not (
                    all(math.isfinite(v) for v in wp)
                    and self.terrain.contains(*wp, margin_m=s.map_margin_m)
                ):
                    raise ValueError(f"waypoint {wp} is not on map {self.terrain.name!r}")
            fixed = True
        else:
            h = s.perimeter_half_m
            wps = [(float(x), float(y)) for x, y in rng.uniform(-h, h, (s.num_waypoints, 2))]
            fixed = False
        yaw = float(options.get("yaw_rad", rng.uniform(-math.pi, math.pi)))
        jitter = rng.uniform(-s.start_jitter_m, s.start_jitter_m, 2) if s.start_jitter_m else (0, 0)
        cx = cy = 0.0
        if s.start_area_half_m and not fixed:  # drawn last: the same episodes when it is 0
            cx, cy = (float(v) for v in rng.uniform(-s.start_area_half_m, s.start_area_half_m, 2))
            wps = [(x + cx, y + cy) for x, y in wps]
        start = options.get("start_xy_m", (cx + float(jitter[0]), cy + float(jitter[1])))
        self.waypoints = wps
        if fixed:
            self._extensions = leg_budgets_s(wps, start, s.time_limit_s, s.physics.top_speed_m_s)
        else:
            self._extensions = [s.time_limit_s] + [s.time_extension_s] * (len(wps) - 1)
        self.time_limit_s = self._extensions[0]
        self.goal_index = 0
        self._missed = None
        self.elapsed_s = 0.0
        self._net_turn_rad = 0.0
        self._stall.reset()
        self._seen_stall.reset()
        if self._recovery:
            self._recovery.reset()
        self.randomization = {}
        if s.randomize:
            self.randomization = s.draw_world(rng, self.time_limit_s)
            self._configure(self.profile.apply(self.randomization))
        if s.wheel_friction_range:
            low, high = s.wheel_friction_range
            self.world.set_wheel_friction(float(rng.uniform(low, high)))
        sensor_seed = 0
        if self._onboard is not None:
            sensor_seed = int(options.get("sensor_seed", rng.integers(2**31)))
            self._onboard.reset(yaw)
        if self._ground is not None:
            self._ground.reset()
        self._state = self.world.reset(float(start[0]), float(start[1]), yaw, sensor_seed)
        self._seen = self._sense()
        info = self._info()
        info["sensor_seed"] = sensor_seed
        info["randomization"] = dict(self.randomization)
        return self._obs(), info

    def _configure(self, profile: Profile) -> None:
        """This episode's world: ``profile``'s physics, motors and sensors, and an onboard
        estimator configured for it (its gravity: a rover knows where it drives)."""
        self.world.configure(profile.sim_settings(self.settings.physics), self._sensors(profile))
        self._set_onboard(profile)

    def _sensors(self, profile: Profile) -> SensorSuiteSettings | None:
        """``profile``'s sensors, less the ground scan when the layout observes none (the
        other sensors' noise does not depend on it; the scan would only cost time)."""
        sensors = profile.sensors
        if sensors is not None and sensors.ground is not None and not self.layout.ground_scan:
            return replace(sensors, ground=None)
        return sensors

    def _set_onboard(self, profile: Profile) -> None:
        """The onboard estimator for ``profile`` (none without sensors) and, for a layout with a
        ground scan, where it comes from: the profile's ground sensor, or (without one) the
        exact scan."""
        estimator = profile.estimator_settings()
        self._onboard = OnboardState(estimator) if estimator is not None else None
        sensors = self._sensors(profile)  # a ground sensor only for a layout that observes it
        self._ground = None
        if sensors is not None and sensors.ground is not None:
            self._ground = GroundHold(self.layout.ground_size)

    def step(
        self, action: npt.NDArray[np.float32]
    ) -> tuple[npt.NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        s, w = self.settings, self.settings.reward
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        assert self._seen is not None
        if self._recovery:
            goal = self._goals()[0]
            action = np.asarray(self._recovery.act(self._seen, (action[0], action[1]), goal))
        left, right = self.action_mapping.to_wheel_speeds(action)
        self.world.command(left, right)
        self.world.step()
        prev, state = self._state, self.world.state()
        self._state = state
        self._seen = self._sense()
        self.elapsed_s += self.dt_s

        goal, _ = self._goals()
        x, y, _ = state.position_m
        to_goal = np.array([goal[0] - x, goal[1] - y])
        dist = float(np.hypot(*to_goal))
        v_goal = float(np.dot(state.velocity_world_m_s[:2], to_goal) / dist) if dist > 1e-9 else 0.0
        reversing = 1.0 if state.velocity_body_m_s[0] < -0.01 else 0.0
        torque = float(sum(abs(t) for t in state.wheel_torques_nm))
        turn = abs(state.angular_velocity_body_rad_s[2])
        terms = {
            "velocity": w.velocity * v_goal,
            "alive": w.alive,
            "reverse": -w.reverse * reversing,
            "torque": -w.torque * torque,
            "turn": -w.turn * turn,
            "reach": 0.0,
            "fail": 0.0,
            "steep": 0.0,
        }
        if w.steep and self.terrain.contains(x, y):
            terms["steep"] = -w.steep * max(0.0, self.terrain.slope(x, y) - s.steep_slope)
        self._net_turn_rad += (state.yaw_rad - prev.yaw_rad + math.pi) % (2 * math.pi) - math.pi

        # Reaching is the rover's own judgement, on what it knows (the runtime's executor);
        # arriving at the last waypoint succeeds only with the truth within goal_tolerance_m
        # of its box (below).
        bx, by = s.reach_box_m
        seen_x, seen_y = self._seen.position_m[0], self._seen.position_m[1]
        if abs(seen_x - goal[0]) <= bx and abs(seen_y - goal[1]) <= by:
            terms["reach"] = w.reach
            self.goal_index += 1
            self._net_turn_rad = 0.0
            if self.goal_index < len(self.waypoints):
                self.time_limit_s += self._extensions[self.goal_index]

        fraction = max(abs(left), abs(right)) / self.action_mapping.max_wheel_speed_rad_s
        stalled_s = self._stall.update(state, fraction, self.dt_s)
        if self._seen_stall is not self._stall:
            self._seen_stall.update(self._seen, fraction, self.dt_s)
        failure = None
        if tilt_rad(state) > s.max_tilt_rad:
            failure = "roll_over"
        elif abs(self._net_turn_rad) > s.max_turn_rad:
            failure = "excessive_turning"
        elif not self.terrain.contains(x, y, margin_m=s.map_margin_m) or not state.is_finite():
            failure = "left_map"
        elif s.stuck_time_s and stalled_s >= s.stuck_time_s - 1e-9:
            failure = "stuck"
        elif self.goal_index >= len(self.waypoints) and not (
            abs(x - goal[0]) <= bx + s.goal_tolerance_m
            and abs(y - goal[1]) <= by + s.goal_tolerance_m
        ):
            failure = self._missed = "missed_goal"
        if failure is not None:
            terms["fail"] = -w.fail
        info = self._info()
        success = info["is_success"]
        terminated = success or failure is not None
        truncated = not terminated and self.elapsed_s >= self.time_limit_s - 1e-9
        info["failure"] = failure
        info["reward_terms"] = terms
        info["recovering"] = bool(self._recovery and self._recovery.active)
        info["recoveries"] = self._recovery.started + self._recovery.drives if self._recovery else 0
        return self._obs(), float(sum(terms.values())), terminated, truncated, info

    def close(self) -> None:
        self.world.close()
