"""The simulated CLOVER rover and its physics, as one validated settings record."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

from sim_vehicle.motors import MotorSettings

EARTH_GRAVITY_M_S2 = 9.81
LUNAR_GRAVITY_M_S2 = 1.62


@dataclass(frozen=True)
class SimSettings:
    """CLOVER to the paper's specification (section IV.D) and Bullet as the paper ran it.

    The wheels are modelled as spheres of the wheel radius: on a heightfield they make one clean
    contact point each, where cylinder rims chatter on triangle edges; rolling radius, mass and
    the motor limits are the paper's.
    """

    chassis_length_m: float = 0.3
    chassis_width_m: float = 0.3
    chassis_height_m: float = 0.1
    wheel_radius_m: float = 0.1
    wheel_mass_kg: float = 0.5
    total_mass_kg: float = 7.5
    # Wheel centres: +-wheelbase/2 forward, +-track/2 sideways from the chassis centre.
    wheelbase_m: float = 0.26
    track_m: float = 0.42
    max_wheel_torque_nm: float = 200.0
    max_wheel_speed_rad_s: float = 2.0
    # Coulomb friction of wheel on regolith. 0.5 is what every policy here was trained and
    # evaluated with (it was Bullet's default sitting under a setting of 1.0 that never took
    # effect; see CloverWorld). At 1.0 the shipped policy fails other trials than at 0.5
    # (docs/experiments/shipped-policy.md, "Wheel friction").
    wheel_friction: float = 0.5
    ground_friction: float = 1.0
    # Contact compliance of wheel on regolith (about 6 mm sinkage under a quarter of the rover's
    # weight). A rigid contact leaves a rigid four-wheel chassis on two diagonal wheels on
    # uneven ground, and Bullet's per-axis friction box then pins a pivoting rover in place.
    wheel_contact_stiffness_n_m: float = 3000.0
    wheel_contact_damping_n_s_m: float = 300.0
    physics_dt_s: float = 0.005
    solver_iterations: int = 100
    # Bullet's solver stops iterating once the residual of its least-squares pass is below this
    # (PyBullet's own default is 1e-7; 0 runs every iteration, as Bullet 2.78 of the paper did).
    # The shipped policy's paths move as far from 0 to 1e-7 as from 0 to 1e-4 (6-8 cm median
    # over 24 trials; 0 vs 1e-7 already flips 2 of them), and 1e-4 steps ~1.9x faster than 1e-7
    # (docs/benchmarks.md, "Solver tolerance"). It is a numerical tolerance, not a robot or
    # terrain fact.
    solver_residual_threshold: float = 1e-4
    gravity_m_s2: float = EARTH_GRAVITY_M_S2
    control_period_s: float = 0.1
    # The chassis centre of mass moved by (x forward, y left) in the body frame: a payload off
    # centre. The state keeps reporting the chassis centre (the wheels' reference point).
    com_offset_m: tuple[float, float] = (0.0, 0.0)
    # Command latency and motor lag between a wheel command and the joints (sim_vehicle.motors);
    # the default is the ideal motor of the paper's simulation.
    motors: MotorSettings = field(default_factory=MotorSettings)

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "motors":
                if not isinstance(value, MotorSettings):
                    raise ValueError(f"motors must be MotorSettings, got {value!r}")
            elif f.name == "com_offset_m":
                if not (
                    isinstance(value, tuple)
                    and len(value) == 2
                    and all(isinstance(v, float | int) and math.isfinite(v) for v in value)
                ):
                    raise ValueError(f"com_offset_m must be two finite numbers, got {value!r}")
                limit = min(self.chassis_length_m, self.chassis_width_m) / 2
                if max(abs(v) for v in value) > limit:
                    raise ValueError(f"com_offset_m {value!r} must lie within the chassis")
            elif f.name == "solver_residual_threshold":
                if not (math.isfinite(value) and value >= 0):
                    raise ValueError(f"{f.name} must be finite and >= 0, got {value!r}")
            elif not (math.isfinite(value) and value > 0):
                raise ValueError(f"{f.name} must be a positive finite number, got {value!r}")
        if self.total_mass_kg <= 4 * self.wheel_mass_kg:
            raise ValueError(
                f"total_mass_kg ({self.total_mass_kg}) must exceed the four wheels' "
                f"{4 * self.wheel_mass_kg} kg"
            )
        ratio = self.control_period_s / self.physics_dt_s
        if abs(ratio - round(ratio)) > 1e-6:
            raise ValueError(
                f"control_period_s ({self.control_period_s}) must be a whole number of "
                f"physics steps of {self.physics_dt_s} s"
            )
        if self.track_m < self.chassis_width_m:
            raise ValueError(f"track_m ({self.track_m}) must be at least the chassis width")

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SimSettings:
        """From plain values (a config's ``physics:``): ``motors`` a mapping, pairs lists."""
        kwargs = dict(data)
        unknown = sorted(set(kwargs) - {f.name for f in fields(cls)})
        if unknown:
            raise ValueError(f"unknown physics setting(s): {', '.join(unknown)}")
        if isinstance(kwargs.get("motors"), dict):
            unknown = sorted(set(kwargs["motors"]) - {f.name for f in fields(MotorSettings)})
            if unknown:
                raise ValueError(f"unknown motors setting(s): {', '.join(unknown)}")
            kwargs["motors"] = MotorSettings(**kwargs["motors"])
        if isinstance(kwargs.get("com_offset_m"), list | tuple):
            kwargs["com_offset_m"] = tuple(float(v) for v in kwargs["com_offset_m"])
        return cls(**kwargs)

    @property
    def chassis_mass_kg(self) -> float:
        return self.total_mass_kg - 4 * self.wheel_mass_kg

    @property
    def steps_per_control(self) -> int:
        return round(self.control_period_s / self.physics_dt_s)

    @property
    def top_speed_m_s(self) -> float:
        return self.max_wheel_speed_rad_s * self.wheel_radius_m
