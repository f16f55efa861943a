"""Whole rollouts collected in the env workers, for SB3's on-policy algorithms (PPO, A2C, ACKTR).

SB3's ``SubprocVecEnv`` steps in lockstep with the policy: at every step the main process runs the
policy and sends each worker one action, and each worker blocks until it comes. On the 2-core
training machine that block-and-wake costs about as much as the physics (docs/benchmarks.md,
"Training throughput"). Here each worker process holds a share of the envs and a copy of the actor,
and runs a whole rollout of ``n_steps`` on its own, sending its steps back in chunks of
``CHUNK_STEPS``: a message per chunk instead of two per step.

The algorithm is unchanged. The actor's weights go to the workers at the start of each rollout,
so every action still comes from the current policy's Gaussian (mean + std * noise, clipped to
the action bounds by the worker as SB3 clips it). As each chunk comes, the main process
computes its values and log-probabilities in one batch and replays it step by step, while the
workers step the next chunk, through the same wrappers (``VecNormalize``), callbacks and buffer
code as SB3's own ``collect_rollouts``. Only the noise comes from the workers' generators
instead of torch's, and the rewards pass through the workers' ``DummyVecEnv``, which keeps them
in float32.
"""

from __future__ import annotations

import contextlib
import functools
import multiprocessing as mp
from collections import deque
from collections.abc import Generator
from dataclasses import dataclass
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv
from stable_baselines3.common.vec_env.base_vec_env import CloudpickleWrapper
from stable_baselines3.common.vec_env.util import dict_to_obs

CHUNK_STEPS = 64
"""Steps per message from a worker during a rollout: the main process replays a chunk while the
workers step the next, so that only the last chunk's replay leaves the workers idle."""


@dataclass(frozen=True)
class Actor:
    """The deterministic part of an SB3 ``ActorCriticPolicy``'s actor, as numpy arrays: the
    hidden layers, their activation, the action layer, and the Gaussian's log std."""

    hidden: tuple[tuple[np.ndarray, np.ndarray], ...]
    activation: str
    out: tuple[np.ndarray, np.ndarray]
    log_std: np.ndarray

    @classmethod
    def of(cls, policy: Any) -> Actor:
        """Refuses a policy whose actor is not a plain MLP on the raw observation, which the
        workers could not reproduce."""
        import torch
        from stable_baselines3.common.distributions import DiagGaussianDistribution
        from stable_baselines3.common.torch_layers import FlattenExtractor

        if not isinstance(policy.action_dist, DiagGaussianDistribution) or not isinstance(
            policy.pi_features_extractor, FlattenExtractor
        ):
            raise ValueError("worker rollouts need a Gaussian MLP policy (MlpPolicy, no gSDE)")
        hidden, activation = [], ""
        for module in policy.mlp_extractor.policy_net:
            if isinstance(module, torch.nn.Linear):
                hidden.append(_arrays(module))
            elif isinstance(module, torch.nn.Tanh | torch.nn.ReLU):
                name = "tanh" if isinstance(module, torch.nn.Tanh) else "relu"
                if activation not in ("", name):
                    raise ValueError("worker rollouts need one activation in the actor")
                activation = name
            else:
                raise ValueError(f"worker rollouts cannot run a {type(module).__name__} layer")
        log_std = policy.log_std.detach().cpu().numpy().astype(np.float32)
        return cls(tuple(hidden), activation or "tanh", _arrays(policy.action_net), log_std)

    def mean(self, obs: np.ndarray) -> np.ndarray:
        h = np.asarray(obs, dtype=np.float32)
        for weight, bias in self.hidden:
            h = h @ weight.T + bias
            h = np.tanh(h) if self.activation == "tanh" else np.maximum(h, 0.0)
        weight, bias = self.out
        return h @ weight.T + bias  # type: ignore[no-any-return]

    def sample(self, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        mean = self.mean(obs)
        noise = rng.standard_normal(mean.shape, dtype=np.float32)
        action: np.ndarray = mean + self.std * noise
        return action

    @functools.cached_property
    def std(self) -> np.ndarray:
        """exp(log std), once per rollout instead of at every step."""
        std: np.ndarray = np.exp(self.log_std)
        return std


def _arrays(layer: Any) -> tuple[np.ndarray, np.ndarray]:
    return (
        layer.weight.detach().cpu().numpy().astype(np.float32),
        layer.bias.detach().cpu().numpy().astype(np.float32),
    )


@dataclass(frozen=True)
class Rollout:
    """Steps of every env: the observations the actions were chosen at
    (``[steps, n_envs, obs]``) and the sampled actions before clipping."""

    obs: np.ndarray
    actions: np.ndarray


class WorkerVecEnv(DummyVecEnv):
    """SB3's ``DummyVecEnv`` (its auto-reset and info conventions) without the deep copies of
    each step's observations and infos: a worker only pickles them to the main process, and
    every step's infos are new dicts and its observation a new array (the envs build them
    afresh), so no later step can change what an earlier one returned."""

    def step_wait(self) -> Any:
        for i, env in enumerate(self.envs):
            obs, self.buf_rews[i], terminated, truncated, self.buf_infos[i] = env.step(
                self.actions[i]
            )
            self.buf_dones[i] = terminated or truncated
            self.buf_infos[i]["TimeLimit.truncated"] = truncated and not terminated
            if self.buf_dones[i]:
                self.buf_infos[i]["terminal_observation"] = obs
                obs, self.reset_infos[i] = env.reset()
            self._save_obs(i, obs)
        obs = dict_to_obs(self.observation_space, {k: np.copy(v) for k, v in self.buf_obs.items()})
        return obs, np.copy(self.buf_rews), np.copy(self.buf_dones), list(self.buf_infos)


def _worker(remote: Any, env_fns: CloudpickleWrapper, seed: int) -> None:
    """A worker's loop: a :class:`WorkerVecEnv` of its envs, driven per step or for a whole
    rollout."""
    envs = WorkerVecEnv(env_fns.var)
    rng = np.random.default_rng(seed)
    obs: Any = None
    low, high = envs.action_space.low, envs.action_space.high  # type: ignore[attr-defined]
    while True:
        try:
            cmd, data = remote.recv()
        except EOFError:
            break
        if cmd == "reset":
            envs._seeds, envs._options = data
            obs = envs.reset()
            remote.send((obs, envs.reset_infos))
        elif cmd == "step":
            obs, rewards, dones, infos = envs.step(data)
            remote.send((obs, rewards, dones, infos, list(envs.reset_infos)))
        elif cmd == "collect":
            actor, n_steps, chunk_steps = data
            for start in range(0, n_steps, chunk_steps):
                seen, sampled, steps = [], [], []
                for _ in range(min(chunk_steps, n_steps - start)):
                    actions = actor.sample(obs, rng)
                    seen.append(obs)
                    sampled.append(actions)
                    obs, rewards, dones, infos = envs.step(np.clip(actions, low, high))
                    steps.append((obs, rewards, dones, infos, list(envs.reset_infos)))
                remote.send((np.stack(seen), np.stack(sampled), steps))
        elif cmd == "call":
            name, args, kwargs, indices = data
            remote.send(getattr(envs, name)(*args, indices=indices, **kwargs))
        elif cmd == "spaces":
            remote.send((envs.observation_space, envs.action_space))
        elif cmd == "close":
            envs.close()
            remote.close()
            break


class RolloutWorkers(VecEnv):
    """A ``VecEnv`` of ``len(env_fns)`` envs in ``n_workers`` processes (env i in worker
    ``i * n_workers // len(env_fns)``) that can also collect whole rollouts (:meth:`collect`).

    Per-step use (``reset``, ``step``) behaves as ``SubprocVecEnv`` does. Each chunk that
    :meth:`collect` yields queues its steps: the next calls of ``step`` replay them instead of
    stepping (each must pass the rollout's clipped actions), so that wrappers such as
    ``VecNormalize`` see every step as they would have.
    """

    def __init__(self, env_fns: list[Any], n_workers: int, seed: int = 0) -> None:
        if not 1 <= n_workers <= len(env_fns):
            raise ValueError(f"n_workers must be in 1..{len(env_fns)} (the envs), got {n_workers}")
        ctx = mp.get_context("forkserver")
        owner = [i * n_workers // len(env_fns) for i in range(len(env_fns))]
        self.shares = [[i for i, w in enumerate(owner) if w == k] for k in range(n_workers)]
        self.remotes, self.processes = [], []
        for k, share in enumerate(self.shares):
            remote, work_remote = ctx.Pipe()
            fns = CloudpickleWrapper([env_fns[i] for i in share])
            process = ctx.Process(target=_worker, args=(work_remote, fns, seed + k), daemon=True)
            process.start()
            work_remote.close()
            self.remotes.append(remote)
            self.processes.append(process)
        self.remotes[0].send(("spaces", None))
        observation_space, action_space = self.remotes[0].recv()
        super().__init__(len(env_fns), observation_space, action_space)
        self.replay: deque[tuple[np.ndarray, Any]] = deque()

    def collect(
        self, actor: Actor, n_steps: int, chunk_steps: int = CHUNK_STEPS
    ) -> Generator[Rollout, None, None]:
        """Every worker runs ``n_steps`` of its envs with ``actor``, sending them ``chunk_steps``
        at a time: yields each chunk as it comes, with its steps queued for ``step`` to replay.
        A caller that stops early (closes the generator) leaves nothing queued: the generator
        drops the steps not yet replayed and drains the chunks still in the pipes."""
        if n_steps < 1 or chunk_steps < 1:
            raise ValueError(f"n_steps and chunk_steps must be >= 1, got {n_steps}, {chunk_steps}")
        for remote in self.remotes:
            remote.send(("collect", (actor, n_steps, chunk_steps)))
        low, high = self.action_space.low, self.action_space.high  # type: ignore[attr-defined]
        chunks = range(0, n_steps, chunk_steps)
        received = 0
        try:
            for _ in chunks:
                parts = [remote.recv() for remote in self.remotes]
                received += 1
                obs = np.concatenate([p[0] for p in parts], axis=1)
                actions = np.concatenate([p[1] for p in parts], axis=1)
                self.replay.extend(
                    (np.clip(actions[t], low, high), self._join([p[2][t] for p in parts]))
                    for t in range(len(actions))
                )
                yield Rollout(obs, actions)
        except GeneratorExit:
            self.replay.clear()
            raise
        finally:
            for _ in range(len(chunks) - received):
                for remote in self.remotes:
                    remote.recv()

    def _join(self, parts: list[Any]) -> Any:
        obs, rewards, dones, infos, reset_infos = zip(*parts, strict=True)
        return (
            np.concatenate(obs),
            np.concatenate(rewards),
            np.concatenate(dones),
            [i for part in infos for i in part],
            [i for part in reset_infos for i in part],
        )

    def reset(self) -> Any:
        self.replay.clear()
        for remote, share in zip(self.remotes, self.shares, strict=True):
            seeds = [self._seeds[i] for i in share]
            remote.send(("reset", (seeds, [self._options[i] for i in share])))
        parts = [remote.recv() for remote in self.remotes]
        self.reset_infos = [i for _, infos in parts for i in infos]
        self._reset_seeds()
        self._reset_options()
        return np.concatenate([obs for obs, _ in parts])

    def step_async(self, actions: np.ndarray) -> None:
        if self.replay:
            expected, _ = self.replay[0]
            if not np.array_equal(actions, expected):
                self.replay.clear()
                raise RuntimeError("a replayed step got other actions than its rollout's")
        else:
            for remote, share in zip(self.remotes, self.shares, strict=True):
                remote.send(("step", actions[share]))

    def step_wait(self) -> Any:
        if self.replay:
            _, step = self.replay.popleft()
        else:
            step = self._join([remote.recv() for remote in self.remotes])
        obs, rewards, dones, infos, self.reset_infos = step
        return obs, rewards, dones, infos

    def _call(
        self, name: str, args: tuple[Any, ...], kwargs: dict[str, Any], indices: Any
    ) -> list[Any]:
        wanted = set(self._get_indices(indices))
        asked = []
        for remote, share in zip(self.remotes, self.shares, strict=True):
            local = [j for j, i in enumerate(share) if i in wanted]
            if local:
                remote.send(("call", (name, args, kwargs, local)))
                asked.append(remote)
        return [value for remote in asked for value in remote.recv()]

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return self._call("get_attr", (attr_name,), {}, indices)

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        self._call("set_attr", (attr_name, value), {}, indices)

    def env_method(
        self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any
    ) -> list[Any]:
        return self._call("env_method", (method_name, *method_args), method_kwargs, indices)

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return self._call("env_is_wrapped", (wrapper_class,), {}, indices)

    def close(self) -> None:
        for remote in self.remotes:
            with contextlib.suppress(BrokenPipeError, OSError):
                remote.send(("close", None))
        for process in self.processes:
            process.join(timeout=10)
        self.closed = True


def with_worker_rollouts(cls: Any) -> Any:
    """``cls`` (an SB3 on-policy algorithm) that collects its rollouts with
    :meth:`RolloutWorkers.collect` when its env is (wrappers around) ``RolloutWorkers``, and
    SB3's own way otherwise."""

    class WorkerRollouts(cls):  # type: ignore[misc]
        def collect_rollouts(
            self, env: Any, callback: Any, rollout_buffer: Any, n_rollout_steps: int
        ) -> bool:
            workers = env.unwrapped
            if not isinstance(workers, RolloutWorkers):
                return bool(
                    super().collect_rollouts(env, callback, rollout_buffer, n_rollout_steps)
                )
            return _collect(self, env, workers, callback, rollout_buffer, n_rollout_steps)

    WorkerRollouts.__name__ = WorkerRollouts.__qualname__ = cls.__name__
    return WorkerRollouts


def _collect(
    model: Any, env: Any, workers: RolloutWorkers, callback: Any, buffer: Any, n_steps: int
) -> bool:
    """SB3's ``OnPolicyAlgorithm.collect_rollouts`` with the actions, values and
    log-probabilities of a rollout the workers ran."""
    import torch as th
    from stable_baselines3.common.utils import obs_as_tensor

    policy = model.policy
    policy.set_training_mode(False)
    buffer.reset()
    callback.on_rollout_start()
    low, high = model.action_space.low, model.action_space.high
    with contextlib.closing(workers.collect(Actor.of(policy), n_steps)) as chunks:
        for chunk in chunks:
            if not np.array_equal(chunk.obs[0], model._last_obs):
                raise RuntimeError(
                    "worker rollouts need the policy to see the envs' observations unchanged "
                    "(no observation normalization)"
                )
            steps, n_envs = chunk.actions.shape[:2]
            with th.no_grad():
                values, log_probs, _ = policy.evaluate_actions(
                    obs_as_tensor(chunk.obs.reshape(steps * n_envs, -1), model.device),
                    th.as_tensor(chunk.actions.reshape(steps * n_envs, -1), device=model.device),
                )
            values = values.reshape(steps, n_envs)
            log_probs = log_probs.reshape(steps, n_envs)
            for t in range(steps):
                actions = chunk.actions[t]
                new_obs, rewards, dones, infos = env.step(np.clip(actions, low, high))
                model.num_timesteps += n_envs
                callback.update_locals(locals())
                if not callback.on_step():
                    # The workers' envs are steps ahead: a later learn() starts from a reset.
                    model._last_obs = None
                    return False
                model._update_info_buffer(infos, dones)
                # Timeouts bootstrap from the value of the last observation (SB3 issue #633).
                for idx, done in enumerate(dones):
                    info = infos[idx]
                    last = info.get("terminal_observation")
                    if done and last is not None and info.get("TimeLimit.truncated", False):
                        terminal_obs = policy.obs_to_tensor(last)[0]
                        with th.no_grad():
                            rewards[idx] += model.gamma * policy.predict_values(terminal_obs)[0]
                starts = model._last_episode_starts
                buffer.add(model._last_obs, actions, rewards, starts, values[t], log_probs[t])
                model._last_obs = new_obs
                model._last_episode_starts = dones
    with th.no_grad():
        last_values = policy.predict_values(obs_as_tensor(new_obs, model.device))
    buffer.compute_returns_and_advantage(last_values=last_values, dones=dones)
    callback.update_locals(locals())
    callback.on_rollout_end()
    return True
