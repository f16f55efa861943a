"""The wheel motors between a wheel command and the wheel joints: latency, then a lag.

A real rover's command takes effect late (the onboard computer's sense-compute-send cycle, the
motor controller's bus and loop) and gradually (a motor and its speed loop have a time constant).
:class:`MotorModel` adds both, per physics step, to the left and right commands before the world
hands them to the joints' velocity motors:

1. each command is clipped to the motor's speed limit (so the lag below never winds up past what
   the joints can be asked for);
2. it enters a FIFO of ``round(latency_s / physics_dt_s)`` physics steps and leaves it that many
   steps later (the FIFO starts full of zeros: the rover starts commanded to rest);
3. a first-order lag moves the output toward it, exactly discretized for a command held over the
   step: ``y += (1 - exp(-dt / time_constant_s)) * (u - y)``, so a step command reaches
   1 - 1/e (63 %) after one time constant.

With ``latency_s = 0`` and ``time_constant_s = 0`` (the defaults) the output is the clipped
command itself, bit for bit, which is what ``CloverWorld.command`` applies today. The torque
limit, and any strength perturbation of it, stays with the world's joint motors.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

_STEP_TOLERANCE = 1e-6
"""How far latency_s / physics_dt_s may be from a whole number of steps (floating point)."""


@dataclass(frozen=True)
class MotorSettings:
    """Command latency and motor lag; 0 and 0 is the ideal motor of the paper's simulation."""

    latency_s: float = 0.0  # from the command to the motor: a whole number of physics steps
    time_constant_s: float = 0.0  # first-order lag of the wheel speed toward the command

    def __post_init__(self) -> None:
        for name in ("latency_s", "time_constant_s"):
            value = getattr(self, name)
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float))
                or not math.isfinite(value)
                or value < 0
            ):
                raise ValueError(f"motors {name} must be a finite number >= 0, got {value!r}")

    @property
    def ideal(self) -> bool:
        """No latency and no lag: the joints get the command as it is."""
        return self.latency_s == 0 and self.time_constant_s == 0


class MotorModel:
    """The left and right motor pairs of one rover. Pure: no clock, no physics; call
    :meth:`step` once per physics step with the current command, in order."""

    def __init__(
        self,
        settings: MotorSettings,
        physics_dt_s: float,
        max_wheel_speed_rad_s: float = math.inf,
    ) -> None:
        if not (math.isfinite(physics_dt_s) and physics_dt_s > 0):
            raise ValueError(f"physics_dt_s must be a positive finite number, got {physics_dt_s!r}")
        if not (max_wheel_speed_rad_s > 0):  # inf allowed: no limit
            raise ValueError(f"max_wheel_speed_rad_s must be > 0, got {max_wheel_speed_rad_s!r}")
        steps = settings.latency_s / physics_dt_s
        if abs(steps - round(steps)) > _STEP_TOLERANCE:
            raise ValueError(
                f"motors latency_s ({settings.latency_s}) must be a whole number of physics "
                f"steps of {physics_dt_s} s"
            )
        self.settings = settings
        self.physics_dt_s = float(physics_dt_s)
        self.max_wheel_speed_rad_s = float(max_wheel_speed_rad_s)
        self.delay_steps = round(steps)
        tau = settings.time_constant_s
        self._alpha = 1.0 if tau == 0 else -math.expm1(-self.physics_dt_s / tau)
        self._fifo: deque[tuple[float, float]] = deque()
        self._left = self._right = 0.0
        self.reset()

    def reset(self) -> None:
        """At rest, commanded to rest: the FIFO full of zeros, the outputs zero."""
        self._fifo = deque([(0.0, 0.0)] * self.delay_steps)
        self._left = self._right = 0.0

    @property
    def output_rad_s(self) -> tuple[float, float]:
        """The speed targets of the latest step (left pair, right pair)."""
        return (self._left, self._right)

    def step(self, command_left_rad_s: float, command_right_rad_s: float) -> tuple[float, float]:
        """One physics step: the command now in, the joints' speed targets for this step out."""
        if not (math.isfinite(command_left_rad_s) and math.isfinite(command_right_rad_s)):
            raise ValueError(
                f"wheel commands must be finite, got ({command_left_rad_s}, {command_right_rad_s})"
            )
        limit = self.max_wheel_speed_rad_s
        left = min(max(float(command_left_rad_s), -limit), limit)
        right = min(max(float(command_right_rad_s), -limit), limit)
        if self.delay_steps:
            self._fifo.append((left, right))
            left, right = self._fifo.popleft()
        if self._alpha == 1.0:
            self._left, self._right = left, right
        else:
            self._left += self._alpha * (left - self._left)
            self._right += self._alpha * (right - self._right)
        return (self._left, self._right)
