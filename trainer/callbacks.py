"""The Stable-Baselines3 callbacks ``ppmc-train`` runs besides SB3's checkpoint callback.

Each does one thing to a run (``trainer.train.train`` builds them, in the order that decides
what a step sees): keep the actor frozen while the critic warms up, set the action std for the
low-noise phase, record each checkpoint's training wall time, log episode outcomes and where the
wall time goes, and evaluate on the fixed cases to keep the best model.
"""

from __future__ import annotations

import collections
import json
import math
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import torch
from stable_baselines3.common.callbacks import BaseCallback

from trainer.config import TrainConfig
from trainer.env import FAILURES, CloverPpmcEnv
from trainer.evaluation.protocol import PAPER_CASES, run_trial
from trainer.finetune import ACTOR_PREFIXES

OUTCOMES = ("success", "timeout", *FAILURES)
"""How a training episode can end, as :class:`EpisodeOutcomes` logs them."""


class CriticWarmup(BaseCallback):
    """Keeps the actor's parameters frozen for the first ``steps`` steps, so only the critic
    learns (``TrainConfig.critic_warmup_steps``).

    A policy started from an exported ONNX actor has a fresh critic; its first advantages are
    noise that would push a good policy around. The actor is unfrozen at the first rollout from
    ``steps`` on, so a whole rollout is collected and learned from under one setting.
    """

    def __init__(self, steps: int) -> None:
        super().__init__()
        self.steps = steps
        self.frozen = False

    def _set_actor_trainable(self, trainable: bool) -> None:
        for name, param in self.model.policy.named_parameters():
            if name.startswith(ACTOR_PREFIXES):
                param.requires_grad_(trainable)

    def _on_training_start(self) -> None:
        self.frozen = self.num_timesteps < self.steps
        if self.frozen:
            self._set_actor_trainable(False)

    def _on_rollout_start(self) -> None:
        if self.frozen and self.num_timesteps >= self.steps:
            self._set_actor_trainable(True)
            self.frozen = False

    def _on_step(self) -> bool:
        return True


class CheckpointTimes(BaseCallback):
    """Appends ``{"steps", "wall_s"}`` to ``RUN/checkpoints.jsonl`` whenever the checkpoint
    callback before it saves (every ``save_freq`` calls), so a run records the training wall
    time to each checkpoint (what ``benchmarks/time_to_360.py`` reports).

    ``started``: ``time.perf_counter()`` when training started. A resumed run goes on from
    ``wall_s_before``, the wall time of the checkpoint it resumed (the pause does not count, the
    restart does); ``None`` where that is unknown, and then every ``wall_s`` is ``None``.
    """

    def __init__(
        self, save_freq: int, out: Path, started: float, wall_s_before: float | None
    ) -> None:
        super().__init__()
        self.save_freq = save_freq
        self.out = out
        self.started = started
        self.wall_s_before = wall_s_before

    def _on_step(self) -> bool:
        if self.n_calls % self.save_freq == 0:
            elapsed = time.perf_counter() - self.started
            before = self.wall_s_before
            wall_s = None if before is None else round(before + elapsed, 1)
            with open(self.out / "checkpoints.jsonl", "a") as f:
                f.write(json.dumps({"steps": self.num_timesteps, "wall_s": wall_s}) + "\n")
        return True


class OnceFromSteps(BaseCallback):
    """Does :meth:`apply` once, at the first rollout from ``steps`` steps on (never for 0).

    At a rollout's start, so that a whole rollout and its log-probabilities come from one
    policy. A run resumed past ``steps`` has the change in its checkpoint already; one resumed at
    exactly ``steps`` does not, since that checkpoint was written at the end of a step, before
    the next rollout began.
    """

    def __init__(self, steps: int) -> None:
        super().__init__()
        self.steps = steps
        self.done = False

    def apply(self) -> None:
        raise NotImplementedError

    def _on_training_start(self) -> None:
        self.done = self.steps == 0 or self.num_timesteps > self.steps

    def _on_rollout_start(self) -> None:
        if not self.done and self.num_timesteps >= self.steps:
            self.apply()
            self.done = True

    def _on_step(self) -> bool:
        return True


class LowNoise(OnceFromSteps):
    """Sets the policy's action std to ``std`` from ``steps`` steps on
    (``TrainConfig.low_noise_from_steps``); the std goes on being learned."""

    def __init__(self, steps: int, std: float) -> None:
        super().__init__(steps)
        self.std = std

    def apply(self) -> None:
        policy: Any = self.model.policy  # a Gaussian actor-critic policy
        with torch.no_grad():
            policy.log_std.fill_(math.log(self.std))


class StallReflexAt(OnceFromSteps):
    """Fits ``config.stall_reflex`` into the run's policy from its ``at_steps`` on
    (``trainer.finetune.fit_reflex``); nothing for ``at_steps`` 0 (done when the run starts)."""

    def __init__(self, config: Any) -> None:
        super().__init__(config.stall_reflex.at_steps if config.stall_reflex is not None else 0)
        self.config = config

    def apply(self) -> None:
        from trainer.finetune import fit_reflex

        print(f"at {self.num_timesteps} steps: ", end="")
        fit_reflex(self.model.policy, self.config)


class EpisodeOutcomes(BaseCallback):
    """Logs how the last ``window`` training episodes ended (``rollout/outcome_success``,
    ``rollout/outcome_stuck``, ... for each of :data:`OUTCOMES`) at the end of each rollout.

    The success rate alone does not say which fail criterion the stochastic policy meets, and
    that decides what to change.
    """

    def __init__(self, window: int = 100) -> None:
        super().__init__()
        self.recent: collections.deque[str] = collections.deque(maxlen=window)

    def _on_step(self) -> bool:
        for done, info in zip(self.locals["dones"], self.locals["infos"], strict=True):
            if done:
                failure = info.get("failure")
                self.recent.append("success" if info.get("is_success") else failure or "timeout")
        return True

    def _on_rollout_end(self) -> None:
        if self.recent:
            for name in OUTCOMES:
                share = sum(o == name for o in self.recent) / len(self.recent)
                self.logger.record(f"rollout/outcome_{name}", share)


class TimeSplit(BaseCallback):
    """Logs the wall time of each rollout (``time/rollout_s``: stepping the envs and the policy,
    periodic evaluations included) and of the update before it (``time/update_s``).

    So a run's log says whether the env workers or the algorithm set the pace
    (``benchmarks/training_throughput.py`` reads them).
    """

    def __init__(self) -> None:
        super().__init__()
        self.started = 0.0
        self.ended: float | None = None

    def _on_training_start(self) -> None:
        self.started = 0.0
        self.ended = None

    def _on_rollout_start(self) -> None:
        self.started = time.perf_counter()
        if self.ended is not None:
            self.logger.record("time/update_s", self.started - self.ended)

    def _on_rollout_end(self) -> None:
        self.ended = time.perf_counter()
        self.logger.record("time/rollout_s", self.ended - self.started)

    def _on_step(self) -> bool:
        return True


class PeriodicEval(BaseCallback):
    """Every ``config.eval_every_steps`` steps, drives the config's eval cases on its eval maps
    (deterministic policy), appends the result to ``RUN/evaluations.jsonl`` and saves the best
    model so far (success rate first, then mean time) as ``RUN/best_model.zip``.

    The evaluation envs have the training physics without the friction randomization: fixed
    cases in a fixed world, so evaluations compare. A resumed run (``resumed``) goes on from the
    run's ``evaluations.jsonl``: the best so far is the one to beat (else its first evaluation
    would replace a better best model), evaluation steps already done are not repeated, and
    ``wall_s`` counts on from the last record (the time from the start of training to a model
    is what a model card reports; the time after the last record until the run stopped is not
    counted).
    """

    def __init__(self, config: TrainConfig, out: Path, resumed: bool = False) -> None:
        super().__init__()
        self.config = config
        self.out = out
        maps = config.eval_maps or (config.env.map,)
        self.envs = [
            CloverPpmcEnv(replace(config.env, map=m, wheel_friction_range=(), randomize={}))
            for m in maps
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

    def _policy(self, obs: Any) -> Any:
        return self.model.predict(obs, deterministic=True)[0]

    def _on_step(self) -> bool:
        config, out = self.config, self.out
        if self.num_timesteps < self.next_at:
            return True
        self.next_at = self.num_timesteps + config.eval_every_steps
        trials = [
            run_trial(env, self._policy, case, PAPER_CASES[case], seed)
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
            env: Any = self.model.get_env()
            if hasattr(env, "save"):
                env.save(str(out / "best_vecnormalize.pkl"))
        return True
