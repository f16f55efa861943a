"""The onboard state estimator: sensor readings in, a :class:`~protocols.state.VehicleState` out.

A real rover knows itself only through its drivers (IMU, wheel encoders, a position fix at its
own rate and latency, a heading sensor where it has one; :mod:`protocols.sensors`). This turns
those readings into the state the policy contract reads, so the runtime and the trainer's env
can build the observation from an estimate rather than from the simulator's exact state. It is
pure: plain Python floats, no clock (``now`` is passed in), no I/O, deterministic to the bit.

**The model.** Two filters, split where the physics splits:

- *Tilt* (roll, pitch): a complementary filter. The gyro's Euler-rate kinematics carry it
  between samples; the accelerometer's gravity direction pulls it back with time constant
  ``tilt_time_constant_s``, only while ``| |a| - g |`` is under ``accel_gate_m_s2`` (a rover is
  mostly not accelerating hard; bumps and starts are what the gate keeps out), and its
  integral learns the x and y gyro biases. The centripetal term of the known speed and yaw
  rate is removed first; forward acceleration is not (it is brief, and the gate and the time
  constant bound its effect to a fraction of a degree). Tilt is observable from gravity
  alone, so it needs no covariance and no replay.
- *Planar motion* (plus height): an extended Kalman filter on ``[x, y, z, yaw, v, b, s]``: ENU
  position, heading, forward (ground) speed, the z gyro's bias and the wheels' slip, the rim
  speed the encoders report beyond the ground speed. It is propagated with the yaw rate
  from the gyro through the tilt (``yaw' = (q sin(roll) + (r - b) cos(roll)) / cos(pitch)``)
  and the forward speed along the body's x axis (``x' = v cos(yaw) cos(pitch)``, ...,
  ``z' = -v sin(pitch)``; pitch is positive nose down, as PyBullet's Euler angles). Its
  measurements are the encoders' mean wheel speed x wheel radius for ``v + s`` (noise: the
  quantization plus a fast-slip allowance of ``wheel_slip_fraction`` of the speed), the fix for
  ``x, y`` and ``z`` (gated by the Mahalanobis distance of the innovation against chi-square
  thresholds) and the heading sensor for ``yaw`` (innovation wrapped, gated the same way).
  The gyro bias is observable from fixes or headings while the rover moves, so the filter
  learns it and dead-reckons on the corrected rate when fixes stop.

**Slip.** ``s`` is a Gauss-Markov process (``wheel_slip_random_walk_m_s_sqrt_s``, fading with
``wheel_slip_time_constant_s`` while fixes come and ``outage_slip_time_constant_s`` once none has
been accepted for ``slip_outage_after_s``): the fixes tell it from the encoders, so a rover that
bogs down with its wheels spinning is seen to stop and stays so (the stuck failsafe fires), and a
persistent error such as sinkage's shorter rolling radius is learned; in an outage the slip
learned on the ground before it fades (over 10 s) and dead reckoning trusts the encoders again.
The price is the fixes' noise in the speed (about 8 mm/s RMS against 4 mm/s on the encoders
alone). Sparse fixes cannot observe it; the profiles then pin it near zero
(``sim_vehicle.profiles``).

*The stop detector.* The encoders see only ``v + s``, and the slip's random walk lets the fixes
move the split slowly: a rover that drives into ground it cannot climb stops within 0.2 s with
its wheels spinning on, and the speed would take 1-2 s to fall under the stall clock's 2 cm/s.
So every accepted fix's innovation along the heading, in its standard deviation, feeds a
two-sided CUSUM (less ``slip_release_drift_sigmas`` per fix); a sum reaching
``slip_release_threshold_sigmas`` adds ``slip_release_std_m_s`` squared of variance along
``v - s`` at the fix where that sum was last zero (when the run began), and the steps since are
replayed: their fixes re-decide the split, and a stop at 0.15-0.2 m/s rim speed is read
0.6-1.2 s after it happens rather than 1.5-1.9 s (``benchmarks/stuck_on_estimate.py``); slower
spins stay under the threshold, and so do the fixes after an outage or between sparse map
fixes (the covariance grown over the gap keeps their innovations in proportion). The release is
stored with that step's measurements, so a replay repeats it.

Body velocity is ``(v, 0, 0)``: skid-steer lateral slip is not modelled (it is a random walk
of the position, ``position_random_walk_m_sqrt_s``).

**Latency.** A fix is valid at ``t_m`` but arrives later. The filter keeps ``history_s`` of
steps (time, inputs, the measurements accepted there, the posterior state and covariance); a
measurement valid at ``t_m`` is applied at ``t_m`` (splitting the step it falls in) and the later
steps are propagated again, their measurements re-applied. A measurement older than the history,
or valid in the future (beyond ``max_future_s``), is refused and counted. Encoders and headings
take the same path, so any sensor may be stamped before the latest IMU sample. The returned
state is the newest step's mean carried forward to ``now`` (at most ``max_reading_age_s``) on
its inputs, so its ``time_s`` is the caller's clock.

**Cost.** A step is a 7x7 propagation and a scalar update; a fix 0.15 s late re-runs ~15 steps
(a stop detector's release, rare, re-runs the steps since its run began).
The history is capped at ``max_history_steps``, which bounds the worst call. It runs ten to
twenty times per 0.1 s control period, onboard and in the training env, so the arithmetic is
written for CPython, where numpy's per-call overhead on 6x6 arrays costs more than the
arithmetic: the state is a list of seven floats and the covariance, symmetric, a list of its 28
upper-triangle entries (row by row, ``_IJ``); the propagation ``F P F' + Q`` is written out for
the Jacobian's nine entries off the identity, and an update is one scalar observation at a time
in closed form (``_update_component``). ``benchmarks/estimator_cost.py`` measures it: on a
2-core x86 machine about 26 us per reading and 0.4 ms per control period at the 99th
percentile (a fix's replay included), a third of what numpy arrays cost.

**Robustness.** Every refusal is counted by reason in :attr:`Estimator.health` (the names are
below). NaN fields are dropped and the rest of the reading used; a reading whose arrival time,
or a sensor whose own time, does not increase is refused; a fix or heading outside the gate is
rejected (after ``reset_after_rejections`` in a row the filter follows the sensor instead: it
has moved, as after a base station's relocation or a datum change); with no fix the filter
dead-reckons on IMU and encoders while the covariance grows, which is what lets a true fix pass
the gate after a long outage. With no gyro the yaw rate comes from the wheel differential (``r
(w_r - w_l) / track``, trusted to ``encoder_yaw_rate_fraction``), or is held. Without a heading
sensor or a reset pose the heading starts unknown and is set from the course over ground between
two fixes ``course_init_distance_m`` apart while driving straight; until then position is a
random walk around the fixes (dead reckoning along a guessed heading would run the wrong way and
be gated out), and position innovations leave the heading alone.

Count names: ``reading_*`` (the arrival time: ``time_nan``, ``from_future``, ``too_old``,
``time_repeated``, ``time_backwards``), the same suffixes for ``imu_``, ``encoders_``, ``fix_``
and ``heading_``; ``imu_missing``, ``encoders_missing`` (readings without them); ``imu_nan``,
``encoders_nan``, ``encoders_implausible``, ``fix_nan``, ``heading_nan``, ``torques_nan``
(fields dropped); ``fix_accepted``, ``fix_rejected``, ``fix_z_rejected``, ``fix_reset``,
``heading_accepted``, ``heading_rejected``, ``heading_reset``, ``course_init``,
``yaw_rate_from_encoders``, ``yaw_rate_held``, ``numeric_fault``, ``now_nan``, ``now_backwards``,
``resets``, ``slip_release``.

Unusable reasons (:attr:`EstimatorHealth.reasons`, all must be absent for ``usable``):
``not_started`` (no IMU sample yet), ``no_imu`` (none for ``imu_timeout_s``), ``heading_unknown``,
``heading_std``, ``position_std``, ``no_fix`` (none accepted for ``max_fix_gap_s`` while
``fix_expected``).
"""

from __future__ import annotations

import bisect
import math
import operator
from collections.abc import Mapping
from dataclasses import dataclass, fields
from types import MappingProxyType

from protocols.sensors import SensorReading
from protocols.state import Vec3, Vec4, VehicleState, wrap_angle

# State indices.
_X, _Y, _Z, _YAW, _V, _B, _S = range(7)
_N = 7
_WHEELS = -1
"""The index of the encoders' measurement in a :data:`_Measurement`: not one state component
but the wheels' rim speed, ``v + s``."""
_RELEASE = -2
"""The index of a stop detector's release in a :data:`_Measurement` (see
:meth:`Estimator._detect_stop`): not an observation but variance added along speed minus
slip, the direction the encoders cannot see."""
_EPS_S = 1e-9
"""Two times this close are the same instant (fixes stamped on IMU ticks, up to rounding)."""
_YAW_UNKNOWN_STD_RAD = 1.0
"""A heading this uncertain is unknown: position innovations do not steer it (a linearization
that far off would teach the filter a wrong heading with confidence)."""
_YAW_UNKNOWN_VAR = _YAW_UNKNOWN_STD_RAD**2
_MAX_TILT_RAD = math.radians(85.0)
"""Pitch clamp for the Euler kinematics (1 / cos(pitch)); the rover rolls over at 60 deg."""
_PI = math.pi
_TWO_PI = 2.0 * math.pi
"""For :func:`~protocols.state.wrap_angle` written out in the hot paths (the same arithmetic
without a call): ``(a + _PI) % _TWO_PI - _PI``."""

_Mean = list[float]
"""The state ``[x, y, z, yaw, v, b, s]``; not changed in place once stored (steps share them)."""
_Cov = list[float]
"""The covariance's upper triangle, row by row (``p[_IJ[i][j]]`` is entry i, j, 28 entries);
not changed in place once stored, as a :data:`_Mean`."""
_IJ = tuple(
    tuple(min(i, j) * _N - min(i, j) * (min(i, j) - 1) // 2 + abs(j - i) for j in range(_N))
    for i in range(_N)
)
"""Where entry (i, j) of the covariance lies in its packed list; ``_IJ[i]`` is column i."""
_UPPER = tuple((i, j) for i in range(_N) for j in range(i, _N))
"""The (row, column) of each packed entry, in order."""
_COLUMN = tuple(operator.itemgetter(*_IJ[i]) for i in range(_N))
"""``_COLUMN[i](p)``: column i of the covariance as a tuple."""
_PXX, _PXY, _PYY = _IJ[_X][_X], _IJ[_X][_Y], _IJ[_Y][_Y]
_PYAW, _PYB, _PVV, _PBB = _IJ[_YAW][_YAW], _IJ[_YAW][_B], _IJ[_V][_V], _IJ[_B][_B]
_PVS, _PSS = _IJ[_V][_S], _IJ[_S][_S]


@dataclass(frozen=True)
class EstimatorSettings:
    """Noise figures, gates, time windows and the limits of a usable estimate."""

    # --- the robot ---
    wheel_radius_m: float = 0.1  # CLOVER (sim_vehicle/settings.py)
    track_m: float = 0.42  # CLOVER's left-to-right wheel centres (sim_vehicle/settings.py)
    gravity_m_s2: float = 9.81  # Earth, the simulator's default; 1.62 on the Moon
    max_wheel_speed_rad_s: float = 6.0  # 3x CLOVER's 2 rad/s motor limit: faster is a glitch
    # --- IMU ---
    gyro_noise_rad_s_sqrt_hz: float = 5e-4  # 0.005 rad/s per sample at 100 Hz: MEMS class
    # (BMI088 datasheet 0.014 deg/s/sqrt(Hz) = 2.4e-4, doubled for motor vibration)
    gyro_bias_std_rad_s: float = 0.01  # initial zero-rate offset: datasheets' +-0.5 deg/s
    gyro_bias_random_walk_rad_s_sqrt_s: float = 1e-4  # bias instability, a few deg/h
    tilt_time_constant_s: float = 1.0  # gyro below ~1 s, accelerometer gravity above
    accel_gate_m_s2: float = 0.5  # 5 % of g: the accelerometer corrects tilt only near 1 g
    tilt_bias_time_constant_s: float = 20.0  # x, y gyro biases learned over ~20 s: slower
    # than the tilt, so a start's forward acceleration barely reaches them
    # --- motion model ---
    speed_random_walk_m_s_sqrt_s: float = 0.5  # CLOVER reaches 0.2 m/s in ~0.1 s
    position_random_walk_m_sqrt_s: float = 0.01  # skid-steer lateral slip, unmodelled
    height_random_walk_m_sqrt_s: float = 0.01  # terrain under the chassis beyond pitch x speed
    initial_speed_std_m_s: float = 0.5  # unknown start: 2.5x top speed
    initial_position_std_m: float = 100.0  # unknown start: the first fix sets it
    # --- encoders ---
    encoder_speed_std_rad_s: float = 0.05  # 4096 counts/rev differenced at 100 Hz:
    # a 0.15 rad/s step, / sqrt(12)
    wheel_slip_fraction: float = 0.05  # fast slip: ground speed within ~5 % of wheel speed
    # over a sample (bumps, a wheel lifting); what persists is the slip state below
    wheel_slip_random_walk_m_s_sqrt_s: float = 0.02  # persistent slip, learned from the fixes:
    # a rover bogging down spins its wheels at 0.05-0.2 m/s rim speed while it stops; with
    # 10 Hz RTK fixes this finds a 0.08 m/s spin in ~1.3 s (the speed error in normal driving
    # doubles, to ~9 mm/s). Sparse fixes cannot observe it: Profile.estimator_settings
    # lowers it there
    wheel_slip_time_constant_s: float = 100.0  # while fixes come, slip fades toward none
    # over this. Long, because the fade is a pull toward no slip that the fixes must overcome
    # at every step: at 10 s a rover stuck with its wheels spinning at 0.15-0.2 m/s still read
    # 1-2 cm/s, above and below the stall clock's 2 cm/s, and the stuck failsafe mostly did not
    # fire within 10 s; at 100 s it reads 6 mm/s and the failsafe fires 3-4 s after the stop
    # (tests/protocols/test_estimator.py)
    outage_slip_time_constant_s: float = 10.0  # ... and over this in a fix outage, so dead
    # reckoning soon trusts the encoders again: a slip learned before the outage is the last
    # ground's, and held for 30 s it tripled the drift (docs/benchmarks.md)
    slip_outage_after_s: float = 1.0  # an outage: no fix accepted for this long (10 RTK fixes)
    slip_release_drift_sigmas: float = 1.0  # the stop detector: a two-sided CUSUM of the fixes'
    # along-track innovations (in their standard deviations), less this drift per fix ...
    slip_release_threshold_sigmas: float = 4.0  # ... reaching this frees the split between
    # speed and slip (the encoders see only their sum) back to where the run began, so the
    # fixes since then re-decide it: a hard stop with the wheels spinning (or a break free)
    # is read in a few fixes, not the slip random walk's 1-2 s. In normal driving the sum
    # stays under it (a false release costs a moment's noisier speed)
    slip_release_std_m_s: float = 0.15  # how far the release frees the split: most of
    # CLOVER's 0.2 m/s top speed
    initial_slip_std_m_s: float = 0.045  # a rover starts without persistent slip; the prior
    # is this or the slip's stationary spread (random walk x sqrt(time constant / 2)),
    # whichever is less
    encoder_yaw_rate_fraction: float = 0.5  # skid-steer turns at 50-100 % of r dw / track
    # --- yaw rate without a gyro ---
    gyro_hold_s: float = 0.05  # a gyro sample stands for the yaw rate this long (5 samples)
    held_yaw_rate_std_rad_s: float = 0.2  # a held rate drifts by CLOVER's turn rates' order
    # --- fixes and headings ---
    min_fix_std_m: float = 0.005  # floor on a receiver's claim: RTK is 1-2 cm at best
    fix_gate_chi2: float = 13.82  # chi-square, 2 degrees of freedom: 1 in 1000 true fixes out
    fix_z_gate_chi2: float = 10.83  # chi-square, 1 degree of freedom, 1 in 1000
    min_heading_std_rad: float = 0.002  # floor: dual-antenna GNSS is ~0.1 deg at best
    heading_gate_chi2: float = 10.83  # chi-square, 1 degree of freedom, 1 in 1000
    reset_after_rejections: int = 10  # 1 s of 10 Hz fixes all disagreeing: the sensor moved
    course_init_distance_m: float = 0.5  # course from 2 fixes this far apart: 1.5 cm noise
    # gives ~2.5 deg
    course_init_max_turn_rad: float = 0.3  # ... while the gyro saw it turn less (17 deg: a
    # steady arc's chord is its mean heading; more, and turns in place or S-bends spoil it)
    # --- time ---
    history_s: float = 1.0  # fixes up to 1 s late are applied at their time (RTK: 0.1-0.3 s)
    max_history_steps: int = 256  # caps replay cost: 100 Hz IMU + two 10 Hz sensors is 120/s
    max_reading_age_s: float = 0.5  # five control periods: an older reading is stale
    max_future_s: float = 0.01  # clock jitter between the drivers and ``now``
    # --- reset to a known state ---
    reset_position_std_m: float = 0.01  # a VehicleState reset: the pose is known to ~1 cm
    reset_yaw_std_rad: float = 0.01  # ... and ~0.6 deg
    # --- when the estimate is unusable (what a failsafe reads) ---
    max_position_std_m: float = 0.5  # the reach box's half-width: beyond it waypoints mislead
    max_heading_std_rad: float = 0.17  # 10 deg
    fix_expected: bool = True  # the profile has a position sensor
    max_fix_gap_s: float = 10.0  # 2 m at top speed without a fix: pause the mission
    imu_timeout_s: float = 0.5  # five control periods without a gyro

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "fix_expected":
                if not isinstance(value, bool):
                    raise ValueError(f"estimator fix_expected must be a bool, got {value!r}")
            elif f.name in ("reset_after_rejections", "max_history_steps"):
                minimum = 0 if f.name == "reset_after_rejections" else 2
                if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
                    raise ValueError(
                        f"estimator {f.name} must be an integer >= {minimum}, got {value!r}"
                    )
            elif isinstance(value, bool) or not (
                isinstance(value, (int, float)) and math.isfinite(value) and value > 0
            ):
                raise ValueError(
                    f"estimator {f.name} must be a positive finite number, got {value!r}"
                )
        if self.course_init_max_turn_rad >= math.pi:
            raise ValueError(
                "estimator course_init_max_turn_rad must be under pi, got "
                f"{self.course_init_max_turn_rad!r}"
            )
        if self.max_reading_age_s > self.history_s:
            raise ValueError(
                f"estimator max_reading_age_s ({self.max_reading_age_s}) must not exceed "
                f"history_s ({self.history_s}): a reading it accepts must land in the history"
            )


@dataclass(frozen=True)
class Pose:
    """A known pose to reset to; ``yaw_rad=None``: heading unknown (set from the course)."""

    time_s: float
    position_m: Vec3
    yaw_rad: float | None = None
    position_std_m: float = 0.01
    yaw_std_rad: float = 0.01


@dataclass(frozen=True)
class EstimatorHealth:
    """How far to trust the estimate, and what the estimator refused (``counts`` by reason)."""

    counts: Mapping[str, int]
    position_std_m: float  # horizontal, along the worst axis
    heading_std_rad: float
    speed_std_m_s: float
    gyro_bias_rad_s: float
    since_fix_s: float  # since the valid time of the newest accepted fix (inf: never)
    since_imu_s: float  # since the newest gyro sample (inf: never)
    usable: bool
    reasons: tuple[str, ...]  # why not usable (empty when usable)


_Measurement = tuple[tuple[int, ...], tuple[float, ...], tuple[float, ...]]
"""(state indices, values, variances) of a direct observation of state components, or of the
wheels' rim speed (the one index :data:`_WHEELS`)."""


class _Step:
    """One instant of the history: the yaw-rate input over the interval ending here
    (``offset + gain * (gyro_z - b)``; a fallback's rate error of variance ``rate_var`` is
    correlated over about a second, so the heading's variance grows by ``rate_var x dt``),
    the cosine and sine of the pitch the speed was resolved with (kept, not recomputed at every
    replay), the slip's fade rate over the interval (faster in a fix outage; fixed when the
    step is made, so a replay fades as the first pass did), the measurements accepted here,
    the posterior."""

    __slots__ = (
        "cos_pitch",
        "gain",
        "gyro_z",
        "meas",
        "offset",
        "p",
        "rate_var",
        "sin_pitch",
        "slip_rate",
        "t",
        "x",
    )

    def __init__(
        self,
        t: float,
        offset: float,
        gain: float,
        gyro_z: float,
        rate_var: float,
        cos_pitch: float,
        sin_pitch: float,
        slip_rate: float,
        x: _Mean,
        p: _Cov,
    ) -> None:
        self.t = t
        self.offset = offset
        self.gain = gain
        self.gyro_z = gyro_z
        self.rate_var = rate_var
        self.cos_pitch = cos_pitch
        self.sin_pitch = sin_pitch
        self.slip_rate = slip_rate
        self.meas: list[_Measurement] = []
        self.x = x
        self.p = p


def _finite(values: tuple[float, ...]) -> bool:
    return all(map(math.isfinite, values))


class Estimator:
    """Feed it every :class:`~protocols.sensors.SensorReading` with the current time; it
    returns the estimated :class:`~protocols.state.VehicleState` at ``now``."""

    def __init__(self, settings: EstimatorSettings | None = None) -> None:
        self.settings = settings if settings is not None else EstimatorSettings()
        self._counts: dict[str, int] = {}
        self._frozen_counts: Mapping[str, int] | None = None
        s = self.settings
        self._q_pos = s.position_random_walk_m_sqrt_s**2
        self._q_z = s.height_random_walk_m_sqrt_s**2
        self._q_gyro = s.gyro_noise_rad_s_sqrt_hz**2
        self._q_v = s.speed_random_walk_m_s_sqrt_s**2
        self._q_b = s.gyro_bias_random_walk_rad_s_sqrt_s**2
        self._q_s = s.wheel_slip_random_walk_m_s_sqrt_s**2
        self._slip_rate = 1.0 / s.wheel_slip_time_constant_s
        self._outage_slip_rate = 1.0 / s.outage_slip_time_constant_s
        self._enc_var = (0.5 * s.wheel_radius_m * s.encoder_speed_std_rad_s) ** 2
        self._max_future_s = s.max_future_s
        self._tilt_bias_tc2 = s.tilt_time_constant_s * s.tilt_bias_time_constant_s
        self._tilt_bias_limit = s.gyro_bias_std_rad_s * 3.0
        self._now = -math.inf
        self._roll = self._pitch = 0.0
        self._tilt_known = False
        self._tilt_bias = (0.0, 0.0)
        self._wheels: Vec4 = (0.0, 0.0, 0.0, 0.0)
        self._torques: Vec4 = (0.0, 0.0, 0.0, 0.0)
        self._fix_t: float | None = None
        self._steps: list[_Step] = []
        self._times: list[float] = []
        self._started = False
        self._last_t: dict[str, float] = {}
        self._gyro: Vec3 | None = None
        self._gyro_t: float | None = None
        self._tilt_t: float | None = None
        self._enc_rate: float | None = None
        self._enc_t = -math.inf
        self._rejections = {"fix": 0, "heading": 0}
        self._anchor: tuple[float, float, float] | None = None  # fix x, y; yaw state there
        self._prior: tuple[_Mean, _Cov] = ([], [])  # the last _measure's state before it
        self._cusum = [0.0, 0.0]  # the stop detector's sums, fixes behind and ahead
        self._cusum_t = [-math.inf, -math.inf]  # ... and the fix time each last was zero
        self._reset(None)

    # ----------------------------------------------------------------------------- public

    def reset(self, at: VehicleState | Pose | None = None) -> None:
        """Forget everything but the counts and start again: from a known state (the
        simulator's, at a restart), from a pose (a surveyed start), or unknown (``None``).

        Raises ValueError for a non-finite state or pose: this is code, not wire data.
        """
        self._count("resets")
        self._reset(at)

    def update(self, reading: SensorReading, now: float) -> VehicleState:
        """Use what is good in ``reading`` and return the estimate at ``now``."""
        if not math.isfinite(now) or now < self._now:
            self._count("now_nan" if not math.isfinite(now) else "now_backwards")
            return self._output(self._now)
        self._now = now
        t = reading.time_s
        if self._check_time("reading", t, now, now - self.settings.max_reading_age_s):
            self._last_t["reading"] = t
            self._use_imu(reading, now)
            self._use_encoders(reading, now)
            if reading.fix is not None:
                self._use_fix(reading, now)
            if reading.heading is not None:
                self._use_heading(reading, now)
            torques = reading.wheel_torques_nm
            if torques is not None:
                if _finite(torques):
                    self._torques = torques
                else:
                    self._count("torques_nan")
                    self._torques = (0.0, 0.0, 0.0, 0.0)
            else:
                self._torques = (0.0, 0.0, 0.0, 0.0)
            head = self._steps[-1]
            if not (math.isfinite(sum(head.x)) and math.isfinite(sum(head.p))):
                # Unreachable with finite inputs and positive noise floors; if it ever happens,
                # an unknown estimate (unusable, so the failsafe acts) beats a poisoned one.
                self._count("numeric_fault")
                self._reset(None)
        return self._output(now)

    def estimate(self, now: float) -> VehicleState:
        """The estimate at ``now`` without a new reading (the control tick between samples);
        ``now`` earlier than the last one is refused and counted, as in :meth:`update`."""
        if not math.isfinite(now) or now < self._now:
            self._count("now_nan" if not math.isfinite(now) else "now_backwards")
            return self._output(self._now)
        self._now = now
        return self._output(now)

    @property
    def health(self) -> EstimatorHealth:
        """The estimate's uncertainty and usability at the last ``now``, and the counts."""
        s = self.settings
        now = self._now
        head = self._steps[-1]
        p = head.p
        # Largest eigenvalue of the horizontal 2x2 block, in closed form.
        a, b, c = p[_PXX], p[_PXY], p[_PYY]
        position_std = math.sqrt(max(0.0, 0.5 * (a + c) + math.hypot(0.5 * (a - c), b)))
        heading_std = math.sqrt(max(0.0, p[_PYAW]))
        since_fix = now - self._fix_t if self._fix_t is not None else math.inf
        since_imu = now - self._gyro_t if self._gyro_t is not None else math.inf
        reasons: list[str] = []
        if self._gyro_t is None:
            reasons.append("not_started")
        elif since_imu > s.imu_timeout_s:
            reasons.append("no_imu")
        if heading_std > _YAW_UNKNOWN_STD_RAD:
            reasons.append("heading_unknown")
        elif heading_std > s.max_heading_std_rad:
            reasons.append("heading_std")
        if position_std > s.max_position_std_m:
            reasons.append("position_std")
        if s.fix_expected and since_fix > s.max_fix_gap_s:
            reasons.append("no_fix")
        return EstimatorHealth(
            counts=self._counts_view(),
            position_std_m=position_std,
            heading_std_rad=heading_std,
            speed_std_m_s=math.sqrt(max(0.0, p[_PVV])),
            gyro_bias_rad_s=head.x[_B],
            since_fix_s=since_fix,
            since_imu_s=since_imu,
            usable=not reasons,
            reasons=tuple(reasons),
        )

    # ----------------------------------------------------------------------------- setup

    def _reset(self, at: VehicleState | Pose | None) -> None:
        s = self.settings
        x = [0.0] * _N
        diag = [
            s.initial_position_std_m**2,
            s.initial_position_std_m**2,
            s.initial_position_std_m**2,
            math.pi**2,
            s.initial_speed_std_m_s**2,
            s.gyro_bias_std_rad_s**2,
            min(s.initial_slip_std_m_s**2, self._q_s * s.wheel_slip_time_constant_s / 2),
        ]
        self._roll = self._pitch = 0.0
        self._tilt_known = False
        self._tilt_bias = (0.0, 0.0)
        self._wheels = (0.0, 0.0, 0.0, 0.0)
        self._torques = (0.0, 0.0, 0.0, 0.0)
        self._fix_t = None
        t0 = -math.inf
        if isinstance(at, VehicleState):
            if not at.is_finite():
                raise ValueError(f"estimator reset state must be finite, got {at!r}")
            x = [float(v) for v in at.position_m]
            x += [wrap_angle(float(at.yaw_rad)), float(at.velocity_body_m_s[0]), 0.0, 0.0]
            diag[:5] = [s.reset_position_std_m**2] * 3 + [s.reset_yaw_std_rad**2, 0.05**2]
            self._roll, self._pitch, self._tilt_known = at.roll_rad, at.pitch_rad, True
            self._wheels = at.wheel_speeds_rad_s
            t0 = self._fix_t = at.time_s
        elif isinstance(at, Pose):
            values = (at.time_s, *at.position_m, at.position_std_m, at.yaw_std_rad)
            if not _finite(values) or at.position_std_m <= 0 or at.yaw_std_rad <= 0:
                raise ValueError(f"estimator reset pose must be finite, stds > 0, got {at!r}")
            if at.yaw_rad is not None and not math.isfinite(at.yaw_rad):
                raise ValueError(f"estimator reset yaw must be finite or None, got {at!r}")
            x[:3] = [float(v) for v in at.position_m]
            diag[:3] = [at.position_std_m**2] * 3
            if at.yaw_rad is not None:
                x[_YAW] = wrap_angle(float(at.yaw_rad))
                diag[_YAW] = at.yaw_std_rad**2
            t0 = self._fix_t = at.time_s
        elif at is not None:
            raise ValueError(f"estimator reset takes a VehicleState, a Pose or None, got {at!r}")
        p = [0.0] * len(_UPPER)
        for i, var in enumerate(diag):
            p[_IJ[i][i]] = var
        pitch = self._pitch
        self._steps = [
            _Step(t0, 0.0, 0.0, 0.0, 0.0, math.cos(pitch), math.sin(pitch), self._slip_rate, x, p)
        ]
        self._times = [t0]
        self._started = at is not None
        self._now = t0 if at is not None else -math.inf
        self._last_t = {}
        self._gyro = None
        self._gyro_t = None
        self._tilt_t = None
        self._enc_rate = None
        self._enc_t = -math.inf
        self._rejections = {"fix": 0, "heading": 0}
        self._anchor = None
        self._restart_stop_detector(t0)

    def _count(self, reason: str) -> None:
        self._counts[reason] = self._counts.get(reason, 0) + 1
        self._frozen_counts = None

    def _counts_view(self) -> Mapping[str, int]:
        """A read-only copy of the counts, made again only after they changed (``health`` is
        read every control period, the counts change far less often)."""
        if self._frozen_counts is None:
            self._frozen_counts = MappingProxyType(dict(self._counts))
        return self._frozen_counts

    def _check_time(self, kind: str, t: float, now: float, oldest: float) -> bool:
        """Whether ``t`` is finite, not in the future, not older than ``oldest`` and after the
        last accepted time of its kind; counts the reason when not."""
        last = self._last_t.get(kind)
        if (
            math.isfinite(t)
            and oldest <= t <= now + self._max_future_s
            and (last is None or t > last)
        ):
            return True  # the usual case, in one test; the reasons one by one below
        if not math.isfinite(t):
            self._count(f"{kind}_time_nan")
            return False
        if t > now + self.settings.max_future_s:
            self._count(f"{kind}_from_future")
            return False
        if t < oldest:
            self._count(f"{kind}_too_old")
            return False
        if last is not None and t <= last:
            self._count(f"{kind}_time_repeated" if t == last else f"{kind}_time_backwards")
            return False
        return True

    def _start(self, t: float) -> None:
        """Anchor an unstarted filter's clock at the first time a sensor reports."""
        if not self._started:
            self._started = True
            head = self._steps[0]
            head.t = t
            self._times[0] = t

    # ----------------------------------------------------------------------------- sensors

    def _use_imu(self, reading: SensorReading, now: float) -> None:
        imu = reading.imu
        if imu is None:
            self._count("imu_missing")
            return
        t = imu.time_s
        if not self._check_time("imu", t, now, now - self.settings.max_reading_age_s):
            return
        gyro, accel = imu.gyro_rad_s, imu.accel_m_s2
        gyro_ok, accel_ok = _finite(gyro), _finite(accel)
        if not (gyro_ok and accel_ok):
            self._count("imu_nan")
            if not (gyro_ok or accel_ok):
                return
        self._last_t["imu"] = t
        if not self._started:
            self._start(t)
        self._update_tilt(t, gyro if gyro_ok else None, accel, accel_ok)
        if gyro_ok:
            self._gyro, self._gyro_t = gyro, t
            if t > self._steps[-1].t + _EPS_S:
                self._advance(t, self._gyro_input(gyro))

    def _update_tilt(self, t: float, gyro: Vec3 | None, accel: Vec3, accel_ok: bool) -> None:
        """The complementary filter, proportional-integral: the accelerometer's tilt error
        pulls the angles back (time constant ``tilt_time_constant_s``) and, integrated, learns
        the x and y gyro biases (``tilt_bias_time_constant_s``), which would otherwise leave
        a standing error of bias x time constant (0.003 rad/s: 0.17 deg)."""
        s = self.settings
        dt = 0.0 if self._tilt_t is None else min(max(t - self._tilt_t, 0.0), s.gyro_hold_s)
        self._tilt_t = t
        roll, pitch = self._roll, self._pitch
        hx = self._steps[-1].x
        bias = hx[_B]
        bx, by = self._tilt_bias
        if gyro is not None and dt > 0.0:
            p, q, r = gyro[0] - bx, gyro[1] - by, gyro[2] - bias
            sr, cr = math.sin(roll), math.cos(roll)
            tp = math.tan(max(-_MAX_TILT_RAD, min(_MAX_TILT_RAD, pitch)))
            roll = (roll + (p + (q * sr + r * cr) * tp) * dt + _PI) % _TWO_PI - _PI  # wrap
            pitch = pitch + (q * cr - r * sr) * dt
        if accel_ok:
            v = hx[_V]
            ax, ay, az = accel
            if gyro is not None:  # remove the centripetal term: (0, r v, -q v)
                ay -= (gyro[2] - bias) * v
                az += (gyro[1] - by) * v
            if abs(math.sqrt(ax * ax + ay * ay + az * az) - s.gravity_m_s2) < s.accel_gate_m_s2:
                roll_g = math.atan2(ay, az)
                pitch_g = math.atan2(-ax, math.hypot(ay, az))
                if not self._tilt_known:
                    roll, pitch, self._tilt_known = roll_g, pitch_g, True
                else:
                    e_roll = (roll_g - roll + _PI) % _TWO_PI - _PI  # wrap_angle
                    e_pitch = pitch_g - pitch
                    k = dt / (s.tilt_time_constant_s + dt)
                    roll = (roll + k * e_roll + _PI) % _TWO_PI - _PI  # wrap_angle
                    pitch = pitch + k * e_pitch
                    # Small-tilt mapping: roll error <- x gyro, pitch error <- y gyro.
                    ki = dt / self._tilt_bias_tc2
                    limit = self._tilt_bias_limit
                    bx = max(-limit, min(limit, bx - ki * e_roll))
                    by = max(-limit, min(limit, by - ki * e_pitch))
                    self._tilt_bias = (bx, by)
        self._roll, self._pitch = roll, max(-_MAX_TILT_RAD, min(_MAX_TILT_RAD, pitch))

    def _use_encoders(self, reading: SensorReading, now: float) -> None:
        s = self.settings
        enc = reading.encoders
        if enc is None:
            self._count("encoders_missing")
            return
        t = enc.time_s
        if not self._check_time("encoders", t, now, now - s.max_reading_age_s):
            return
        speeds = enc.wheel_speeds_rad_s
        limit = s.max_wheel_speed_rad_s
        w0, w1, w2, w3 = speeds
        if abs(w0) <= limit and abs(w1) <= limit and abs(w2) <= limit and abs(w3) <= limit:
            # The usual case (NaN and inf fail the test too): both sides' means of two wheels.
            self._wheels = (w0, w1, w2, w3)
            sides = ((w0 + w1) / 2, 2, (w2 + w3) / 2, 2)
        else:
            partial = self._good_wheels(speeds)
            if partial is None:
                return
            sides = partial
        self._last_t["encoders"] = t
        mean_l, n_left, mean_r, n_right = sides
        if not (n_left and n_right):
            return  # one side alone is not the rover's speed in a turn
        r = s.wheel_radius_m
        speed = float(r * 0.5 * (mean_l + mean_r))
        self._enc_rate = float(r * (mean_r - mean_l) / s.track_m)
        self._enc_t = t
        var = self._enc_var * (1 / n_left + 1 / n_right)
        var += (s.wheel_slip_fraction * speed) ** 2
        if not self._started:
            self._start(t)
        spec: _Measurement = ((_WHEELS,), (speed,), (var,))
        head = self._steps[-1]
        if abs(head.t - t) <= _EPS_S:  # with the IMU sample, at the head: nothing to replay
            out = self._correct(head.x, head.p, spec, None)
            if out is not None:
                head.meas.append(spec)
                head.x, head.p = out
        else:
            self._measure(t, [spec], None)

    def _good_wheels(self, speeds: Vec4) -> tuple[float, int, float, int] | None:
        """Some wheel speeds NaN or implausible: count it, keep the last good value of each bad
        wheel for the output, and return (mean, count) of each side's good wheels (None: no
        wheel good)."""
        limit = self.settings.max_wheel_speed_rad_s
        good = [abs(w) <= limit for w in speeds]
        self._count("encoders_nan" if not _finite(speeds) else "encoders_implausible")
        if not any(good):
            return None
        wheels = [w if ok else old for w, ok, old in zip(speeds, good, self._wheels, strict=True)]
        self._wheels = (wheels[0], wheels[1], wheels[2], wheels[3])
        left = [w for w, ok in zip(speeds[:2], good[:2], strict=True) if ok]
        right = [w for w, ok in zip(speeds[2:], good[2:], strict=True) if ok]
        return (
            sum(left) / len(left) if left else 0.0,
            len(left),
            sum(right) / len(right) if right else 0.0,
            len(right),
        )

    def _use_fix(self, reading: SensorReading, now: float) -> None:
        s = self.settings
        fix = reading.fix
        if fix is None:
            return
        oldest = max(now - s.history_s, self._steps[0].t) if self._started else -math.inf
        if not self._check_time("fix", fix.time_s, now, oldest):
            return
        px, py, pz = (float(v) for v in fix.position_m)
        if not (_finite((px, py, fix.std_m)) and fix.std_m > 0):
            self._count("fix_nan")
            return
        t = fix.time_s
        self._last_t["fix"] = t
        var = float(max(fix.std_m, s.min_fix_std_m) ** 2)
        specs: list[_Measurement] = [((_X, _Y), (px, py), (var, var))]
        gates = [s.fix_gate_chi2]
        if math.isfinite(pz):
            specs.append(((_Z,), (pz,), (var,)))
            gates.append(s.fix_z_gate_chi2)
        else:
            self._count("fix_nan")
        self._start(t)
        accepted = self._measure(t, specs, gates)
        if accepted is None:
            self._count("fix_too_old")
            return
        if accepted[0]:
            self._count("fix_accepted")
            self._rejections["fix"] = 0
            self._fix_t = t if self._fix_t is None else max(self._fix_t, t)
            if len(accepted) > 1 and not accepted[1]:
                self._count("fix_z_rejected")
            self._detect_stop(t, px, py, var)
            self._course_init(t, px, py)
        else:
            self._count("fix_rejected")
            self._rejections["fix"] += 1
            if 0 < s.reset_after_rejections <= self._rejections["fix"]:
                self._count("fix_reset")
                self._follow(t, specs)
                self._fix_t = t if self._fix_t is None else max(self._fix_t, t)
                self._rejections["fix"] = 0
                self._anchor = None
                self._restart_stop_detector(t)

    def _use_heading(self, reading: SensorReading, now: float) -> None:
        s = self.settings
        heading = reading.heading
        if heading is None:
            return
        oldest = max(now - s.history_s, self._steps[0].t) if self._started else -math.inf
        if not self._check_time("heading", heading.time_s, now, oldest):
            return
        if not (_finite((heading.yaw_rad, heading.std_rad)) and heading.std_rad > 0):
            self._count("heading_nan")
            return
        t = heading.time_s
        self._last_t["heading"] = t
        var = float(max(heading.std_rad, s.min_heading_std_rad) ** 2)
        spec: _Measurement = ((_YAW,), (wrap_angle(float(heading.yaw_rad)),), (var,))
        self._start(t)
        accepted = self._measure(t, [spec], [s.heading_gate_chi2])
        if accepted is None:
            self._count("heading_too_old")
        elif accepted[0]:
            self._count("heading_accepted")
            self._rejections["heading"] = 0
        else:
            self._count("heading_rejected")
            self._rejections["heading"] += 1
            if 0 < s.reset_after_rejections <= self._rejections["heading"]:
                self._count("heading_reset")
                self._follow(t, [spec])
                self._rejections["heading"] = 0

    # ----------------------------------------------------------------------------- filter

    def _gyro_input(self, gyro: Vec3) -> tuple[float, float, float, float]:
        """(offset, gain, gyro_z, rate_var) of the Euler yaw rate through the current tilt."""
        cp = math.cos(self._pitch)
        return (
            float(gyro[1]) * math.sin(self._roll) / cp,
            math.cos(self._roll) / cp,
            float(gyro[2]),
            0.0,
        )

    def _held_input(self, t: float) -> tuple[float, float, float, float]:
        """The yaw-rate input up to ``t`` without a gyro sample there: the last sample while
        fresh, else the wheel differential, else the last sample (or zero) held, uncertain."""
        s = self.settings
        if (
            self._gyro is not None
            and self._gyro_t is not None
            and t - self._gyro_t <= s.gyro_hold_s
        ):
            return self._gyro_input(self._gyro)
        if self._enc_rate is not None and t - self._enc_t <= s.gyro_hold_s:
            self._count("yaw_rate_from_encoders")
            rate = self._enc_rate
            var = (s.encoder_yaw_rate_fraction * rate) ** 2 + self._q_gyro / s.gyro_hold_s
            return (rate, 0.0, 0.0, var)
        self._count("yaw_rate_held")
        held = self._gyro_input(self._gyro) if self._gyro is not None else (0.0, 0.0, 0.0, 0.0)
        return (held[0], held[1], held[2], s.held_yaw_rate_std_rad_s**2)

    def _mean(self, x: _Mean, dt: float, step: _Step, heading_known: bool) -> _Mean:
        """The motion model's mean over ``dt`` with ``step``'s inputs (midpoint heading); with
        the heading unknown the rover is not moved: it went somewhere within ``v dt``.
        (:meth:`_propagate` computes the same mean, inline.)"""
        rate = step.offset + step.gain * (step.gyro_z - x[_B])
        yaw_mid = x[_YAW] + 0.5 * rate * dt
        vdt = x[_V] * dt
        horizontal = vdt * step.cos_pitch if heading_known else 0.0
        return [
            x[_X] + horizontal * math.cos(yaw_mid),
            x[_Y] + horizontal * math.sin(yaw_mid),
            x[_Z] - vdt * step.sin_pitch,
            wrap_angle(x[_YAW] + rate * dt),
            x[_V],
            x[_B],
            x[_S] * math.exp(-dt * step.slip_rate),
        ]

    def _propagate(self, x: _Mean, p: _Cov, dt: float, step: _Step) -> tuple[_Mean, _Cov]:
        """Mean and covariance over ``dt`` with ``step``'s inputs: ``F P F' + Q``.

        The Jacobian ``F`` is the identity but for nine entries: the x and y rows' yaw, speed
        and bias columns (``fx3 fx4 fx5``, ``fy3 fy4 fy5``), z's speed (``fz4``), yaw's bias
        (``f35``) and the slip's decay (``f66``); rows v and b are the identity's. So
        ``M = F P`` differs from ``P`` only in rows x, y, z, yaw and s, and ``F P F' = M F'``
        from ``M`` only in columns x, y, z, yaw and s; both are written out below for the upper
        triangle alone (the result is symmetric), about 100 multiply-adds instead of a 7x7
        matrix product's 686.
        """
        b = x[_B]
        v = x[_V]
        rate = step.offset + step.gain * (step.gyro_z - b)
        yaw_mid = x[_YAW] + 0.5 * rate * dt
        c_yaw, s_yaw = math.cos(yaw_mid), math.sin(yaw_mid)
        c_pitch, s_pitch = step.cos_pitch, step.sin_pitch
        known = p[_PYAW] <= _YAW_UNKNOWN_VAR
        vdt = v * dt * c_pitch if known else 0.0
        f66 = math.exp(-dt * step.slip_rate)
        # The mean, as _mean: with the heading unknown the rover is not moved.
        xn = [
            x[_X] + vdt * c_yaw,
            x[_Y] + vdt * s_yaw,
            x[_Z] - v * dt * s_pitch,
            (x[_YAW] + rate * dt + _PI) % _TWO_PI - _PI,  # wrap_angle
            v,
            b,
            x[_S] * f66,
        ]
        g = step.gain
        # With the heading unknown the displacement's direction is too: a random walk of
        # v^2 x 1 s per second, wide enough for the gate (0.1 s at 0.2 m/s: 6 cm against 2 cm).
        q_pos = self._q_pos if known else self._q_pos + v**2
        # The Jacobian's off-diagonal entries (rows x, y, z, yaw; columns yaw, v, b).
        fx3 = -vdt * s_yaw
        fx4 = dt * c_pitch * c_yaw if known else 0.0
        fx5 = 0.5 * vdt * dt * g * s_yaw
        fy3 = vdt * c_yaw
        fy4 = dt * c_pitch * s_yaw if known else 0.0
        fy5 = -0.5 * vdt * dt * g * c_yaw
        fz4 = -dt * s_pitch
        f35 = -g * dt
        (p00, p01, p02, p03, p04, p05, p06,
              p11, p12, p13, p14, p15, p16,
                   p22, p23, p24, p25, p26,
                        p33, p34, p35, p36,
                             p44, p45, p46,
                                  p55, p56,
                                       p66) = p  # fmt: skip
        # M = F P, rows x, y, z, yaw (the columns M F' reads: from the row's own index on);
        # row s is f66 x P's, folded into the last column below.
        m00 = p00 + fx3 * p03 + fx4 * p04 + fx5 * p05
        m01 = p01 + fx3 * p13 + fx4 * p14 + fx5 * p15
        m02 = p02 + fx3 * p23 + fx4 * p24 + fx5 * p25
        m03 = p03 + fx3 * p33 + fx4 * p34 + fx5 * p35
        m04 = p04 + fx3 * p34 + fx4 * p44 + fx5 * p45
        m05 = p05 + fx3 * p35 + fx4 * p45 + fx5 * p55
        m06 = p06 + fx3 * p36 + fx4 * p46 + fx5 * p56
        m11 = p11 + fy3 * p13 + fy4 * p14 + fy5 * p15
        m12 = p12 + fy3 * p23 + fy4 * p24 + fy5 * p25
        m13 = p13 + fy3 * p33 + fy4 * p34 + fy5 * p35
        m14 = p14 + fy3 * p34 + fy4 * p44 + fy5 * p45
        m15 = p15 + fy3 * p35 + fy4 * p45 + fy5 * p55
        m16 = p16 + fy3 * p36 + fy4 * p46 + fy5 * p56
        m22 = p22 + fz4 * p24
        m23 = p23 + fz4 * p34
        m24 = p24 + fz4 * p44
        m25 = p25 + fz4 * p45
        m26 = p26 + fz4 * p46
        m33 = p33 + f35 * p35
        m34 = p34 + f35 * p45
        m35 = p35 + f35 * p55
        m36 = p36 + f35 * p56
        # M F' + Q: columns x, y, z, yaw and s change; columns v and b are M's (rows v, b: P's).
        n33 = m33 + f35 * m35 + g * g * self._q_gyro * dt + step.rate_var * dt
        pn = [
            m00 + fx3 * m03 + fx4 * m04 + fx5 * m05 + q_pos * dt,
            m01 + fy3 * m03 + fy4 * m04 + fy5 * m05,
            m02 + fz4 * m04,
            m03 + f35 * m05,
            m04,
            m05,
            m06 * f66,
            m11 + fy3 * m13 + fy4 * m14 + fy5 * m15 + q_pos * dt,
            m12 + fz4 * m14,
            m13 + f35 * m15,
            m14,
            m15,
            m16 * f66,
            m22 + fz4 * m24 + self._q_z * dt,
            m23 + f35 * m25,
            m24,
            m25,
            m26 * f66,
            n33,
            m34,
            m35,
            m36 * f66,
            p44 + self._q_v * dt,
            p45,
            p46 * f66,
            p55 + self._q_b * dt,
            p56 * f66,
            p66 * f66 * f66 + self._q_s * dt,
        ]
        # An unknown heading is unknown, not more: keep its variance at most pi^2.
        if n33 > math.pi**2:
            scale = math.pi / math.sqrt(n33)
            for k in _IJ[_YAW]:
                pn[k] *= scale
            pn[_PYAW] *= scale  # the diagonal is in the yaw row and the yaw column
        return xn, pn

    def _correct(
        self, x: _Mean, p: _Cov, meas: _Measurement, gate: float | None
    ) -> tuple[_Mean, _Cov] | None:
        """Kalman update with a direct observation (or the wheels' ``v + s``); None when gated
        out.

        The gate reads the joint Mahalanobis distance; the update then takes the components one
        at a time (the same result for a diagonal noise, without matrix inverses). Each is in
        Joseph form, ``(I - k h') P (I - k h')' + r k k'``, right for any gain, so the gain
        may leave the heading and the bias alone while the heading is unknown.
        """
        idx, values, variances = meas
        if len(idx) == 1:  # the usual case: wheels, height or heading
            i = idx[0]
            if i == _RELEASE:
                p = list(p)
                p[_PVV] += values[0]
                p[_PSS] += values[0]
                p[_PVS] -= values[0]
                return list(x), p
            if i == _WHEELS:
                col = tuple(map(operator.add, _COLUMN[_V](p), _COLUMN[_S](p)))  # P h
                innovation = values[0] - x[_V] - x[_S]
                s = col[_V] + col[_S] + variances[0]
            else:
                col = _COLUMN[i](p)
                innovation = values[0] - x[i]
                if i == _YAW:
                    innovation = wrap_angle(innovation)
                s = col[i] + variances[0]
            d2 = innovation * innovation / s
            if not math.isfinite(d2) or (gate is not None and d2 > gate):
                return None
            steer = i == _YAW or p[_PYAW] <= _YAW_UNKNOWN_VAR
            x, p = self._update_component(x, p, col, s, innovation, steer)
            x[_YAW] = (x[_YAW] + _PI) % _TWO_PI - _PI  # wrap_angle
            return x, p
        nu = [values[j] - x[i] for j, i in enumerate(idx)]
        for j, i in enumerate(idx):
            if i == _YAW:
                nu[j] = wrap_angle(nu[j])
        # Two components (x, y): the 2x2 inverse in closed form.
        i0, i1 = idx
        s00 = p[_IJ[i0][i0]] + variances[0]
        s11 = p[_IJ[i1][i1]] + variances[1]
        s01 = p[_IJ[i0][i1]]
        d2 = (s11 * nu[0] * nu[0] - 2.0 * s01 * nu[0] * nu[1] + s00 * nu[1] * nu[1]) / (
            s00 * s11 - s01 * s01
        )
        if not math.isfinite(d2) or (gate is not None and d2 > gate):
            return None
        free = p[_PYAW] <= _YAW_UNKNOWN_VAR
        for j, i in enumerate(idx):
            innovation = values[j] - x[i]
            if i == _YAW:
                innovation = wrap_angle(innovation)
            col = _COLUMN[i](p)
            x, p = self._update_component(
                x, p, col, col[i] + variances[j], innovation, free or i == _YAW
            )
        x[_YAW] = wrap_angle(x[_YAW])
        return x, p

    @staticmethod
    def _update_component(
        x: _Mean, p: _Cov, c: tuple[float, ...], s: float, innovation: float, steer_heading: bool
    ) -> tuple[_Mean, _Cov]:
        """One scalar update (see :meth:`_correct`): ``c = P h`` and ``s = h' P h + var`` for
        the observation ``h'x``; without ``steer_heading`` the gain leaves the heading and the
        gyro bias alone.

        With ``g = c / s``, the Joseph form's entry (a, b) is
        ``P_ab - k_a c_b - c_a k_b + s k_a k_b``: ``P_ab - c_a g_b`` where the gain ``k`` is
        ``g``, and the same where only one of ``k_a``, ``k_b`` is clipped to zero; where both
        are (the yaw and bias block, heading unknown) it is ``P_ab``. So it is computed in that
        closed form, entry by entry on the upper triangle (a loop over the 28 entries costs
        three times as much in CPython).
        """
        c0, c1, c2, c3, c4, c5, c6 = c
        g0, g1, g2, g3, g4, g5, g6 = c0 / s, c1 / s, c2 / s, c3 / s, c4 / s, c5 / s, c6 / s
        x0, x1, x2, x3, x4, x5, x6 = x
        (p00, p01, p02, p03, p04, p05, p06,
              p11, p12, p13, p14, p15, p16,
                   p22, p23, p24, p25, p26,
                        p33, p34, p35, p36,
                             p44, p45, p46,
                                  p55, p56,
                                       p66) = p  # fmt: skip
        pn = [
            p00 - c0 * g0,
            p01 - c0 * g1,
            p02 - c0 * g2,
            p03 - c0 * g3,
            p04 - c0 * g4,
            p05 - c0 * g5,
            p06 - c0 * g6,
            p11 - c1 * g1,
            p12 - c1 * g2,
            p13 - c1 * g3,
            p14 - c1 * g4,
            p15 - c1 * g5,
            p16 - c1 * g6,
            p22 - c2 * g2,
            p23 - c2 * g3,
            p24 - c2 * g4,
            p25 - c2 * g5,
            p26 - c2 * g6,
            p33 - c3 * g3,
            p34 - c3 * g4,
            p35 - c3 * g5,
            p36 - c3 * g6,
            p44 - c4 * g4,
            p45 - c4 * g5,
            p46 - c4 * g6,
            p55 - c5 * g5,
            p56 - c5 * g6,
            p66 - c6 * g6,
        ]
        if not steer_heading:
            pn[_PYAW], pn[_PYB], pn[_PBB] = p33, p35, p55
            g3 = g5 = 0.0
        return [
            x0 + g0 * innovation,
            x1 + g1 * innovation,
            x2 + g2 * innovation,
            x3 + g3 * innovation,
            x4 + g4 * innovation,
            x5 + g5 * innovation,
            x6 + g6 * innovation,
        ], pn

    def _advance(self, t: float, rate_input: tuple[float, float, float, float]) -> None:
        """Append a step at ``t`` (after the head) with the yaw-rate input over the gap."""
        head = self._steps[-1]
        pitch = self._pitch
        fix_t = self._fix_t
        outage = fix_t is None or t - fix_t > self.settings.slip_outage_after_s
        slip_rate = self._outage_slip_rate if outage else self._slip_rate
        step = _Step(t, *rate_input, math.cos(pitch), math.sin(pitch), slip_rate, head.x, head.p)
        step.x, step.p = self._propagate(head.x, head.p, t - head.t, step)
        self._steps.append(step)
        self._times.append(t)
        self._prune()

    def _prune(self) -> None:
        """Keep one step at or before ``now - history_s`` (the base) and everything after."""
        horizon = self._now - self.settings.history_s
        times = self._times
        n, limit = len(times), self.settings.max_history_steps
        if n < 2 or (times[1] > horizon and n <= limit):
            return  # nothing to cut
        if (n == 2 or times[2] > horizon) and n <= limit + 1:
            cut = 1  # the usual case: a step in, the oldest out (what the search would give)
        else:
            cut = bisect.bisect_right(times, horizon) - 1
            cut = max(cut, n - limit)
            cut = min(cut, n - 1)
        if cut > 0:
            del self._steps[:cut]
            del self._times[:cut]

    def _measure(
        self, t: float, specs: list[_Measurement], gates: list[float] | None
    ) -> list[bool] | None:
        """Apply measurements valid at ``t`` there and re-run the steps after it.

        Each spec is gated by its entry in ``gates`` (None: not gated); a spec after the first
        is tried only if the first was accepted. Returns which were accepted, or None when
        ``t`` lies before the history.
        """
        steps, times = self._steps, self._times
        if t > steps[-1].t + _EPS_S:
            self._advance(t, self._held_input(t))
        i = len(steps) - 1
        if abs(times[i] - t) > _EPS_S:  # not at the head (where encoders meet the IMU)
            i = min(bisect.bisect_left(times, t - _EPS_S), i)
        step = steps[i]
        split = abs(times[i] - t) > _EPS_S
        if split:  # t falls inside step i's interval: a step at t, on step i's inputs
            if i == 0:
                return None
            before = steps[i - 1]
            step = _Step(
                t,
                step.offset,
                step.gain,
                step.gyro_z,
                step.rate_var,
                step.cos_pitch,
                step.sin_pitch,
                step.slip_rate,
                step.x,
                step.p,
            )
            x, p = self._propagate(before.x, before.p, t - before.t, step)
        else:
            x, p = step.x, step.p
        self._prior = (x, p)
        accepted: list[bool] = []
        applied: list[_Measurement] = []
        for k, spec in enumerate(specs):
            out = None
            if k == 0 or accepted[0]:
                out = self._correct(x, p, spec, None if gates is None else gates[k])
            accepted.append(out is not None)
            if out is not None:
                x, p = out
                applied.append(spec)
        if applied:
            if split:
                steps.insert(i, step)
                times.insert(i, t)
            step.meas.extend(applied)
            step.x, step.p = x, p
            if i + 1 < len(steps):
                self._replay(i + 1)
        return accepted

    def _detect_stop(self, t: float, px: float, py: float, var: float) -> None:
        """The stop detector, on a fix at ``t`` just accepted (``self._prior``: the state
        before it). The fix's innovation along the heading, in its standard deviation, feeds
        a two-sided CUSUM; one sum reaching ``slip_release_threshold_sigmas`` means the rover
        has run behind (or ahead of) what its wheels say since the fix where that sum was last
        zero: its speed and slip are freed there (a ``_RELEASE`` measurement, replayed like
        any other) and the steps since are propagated again, re-applying their fixes. Without
        a known heading there is no along-track."""
        s = self.settings
        x, p = self._prior
        if p[_PYAW] > _YAW_UNKNOWN_VAR:
            self._restart_stop_detector(t)
            return
        c, sn = math.cos(x[_YAW]), math.sin(x[_YAW])
        along = (px - x[_X]) * c + (py - x[_Y]) * sn
        spread = c * c * p[_PXX] + 2.0 * c * sn * p[_PXY] + sn * sn * p[_PYY] + var
        z = along / math.sqrt(spread)
        k = s.slip_release_drift_sigmas
        for side, step_z in enumerate((-z, z)):  # behind (a stop going forward), ahead
            g = self._cusum[side] + step_z - k
            if g <= 0.0:
                self._cusum[side], self._cusum_t[side] = 0.0, t
            elif g < s.slip_release_threshold_sigmas:
                self._cusum[side] = g
            else:
                self._count("slip_release")
                onset = max(self._cusum_t[side], self._steps[0].t)
                self._restart_stop_detector(t)
                self._measure(onset, [((_RELEASE,), (s.slip_release_std_m_s**2,), ())], None)
                return

    def _restart_stop_detector(self, t: float) -> None:
        """Both sums to zero, as of the fix (or reset) at ``t``."""
        self._cusum, self._cusum_t = [0.0, 0.0], [t, t]

    def _replay(self, start: int) -> None:
        """Propagate again from step ``start`` to the head, re-applying each step's
        measurements (already accepted: not gated again)."""
        steps = self._steps
        prev = steps[start - 1]
        for step in steps[start:]:
            x, p = self._propagate(prev.x, prev.p, step.t - prev.t, step)
            for meas in step.meas:
                out = self._correct(x, p, meas, None)
                if out is not None:
                    x, p = out
            step.x, step.p = x, p
            prev = step

    def _step_at(self, t: float) -> int:
        """The index of the first step at or after ``t`` (the head if none)."""
        return min(bisect.bisect_left(self._times, t - _EPS_S), len(self._steps) - 1)

    def _rebase_at(self, i: int, x: _Mean, p: _Cov) -> None:
        """A discontinuity at step ``i`` (its state replaced by ``x``, ``p``): nothing before it
        can be re-run, so it becomes the base; the steps after it are propagated again."""
        del self._steps[:i]
        del self._times[:i]
        base = self._steps[0]
        base.meas = []
        base.x, base.p = x, p
        self._replay(1)

    @staticmethod
    def _decorrelate(p: _Cov, i: int, var: float) -> None:
        """Set component ``i``'s variance to ``var`` and its covariances to zero, in place."""
        for ij in _IJ[i]:
            p[ij] = 0.0
        p[_IJ[i][i]] = var

    def _follow(self, t: float, specs: list[_Measurement]) -> None:
        """Give in to a sensor that has disagreed ``reset_after_rejections`` times in a row:
        at its time ``t``, take its values with its variances, uncorrelated."""
        i = self._step_at(t)
        x, p = list(self._steps[i].x), list(self._steps[i].p)
        for ix, values, variances in specs:
            for j, value, var in zip(ix, values, variances, strict=True):
                x[j] = wrap_angle(value) if j == _YAW else value
                self._decorrelate(p, j, var)
        self._rebase_at(i, x, p)

    def _course_init(self, t: float, px: float, py: float) -> None:
        """While the heading is unknown: set it from the course between two accepted fixes
        ``course_init_distance_m`` apart, if the gyro saw the rover turn less than
        ``course_init_max_turn_rad`` in between (the chord then points along the mean heading).

        While unknown, the heading state is the gyro's integral (no measurement steers it), so
        its change between the fixes is the turn, and the offset to the course applies to it.
        """
        i = self._step_at(t)
        at = self._steps[i]
        if at.p[_PYAW] <= _YAW_UNKNOWN_VAR:
            self._anchor = None
            return
        s = self.settings
        yaw_t = at.x[_YAW]
        if self._anchor is None:
            self._anchor = (px, py, yaw_t)
            return
        ax, ay, a_yaw = self._anchor
        distance = math.hypot(px - ax, py - ay)
        if distance < s.course_init_distance_m:
            return
        turn = wrap_angle(yaw_t - a_yaw)
        speed = at.x[_V]
        if abs(turn) > s.course_init_max_turn_rad or abs(speed) < 0.02:
            self._anchor = (px, py, yaw_t)  # turned or stopped: start the chord again
            return
        course = math.atan2(py - ay, px - ax) + (math.pi if speed < 0 else 0.0)
        x, p = list(at.x), list(at.p)
        x[_YAW] = wrap_angle(course + 0.5 * turn)
        # Two fixes' noise across the chord, plus half the turn (the chord's own ambiguity).
        std = 2.0 * math.sqrt(p[_PXX] + p[_PYY]) / distance + 0.5 * abs(turn) + 0.02
        self._decorrelate(p, _YAW, std**2)
        self._anchor = None
        self._count("course_init")
        self._rebase_at(i, x, p)

    # ----------------------------------------------------------------------------- output

    def _output(self, now: float) -> VehicleState:
        head = self._steps[-1]
        xs = head.x
        if now > head.t and math.isfinite(now) and math.isfinite(head.t):
            # Extrapolate the mean on the head's inputs, at most max_reading_age_s.
            dt = min(now - head.t, self.settings.max_reading_age_s)
            xs = self._mean(xs, dt, head, head.p[_PYAW] <= _YAW_UNKNOWN_VAR)
        v, yaw, bias = xs[_V], xs[_YAW], xs[_B]
        pitch = self._pitch
        cp = math.cos(pitch)
        gyro = self._gyro if self._gyro is not None else (*self._tilt_bias, bias)
        return VehicleState(
            time_s=now if math.isfinite(now) else 0.0,
            position_m=(xs[_X], xs[_Y], xs[_Z]),
            velocity_world_m_s=(
                v * cp * math.cos(yaw),
                v * cp * math.sin(yaw),
                -v * math.sin(pitch),
            ),
            velocity_body_m_s=(v, 0.0, 0.0),
            angular_velocity_body_rad_s=(
                gyro[0] - self._tilt_bias[0],
                gyro[1] - self._tilt_bias[1],
                gyro[2] - bias,
            ),
            roll_rad=self._roll,
            pitch_rad=pitch,
            yaw_rad=(yaw + _PI) % _TWO_PI - _PI,  # wrap_angle
            wheel_speeds_rad_s=self._wheels,
            wheel_torques_nm=self._torques,
        )
