"""The evaluation protocol (the paper's Table II made precise) and the spec of one evaluation.

A trial drives one test case on one map from the origin: its seed sets the start heading
(uniform in [-pi, pi)) and a few centimetres of start jitter; the policy acts deterministically.
Each leg's time budget is max(100 s, 2 x leg length / top speed) (``trainer.env.leg_budgets_s``).
SPL follows Anderson et al. 2018 with the straight-line path origin -> waypoint 1 -> waypoint 2.
An evaluation (``EvalSpec``) is every test case on every map, N trials each, trial seeds counted
up from a base seed.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from sim_vehicle.profiles import DEFAULT_PROFILE, PerturbationValue, Profile, get_profile
from sim_vehicle.settings import SimSettings
from sim_vehicle.terrain import map_params
from trainer.env import CloverPpmcEnv, PpmcSettings

Policy = Callable[[npt.NDArray[np.float32]], npt.NDArray[np.float32]]
Waypoint = tuple[float, float]
Cases = dict[str, tuple[Waypoint, ...]]

# The paper's four test cases: intermediate then final waypoint, metres ENU from the origin.
PAPER_CASES: Cases = {
    "1": ((12.0, 7.0), (-12.0, 7.0)),
    "2": ((-10.0, -10.0), (10.0, 10.0)),
    "3": ((7.0, -1.0), (-7.0, 9.0)),
    "4": ((0.0, 8.0), (3.0, 10.0)),
}
Perturbations = tuple[tuple[str, PerturbationValue], ...]
START_JITTER_M = 0.03
STUCK_TIME_S = 2.0
"""A trial stalled this long fails, as the runtime's stuck failsafe would stop the vehicle
(the paper's protocol has no such criterion: ``ppmc-eval --stuck-time 0`` is that protocol)."""


@dataclass(frozen=True)
class TrialResult:
    case: str
    map: str
    seed: int
    success: bool
    failure: str | None
    time_s: float
    path_length_m: float
    shortest_m: float
    waypoints_reached: int
    path_xyz_m: list[tuple[float, float, float]] = field(repr=False)
    recoveries: int = 0  # stall recovery maneuvers (protocols.recovery) the trial needed

    @property
    def spl(self) -> float:
        if not self.success:
            return 0.0
        return self.shortest_m / max(self.path_length_m, self.shortest_m)


def trial_start(seed: int) -> tuple[float, tuple[float, float]]:
    """Start heading and jittered start position of trial ``seed`` (same for every policy)."""
    rng = np.random.default_rng([2024, seed])
    yaw = float(rng.uniform(-math.pi, math.pi))
    jx, jy = rng.uniform(-START_JITTER_M, START_JITTER_M, 2)
    return yaw, (float(jx), float(jy))


def run_trial(
    env: CloverPpmcEnv,
    policy: Policy,
    case: str,
    waypoints: Sequence[Waypoint],
    seed: int,
) -> TrialResult:
    yaw, start = trial_start(seed)
    obs, info = env.reset(
        seed=seed, options={"waypoints": list(waypoints), "yaw_rad": yaw, "start_xy_m": start}
    )
    path = [info["position_m"]]
    while True:
        obs, _, terminated, truncated, info = env.step(policy(obs))
        path.append(info["position_m"])
        if terminated or truncated:
            break
    xy = np.asarray(path)[:, :2]
    length = float(np.sum(np.hypot(*np.diff(xy, axis=0).T)))
    legs = zip([start, *waypoints[:-1]], waypoints, strict=True)
    shortest = sum(math.dist(a, b) for a, b in legs)
    return TrialResult(
        case=case,
        map=env.settings.map,
        seed=seed,
        success=bool(info["is_success"]),
        failure=info["failure"] or (None if info["is_success"] else "timeout"),
        time_s=env.elapsed_s,
        path_length_m=length,
        shortest_m=shortest,
        waypoints_reached=int(info["goal_index"]),
        path_xyz_m=[tuple(p) for p in path],
        recoveries=info["recoveries"],
    )


def summarize(trials: Sequence[TrialResult]) -> dict[str, Any]:
    """One results row for the trials of one (case, map)."""
    ok = [t for t in trials if t.success]
    return {
        "case": trials[0].case,
        "map": trials[0].map,
        "trials": len(trials),
        "successes": len(ok),
        "success_rate": len(ok) / len(trials),
        "spl": float(np.mean([t.spl for t in trials])),
        "mean_time_s": float(np.mean([t.time_s for t in ok])) if ok else None,
        "failures": sorted({t.failure for t in trials if t.failure}),
        "recoveries": sum(t.recoveries for t in trials),
    }


def evaluation_settings(
    base: PpmcSettings,
    map_name: str,
    stuck_time_s: float = STUCK_TIME_S,
    sim_profile: str = DEFAULT_PROFILE,
    perturb: Perturbations = (),
) -> PpmcSettings:
    """The protocol's env settings: the policy's layout and reward, the given map, CLOVER's
    default physics (whatever the policy was trained with) in the given profile with its
    perturbations, no start jitter from the env, no friction randomization, and the stuck
    criterion of the protocol (not the one the policy was trained with)."""
    return replace(
        base,
        map=str(map_name),
        physics=SimSettings(),
        start_jitter_m=0.0,
        wheel_friction_range=(),
        randomize={},
        stuck_time_s=stuck_time_s,
        sim_profile=sim_profile,
        perturb=dict(perturb),
    )


@dataclass(frozen=True)
class EvalSpec:
    """One evaluation: MODEL on every case on every map, ``trials`` trials each with the seeds
    ``seed`` .. ``seed + trials - 1``, and the stuck criterion and stall recovery to run with."""

    model: str
    maps: tuple[str, ...] = ("1", "2", "3")
    trials: int = 30
    seed: int = 0
    cases: tuple[tuple[str, tuple[tuple[float, float], ...]], ...] = tuple(PAPER_CASES.items())
    stuck_time_s: float = STUCK_TIME_S
    recovery: bool = True  # run the stall recovery the model names; False: the policy alone
    sim_profile: str = DEFAULT_PROFILE
    perturb: Perturbations = ()  # (key, value) pairs of sim_vehicle.profiles' perturbations

    def __post_init__(self) -> None:
        if self.trials < 1:
            raise ValueError(f"--trials must be >= 1, got {self.trials}")
        checked = self.profile.perturbations
        object.__setattr__(self, "perturb", tuple(checked.items()))
        for m in self.maps:
            map_params(m)
        if not self.cases:
            raise ValueError("no test cases")
        if not (self.stuck_time_s >= 0 and math.isfinite(self.stuck_time_s)):
            raise ValueError(f"--stuck-time must be >= 0, got {self.stuck_time_s}")

    @property
    def profile(self) -> Profile:
        """The world the trials run in: the named profile with the perturbations applied."""
        return get_profile(self.sim_profile).apply(dict(self.perturb))


def load_cases(path: Path) -> Cases:
    """A cases file: JSON ``{"name": [[x1, y1], [x2, y2], ...], ...}`` in metres ENU."""
    try:
        raw = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"cannot read cases file {path}: {exc}") from None
    if not isinstance(raw, dict) or not raw:
        raise ValueError(f"{path}: expected an object of case name -> list of [x, y] waypoints")
    cases: Cases = {}
    for name, wps in raw.items():
        try:
            pts = tuple((float(x), float(y)) for x, y in wps)
        except (TypeError, ValueError):
            raise ValueError(f"{path}: case {name!r} must be a list of [x, y] pairs") from None
        if not pts or not all(np.isfinite(pts).flatten()):
            raise ValueError(f"{path}: case {name!r} needs finite waypoints")
        cases[str(name)] = pts
    return cases
