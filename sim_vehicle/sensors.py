"""Simulated sensors: the simulator's exact state in, what a rover's drivers deliver out.

The world knows the truth (:class:`~protocols.state.VehicleState`); a real rover knows only its
drivers' readings (:mod:`protocols.sensors`). A :class:`SensorSuite` turns the one into the
other with the error models below, so the onboard estimator (:mod:`protocols.estimator`) can be
fed in simulation what it would be fed on hardware.

**Calling it.** ``SensorSuite(settings, seed)``; ``reset(seed)`` at every episode start; then
``sample(truth, specific_force_body_m_s2)`` from the world's loop with the state after each
physics step (or at least every :attr:`SensorSuite.sample_period_s`, the fastest sensor's
period). Each sensor keeps its own schedule, ``t0 + k / rate_hz`` from the first call's time, and
samples at the first call at or after each of its instants, so the call rate only has to be at
least the fastest rate (slower calls skip samples, counted as ``<sensor>_skipped``). A call
returns one :class:`~protocols.sensors.SensorReading` stamped with ``truth.time_s`` (the arrival
time) holding what was sampled or arrived then, or ``None`` when nothing was: pass each reading to
:meth:`protocols.estimator.Estimator.update`. The clock is ``truth.time_s`` and must increase.

**The truth it needs.** ``truth`` gives the gyro (body angular velocity), the encoders (wheel
speeds; or the joints' angles, ``wheel_angles_rad``, when the world has them), the position and
heading fixes and the torques. An accelerometer measures specific force, acceleration minus
gravity in the body frame, which a state does not hold; :func:`specific_force_body_m_s2` computes
it from two successive states, as ``ppmc-sim``'s JSON reply does.

**Error models.**

- *IMU* (gyro and accelerometer, per axis): truth + turn-on bias (drawn at reset) + a bias random
  walk (the bias instability: its spread grows as sqrt(t)) + white noise of the datasheet's noise
  density (per-sample std = density x sqrt(rate)); then quantized to the output's resolution and
  clipped to its range.
- *Encoders* (per wheel): the wheel angle, offset by a random index phase, counted in whole
  counts; the speed is the count difference x (2 pi / counts per rev) over the time since the
  previous sample, plus white noise (sample-time jitter). The first sample after reset is the
  count baseline and reports nothing.
- *Position fix* (RTK GNSS, or a sparse map-matched fix where there is no GNSS): at its rate, the
  true position at the sample instant + white noise (horizontal std on x and y, vertical on z),
  stamped with that instant and delivered ``latency_s`` later; none for instants inside an
  outage window, and each lost with ``dropout_probability``. The fix reports its horizontal std.
- *Heading*: the true yaw + white noise, wrapped, at its rate and latency.
- Torques pass through exact with each encoder sample (the motor driver reports both).
- *Ground scan*: the terrain's exact heights at the scan's points around the true pose
  (``SensorSuite(ground=...)``), each + white noise, at its rate and latency, none for
  instants inside an outage window; the first one, of the rover at rest at the start, arrives
  at once (it has been scanning before).

The reading has one fix slot and one heading slot; when calls are slower than a sensor, several
of its measurements can arrive at once, and the newest is delivered (the others are counted as
``<sensor>_superseded``: the estimator refuses a sensor time that goes backwards anyway).

**Determinism.** Every sensor draws from its own :class:`numpy.random.Generator`, spawned from
the seed by :class:`numpy.random.SeedSequence` in a fixed order of sensor slots whether or not
the slot is filled, and draws the same numbers per sample whatever the truth (a fix lost to an
outage or a dropout still draws). So a seed gives the same noise bit for bit whatever the physics
does, and removing one sensor leaves the others' noise unchanged.

Not modelled: scale-factor and misalignment errors, vibration, the GNSS antenna's lever arm,
multipath, wheel slip (the physics produces that one), a sun sensor's shadowing.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, fields
from types import MappingProxyType

import numpy as np

from protocols.geo import zyx_rotation
from protocols.sensors import (
    GROUND_SCAN_POINTS_M,
    EncoderReading,
    GroundScan,
    HeadingFix,
    ImuReading,
    PositionFix,
    SensorReading,
)
from protocols.state import Vec3, Vec4, VehicleState, wrap_angle

_TIME_EPS_S = 1e-6
"""Two times this close are the same instant: the world's clock accumulates physics steps in
floating point, so a schedule instant and the call meant for it can differ in the last bits."""

_G0_M_S2 = 9.80665  # standard gravity: datasheets' "g" in ranges and resolutions
_SLOTS = ("imu", "encoders", "gnss", "map_fix", "heading", "ground")
"""The order the seed's child sequences are handed out in; fixed, so each sensor's noise does
not depend on which others a suite has."""


# -- validation -------------------------------------------------------------------------------


def _number(owner: str, name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{owner} {name} must be a finite number, got {value!r}")
    return float(value)


def _positive(owner: str, name: str, value: object) -> None:
    if _number(owner, name, value) <= 0:
        raise ValueError(f"{owner} {name} must be > 0, got {value!r}")


def _non_negative(owner: str, name: str, value: object) -> None:
    if _number(owner, name, value) < 0:
        raise ValueError(f"{owner} {name} must be >= 0, got {value!r}")


def _check_outages(owner: str, outages: object) -> None:
    if not isinstance(outages, tuple):
        raise ValueError(f"{owner} outages_s must be a tuple of (start_s, end_s), got {outages!r}")
    for window in outages:
        if not (isinstance(window, tuple) and len(window) == 2):
            raise ValueError(f"{owner} outages_s entries must be (start_s, end_s), got {window!r}")
        start, end = (_number(owner, "outages_s", v) for v in window)
        if not 0 <= start < end:
            raise ValueError(f"{owner} outages_s window {window!r} must have 0 <= start < end")


def _check_all(owner: str, obj: object, non_negative: tuple[str, ...] = ()) -> None:
    """Every float field positive, except those named ``non_negative`` (may be 0)."""
    for f in fields(obj):  # type: ignore[arg-type]
        value = getattr(obj, f.name)
        if f.name in ("outages_s", "counts_per_rev"):
            continue
        if f.name in non_negative:
            _non_negative(owner, f.name, value)
        else:
            _positive(owner, f.name, value)


# -- settings ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class ImuSettings:
    """A MEMS IMU of the BMI088 / ICM-42688 class (drone and robot flight controllers).

    Noise densities are continuous-time (the per-sample std is density x sqrt(rate_hz)); random
    walks are per sqrt(second) (rad/s^2/sqrt(Hz) in Kalibr's terms). A resolution of 0 turns
    quantization off. Bias std and random walks of 0 give an unbiased sensor.
    """

    rate_hz: float = 100.0  # the estimator's IMU rate; this class outputs 100 Hz-kHz
    gyro_noise_density_rad_s_sqrt_hz: float = 2.4e-4  # BMI088-class gyro: 0.014 deg/s/sqrt(Hz)
    # typical (Bosch's figure; ICM-42688-class parts quote less), so 2.4e-3 rad/s per sample
    gyro_bias_std_rad_s: float = 0.005  # zero-rate offset: this class quotes up to +-0.5-1
    # deg/s untrimmed; 0.3 deg/s is within it and within the estimator's 0.01 rad/s prior
    gyro_bias_random_walk_rad_s_sqrt_s: float = 4e-5  # rate random walk is not on MEMS
    # datasheets; Kalibr's example for a tactical ADIS16448 is 4e-6, taken 10x worse here
    gyro_resolution_rad_s: float = 2.66e-4  # 16-bit output over a +-500 deg/s range
    gyro_range_rad_s: float = 8.73  # +-500 deg/s: a range this class offers (125-2000 deg/s)
    accel_noise_density_m_s2_sqrt_hz: float = 1.5e-3  # 150 ug/sqrt(Hz): this class quotes
    # 70-200 ug/sqrt(Hz)
    accel_bias_std_m_s2: float = 0.03  # ~3 mg: a zero-g offset after a one-time calibration
    # (untrimmed, this class quotes tens of mg)
    accel_bias_random_walk_m_s2_sqrt_s: float = 2e-3  # Kalibr's ADIS16448 example (2e-4
    # m/s^3/sqrt(Hz)) taken 10x worse, as for the gyro
    accel_resolution_m_s2: float = 1.8e-3  # 16-bit output over a +-6 g range
    accel_range_m_s2: float = 6 * _G0_M_S2  # +-6 g: a range this class offers (3-24 g)

    def __post_init__(self) -> None:
        _check_all(
            "imu",
            self,
            non_negative=(
                "gyro_noise_density_rad_s_sqrt_hz",
                "gyro_bias_std_rad_s",
                "gyro_bias_random_walk_rad_s_sqrt_s",
                "gyro_resolution_rad_s",
                "accel_noise_density_m_s2_sqrt_hz",
                "accel_bias_std_m_s2",
                "accel_bias_random_walk_m_s2_sqrt_s",
                "accel_resolution_m_s2",
            ),
        )


@dataclass(frozen=True)
class EncoderSettings:
    """Quadrature encoders on the four wheels, read by the motor driver."""

    rate_hz: float = 100.0  # the estimator's encoder rate (EstimatorSettings)
    counts_per_rev: int = 4096  # a 1024-line quadrature encoder decoded x4, per wheel turn:
    # 0.15 rad/s per count over 10 ms, what EstimatorSettings.encoder_speed_std_rad_s assumes
    speed_noise_std_rad_s: float = 0.01  # sample-time jitter: ~50 us on a 10 ms window at
    # CLOVER's 2 rad/s top speed is 2 x 50e-6 / 0.01 = 0.01 rad/s

    def __post_init__(self) -> None:
        _check_all("encoders", self, non_negative=("speed_noise_std_rad_s",))
        n = self.counts_per_rev
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"encoders counts_per_rev must be an integer >= 1, got {n!r}")


@dataclass(frozen=True)
class GnssSettings:
    """An RTK GNSS receiver with a fixed solution, projected to local ENU.

    ``outages_s``: windows ``[start_s, end_s)`` of valid time (the world's clock, which restarts
    at 0 on reset) in which no fix is produced, as under trees or beside a wall.
    ``dropout_probability``: each fix lost independently (a radio link's corrections or
    messages dropped).
    """

    rate_hz: float = 10.0  # RTK receivers of this class: 5-10 Hz (some up to 20 Hz)
    latency_s: float = 0.15  # 100-200 ms from the measurement epoch to the fix on the port
    horizontal_std_m: float = 0.015  # RTK fixed: ~1-2 cm horizontal (1 cm + 1 ppm of baseline)
    vertical_std_m: float = 0.03  # vertical ~2x horizontal: satellites are only overhead
    dropout_probability: float = 0.0  # none by default; a perturbation or a profile sets it
    outages_s: tuple[tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        _check_fix("gnss", self)


@dataclass(frozen=True)
class MapFixSettings:
    """A sparse absolute fix without GNSS: the rover localizing itself against an orbital map
    (images or terrain matched to orbital imagery and elevation models). Same model and fields
    as :class:`GnssSettings`, other figures."""

    rate_hz: float = 1.0 / 30.0  # once every 30 s: a stop-and-match step, not a stream
    latency_s: float = 0.5  # matching takes time; kept within the estimator's 1 s history
    # (EstimatorSettings.history_s), which refuses older measurements: a slower matcher needs
    # a longer history there
    horizontal_std_m: float = 0.25  # half a pixel of 0.5 m/pixel orbital imagery (LRO NAC
    # class)
    vertical_std_m: float = 0.5  # from an elevation model of metre-scale posting
    dropout_probability: float = 0.0  # a failed match; none by default
    outages_s: tuple[tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        _check_fix("map_fix", self)


FixSettings = GnssSettings | MapFixSettings


def _check_fix(owner: str, s: FixSettings) -> None:
    _check_all(
        owner,
        s,
        non_negative=("latency_s", "horizontal_std_m", "vertical_std_m", "dropout_probability"),
    )
    if s.dropout_probability >= 1:
        raise ValueError(f"{owner} dropout_probability must be < 1, got {s.dropout_probability!r}")
    _check_outages(owner, s.outages_s)


@dataclass(frozen=True)
class HeadingSettings:
    """An absolute heading sensor: a sun sensor or star tracker on a lunar rover (dual-antenna
    GNSS on Earth), yaw counter-clockwise from +x east."""

    rate_hz: float = 1.0  # star trackers and camera sun sensors update at 1-10 Hz
    latency_s: float = 0.1  # a frame's exposure and processing
    std_rad: float = 0.0087  # 0.5 deg: a fine sun sensor's 0.1-0.5 deg class, with the tilt
    # and the sun's ephemeris folded in (a star tracker is arcsecond class; its mounting
    # alignment then dominates)

    def __post_init__(self) -> None:
        _check_all("heading", self, non_negative=("latency_s", "std_rad"))


@dataclass(frozen=True)
class GroundScanSettings:
    """A terrain sensor: stereo hazard cameras (or a lidar) and the local elevation map made
    from them, read at the points of ``protocols.sensors.GROUND_SCAN_POINTS_M``, 0.4-1.2 m
    ahead. Each height gets its own white noise."""

    rate_hz: float = 10.0  # one scan per control period; stereo cameras run at 10-30 Hz
    latency_s: float = 0.1  # a frame's exposure, matching and the map's update
    height_std_m: float = 0.02  # stereo depth of the RealSense D4xx class is good to ~2 % of
    # range, 1-2.5 cm at 0.4-1.2 m, before the map averages frames (legged robots' training
    # draws +-0.1 m uniform, for a coarser map under a walking robot's feet)
    outages_s: tuple[tuple[float, float], ...] = ()  # windows [start_s, end_s) with no scan:
    # cameras blinded by the sun low ahead, or dust

    def __post_init__(self) -> None:
        _check_all("ground", self, non_negative=("latency_s", "height_std_m"))
        _check_outages("ground", self.outages_s)


@dataclass(frozen=True)
class SensorSuiteSettings:
    """Which sensors a rover has (``None``: it has no such sensor) and one noise scale.

    ``noise_scale`` multiplies every noise figure (white noise, biases, random walks, fix and
    heading std), not resolutions, ranges, counts, rates, latencies or dropouts; 0 leaves the
    sensors' timing and quantization with no noise. ``gnss`` and ``map_fix`` both fill the
    reading's one fix slot, whose times the estimator needs increasing, so a suite has at most
    one of them.
    """

    imu: ImuSettings | None = None
    encoders: EncoderSettings | None = None
    gnss: GnssSettings | None = None
    map_fix: MapFixSettings | None = None
    heading: HeadingSettings | None = None
    ground: GroundScanSettings | None = None
    noise_scale: float = 1.0

    def __post_init__(self) -> None:
        kinds: dict[str, type] = {
            "imu": ImuSettings,
            "encoders": EncoderSettings,
            "gnss": GnssSettings,
            "map_fix": MapFixSettings,
            "heading": HeadingSettings,
            "ground": GroundScanSettings,
        }
        for name, kind in kinds.items():
            value = getattr(self, name)
            if value is not None and not isinstance(value, kind):
                raise ValueError(
                    f"sensors {name} must be {kind.__name__} or None, got {type(value).__name__}"
                )
        if self.gnss is not None and self.map_fix is not None:
            raise ValueError(
                "sensors gnss and map_fix are both set: they share the reading's one fix slot; "
                "choose one"
            )
        _non_negative("sensors", "noise_scale", self.noise_scale)

    @property
    def fix(self) -> FixSettings | None:
        """The position fix sensor, GNSS or map-matched, or ``None``."""
        return self.gnss if self.gnss is not None else self.map_fix


# -- truth helpers ----------------------------------------------------------------------------


def specific_force_body_m_s2(
    state: VehicleState, previous: VehicleState | None, gravity_m_s2: float
) -> Vec3:
    """What an accelerometer at the body origin reads: (acceleration - gravity) in body FLU.

    The acceleration is the world velocity's change since ``previous`` (zero without one, or if
    no time passed), so at rest on flat ground it is (0, 0, +g). ``ppmc-sim``'s JSON reply sends
    it too, in FRD.
    """
    ax = ay = az = 0.0
    if previous is not None and state.time_s > previous.time_s:
        dt = state.time_s - previous.time_s
        v, u = state.velocity_world_m_s, previous.velocity_world_m_s
        ax, ay, az = (v[0] - u[0]) / dt, (v[1] - u[1]) / dt, (v[2] - u[2]) / dt
    # R' a with R: FLU -> ENU, in plain floats (this runs at every IMU sample)
    r0, r1, r2 = zyx_rotation(state.roll_rad, state.pitch_rad, state.yaw_rad)
    az += gravity_m_s2
    return (
        r0[0] * ax + r1[0] * ay + r2[0] * az,
        r0[1] * ax + r1[1] * ay + r2[1] * az,
        r0[2] * ax + r1[2] * ay + r2[2] * az,
    )


# -- the models -------------------------------------------------------------------------------


class _Schedule:
    """Sample instants ``t0 + k * period_s``, ``t0`` the first call's time; a call is due when
    it is at or past the next instant, and then the schedule moves past the call's time."""

    def __init__(self, rate_hz: float) -> None:
        self.period_s = 1.0 / rate_hz
        self._t0: float | None = None
        self._k = 0
        self.skipped = 0

    def due(self, t: float) -> bool:
        if self._t0 is None:
            self._t0, self._k = t, 1
            return True
        if t + _TIME_EPS_S < self._t0 + self._k * self.period_s:
            return False
        k = math.floor((t - self._t0 + _TIME_EPS_S) / self.period_s) + 1
        self.skipped += k - self._k - 1
        self._k = k
        return True


class _ImuModel:
    """Per-axis arithmetic on Python floats: a sample costs a few microseconds, where numpy's
    per-call overhead on 3-vectors would cost ten times that."""

    def __init__(self, s: ImuSettings, noise_scale: float, rng: np.random.Generator) -> None:
        self._s = s
        self._rng = rng
        self._schedule = _Schedule(s.rate_hz)
        root_rate = math.sqrt(s.rate_hz)
        self._gyro_std = s.gyro_noise_density_rad_s_sqrt_hz * root_rate * noise_scale
        self._accel_std = s.accel_noise_density_m_s2_sqrt_hz * root_rate * noise_scale
        self._gyro_walk = s.gyro_bias_random_walk_rad_s_sqrt_s * noise_scale
        self._accel_walk = s.accel_bias_random_walk_m_s2_sqrt_s * noise_scale
        turn_on = rng.standard_normal(6).tolist()
        self.gyro_bias = [b * s.gyro_bias_std_rad_s * noise_scale for b in turn_on[:3]]
        self.accel_bias = [b * s.accel_bias_std_m_s2 * noise_scale for b in turn_on[3:]]
        self._last_t: float | None = None

    @property
    def skipped(self) -> int:
        return self._schedule.skipped

    def sample(self, truth: VehicleState, specific_force: Vec3) -> ImuReading | None:
        t = truth.time_s
        if not self._schedule.due(t):
            return None
        s = self._s
        d = self._rng.standard_normal(12).tolist()  # walk gyro, walk accel, white gyro, accel
        gb, ab = self.gyro_bias, self.accel_bias
        if self._last_t is not None:
            root_dt = math.sqrt(t - self._last_t)
            gw, aw = self._gyro_walk * root_dt, self._accel_walk * root_dt
            for i in range(3):
                gb[i] += d[i] * gw
                ab[i] += d[3 + i] * aw
        self._last_t = t
        w, f = truth.angular_velocity_body_rad_s, specific_force
        gr, gq, g_std = s.gyro_range_rad_s, s.gyro_resolution_rad_s, self._gyro_std
        ar, aq, a_std = s.accel_range_m_s2, s.accel_resolution_m_s2, self._accel_std
        return ImuReading(
            t,
            (
                _digitize(w[0] + gb[0] + d[6] * g_std, gq, gr),
                _digitize(w[1] + gb[1] + d[7] * g_std, gq, gr),
                _digitize(w[2] + gb[2] + d[8] * g_std, gq, gr),
            ),
            (
                _digitize(f[0] + ab[0] + d[9] * a_std, aq, ar),
                _digitize(f[1] + ab[1] + d[10] * a_std, aq, ar),
                _digitize(f[2] + ab[2] + d[11] * a_std, aq, ar),
            ),
        )


def _digitize(value: float, resolution: float, full_range: float) -> float:
    """To the nearest output step (ties to even, as numpy rounds), within the range."""
    if resolution > 0:
        value = round(value / resolution) * resolution
    return min(max(value, -full_range), full_range)


class _EncoderModel:
    def __init__(self, s: EncoderSettings, noise_scale: float, rng: np.random.Generator) -> None:
        self._rng = rng
        self._schedule = _Schedule(s.rate_hz)
        self._count_rad = 2.0 * math.pi / s.counts_per_rev
        self._noise_std = s.speed_noise_std_rad_s * noise_scale
        # Where each wheel's count boundaries sit relative to the angle's origin.
        self._phase = rng.uniform(0.0, self._count_rad, 4).tolist()
        self._angle = [0.0] * 4
        self._last_t: float | None = None
        self._last_speed: Vec4 = (0.0, 0.0, 0.0, 0.0)
        self._from_angles: bool | None = None
        self._counts: list[int] | None = None
        self._counts_t = 0.0

    @property
    def skipped(self) -> int:
        return self._schedule.skipped

    def sample(self, truth: VehicleState, wheel_angles_rad: Vec4 | None) -> EncoderReading | None:
        t = truth.time_s
        speed = truth.wheel_speeds_rad_s
        from_angles = wheel_angles_rad is not None
        if self._from_angles is None:
            self._from_angles = from_angles
        elif from_angles != self._from_angles:
            raise ValueError(
                "encoders: pass wheel_angles_rad on every call or on none (the angle's origin "
                "would jump)"
            )
        if wheel_angles_rad is not None:
            self._angle = [float(a) for a in wheel_angles_rad]
        elif self._last_t is not None:  # trapezoid between calls
            half_dt = 0.5 * (t - self._last_t)
            last = self._last_speed
            self._angle = [a + (speed[i] + last[i]) * half_dt for i, a in enumerate(self._angle)]
        self._last_t, self._last_speed = t, speed
        if not self._schedule.due(t):
            return None
        q = self._count_rad
        counts = [math.floor((a + self._phase[i]) / q) for i, a in enumerate(self._angle)]
        previous, previous_t = self._counts, self._counts_t
        self._counts, self._counts_t = counts, t
        if previous is None:
            return None  # the baseline: no interval to count over yet
        n0, n1, n2, n3 = self._rng.standard_normal(4).tolist()
        per_count, std = q / (t - previous_t), self._noise_std
        c0, c1, c2, c3 = counts
        b0, b1, b2, b3 = previous
        return EncoderReading(
            t,
            (
                (c0 - b0) * per_count + n0 * std,
                (c1 - b1) * per_count + n1 * std,
                (c2 - b2) * per_count + n2 * std,
                (c3 - b3) * per_count + n3 * std,
            ),
        )


_Measurement = PositionFix | HeadingFix | GroundScan


class _Delayed:
    """Measurements in flight: (arrival time, measurement); the newest arrived one is taken."""

    def __init__(self) -> None:
        self._queue: deque[tuple[float, _Measurement]] = deque()
        self.superseded = 0

    def push(self, arrival_s: float, measurement: _Measurement) -> None:
        self._queue.append((arrival_s, measurement))

    def pop(self, t: float) -> _Measurement | None:
        out = None
        while self._queue and self._queue[0][0] <= t + _TIME_EPS_S:
            if out is not None:
                self.superseded += 1
            out = self._queue.popleft()[1]
        return out


class _FixModel:
    def __init__(self, s: FixSettings, noise_scale: float, rng: np.random.Generator) -> None:
        self._s = s
        self._rng = rng
        self._schedule = _Schedule(s.rate_hz)
        self._h_std = s.horizontal_std_m * noise_scale
        self._v_std = s.vertical_std_m * noise_scale
        self._delayed = _Delayed()
        self.outage = 0
        self.dropped = 0

    def counts(self, name: str) -> dict[str, int]:
        return {
            f"{name}_outage": self.outage,
            f"{name}_dropped": self.dropped,
            f"{name}_skipped": self._schedule.skipped,
            f"{name}_superseded": self._delayed.superseded,
        }

    def sample(self, truth: VehicleState) -> PositionFix | None:
        t = truth.time_s
        if self._schedule.due(t):
            noise = self._rng.standard_normal(3)
            lost = self._rng.random() < self._s.dropout_probability
            if any(a <= t < b for a, b in self._s.outages_s):
                self.outage += 1
            elif lost:
                self.dropped += 1
            else:
                x, y, z = truth.position_m
                position = (
                    x + float(noise[0]) * self._h_std,
                    y + float(noise[1]) * self._h_std,
                    z + float(noise[2]) * self._v_std,
                )
                self._delayed.push(t + self._s.latency_s, PositionFix(t, position, self._h_std))
        fix = self._delayed.pop(t)
        assert fix is None or isinstance(fix, PositionFix)
        return fix


class _HeadingModel:
    def __init__(self, s: HeadingSettings, noise_scale: float, rng: np.random.Generator) -> None:
        self._s = s
        self._rng = rng
        self._schedule = _Schedule(s.rate_hz)
        self._std = s.std_rad * noise_scale
        self._delayed = _Delayed()

    def counts(self) -> dict[str, int]:
        return {
            "heading_skipped": self._schedule.skipped,
            "heading_superseded": self._delayed.superseded,
        }

    def sample(self, truth: VehicleState) -> HeadingFix | None:
        t = truth.time_s
        if self._schedule.due(t):
            yaw = wrap_angle(truth.yaw_rad + float(self._rng.standard_normal()) * self._std)
            self._delayed.push(t + self._s.latency_s, HeadingFix(t, yaw, self._std))
        heading = self._delayed.pop(t)
        assert heading is None or isinstance(heading, HeadingFix)
        return heading


class _GroundModel:
    def __init__(
        self,
        s: GroundScanSettings,
        noise_scale: float,
        rng: np.random.Generator,
        ground: Callable[[VehicleState], Sequence[float]],
    ) -> None:
        self._s = s
        self._rng = rng
        self._ground = ground
        self._schedule = _Schedule(s.rate_hz)
        self._std = s.height_std_m * noise_scale
        self._delayed = _Delayed()
        self._first = True
        self.outage = 0

    def counts(self) -> dict[str, int]:
        return {
            "ground_outage": self.outage,
            "ground_skipped": self._schedule.skipped,
            "ground_superseded": self._delayed.superseded,
        }

    def sample(self, truth: VehicleState) -> GroundScan | None:
        t = truth.time_s
        if self._schedule.due(t):
            noise = self._rng.standard_normal(len(GROUND_SCAN_POINTS_M)).tolist()
            # A rover at rest has scanned its ground before it starts: the first scan is there
            latency_s = 0.0 if self._first else self._s.latency_s
            self._first = False
            if any(a <= t < b for a, b in self._s.outages_s):
                self.outage += 1
            else:
                exact = self._ground(truth)
                heights = tuple(h + n * self._std for h, n in zip(exact, noise, strict=True))
                self._delayed.push(t + latency_s, GroundScan(t, heights))
        scan = self._delayed.pop(t)
        assert scan is None or isinstance(scan, GroundScan)
        return scan


def _flat_ground(_: VehicleState) -> list[float]:
    return [0.0] * len(GROUND_SCAN_POINTS_M)


class SensorSuite:
    """The rover's sensors over one episode: ``reset(seed)``, then ``sample`` in time order.

    See the module docstring for the calling pattern and the error models. ``ground`` gives
    the ground scan's truth at a state (the world's: ``Terrain.scan`` at
    ``protocols.sensors.ground_scan_points``); without it the ground is flat.
    """

    def __init__(
        self,
        settings: SensorSuiteSettings,
        seed: int = 0,
        ground: Callable[[VehicleState], Sequence[float]] | None = None,
    ) -> None:
        if not isinstance(settings, SensorSuiteSettings):
            raise ValueError(
                f"SensorSuite needs SensorSuiteSettings, got {type(settings).__name__}"
            )
        self.settings = settings
        self._ground_truth = ground or _flat_ground
        self.reset(seed)

    def reset(self, seed: int) -> None:
        """Start over: new turn-on biases and index phases, empty queues, schedules restart at
        the next call's time. The same seed gives the same noise, bit for bit."""
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ValueError(f"sensor seed must be an integer >= 0, got {seed!r}")
        s, k = self.settings, self.settings.noise_scale
        children = np.random.SeedSequence(seed).spawn(len(_SLOTS))
        rngs = {slot: np.random.default_rng(c) for slot, c in zip(_SLOTS, children, strict=True)}
        self._imu = _ImuModel(s.imu, k, rngs["imu"]) if s.imu is not None else None
        self._encoders = (
            _EncoderModel(s.encoders, k, rngs["encoders"]) if s.encoders is not None else None
        )
        self._fix_name = "gnss" if s.gnss is not None else "map_fix"
        fix = s.fix
        self._fix = _FixModel(fix, k, rngs[self._fix_name]) if fix is not None else None
        self._heading = (
            _HeadingModel(s.heading, k, rngs["heading"]) if s.heading is not None else None
        )
        self._ground: _GroundModel | None = None
        if s.ground is not None:
            self._ground = _GroundModel(s.ground, k, rngs["ground"], self._ground_truth)
        self._last_t: float | None = None

    @property
    def sample_period_s(self) -> float | None:
        """The fastest sensor's period: call :meth:`sample` at least this often (``None``: the
        suite has no sensor)."""
        rates = [
            x.rate_hz
            for x in (self.settings.imu, self.settings.encoders, self.settings.fix,
                      self.settings.heading, self.settings.ground)
            if x is not None
        ]  # fmt: skip
        return 1.0 / max(rates) if rates else None

    @property
    def gyro_bias_rad_s(self) -> Vec3 | None:
        """The gyro's current true bias (what an estimator should learn), or ``None``."""
        if self._imu is None:
            return None
        x, y, z = self._imu.gyro_bias
        return (x, y, z)

    @property
    def counts(self) -> Mapping[str, int]:
        """Samples skipped (calls slower than a sensor), fixes lost to outages and dropouts,
        measurements superseded in one call; for results and diagnosis."""
        out: dict[str, int] = {}
        if self._imu is not None:
            out["imu_skipped"] = self._imu.skipped
        if self._encoders is not None:
            out["encoders_skipped"] = self._encoders.skipped
        if self._fix is not None:
            out.update(self._fix.counts(self._fix_name))
        if self._heading is not None:
            out.update(self._heading.counts())
        if self._ground is not None:
            out.update(self._ground.counts())
        return MappingProxyType(out)

    def sample(
        self,
        truth: VehicleState,
        specific_force_body_m_s2: Vec3,
        wheel_angles_rad: Vec4 | None = None,
    ) -> SensorReading | None:
        """The reading that arrives at ``truth.time_s``, or ``None`` when nothing does.

        ``specific_force_body_m_s2``: see :func:`specific_force_body_m_s2`. ``wheel_angles_rad``:
        the wheel joints' angles, if the caller has them (on every call or on none); without
        them the encoders integrate the wheel speeds between calls.
        """
        t = truth.time_s
        if not math.isfinite(t) or (self._last_t is not None and t <= self._last_t):
            raise ValueError(
                f"sensor time must be finite and increase: {t!r} after {self._last_t!r}"
            )
        self._last_t = t
        imu = self._imu.sample(truth, specific_force_body_m_s2) if self._imu else None
        encoders = self._encoders.sample(truth, wheel_angles_rad) if self._encoders else None
        fix = self._fix.sample(truth) if self._fix else None
        heading = self._heading.sample(truth) if self._heading else None
        ground = self._ground.sample(truth) if self._ground else None
        if imu is None and encoders is None and fix is None and heading is None and ground is None:
            return None
        return SensorReading(
            time_s=t,
            imu=imu,
            encoders=encoders,
            fix=fix,
            heading=heading,
            wheel_torques_nm=truth.wheel_torques_nm if encoders is not None else None,
            ground=ground,
        )
