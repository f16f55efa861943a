"""A hand-written waypoint follower: the baseline the demo drives and the tests' known outcome.

It is the heading follower the stall recovery's progress watch drives with
(:func:`protocols.recovery.heading_error_action`): far off the nose it turns in place, otherwise
it drives at full speed with proportional steering. As a policy it reads only the heading error
of an ``ego-20`` observation, not the env's internals.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from protocols.recovery import heading_error_action


def ego20_policy(obs: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    """The follower as a policy of ``ego-20`` observations (heading error at 12, 13)."""
    return np.array(heading_error_action(math.atan2(float(obs[13]), float(obs[12]))), np.float32)
