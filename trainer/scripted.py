"""A hand-written waypoint follower: the baseline the demo drives and the tests' known outcome.

Far off the nose (|heading error| > ``turn_in_place_rad``) it turns in place with both sides
driven in opposite directions; a pivot on one locked side tends to stall a rigid four-wheel
chassis that rests on a diagonal wheel pair. Otherwise it drives at full speed with proportional
steering. It reads what an evaluation records (position and yaw), not the env's internals.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from protocols.contract import wrap_angle
from protocols.recovery import heading_error_action as _follow


def waypoint_action(
    position_m: tuple[float, ...],
    yaw_rad: float,
    goal_xy_m: tuple[float, float],
    turn_in_place_rad: float = 0.6,
) -> npt.NDArray[np.float32]:
    """Action (left, right) in [-1, 1] that drives toward ``goal_xy_m``."""
    dx, dy = goal_xy_m[0] - position_m[0], goal_xy_m[1] - position_m[1]
    err = wrap_angle(math.atan2(dy, dx) - yaw_rad)
    return np.array(_follow(err, turn_in_place_rad), dtype=np.float32)


def ego20_policy(obs: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    """The same follower as a policy of ``ego-20`` observations (heading error at 12, 13)."""
    return np.array(_follow(math.atan2(float(obs[13]), float(obs[12]))), dtype=np.float32)
