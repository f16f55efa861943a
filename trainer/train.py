"""``ppmc-train``: Stable-Baselines3 on ``ppmc/Clover-v0`` from a YAML config (RL Zoo style).

The config is a :class:`trainer.config.TrainConfig`; the callbacks the run adds are in
``trainer.callbacks``, starting from trained weights in ``trainer.finetune``. A run folder holds
everything needed to audit and resume the run::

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

import contextlib
import json
import re
import subprocess
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml

from trainer.config import TrainConfig
from trainer.env import CloverPpmcEnv, PpmcSettings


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
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback
    from stable_baselines3.common.vec_env import VecNormalize

    from trainer.callbacks import (
        CheckpointTimes,
        CriticWarmup,
        EpisodeOutcomes,
        LowNoise,
        PeriodicEval,
        StallReflexAt,
        TimeSplit,
    )
    from trainer.finetune import init_model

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
        init_model(model, config)

    # Built before the list's callbacks (its eval envs first), an order training depends on.
    evaluator = PeriodicEval(config, out, resumed=last is not None)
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
            CheckpointTimes(save_freq, out, started, wall_s_before),  # after the checkpoint
            evaluator,
            EpisodeOutcomes(),
            CriticWarmup(config.critic_warmup_steps),
            LowNoise(config.low_noise_from_steps, config.low_noise_std),
            StallReflexAt(config),
            TimeSplit(),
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
