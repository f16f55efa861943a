"""``ppmc-train``: Stable-Baselines3 on ``ppmc/Clover-v0`` from a YAML config (RL Zoo style).

A run folder holds everything needed to audit and resume the run::

    RUN/config.yaml        the resolved config (defaults filled in)
    RUN/git_rev.txt        the source revision it ran from
    RUN/checkpoints/       model_<steps>_steps.zip (+ vecnormalize_<steps>_steps.pkl)
    RUN/checkpoints.jsonl  one line per checkpoint: steps and training wall time when written
    RUN/best_model.zip     the best model of the periodic evaluations
    RUN/final_model.zip    the model at the end of training
    RUN/evaluations.jsonl  one line per periodic evaluation (steps, wall time, success rate)
    RUN/tb/                TensorBoard logs
"""

from __future__ import annotations

import collections
import contextlib
import json
import math
import os
import re
import subprocess
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import yaml

from sim_vehicle.terrain import map_params
from trainer.env import FAILURES, CloverPpmcEnv, PpmcSettings
from trainer.evaluate import PAPER_CASES, run_trial
from trainer.reflex import FIRST_LAYER, StallReflex, fit_stall_reflex, visited_observations
from trainer.saturation import desaturate_actor

ALGOS = ("ppo", "a2c", "sac", "td3", "acktr")


@dataclass(frozen=True)
class TrainConfig:
    """A training run; every field can be set in the YAML config."""

    algo: str = "ppo"
    seed: int = 1
    total_timesteps: int = 1_000_000
    """0: no training, only the model as initialized (``init_from``, ``stall_reflex``,
    ``desaturate_steps``) saved."""
    n_envs: int = 0  # 0: two envs per CPU core
    rollout_workers: int = 0
    """0: SB3's ``SubprocVecEnv``, one process per env, stepping in lockstep with the policy in
    the main process. N (PPO, A2C, ACKTR): N processes that share the envs and each run whole
    rollouts with a copy of the actor (``trainer.rollouts``), the same algorithm without a
    message per step; 1.4-1.8x the training throughput of 0 on the 2-core machine (README,
    Benchmarks)."""
    env: PpmcSettings = field(default_factory=PpmcSettings)
    hyperparams: dict[str, Any] = field(default_factory=dict)
    net_arch: tuple[int, ...] = (80, 80, 80, 80, 80)
    activation: str = "tanh"
    normalize_reward: bool = True
    checkpoint_every_steps: int = 100_000
    eval_every_steps: int = 100_000
    eval_cases: tuple[str, ...] = ("1", "2", "3", "4")
    eval_trials: int = 1
    init_from: str | None = None
    """Fine-tuning: the weights this run starts from, an SB3 zip of the same config (all of the
    model) or an exported ONNX policy (the actor only: see :func:`init_actor_from_onnx`)."""
    init_action_std: float | None = None
    """Fine-tuning: the Gaussian policy's action std after loading ``init_from`` (PPO, A2C,
    ACKTR; it goes on being learned). A std learned early (about 0.5) hides the stalls the
    deterministic policy drives into: such noise breaks them, so training hardly ever meets
    them (models/clover_ppmc.md, "Why the deterministic policy stalls")."""
    low_noise_from_steps: int = 0
    """From this many steps on (0: never), the Gaussian policy's action std is ``low_noise_std``
    (set once; it goes on being learned): the low-noise phase that the shipped weights got in
    fine-tuning runs (stages 5-7, ``init_action_std``), in the same run (PPO, A2C, ACKTR)."""
    low_noise_std: float = 0.1
    critic_warmup_steps: int = 0
    """Steps at the start during which only the value function learns (PPO, A2C, ACKTR): a
    policy started from ONNX has a fresh critic, whose first advantages are noise that would
    otherwise push a good policy around."""
    stall_reflex: StallReflex | None = None
    """Fine-tuning an ``ego-21`` policy: fit a stall reflex into its weights before training
    (``trainer.reflex``; a mapping of :class:`StallReflex` fields in YAML)."""
    desaturate_steps: int = 0
    """Fine-tuning: fit the actor for this many steps (on states its deterministic policy visits)
    so that its means lie inside the action bounds, acting as before; done after
    ``stall_reflex``. RL's noise cannot move an action whose mean lies far beyond the clip
    (``trainer.saturation``)."""
    train_maps: tuple[str, ...] = ()
    """Maps the training envs run on, env i on ``train_maps[i % len]`` (domain randomization over
    terrain); empty: every env on ``env.map``. One map per env because building a heightfield
    costs about a second, too much for every episode."""
    eval_maps: tuple[str, ...] = ()
    """Maps of the periodic evaluation (model selection); empty: ``env.map``. Keep the test
    maps out of it, or the best model is chosen on the test set."""

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ValueError(f"algo must be one of {', '.join(ALGOS)}, got {self.algo!r}")
        for name in ("critic_warmup_steps", "desaturate_steps", "low_noise_from_steps"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.total_timesteps < 0:
            raise ValueError(f"total_timesteps must be >= 0, got {self.total_timesteps}")
        for name in ("checkpoint_every_steps", "eval_every_steps"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.n_envs < 0:
            raise ValueError(f"n_envs must be >= 0, got {self.n_envs}")
        if not 0 <= self.rollout_workers <= self.num_envs:
            raise ValueError(
                f"rollout_workers must be in 0..{self.num_envs} (the envs), "
                f"got {self.rollout_workers}"
            )
        if self.rollout_workers and self.algo not in ("ppo", "a2c", "acktr"):
            raise ValueError("rollout_workers needs an on-policy algo: ppo, a2c or acktr")
        if self.activation not in ("tanh", "relu"):
            raise ValueError(f"activation must be tanh or relu, got {self.activation!r}")
        unknown = [c for c in self.eval_cases if c not in PAPER_CASES]
        if unknown:
            raise ValueError(f"unknown eval case(s) {unknown}; known: {sorted(PAPER_CASES)}")
        for name in (*self.train_maps, *self.eval_maps):
            map_params(name)  # raises for an unknown map
        for name in ("init_action_std", "low_noise_std"):
            std = getattr(self, name)
            if std is not None and not (
                isinstance(std, int | float) and math.isfinite(std) and std > 0
            ):
                raise ValueError(f"{name} must be a positive number, got {std!r}")
        std = self.init_action_std
        # Settings of the Gaussian actor-critic policies only; (name, in use, needs init_from).
        onnx_init = self.init_from is not None and self.init_from.endswith(".onnx")
        for name, used, needs_init in (
            ("init_action_std", std is not None, True),
            ("stall_reflex", self.stall_reflex is not None, True),
            ("desaturate_steps", self.desaturate_steps > 0, True),
            ("critic_warmup_steps", self.critic_warmup_steps > 0, False),
            ("low_noise_from_steps", self.low_noise_from_steps > 0, False),
            ("init_from an ONNX policy", onnx_init, False),
        ):
            no_init = needs_init and self.init_from is None
            if used and (no_init or self.algo not in ("ppo", "a2c", "acktr")):
                needs = "init_from and " if needs_init else ""
                raise ValueError(f"{name} needs {needs}algo ppo, a2c or acktr")

    @property
    def num_envs(self) -> int:
        return self.n_envs or 2 * (os.cpu_count() or 1)

    @classmethod
    def load(cls, path: str | Path) -> TrainConfig:
        try:
            raw = yaml.safe_load(Path(path).read_text()) or {}
        except (OSError, yaml.YAMLError) as exc:
            raise ValueError(f"cannot read config {path}: {exc}") from None
        if not isinstance(raw, dict):
            raise ValueError(f"config {path} must be a mapping of settings")
        unknown = set(raw) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"config {path}: unknown key(s) {', '.join(sorted(unknown))}")
        raw["env"] = PpmcSettings.from_kwargs(**(raw.get("env") or {}))
        if isinstance(raw.get("stall_reflex"), dict):
            reflex = raw["stall_reflex"]
            if "action" in reflex:
                reflex["action"] = tuple(float(a) for a in reflex["action"])
            try:
                raw["stall_reflex"] = StallReflex(**reflex)
            except TypeError as exc:
                raise ValueError(f"config {path}: stall_reflex: {exc}") from None
        for key in ("net_arch", "eval_cases", "train_maps", "eval_maps"):
            if key in raw:
                raw[key] = tuple(int(v) if key == "net_arch" else str(v) for v in raw[key])
        try:
            return cls(**raw)
        except TypeError as exc:
            raise ValueError(f"config {path}: {exc}") from None

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["env"] = self.env.to_dict()
        if self.stall_reflex is not None:
            d["stall_reflex"]["action"] = list(self.stall_reflex.action)
        d["net_arch"] = list(self.net_arch)
        for key in ("eval_cases", "train_maps", "eval_maps"):
            d[key] = list(getattr(self, key))
        return d

    def env_settings(self, rank: int) -> PpmcSettings:
        """The settings of training env ``rank``."""
        if not self.train_maps:
            return self.env
        return replace(self.env, map=self.train_maps[rank % len(self.train_maps)])


def git_revision() -> str:
    here = Path(__file__).resolve().parent
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain"], cwd=here, capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return rev + ("-dirty" if dirty else "")


def _algo_class(name: str) -> Any:
    """The algorithm; the on-policy ones collect from ``RolloutWorkers`` when given them, and
    PPO updates its actor and critic on two threads (``trainer.ppo_update``)."""
    import stable_baselines3 as sb3

    from trainer.rollouts import with_worker_rollouts

    if name == "acktr":
        from trainer.acktr import ACKTR

        return with_worker_rollouts(ACKTR)
    if name == "ppo":
        from trainer.ppo_update import ParallelUpdatePPO

        return with_worker_rollouts(ParallelUpdatePPO)
    cls = getattr(sb3, name.upper())
    return with_worker_rollouts(cls) if name == "a2c" else cls


def _schedule(value: Any) -> Any:
    """RL Zoo style: ``lin_3e-4`` decays linearly from 3e-4 to 0."""
    if isinstance(value, str) and value.startswith("lin_"):
        start = float(value[4:])
        return lambda progress_remaining: progress_remaining * start
    return value


def make_vec_env(settings: list[PpmcSettings], seed: int, rollout_workers: int = 0) -> Any:
    """One monitored env per entry of ``settings``, env i seeded ``seed + i``; in
    ``rollout_workers`` processes (``TrainConfig.rollout_workers``) or SB3's usual way (0)."""
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    from trainer.rollouts import RolloutWorkers

    def thunk(rank: int) -> Any:
        def make() -> Any:
            env = Monitor(CloverPpmcEnv(settings[rank]), info_keywords=("is_success",))
            env.reset(seed=seed + rank)
            return env

        return make

    fns = [thunk(i) for i in range(len(settings))]
    if rollout_workers:
        return RolloutWorkers(fns, rollout_workers, seed=seed)
    if len(fns) == 1:
        return DummyVecEnv(fns)
    return SubprocVecEnv(fns, start_method="forkserver")


def new_model(config: TrainConfig, venv: Any, tensorboard_log: str | None = None) -> Any:
    """A fresh ``config.algo`` model on ``venv``: the config's network, hyperparameters and
    seed, and reward normalization around ``venv`` if the config asks for it. ``ppmc-train``
    and ``benchmarks/acktr_vs_ppo.py`` both build their models here, so they train the same."""
    import torch
    from stable_baselines3.common.vec_env import VecNormalize

    if config.normalize_reward:
        gamma = float(config.hyperparams.get("gamma", 0.99))
        venv = VecNormalize(venv, norm_obs=False, norm_reward=True, gamma=gamma)
    act = torch.nn.Tanh if config.activation == "tanh" else torch.nn.ReLU
    arch = list(config.net_arch)
    policy_kwargs: dict[str, Any] = {"activation_fn": act}
    policy_kwargs["net_arch"] = (
        {"pi": arch, "vf": arch} if config.algo in ("ppo", "a2c", "acktr") else arch
    )
    return _algo_class(config.algo)(
        "MlpPolicy",
        venv,
        seed=config.seed,
        verbose=0,
        policy_kwargs=policy_kwargs,
        tensorboard_log=tensorboard_log,
        **{k: _schedule(v) for k, v in config.hyperparams.items()},
    )


def checkpoints(run: Path) -> list[tuple[int, Path]]:
    """The run's checkpoints, ``(steps, model zip)`` in step order."""
    found = []
    for path in (run / "checkpoints").glob("model_*_steps.zip"):
        match = re.fullmatch(r"model_(\d+)_steps\.zip", path.name)
        if match:
            found.append((int(match.group(1)), path))
    return sorted(found)


def _last_checkpoint(run: Path) -> tuple[Path, Path | None, int] | None:
    if not (found := checkpoints(run)):
        return None
    steps, path = found[-1]
    norm = run / "checkpoints" / f"model_vecnormalize_{steps}_steps.pkl"
    return path, norm if norm.exists() else None, steps


def train(
    config: TrainConfig,
    out: Path,
    resume: bool = False,
    progress: bool = True,
    callbacks: Sequence[Any] = (),
) -> Path:
    """Train per ``config`` into run folder ``out``; returns the path of the final model.
    ``callbacks``: SB3 callbacks to run before the run's own (the throughput benchmark pauses
    training with one to measure the physics limit between iterations)."""
    import torch
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback
    from stable_baselines3.common.vec_env import VecNormalize

    started = time.perf_counter()
    torch.set_num_threads(1)
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.yaml").write_text(yaml.safe_dump(config.to_dict(), sort_keys=False))
    (out / "git_rev.txt").write_text(git_revision() + "\n")
    n_envs = config.num_envs
    settings = [config.env_settings(i) for i in range(n_envs)]
    venv = make_vec_env(settings, config.seed, config.rollout_workers)
    cls = _algo_class(config.algo)
    last = _last_checkpoint(out) if resume else None
    if resume and last is None:
        raise ValueError(f"--resume: no checkpoint in {out / 'checkpoints'}")
    if last is not None:
        model_path, norm_path, _ = last
        if norm_path is not None:
            venv = VecNormalize.load(str(norm_path), venv)
        model = cls.load(model_path, env=venv, tensorboard_log=str(out / "tb"))
        print(f"resuming from {model_path.name} ({model.num_timesteps} steps)")
        wall_s_before = checkpoint_wall_times(out).get(last[2])
    else:
        wall_s_before = 0.0
        (out / "checkpoints.jsonl").unlink(missing_ok=True)  # a fresh run's times only
        if config.init_from is not None and not Path(config.init_from).is_file():
            raise ValueError(f"init_from: no model at {config.init_from}")
        model = new_model(config, venv, tensorboard_log=str(out / "tb"))
        if config.init_from is not None:
            if config.init_from.endswith(".onnx"):
                init_actor_from_onnx(model.policy, config.init_from, config.env)
            else:
                model.set_parameters(config.init_from, exact_match=True, device="cpu")
            print(f"initialized from {config.init_from}")
            if config.init_action_std is not None:
                with torch.no_grad():
                    model.policy.log_std.fill_(math.log(config.init_action_std))
            if config.stall_reflex is not None:
                obs = visited_observations(model.policy, config.env, 4000, seed=config.seed)
                fit = fit_stall_reflex(model.policy, config.env.layout, obs, config.stall_reflex)
                print("stall reflex fitted: " + ", ".join(f"{k} {v:.3g}" for k, v in fit.items()))
            if config.desaturate_steps:
                obs = visited_observations(model.policy, config.env, 10000, seed=config.seed + 1)
                steps = config.desaturate_steps
                fit = desaturate_actor(model.policy, config.env.layout, obs, steps)
                print("actor desaturated: " + ", ".join(f"{k} {v:.3g}" for k, v in fit.items()))

    evaluator = _PeriodicEval(config, out, BaseCallback, resumed=last is not None)
    save_freq = max(1, config.checkpoint_every_steps // n_envs)
    everything = CallbackList(
        [
            *callbacks,
            CheckpointCallback(
                save_freq=save_freq,
                save_path=str(out / "checkpoints"),
                name_prefix="model",
                save_vecnormalize=True,
            ),
            _CheckpointTimes(BaseCallback, save_freq, out, started, wall_s_before),
            evaluator,
            _EpisodeOutcomes(BaseCallback),
            _CriticWarmup(BaseCallback, config.critic_warmup_steps),
            _LowNoise(BaseCallback, config.low_noise_from_steps, config.low_noise_std),
            _TimeSplit(BaseCallback),
        ]
    )
    remaining = config.total_timesteps - model.num_timesteps
    if remaining > 0:
        model.learn(
            total_timesteps=remaining,
            callback=everything,
            progress_bar=progress,
            reset_num_timesteps=last is None,
            tb_log_name=config.algo,
        )
    final = out / "final_model.zip"
    model.save(final)
    if isinstance(model.get_env(), VecNormalize):
        model.get_env().save(str(out / "vecnormalize.pkl"))
    venv.close()
    return final


ACTOR_PREFIXES = ("mlp_extractor.policy_net.", "action_net.", "log_std")
"""The parameters of an SB3 ActorCriticPolicy that make up the actor (what ppmc-export keeps)."""


def init_actor_from_onnx(policy: Any, path: str | Path, env: PpmcSettings) -> None:
    """Load an exported policy's actor weights into ``policy`` (the critic stays fresh).

    The ONNX initializers keep SB3's parameter names (``policy.<name>``). The first layer's
    columns are matched by observation field name, and fields the ONNX model's layout lacks get
    zero weights: a model trained on ``ego-20`` starts an ``ego-21`` run acting exactly as it
    did, and learns what to do with the new input. Refuses what would change the policy
    silently: another network shape, a dropped field, observation normalization, another
    action mapping or control period.
    """
    import onnx
    import torch
    from onnx import numpy_helper

    from protocols.contract import PolicyContract, get_layout

    proto = onnx.load(str(path))
    meta = {p.key: p.value for p in proto.metadata_props}
    try:
        source = PolicyContract.from_metadata(meta)
    except ValueError as error:
        raise ValueError(f"init_from {path}: {error}") from None
    if source.control_period_s != env.physics.control_period_s or (
        source.action.max_wheel_speed_rad_s != env.physics.max_wheel_speed_rad_s
    ):
        raise ValueError(f"init_from {path}: its control period or wheel speed differ from env's")
    weights = {
        i.name.removeprefix("policy."): numpy_helper.to_array(i)
        for i in proto.graph.initializer
        if i.name.startswith("policy.")
    }
    if {"mean", "std"} & {i.name for i in proto.graph.initializer}:
        raise ValueError(f"init_from {path}: observation normalization is not supported")
    state = policy.state_dict()
    actor = [k for k in state if k.startswith(ACTOR_PREFIXES)]
    old = [f.name for f in source.layout.fields]
    new = [f.name for f in get_layout(env.layout).fields]
    dropped = sorted(set(old) - set(new))
    if dropped:
        raise ValueError(f"init_from {path}: layout {env.layout!r} lacks input(s) {dropped}")
    loaded = {}
    for key in actor:
        if key not in weights:
            raise ValueError(f"init_from {path}: no {key!r}; not an SB3 policy of this net_arch")
        value = torch.as_tensor(weights[key].copy())
        if key == FIRST_LAYER and value.shape[1:] == (len(old),):
            columns = torch.zeros(value.shape[0], len(new))
            for i, name in enumerate(old):
                columns[:, new.index(name)] = value[:, i]
            value = columns
        if value.shape != state[key].shape:
            raise ValueError(
                f"init_from {path}: {key} has shape {tuple(value.shape)}, this config's "
                f"network needs {tuple(state[key].shape)}"
            )
        loaded[key] = value
    policy.load_state_dict(loaded, strict=False)


def _CriticWarmup(base: Any, steps: int) -> Any:
    """A callback that keeps the actor's parameters frozen for the first ``steps`` steps."""

    class CriticWarmup(base):  # type: ignore[misc]
        def _set_actor_trainable(self, trainable: bool) -> None:
            for name, param in self.model.policy.named_parameters():
                if name.startswith(ACTOR_PREFIXES):
                    param.requires_grad_(trainable)

        def _on_training_start(self) -> None:
            self.frozen = self.num_timesteps < steps
            if self.frozen:
                self._set_actor_trainable(False)

        def _on_rollout_start(self) -> None:
            if self.frozen and self.num_timesteps >= steps:
                self._set_actor_trainable(True)
                self.frozen = False

        def _on_step(self) -> bool:
            return True

    return CriticWarmup()


def checkpoint_wall_times(run: Path) -> dict[int, float | None]:
    """Steps -> training wall time (s) when that checkpoint was written, from
    ``RUN/checkpoints.jsonl`` (empty for a run without one)."""
    path = run / "checkpoints.jsonl"
    if not path.exists():
        return {}
    times: dict[int, float | None] = {}
    for line in path.read_text().splitlines():
        with contextlib.suppress(json.JSONDecodeError, KeyError, TypeError):
            entry = json.loads(line)
            times[int(entry["steps"])] = entry["wall_s"]
    return times


def _CheckpointTimes(
    base: Any, save_freq: int, out: Path, started: float, wall_s_before: float | None
) -> Any:
    """A callback that appends ``{"steps", "wall_s"}`` to ``RUN/checkpoints.jsonl`` whenever
    the checkpoint callback before it saves: the time from the start of training to each
    checkpoint, which the time-to-360 benchmark reports (benchmarks/time_to_360.py). A resumed
    run goes on from the wall time of the checkpoint it resumed (the pause does not count, the
    restart does); ``None`` where that is unknown."""

    class CheckpointTimes(base):  # type: ignore[misc]
        def _on_step(self) -> bool:
            if self.n_calls % save_freq == 0:
                elapsed = time.perf_counter() - started
                wall_s = None if wall_s_before is None else round(wall_s_before + elapsed, 1)
                with open(out / "checkpoints.jsonl", "a") as f:
                    f.write(json.dumps({"steps": self.num_timesteps, "wall_s": wall_s}) + "\n")
            return True

    return CheckpointTimes()


def _LowNoise(base: Any, steps: int, std: float) -> Any:
    """A callback that sets the policy's action std to ``std`` at the first rollout after
    ``steps`` steps (``TrainConfig.low_noise_from_steps``; never for 0): a whole rollout and its
    log-probabilities come from one std. A run resumed past ``steps`` has it in its checkpoint
    already; one resumed at exactly ``steps`` does not, since that checkpoint was written at the
    end of a step, before the next rollout began."""

    class LowNoise(base):  # type: ignore[misc]
        def _on_training_start(self) -> None:
            self.done = steps == 0 or self.num_timesteps > steps

        def _on_rollout_start(self) -> None:
            if not self.done and self.num_timesteps >= steps:
                import torch

                with torch.no_grad():
                    self.model.policy.log_std.fill_(math.log(std))
                self.done = True

        def _on_step(self) -> bool:
            return True

    return LowNoise()


OUTCOMES = ("success", "timeout", *FAILURES)


def _EpisodeOutcomes(base: Any, window: int = 100) -> Any:
    """A callback that logs how the last ``window`` training episodes ended
    (``rollout/outcome_stuck`` ...): the success rate alone does not say which fail criterion
    the stochastic policy meets, and that decides what to change."""

    class EpisodeOutcomes(base):  # type: ignore[misc]
        def __init__(self) -> None:
            super().__init__()
            self.recent: collections.deque[str] = collections.deque(maxlen=window)

        def _on_step(self) -> bool:
            for done, info in zip(self.locals["dones"], self.locals["infos"], strict=True):
                if done:
                    failure = info.get("failure")
                    self.recent.append(
                        "success" if info.get("is_success") else failure or "timeout"
                    )
            return True

        def _on_rollout_end(self) -> None:
            if self.recent:
                for name in OUTCOMES:
                    share = sum(o == name for o in self.recent) / len(self.recent)
                    self.logger.record(f"rollout/outcome_{name}", share)

    return EpisodeOutcomes()


def _TimeSplit(base: Any) -> Any:
    """A callback that logs the wall time of each rollout (``time/rollout_s``: stepping the envs
    and the policy, periodic evaluations included) and of the update before it
    (``time/update_s``), so a run's log says whether the env workers or the algorithm set the
    pace (benchmarks/training_throughput.py reads them)."""

    class TimeSplit(base):  # type: ignore[misc]
        def _on_training_start(self) -> None:
            self.started = 0.0
            self.ended: float | None = None

        def _on_rollout_start(self) -> None:
            self.started = time.perf_counter()
            if self.ended is not None:
                self.logger.record("time/update_s", self.started - self.ended)

        def _on_rollout_end(self) -> None:
            self.ended = time.perf_counter()
            self.logger.record("time/rollout_s", self.ended - self.started)

        def _on_step(self) -> bool:
            return True

    return TimeSplit()


def _PeriodicEval(config: TrainConfig, out: Path, base: Any, resumed: bool = False) -> Any:
    """A callback that drives the fixed eval cases (deterministic) and keeps the best model.

    A resumed run goes on from the run's ``evaluations.jsonl``: the best so far is the one to
    beat (else its first evaluation would replace a better best model), evaluation steps
    already done are not repeated, and ``wall_s`` counts on from the last record (the time
    from the start of training to a model is what the model card reports; the time after the
    last record until the run stopped is not counted).

    Built as a closure over SB3's BaseCallback so that importing this module needs no SB3.
    """

    class PeriodicEval(base):  # type: ignore[misc]
        def __init__(self) -> None:
            super().__init__()
            maps = config.eval_maps or (config.env.map,)
            # The training physics without the friction randomization: fixed cases, fixed world.
            self.envs = [
                CloverPpmcEnv(replace(config.env, map=m, wheel_friction_range=())) for m in maps
            ]
            self.next_at = config.eval_every_steps
            self.best = (-1.0, -math.inf)
            self.started = time.monotonic()
            log = out / "evaluations.jsonl"
            if resumed and log.is_file():
                for record in map(json.loads, log.read_text().splitlines()):
                    self.best = max(self.best, (record["success_rate"], -record["mean_time_s"]))
                    self.next_at = record["steps"] + config.eval_every_steps
                    self.started = time.monotonic() - record["wall_s"]

        def _on_step(self) -> bool:
            if self.num_timesteps < self.next_at:
                return True
            self.next_at = self.num_timesteps + config.eval_every_steps

            def policy(obs: Any) -> Any:
                return self.model.predict(obs, deterministic=True)[0]

            trials = [
                run_trial(env, policy, case, PAPER_CASES[case], seed)
                for env in self.envs
                for case in config.eval_cases
                for seed in range(config.eval_trials)
            ]
            rate = sum(t.success for t in trials) / len(trials)
            speed = -sum(t.time_s for t in trials) / len(trials)
            record = {
                "steps": self.num_timesteps,
                "wall_s": round(time.monotonic() - self.started, 1),
                "success_rate": rate,
                "mean_time_s": -speed,
                "failures": [f"{t.map}/{t.case}: {t.failure}" for t in trials if not t.success],
            }
            with (out / "evaluations.jsonl").open("a") as fh:
                fh.write(json.dumps(record) + "\n")
            self.logger.record("eval/success_rate", rate)
            if (rate, speed) > self.best:
                self.best = (rate, speed)
                self.model.save(out / "best_model.zip")
                env = self.model.get_env()
                if hasattr(env, "save"):
                    env.save(str(out / "best_vecnormalize.pkl"))
            return True

    return PeriodicEval()
