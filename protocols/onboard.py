"""The rover's view of itself, as the runtime and the trainer's env both build it.

Once per control period the onboard computer has the sensor readings that arrived since the
last one (:mod:`protocols.sensors`) and the period's end time. :class:`OnboardState` feeds each
reading to the estimator at its arrival time, then asks for the estimate at the period's end:
that estimate is what the policy observes and what the failsafes judge. The runtime does this
with the readings ``ppmc-sim`` sends over JSON-SITL, the env with the ones its world sampled;
same readings, same numbers (the wire carries floats exactly). :class:`GroundHold` keeps the
readings' newest ground scan for a policy that observes one.

The start. A rover set down at a surveyed heading knows its heading but not, to the centimetre,
where it is: the estimator starts from the given yaw (``reset_yaw_std_rad``) with the position
unknown (``initial_position_std_m``) until the first fix; with no start heading it starts unknown
and takes it from the course over ground or a heading sensor (the estimate is then unusable until
it has one, which the runtime's estimator failsafe reads).
"""

from __future__ import annotations

import math
from collections.abc import Iterable

from protocols.estimator import Estimator, EstimatorHealth, EstimatorSettings, Pose
from protocols.sensors import GroundScan, PositionFix, SensorReading
from protocols.state import VehicleState


class OnboardState:
    """An :class:`~protocols.estimator.Estimator` fed one control period at a time."""

    def __init__(self, settings: EstimatorSettings | None = None) -> None:
        self.estimator = Estimator(settings)
        self.settings = self.estimator.settings
        self.last_fix: PositionFix | None = None
        """The newest position fix that arrived (raw, before the estimator's gate), for the
        ground station's GNSS telemetry."""

    def reset(self, start_yaw_rad: float | None, time_s: float = 0.0) -> None:
        """Start over at ``time_s``: heading known to be ``start_yaw_rad`` (None: unknown),
        position unknown until the first fix."""
        s = self.settings
        self.last_fix = None
        if start_yaw_rad is None:
            self.estimator.reset(None)
            return
        self.estimator.reset(
            Pose(
                time_s=time_s,
                position_m=(0.0, 0.0, 0.0),
                yaw_rad=start_yaw_rad,
                position_std_m=s.initial_position_std_m,
                yaw_std_rad=s.reset_yaw_std_rad,
            )
        )

    def update(self, readings: Iterable[SensorReading], now: float) -> VehicleState:
        """Every reading at its own arrival time, oldest first, then the estimate at ``now``."""
        estimator = self.estimator
        for reading in readings:
            estimator.update(reading, reading.time_s)
            if reading.fix is not None:
                self.last_fix = reading.fix
        return estimator.estimate(now)

    @property
    def health(self) -> EstimatorHealth:
        return self.estimator.health


class GroundHold:
    """The newest ground scan of the readings (``SensorReading.ground``), for a policy that
    observes one (``ObservationLayout.ground_scan``).

    :meth:`heights` gives the held scan while it is at most ``max_age_s`` old at ``now``, and
    NaN heights otherwise (none yet, or the sensor stopped), so the observation is not finite
    and the caller's check holds the rover rather than feeding the policy old ground. A scan of
    the wrong length, with a non-finite time or height, or older than the one held is refused
    and counted (``refused``)."""

    def __init__(self, num_points: int, max_age_s: float = 0.5) -> None:
        if num_points < 0 or not max_age_s > 0:
            raise ValueError(f"GroundHold needs num_points >= 0 and max_age_s > 0, got "
                             f"{num_points}, {max_age_s}")  # fmt: skip
        self.num_points = num_points
        self.max_age_s = max_age_s
        self.refused = 0
        self._held: GroundScan | None = None

    def reset(self) -> None:
        self._held = None

    def update(self, readings: Iterable[SensorReading]) -> None:
        for reading in readings:
            scan = reading.ground
            if scan is None:
                continue
            heights = scan.heights_m
            if (
                len(heights) != self.num_points
                or not math.isfinite(scan.time_s)
                or not all(math.isfinite(h) for h in heights)
                or (self._held is not None and scan.time_s <= self._held.time_s)
            ):
                self.refused += 1
                continue
            self._held = scan

    def heights(self, now: float) -> tuple[float, ...]:
        held = self._held
        if held is None or not now - held.time_s <= self.max_age_s:
            return (math.nan,) * self.num_points
        return held.heights_m
