"""The policy I/O contract: the one place that says what a policy sees and what its outputs mean.

The trainer's env and the onboard runtime both build observations with :func:`observe` and map
actions with :func:`action_to_wheel_speeds`, so a policy is fed the same numbers in training, in
evaluation through ONNX and on the vehicle. Layouts are named and versioned: a model records the
layout it was trained with (:meth:`PolicyContract.to_metadata`) and a consumer that does not know
that exact name and version refuses the model instead of feeding it the wrong vector.

Frames: local ENU (x east, y north, z up), yaw counter-clockwise from +x; the body frame is
x forward, y left, z up (``protocols.state``).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from protocols.recovery import RecoverySettings
from protocols.sensors import GROUND_SCAN_FAN, GROUND_SCAN_POINTS_M
from protocols.state import Vec2, VehicleState, heading_error, wrap_angle

# Every observation value lies strictly inside (-1, 1): scaled values are clipped to this bound.
OBS_BOUND = np.float32(1.0 - 1e-6)

# An exported policy is an ONNX graph from float32 ``obs`` [batch, layout.size] to float32
# ``action`` [batch, 2] already clipped to [-1, 1], with PolicyContract.to_metadata() as metadata.
ONNX_INPUT = "obs"
ONNX_OUTPUT = "action"


@dataclass(frozen=True)
class ObsField:
    """One row of a layout's table: what index i holds and how it is scaled (value / scale)."""

    name: str
    unit: str
    scale: float


Builder = Callable[[VehicleState, Vec2, Vec2, float, float, Sequence[float]], list[float]]
"""(state, goal, next goal, elapsed s, stalled s, ground scan m) -> raw values, in the layout's
order."""


@dataclass(frozen=True)
class ObservationLayout:
    name: str
    version: int
    fields: tuple[ObsField, ...]
    raw: Builder = field(repr=False, compare=False)
    summary: str = ""
    # Whether the layout observes the ground scan (protocols.sensors.GroundScan): its builder
    # then gets one height per point of GROUND_SCAN_POINTS_M.
    ground_scan: bool = False

    @property
    def ground_size(self) -> int:
        """How many ground-scan heights the layout takes: the scan's points, or 0."""
        return len(GROUND_SCAN_POINTS_M) if self.ground_scan else 0

    @property
    def size(self) -> int:
        return len(self.fields)

    @functools.cached_property
    def scales(self) -> npt.NDArray[np.float32]:
        """Built once (every observation divides by it), read-only so no caller changes it."""
        scales = np.array([f.scale for f in self.fields], dtype=np.float32)
        scales.setflags(write=False)
        return scales

    def table(self) -> str:
        """The layout as a Markdown table (index, name, unit, scale) for docs and model cards."""
        rows = ["| index | name | unit | scale |", "|---:|---|---|---:|"]
        rows += [f"| {i} | {f.name} | {f.unit} | {f.scale:g} |" for i, f in enumerate(self.fields)]
        return "\n".join(rows)


def _paper29(
    state: VehicleState,
    goal: Vec2,
    next_goal: Vec2,
    elapsed_s: float,
    stalled_s: float,
    ground_m: Sequence[float],
) -> list[float]:
    return [
        *state.wheel_speeds_rad_s,
        *state.wheel_torques_nm,
        *state.position_m,
        *state.velocity_world_m_s,
        *state.velocity_body_m_s,
        *state.angular_velocity_body_rad_s,
        state.roll_rad,
        state.pitch_rad,
        state.yaw_rad,
        elapsed_s,
        heading_error(state, goal),
        *goal,
        *next_goal,
    ]


PAPER_29 = ObservationLayout(
    name="paper-29",
    version=1,
    fields=(
        ObsField("wheel_speed_fl", "rad/s", 2.0),
        ObsField("wheel_speed_rl", "rad/s", 2.0),
        ObsField("wheel_speed_fr", "rad/s", 2.0),
        ObsField("wheel_speed_rr", "rad/s", 2.0),
        ObsField("wheel_torque_fl", "N m", 20.0),
        ObsField("wheel_torque_rl", "N m", 20.0),
        ObsField("wheel_torque_fr", "N m", 20.0),
        ObsField("wheel_torque_rr", "N m", 20.0),
        ObsField("position_x", "m (ENU)", 20.0),
        ObsField("position_y", "m (ENU)", 20.0),
        ObsField("position_z", "m (ENU)", 2.0),
        ObsField("velocity_world_x", "m/s", 0.5),
        ObsField("velocity_world_y", "m/s", 0.5),
        ObsField("velocity_world_z", "m/s", 0.5),
        ObsField("velocity_body_x", "m/s", 0.5),
        ObsField("velocity_body_y", "m/s", 0.5),
        ObsField("velocity_body_z", "m/s", 0.5),
        ObsField("angular_velocity_body_x", "rad/s", 2.0),
        ObsField("angular_velocity_body_y", "rad/s", 2.0),
        ObsField("angular_velocity_body_z", "rad/s", 2.0),
        ObsField("roll", "rad", math.pi),
        ObsField("pitch", "rad", math.pi),
        ObsField("yaw", "rad", math.pi),
        ObsField("elapsed_time", "s", 600.0),
        ObsField("heading_error_to_goal", "rad", math.pi),
        ObsField("goal_x", "m (ENU)", 20.0),
        ObsField("goal_y", "m (ENU)", 20.0),
        ObsField("next_goal_x", "m (ENU)", 20.0),
        ObsField("next_goal_y", "m (ENU)", 20.0),
    ),
    raw=_paper29,
    summary=(
        "The paper's 29-value state in the paper's order (section IV.B). Absolute positions and "
        "goals: the policy sees the training perimeter in its inputs, which is what makes "
        "waypoints outside the perimeter (test case 1) hard for it."
    ),
)


def _ego20(
    state: VehicleState,
    goal: Vec2,
    next_goal: Vec2,
    elapsed_s: float,
    stalled_s: float,
    ground_m: Sequence[float],
) -> list[float]:
    dx, dy = goal[0] - state.position_m[0], goal[1] - state.position_m[1]
    dist = math.hypot(dx, dy)
    err = heading_error(state, goal)
    ndx, ndy = next_goal[0] - goal[0], next_goal[1] - goal[1]
    next_err = wrap_angle(math.atan2(ndy, ndx) - state.yaw_rad)
    vx, vy = state.velocity_world_m_s[0], state.velocity_world_m_s[1]
    v_goal = (vx * dx + vy * dy) / dist if dist > 1e-9 else 0.0
    return [
        *state.wheel_speeds_rad_s,
        *state.velocity_body_m_s,
        *state.angular_velocity_body_rad_s,
        state.roll_rad,
        state.pitch_rad,
        math.cos(err),
        math.sin(err),
        dist,
        dist,
        math.cos(next_err),
        math.sin(next_err),
        math.hypot(ndx, ndy),
        v_goal,
    ]


EGO_20 = ObservationLayout(
    name="ego-20",
    version=1,
    fields=(
        ObsField("wheel_speed_fl", "rad/s", 2.0),
        ObsField("wheel_speed_rl", "rad/s", 2.0),
        ObsField("wheel_speed_fr", "rad/s", 2.0),
        ObsField("wheel_speed_rr", "rad/s", 2.0),
        ObsField("velocity_body_x", "m/s", 0.5),
        ObsField("velocity_body_y", "m/s", 0.5),
        ObsField("velocity_body_z", "m/s", 0.5),
        ObsField("angular_velocity_body_x", "rad/s", 2.0),
        ObsField("angular_velocity_body_y", "rad/s", 2.0),
        ObsField("angular_velocity_body_z", "rad/s", 2.0),
        ObsField("roll", "rad", math.pi),
        ObsField("pitch", "rad", math.pi),
        ObsField("cos_heading_error_to_goal", "1", 1.0),
        ObsField("sin_heading_error_to_goal", "1", 1.0),
        ObsField("distance_to_goal", "m (saturates at 10 m)", 10.0),
        ObsField("distance_to_goal_near", "m (saturates at 2 m)", 2.0),
        ObsField("cos_heading_error_goal_to_next", "1", 1.0),
        ObsField("sin_heading_error_goal_to_next", "1", 1.0),
        ObsField("distance_goal_to_next", "m (saturates at 10 m)", 10.0),
        ObsField("velocity_toward_goal", "m/s", 0.5),
    ),
    raw=_ego20,
    summary=(
        "Goals relative to the rover: heading errors (sin/cos, no jump at +-pi) and saturating "
        "distances, no absolute position or time. What the policy sees does not depend on where "
        "on the map it is, and a goal 28 m away looks like one 10 m away, so waypoints outside "
        "the training perimeter look like ones inside it."
    ),
)


def _ego21(
    state: VehicleState,
    goal: Vec2,
    next_goal: Vec2,
    elapsed_s: float,
    stalled_s: float,
    ground_m: Sequence[float],
) -> list[float]:
    return [*_ego20(state, goal, next_goal, elapsed_s, stalled_s, ground_m), stalled_s]


EGO_21 = ObservationLayout(
    name="ego-21",
    version=1,
    fields=(*EGO_20.fields, ObsField("stalled_time", "s (StallClock; saturates at 2 s)", 2.0)),
    raw=_ego21,
    summary=(
        "ego-20 plus how long the rover has been driven without moving (StallClock). A "
        "deterministic policy that sees only the present has fixed points: a pivot turn resting "
        "on two wheels gives the same observation every step, so the same action, forever. "
        "The clock changes while stalled, so the policy can act differently the longer it lasts."
    ),
)


def _ego36(
    state: VehicleState,
    goal: Vec2,
    next_goal: Vec2,
    elapsed_s: float,
    stalled_s: float,
    ground_m: Sequence[float],
) -> list[float]:
    return [*_ego20(state, goal, next_goal, elapsed_s, stalled_s, ground_m), *ground_m, stalled_s]


_GROUND_UNIT = "m (relative to the ground under the rover)"

EGO_36 = ObservationLayout(
    name="ego-36",
    version=1,
    fields=(
        *EGO_20.fields,
        *(
            ObsField(f"ground_{r_m:g}m_{a_deg:+d}deg", _GROUND_UNIT, 0.5)
            for r_m, a_deg in GROUND_SCAN_FAN
        ),
        EGO_21.fields[-1],
    ),
    raw=_ego36,
    summary=(
        "ego-20, then the ground ahead, then the stall clock. The ground is 15 heights of a scan "
        "(a rover's hazard cameras or lidar make one), each relative to the ground under the "
        "rover, at points of a fan ahead of it in its heading frame. The stalls left on rough "
        "ground end on slopes near the most the wheels' friction climbs, which the ego-21 "
        "policy cannot see coming."
    ),
    ground_scan=True,
)

LAYOUTS: dict[str, ObservationLayout] = {
    layout.name: layout for layout in (PAPER_29, EGO_20, EGO_21, EGO_36)
}


def get_layout(name: str) -> ObservationLayout:
    try:
        return LAYOUTS[name]
    except KeyError:
        known = ", ".join(sorted(LAYOUTS))
        raise ValueError(f"unknown observation layout {name!r}; known layouts: {known}") from None


def observe(
    layout: ObservationLayout,
    state: VehicleState,
    goal_xy_m: Vec2,
    next_goal_xy_m: Vec2,
    elapsed_s: float,
    stalled_s: float,
    ground_m: Sequence[float] = (),
) -> npt.NDArray[np.float32]:
    """The observation vector for ``layout``: raw values / scales, clipped into (-1, 1).

    ``next_goal_xy_m`` is the waypoint after ``goal_xy_m``; on the last leg pass the final
    waypoint for both. ``stalled_s`` is the caller's :class:`StallClock` (layouts without it
    ignore it). ``ground_m`` is the ground scan (``protocols.sensors.GroundScan``), one height
    per point of ``GROUND_SCAN_POINTS_M`` for a layout that observes it, none otherwise
    (``layout.ground_size``; ValueError for another length). Non-finite inputs give non-finite
    outputs on purpose, so a broken sensor is caught by the caller's check instead of being
    clipped into a plausible number.
    """
    if len(ground_m) != layout.ground_size:
        raise ValueError(
            f"layout {layout.name!r} takes a ground scan of {layout.ground_size} "
            f"heights, got {len(ground_m)}"
        )
    raw = np.asarray(
        layout.raw(state, goal_xy_m, next_goal_xy_m, elapsed_s, stalled_s, ground_m),
        dtype=np.float32,
    )
    scaled: npt.NDArray[np.float32] = np.clip(raw / layout.scales, -OBS_BOUND, OBS_BOUND)
    return scaled


@dataclass(frozen=True)
class ActionMapping:
    """action[0] drives the left wheel pair, action[1] the right; each in [-1, 1] maps linearly
    to [-max, +max] wheel speed. So (-1, 1) turns counter-clockwise (left back, right forward)."""

    max_wheel_speed_rad_s: float = 2.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_wheel_speed_rad_s) and self.max_wheel_speed_rad_s > 0):
            raise ValueError(f"max_wheel_speed_rad_s must be > 0, got {self.max_wheel_speed_rad_s}")

    def to_wheel_speeds(self, action: Sequence[float] | npt.NDArray[np.floating]) -> Vec2:
        """(left, right) wheel speed in rad/s; the action is clipped to [-1, 1] first."""
        left = min(max(float(action[0]), -1.0), 1.0)
        right = min(max(float(action[1]), -1.0), 1.0)
        return (left * self.max_wheel_speed_rad_s, right * self.max_wheel_speed_rad_s)


@dataclass(frozen=True)
class PolicyContract:
    """Everything a consumer of a policy must agree with, as stored in an ONNX model's metadata."""

    layout_name: str = EGO_20.name
    layout_version: int = EGO_20.version
    action: ActionMapping = ActionMapping()
    control_period_s: float = 0.1
    robot: str = "CLOVER"
    # Whoever runs the policy also runs this stall recovery (protocols.recovery); None: none.
    recovery: RecoverySettings | None = None

    def __post_init__(self) -> None:
        layout = get_layout(self.layout_name)
        if layout.version != self.layout_version:
            raise ValueError(
                f"layout {self.layout_name!r} version {self.layout_version} is not supported; "
                f"this build knows version {layout.version}"
            )
        if not (math.isfinite(self.control_period_s) and self.control_period_s > 0):
            raise ValueError(f"control_period_s must be > 0, got {self.control_period_s}")

    @property
    def layout(self) -> ObservationLayout:
        return get_layout(self.layout_name)

    def to_metadata(self) -> dict[str, str]:
        layout = self.layout
        return {
            "ppmc.layout": layout.name,
            "ppmc.layout_version": str(layout.version),
            "ppmc.obs_size": str(layout.size),
            "ppmc.obs_scales": ",".join(f"{s:.9g}" for s in layout.scales),
            "ppmc.action": "left,right wheel speed = clip(action, -1, 1) * max_wheel_speed",
            "ppmc.max_wheel_speed_rad_s": f"{self.action.max_wheel_speed_rad_s:g}",
            "ppmc.control_period_s": f"{self.control_period_s:g}",
            "ppmc.robot": self.robot,
        } | ({"ppmc.recovery": self.recovery.to_json()} if self.recovery else {})

    @classmethod
    def from_metadata(cls, meta: dict[str, str]) -> PolicyContract:
        """Rebuild the contract a model was made for; ValueError saying what does not match."""
        missing = [k for k in ("ppmc.layout", "ppmc.layout_version", "ppmc.robot") if k not in meta]
        if missing:
            raise ValueError(f"model metadata lacks {', '.join(missing)}: not a PPMC policy")
        try:
            version = int(meta["ppmc.layout_version"])
            max_speed = float(meta.get("ppmc.max_wheel_speed_rad_s", "2"))
            period = float(meta.get("ppmc.control_period_s", "0.1"))
        except ValueError as exc:
            raise ValueError(f"model metadata has a malformed number: {exc}") from None
        contract = cls(
            layout_name=meta["ppmc.layout"],
            layout_version=version,
            action=ActionMapping(max_speed),
            control_period_s=period,
            robot=meta["ppmc.robot"],
            recovery=RecoverySettings.from_json(meta["ppmc.recovery"])
            if "ppmc.recovery" in meta
            else None,
        )
        size = meta.get("ppmc.obs_size")
        if size is not None and size != str(contract.layout.size):
            raise ValueError(
                f"model expects {size} observation values but layout {contract.layout_name!r} "
                f"has {contract.layout.size}"
            )
        scales = meta.get("ppmc.obs_scales")
        if scales is not None and scales != contract.to_metadata()["ppmc.obs_scales"]:
            raise ValueError(
                f"model's observation scales differ from layout {contract.layout_name!r}"
            )
        return contract
