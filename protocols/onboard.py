"""The rover's view of itself, as the runtime and the trainer's env both build it.

Once per control period the onboard computer has the sensor readings that arrived since the
last one (:mod:`protocols.sensors`) and the period's end time. :class:`OnboardState` feeds each
reading to the estimator at its arrival time, then asks for the estimate at the period's end:
that estimate is what the policy observes and what the failsafes judge. The runtime does this
with the readings ``ppmc-sim`` sends over JSON-SITL, the env with the ones its world sampled;
same readings, same numbers (the wire carries floats exactly).

The start. A rover set down at a surveyed heading knows its heading but not, to the centimetre,
where it is: the estimator starts from the given yaw (``reset_yaw_std_rad``) with the position
unknown (``initial_position_std_m``) until the first fix; with no start heading it starts unknown
and takes it from the course over ground or a heading sensor (the estimate is then unusable until
it has one, which the runtime's estimator failsafe reads).
"""

from __future__ import annotations

from collections.abc import Iterable

from protocols.estimator import Estimator, EstimatorHealth, EstimatorSettings, Pose
from protocols.sensors import PositionFix, SensorReading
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
