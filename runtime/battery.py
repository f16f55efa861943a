"""A simple battery model: the wheels' power and the electronics draw a pack down.

The simulated rover has no battery, yet an operator needs a charge to watch and a low-battery
failsafe to trust, and both must react to how the rover is driven. So the runtime integrates
the power the vehicle state implies: each wheel's mechanical power |torque x speed| over the
drive's efficiency, plus the electronics' constant draw. The pack's voltage falls linearly
from full to empty with the charge used (a LiPo's discharge curve is flat in its middle; a
line is the simplest honest stand-in), and the current is the power over that voltage.
``ArduPilot``'s monitor reads a real sensor instead; a real rover would feed its readings here.

The numbers: a 4S LiPo of 5000 mAh (BATT_CAPACITY, a vehicle parameter) for a 7.5 kg rover,
5 W for the onboard computer and sensors, 70 % from battery to wheel. Driving on the training
map at 0.2 m/s the wheels take a few watts, so the pack lasts hours; the failsafe
(BATT_LOW_MAH, BATT_FS_LOW_ACT in ``runtime.vehicle``) is what the tests exercise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from protocols.state import VehicleState

MAX_STEP_S = 1.0
"""The longest interval one update integrates: after a gap (a silent vehicle link, a
simulator restart) the motors were not driven, and a guess must not empty the pack."""


@dataclass(frozen=True)
class BatterySettings:
    """The pack and the loads on it."""

    cells: int = 4
    cell_full_v: float = 4.2
    cell_empty_v: float = 3.3
    idle_power_w: float = 5.0
    """The onboard computer, sensors and radio, drawn whatever the wheels do."""
    drive_efficiency: float = 0.7
    """Mechanical power at the wheels over electrical power from the pack."""

    def __post_init__(self) -> None:
        if not 1 <= self.cells <= 24:
            raise ValueError(f"cells must be in [1, 24], got {self.cells}")
        if not (math.isfinite(self.cell_empty_v) and 0 < self.cell_empty_v < self.cell_full_v):
            raise ValueError(
                f"cell voltages must satisfy 0 < empty < full, got empty {self.cell_empty_v}, "
                f"full {self.cell_full_v}"
            )
        if not math.isfinite(self.cell_full_v):
            raise ValueError(f"cell_full_v must be finite, got {self.cell_full_v}")
        if not (math.isfinite(self.idle_power_w) and self.idle_power_w >= 0):
            raise ValueError(f"idle_power_w must be >= 0, got {self.idle_power_w}")
        if not (math.isfinite(self.drive_efficiency) and 0 < self.drive_efficiency <= 1):
            raise ValueError(f"drive_efficiency must be in (0, 1], got {self.drive_efficiency}")


def wheel_power_w(state: VehicleState) -> float:
    """The mechanical power the four wheels deliver or brake with: sum |torque x speed|
    (braking costs a skid-steer drive power too; nothing is regenerated). 0 if not finite."""
    total = sum(
        abs(t * w) for t, w in zip(state.wheel_torques_nm, state.wheel_speeds_rad_s, strict=True)
    )
    return total if math.isfinite(total) else 0.0


class Battery:
    """The pack's state, advanced by :meth:`update` on the vehicle's clock."""

    def __init__(self, capacity_mah: float, settings: BatterySettings | None = None) -> None:
        self.settings = settings or BatterySettings()
        self.capacity_mah = capacity_mah
        self.consumed_mah = 0.0
        self.energy_j = 0.0
        self.current_a = 0.0
        self._last_s: float | None = None

    def update(self, state: VehicleState, now: float) -> None:
        """Draw the pack down over the time since the last state, at this state's power."""
        s = self.settings
        dt_s = 0.0 if self._last_s is None else min(MAX_STEP_S, max(0.0, now - self._last_s))
        self._last_s = now
        power_w = s.idle_power_w + wheel_power_w(state) / s.drive_efficiency
        self.current_a = power_w / self.voltage_v
        self.energy_j += power_w * dt_s
        self.consumed_mah += self.current_a * dt_s / 3.6  # A s -> mAh

    @property
    def remaining_mah(self) -> float:
        return max(0.0, self.capacity_mah - self.consumed_mah)

    @property
    def remaining_fraction(self) -> float:
        return self.remaining_mah / self.capacity_mah if self.capacity_mah > 0 else 0.0

    @property
    def voltage_v(self) -> float:
        s = self.settings
        cell = s.cell_empty_v + (s.cell_full_v - s.cell_empty_v) * self.remaining_fraction
        return s.cells * cell

    @property
    def remaining_pct(self) -> int:
        return max(0, min(100, math.floor(self.remaining_fraction * 100)))

    def time_remaining_s(self) -> int:
        """At the present current; 0 when nothing is drawn (MAVLink's "not provided")."""
        if self.current_a <= 0:
            return 0
        return min(2**31 - 1, round(self.remaining_mah * 3.6 / self.current_a))
