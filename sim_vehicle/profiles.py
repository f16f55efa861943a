"""Named simulated worlds (what the rover senses, how its motors answer, its gravity) and the
``--perturb KEY=VALUE`` overrides that move one of them off its nominal figures.

A :class:`Profile` is what a run records about the rover's world beside the map and the seed:

- ``paper``: the exact state, ideal motors, Earth gravity: the simulator as the paper ran it.
- ``field``: a rover on Earth: an RTK-class fix, a MEMS IMU, wheel encoders, no heading sensor
  (the estimator takes the heading from the course over ground), a ground scan (for layouts
  that observe one), a motor lag and one control period of command latency.
- ``lunar``: no GNSS: dead reckoning on the encoders and the IMU, a heading sensor (sun sensor
  or star tracker), a sparse map-matched absolute fix, a ground scan, lunar gravity; the same
  motors as field.

**Perturbations.** Every key sets a value (none scales a previous perturbation), so applying
``a`` then ``b`` is applying ``a`` updated by ``b``, and the record says exactly what was run.
The consumer of each:

- ``wheel_friction``: the world, the wheels' friction coefficient (``CloverWorld``'s
  ``set_wheel_friction``; ``SimSettings.wheel_friction``).
- ``mass_scale``: the world, chassis and wheel masses x this (``SimSettings.total_mass_kg``,
  ``wheel_mass_kg``).
- ``com_offset_m``: the world, the chassis centre of mass moved by (x forward, y left) in the
  body frame (``SimSettings.com_offset_m``).
- ``motor_strength``: the world, the joint motors' torque limit x this
  (``SimSettings.max_wheel_torque_nm``).
- ``gravity_m_s2``: the world (``SimSettings.gravity_m_s2``), hence the specific force the IMU
  reads, and the estimator's ``gravity_m_s2``; held in ``Profile.gravity_m_s2``.
- ``motor_lag_s``: :class:`~sim_vehicle.motors.MotorModel`, ``MotorSettings.time_constant_s``.
- ``latency_s``: :class:`~sim_vehicle.motors.MotorModel`, ``MotorSettings.latency_s`` (the
  command latency).
- ``sensor_noise_scale``: :class:`~sim_vehicle.sensors.SensorSuite`,
  ``SensorSuiteSettings.noise_scale``.
- ``fix_outage_s``: :class:`~sim_vehicle.sensors.SensorSuite`, ``START,END``: the position fix's
  ``outages_s`` (GNSS or map fix), no fix valid in [START, END) s.
- ``ground_outage_s``: :class:`~sim_vehicle.sensors.SensorSuite`, ``START,END``: the terrain
  sensor's ``outages_s``, no ground scan of [START, END) s.

The five world keys are recorded in ``Profile.perturbations`` (and, for gravity, in
``gravity_m_s2``); :meth:`Profile.sim_settings` folds them and the motors into the world's
``SimSettings``. The others change the profile's motor or sensor settings.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field, replace
from types import MappingProxyType
from typing import Any

from protocols.estimator import EstimatorSettings
from sim_vehicle.motors import MotorSettings
from sim_vehicle.sensors import (
    EncoderSettings,
    GnssSettings,
    GroundScanSettings,
    HeadingSettings,
    ImuSettings,
    MapFixSettings,
    SensorSuiteSettings,
)
from sim_vehicle.settings import EARTH_GRAVITY_M_S2, LUNAR_GRAVITY_M_S2, SimSettings

PerturbationValue = float | tuple[float, float]

_NOMINAL = SimSettings()
_COM_LIMIT_M = min(_NOMINAL.chassis_length_m, _NOMINAL.chassis_width_m) / 2


@dataclass(frozen=True)
class _Key:
    kind: str  # "positive", "non_negative", "offset", "window"
    allowed: str  # what the one-line error says is allowed


_WINDOW = _Key("window", "START,END in seconds with 0 <= START < END (e.g. 20,40)")

PERTURBATION_KEYS: Mapping[str, _Key] = MappingProxyType(
    {
        "com_offset_m": _Key(
            "offset", f"X,Y in metres, each within +-{_COM_LIMIT_M} (e.g. 0.02,-0.01)"
        ),
        "fix_outage_s": _WINDOW,
        "gravity_m_s2": _Key("positive", "a number > 0 in m/s^2 (e.g. 1.62)"),
        "ground_outage_s": _WINDOW,
        "latency_s": _Key("non_negative", "a number >= 0 in seconds (e.g. 0.1)"),
        "mass_scale": _Key("positive", "a factor > 0 (e.g. 1.2)"),
        "motor_lag_s": _Key("non_negative", "a time constant >= 0 in seconds (e.g. 0.05)"),
        "motor_strength": _Key("positive", "a torque factor > 0 (e.g. 0.8)"),
        "sensor_noise_scale": _Key("non_negative", "a factor >= 0 (e.g. 2)"),
        "wheel_friction": _Key("positive", "a friction coefficient > 0 (e.g. 0.4)"),
    }
)
"""Every key ``--perturb`` accepts, with what its value may be."""

_KEY_LIST = ", ".join(PERTURBATION_KEYS)


def _unknown(key: str) -> ValueError:
    return ValueError(f"perturbation {key!r} is unknown; allowed keys: {_KEY_LIST}")


def validate_perturbation(key: str, value: object) -> PerturbationValue:
    """``value`` checked for ``key`` (a number, or a pair for the two-number keys; a list is
    taken as a pair, as JSON gives it back); ValueError of one line naming the key otherwise."""
    spec = PERTURBATION_KEYS.get(key)
    if spec is None:
        raise _unknown(key)
    bad = ValueError(f"perturbation {key}={value!r}: must be {spec.allowed}")
    if spec.kind in ("offset", "window"):
        if not isinstance(value, (tuple, list)) or len(value) != 2:
            raise bad
        pair = tuple(_finite(v, bad) for v in value)
        a, b = pair
        if spec.kind == "offset" and not (abs(a) <= _COM_LIMIT_M and abs(b) <= _COM_LIMIT_M):
            raise bad
        if spec.kind == "window" and not 0 <= a < b:
            raise bad
        return (a, b)
    number = _finite(value, bad)
    if number < 0 or (spec.kind == "positive" and number == 0):
        raise bad
    return number


def _finite(value: object, error: ValueError) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise error
    return float(value)


def parse_perturbations(items: Iterable[str]) -> dict[str, PerturbationValue]:
    """``["wheel_friction=0.4", "com_offset_m=0.02,-0.01"]`` -> ``{"wheel_friction": 0.4,
    "com_offset_m": (0.02, -0.01)}``, each value validated; a key given twice, an unknown key
    or a bad value is a ValueError of one line naming the key and what is allowed."""
    out: dict[str, PerturbationValue] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep:
            raise ValueError(f"--perturb {item!r}: expected KEY=VALUE; allowed keys: {_KEY_LIST}")
        spec = PERTURBATION_KEYS.get(key)
        if spec is None:
            raise _unknown(key)
        if key in out:
            raise ValueError(f"perturbation {key} is given twice")
        parts = text.split(",")
        try:
            numbers = [float(p) for p in parts]
        except ValueError:
            raise ValueError(f"perturbation {key}={text!r}: must be {spec.allowed}") from None
        value: object
        if spec.kind in ("offset", "window"):
            value = tuple(numbers)
        elif len(numbers) == 1:
            value = numbers[0]
        else:
            raise ValueError(f"perturbation {key}={text!r}: must be {spec.allowed}")
        try:
            out[key] = validate_perturbation(key, value)
        except ValueError:
            raise ValueError(f"perturbation {key}={text!r}: must be {spec.allowed}") from None
    return out


def _frozen(mapping: Mapping[str, PerturbationValue]) -> Mapping[str, PerturbationValue]:
    return MappingProxyType(dict(sorted(mapping.items())))


def _jsonable(data: object) -> Any:
    return json.loads(json.dumps(data))


SLIP_FIX_RATE_HZ = 1.0
"""The slowest fix stream the estimator learns the wheels' slip from (see
:meth:`Profile.estimator_settings`)."""
PINNED_SLIP_RANDOM_WALK_M_S_SQRT_S = 1e-3
PINNED_SLIP_TIME_CONSTANT_S = 10.0
"""The slip state's random walk and time constant below that rate: a stationary spread of
2 mm/s (7 cm over a 30 s dead-reckoning leg), the encoders' own error class."""


@dataclass(frozen=True)
class Profile:
    """A named world: the sensor suite (``None``: the runtime gets the exact state), the motor
    settings, the gravity, and the perturbations applied to reach them from the named profile.

    Make one with :func:`get_profile` and :meth:`apply`; ``perturbations`` is the record of
    what :meth:`apply` changed, so constructing a Profile with perturbations it does not
    reflect records a world that was not run.
    """

    name: str
    sensors: SensorSuiteSettings | None
    motors: MotorSettings
    gravity_m_s2: float = EARTH_GRAVITY_M_S2
    perturbations: Mapping[str, PerturbationValue] = field(
        default_factory=lambda: MappingProxyType({})
    )

    def __post_init__(self) -> None:
        if not (isinstance(self.name, str) and self.name):
            raise ValueError(f"profile name must be a non-empty string, got {self.name!r}")
        if self.sensors is not None and not isinstance(self.sensors, SensorSuiteSettings):
            raise ValueError(f"profile {self.name} sensors must be SensorSuiteSettings or None")
        if not isinstance(self.motors, MotorSettings):
            raise ValueError(f"profile {self.name} motors must be MotorSettings")
        g = self.gravity_m_s2
        if (
            isinstance(g, bool)
            or not isinstance(g, (int, float))
            or not (math.isfinite(g) and g > 0)
        ):
            raise ValueError(f"profile {self.name} gravity_m_s2 must be > 0, got {g!r}")
        checked = {k: validate_perturbation(k, v) for k, v in self.perturbations.items()}
        object.__setattr__(self, "perturbations", _frozen(checked))

    @property
    def exact_state(self) -> bool:
        """The runtime gets the simulator's exact state (no sensors, no estimator)."""
        return self.sensors is None

    def apply(self, perturbations: Mapping[str, object]) -> Profile:
        """This profile with ``perturbations`` applied (validated; they update the record)."""
        checked = {k: validate_perturbation(k, v) for k, v in perturbations.items()}
        sensors, motors, gravity = self.sensors, self.motors, self.gravity_m_s2
        for key, value in checked.items():
            number = value if isinstance(value, float) else math.nan  # the one-number keys
            if key == "motor_lag_s":
                motors = replace(motors, time_constant_s=number)
            elif key == "latency_s":
                motors = replace(motors, latency_s=number)
            elif key == "gravity_m_s2":
                gravity = number
            elif key == "sensor_noise_scale":
                if sensors is None:
                    raise ValueError(
                        f"perturbation {key}: profile {self.name} has the exact state, no sensors"
                    )
                sensors = replace(sensors, noise_scale=number)
            elif key == "fix_outage_s":
                assert isinstance(value, tuple)
                if sensors is None or sensors.fix is None:
                    raise ValueError(
                        f"perturbation {key}: profile {self.name} has no position fix to lose"
                    )
                if sensors.gnss is not None:
                    sensors = replace(sensors, gnss=replace(sensors.gnss, outages_s=(value,)))
                elif sensors.map_fix is not None:
                    outage = replace(sensors.map_fix, outages_s=(value,))
                    sensors = replace(sensors, map_fix=outage)
            elif key == "ground_outage_s":
                assert isinstance(value, tuple)
                if sensors is None or sensors.ground is None:
                    raise ValueError(
                        f"perturbation {key}: profile {self.name} has no ground sensor to lose"
                    )
                sensors = replace(sensors, ground=replace(sensors.ground, outages_s=(value,)))
            # wheel_friction, mass_scale, com_offset_m, motor_strength: recorded for the world
        merged = {**self.perturbations, **checked}
        return replace(
            self, sensors=sensors, motors=motors, gravity_m_s2=gravity, perturbations=merged
        )

    def sim_settings(self, base: SimSettings | None = None) -> SimSettings:
        """``base`` (default: CLOVER's) with this profile's motors and gravity and the world
        perturbations: wheel_friction, mass_scale, motor_strength, com_offset_m."""
        s = base if base is not None else SimSettings()
        p = self.perturbations
        s = replace(s, gravity_m_s2=self.gravity_m_s2, motors=self.motors)
        friction, mass, strength = (p.get(k) for k in ("wheel_friction", "mass_scale",
                                                        "motor_strength"))  # fmt: skip
        if isinstance(friction, float):
            s = replace(s, wheel_friction=friction)
        if isinstance(mass, float):
            s = replace(
                s, total_mass_kg=s.total_mass_kg * mass, wheel_mass_kg=s.wheel_mass_kg * mass
            )
        if isinstance(strength, float):
            s = replace(s, max_wheel_torque_nm=s.max_wheel_torque_nm * strength)
        offset = p.get("com_offset_m")
        if isinstance(offset, tuple):
            s = replace(s, com_offset_m=offset)
        return s

    def estimator_settings(self) -> EstimatorSettings | None:
        """What the rover's onboard estimator is configured with for this world (``None``: the
        exact state, no estimator): its gravity, whether a fix is expected, how long a gap
        between fixes is normal, and whether the fixes come often enough to learn the wheels'
        slip from (a fix stream of ``SLIP_FIX_RATE_HZ`` or more; with sparser fixes the slip
        is unobservable between them, and a slip state left free would only grow the
        covariance past the failsafe's bound, so it is pinned near zero and dead reckoning
        trusts the encoders). Perturbations of the sensors' noise are not told to it (a rover
        does not know its sensors got worse); a gravity perturbation is (it knows where it
        drives)."""
        if self.sensors is None:
            return None
        fix = self.sensors.fix
        default = EstimatorSettings()
        gap_s = default.max_fix_gap_s
        slip = default.wheel_slip_random_walk_m_s_sqrt_s
        slip_tau = default.wheel_slip_time_constant_s
        outage_tau = default.outage_slip_time_constant_s
        outage_s = default.slip_outage_after_s
        missed_s = 2.5 / fix.rate_hz if fix is not None else 0.0  # two fixes missed in a row
        gap_s = max(gap_s, missed_s)  # ... is a fault
        if fix is None or fix.rate_hz < SLIP_FIX_RATE_HZ:
            slip = PINNED_SLIP_RANDOM_WALK_M_S_SQRT_S
            slip_tau = outage_tau = PINNED_SLIP_TIME_CONSTANT_S
        else:  # a fix stream the slip is learned from: two missed fixes are an outage too
            outage_s = max(outage_s, missed_s)
        return EstimatorSettings(
            gravity_m_s2=self.gravity_m_s2,
            fix_expected=fix is not None,
            max_fix_gap_s=gap_s,
            wheel_slip_random_walk_m_s_sqrt_s=slip,
            wheel_slip_time_constant_s=slip_tau,
            outage_slip_time_constant_s=outage_tau,
            slip_outage_after_s=outage_s,
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready record for results.json: the name, every setting, every perturbation."""
        record: dict[str, Any] = _jsonable(
            {
                "name": self.name,
                "exact_state": self.exact_state,
                "sensors": asdict(self.sensors) if self.sensors is not None else None,
                "motors": asdict(self.motors),
                "gravity_m_s2": self.gravity_m_s2,
                "perturbations": dict(self.perturbations),
            }
        )
        return record

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Profile:
        """The profile a :meth:`to_dict` record describes: its named profile with its
        perturbations applied. ValueError if the record's settings differ from what this build
        makes of them (the named profile changed since the record was written)."""
        try:
            name, perturbations = data["name"], data["perturbations"]
        except (KeyError, TypeError):
            raise ValueError("profile record needs 'name' and 'perturbations'") from None
        profile = get_profile(name).apply(perturbations)
        rebuilt = profile.to_dict()
        differing = sorted(k for k in set(rebuilt) | set(data) if rebuilt.get(k) != data.get(k))
        if differing:
            raise ValueError(
                f"profile record {name!r} differs from this build's {name} with the same "
                f"perturbations in: {', '.join(differing)}"
            )
        return profile


_FIELD_MOTORS = MotorSettings(
    latency_s=_NOMINAL.control_period_s,  # one control period: a command computed from the
    # readings of one period drives the wheels over the next (sense, compute, send, bus)
    time_constant_s=0.05,  # a small geared DC motor under its driver's speed loop: mechanical
    # time constants of tens of ms, with the rover's inertia on the wheels
)

PROFILES: Mapping[str, Profile] = MappingProxyType(
    {
        "paper": Profile("paper", sensors=None, motors=MotorSettings()),
        "field": Profile(
            "field",
            sensors=SensorSuiteSettings(
                imu=ImuSettings(),
                encoders=EncoderSettings(),
                gnss=GnssSettings(),
                ground=GroundScanSettings(),
            ),
            motors=_FIELD_MOTORS,
        ),
        "lunar": Profile(
            "lunar",
            sensors=SensorSuiteSettings(
                imu=ImuSettings(),
                encoders=EncoderSettings(),
                map_fix=MapFixSettings(),
                heading=HeadingSettings(),
                ground=GroundScanSettings(),
            ),
            motors=_FIELD_MOTORS,
            gravity_m_s2=LUNAR_GRAVITY_M_S2,
        ),
    }
)
"""The named profiles, ``paper`` first (the default: today's simulator)."""


def get_profile(name: str) -> Profile:
    """The named profile; ValueError of one line listing the names otherwise."""
    profile = PROFILES.get(name)
    if profile is None:
        raise ValueError(f"profile {name!r} is unknown; allowed: {', '.join(PROFILES)}")
    return profile


DEFAULT_PROFILE = "field"
"""The world ``ppmc-sim``, ``ppmc-sitl``, ``ppmc-eval`` and training run in unless told."""


def add_world_arguments(parser: argparse.ArgumentParser) -> None:
    """``--sim-profile`` and ``--perturb``, as every command that builds a world takes them."""
    parser.add_argument(
        "--sim-profile",
        choices=tuple(PROFILES),
        default=DEFAULT_PROFILE,
        help="the simulated world: paper (the exact state, ideal motors: the paper's "
        "simulation), field (RTK fix, MEMS IMU, encoders, motor lag and one control period "
        "of latency) or lunar (no GNSS: odometry, IMU, a heading sensor, a fix every 30 s, "
        "lunar gravity) (default: %(default)s)",
    )
    parser.add_argument(
        "--perturb",
        nargs="+",
        default=[],
        metavar="KEY=VALUE",
        help=f"single settings on top of the profile; keys: {_KEY_LIST} "
        "(e.g. --perturb wheel_friction=0.4 mass_scale=1.2 com_offset_m=0.05,0 "
        "fix_outage_s=20,40)",
    )


def profile_from_arguments(args: argparse.Namespace) -> Profile:
    """The profile ``add_world_arguments``' options name (ValueError of one line if bad)."""
    return get_profile(args.sim_profile).apply(parse_perturbations(args.perturb))
