"""Rollout workers: the same env steps as SB3's SubprocVecEnv, and the same PPO rollouts."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
import yaml

from trainer.config import TrainConfig
from trainer.env import PpmcSettings
from trainer.rollouts import Actor, RolloutWorkers, WorkerVecEnv
from trainer.train import make_vec_env, new_model, train

pytestmark = pytest.mark.slow

ENV = PpmcSettings(map="1", layout="ego-21", time_limit_s=3.0, time_extension_s=0.0)
"""Short episodes, so that a few hundred steps cross episode ends (auto-reset, timeouts)."""
SETTINGS = [ENV, replace(ENV, map="flat"), ENV]
"""Three envs in two workers: an uneven share."""
CONFIG = TrainConfig(env=ENV, n_envs=3, rollout_workers=2, hyperparams={"n_steps": 64})


@pytest.fixture(scope="module")
def workers() -> Iterator[Any]:
    venv = make_vec_env(SETTINGS, seed=5, rollout_workers=2)
    yield venv
    venv.close()


def test_per_step_use_steps_as_subprocvecenv_does(workers: Any) -> None:
    reference = make_vec_env(SETTINGS, seed=5)
    try:
        assert isinstance(workers, RolloutWorkers) and workers.shares == [[0, 1], [2]]
        workers.seed(5)
        reference.seed(5)
        np.testing.assert_array_equal(workers.reset(), reference.reset())
        rng = np.random.default_rng(0)
        ends = 0
        for _ in range(200):
            actions = rng.uniform(-1, 1, (3, 2)).astype(np.float32)
            obs, rewards, dones, infos = workers.step(actions)
            ref_obs, ref_rewards, ref_dones, ref_infos = reference.step(actions)
            np.testing.assert_array_equal(obs, ref_obs)
            np.testing.assert_array_equal(dones, ref_dones)
            # The workers' DummyVecEnv keeps rewards in float32.
            np.testing.assert_allclose(rewards, ref_rewards, rtol=1e-6, atol=1e-6)
            for info, ref in zip(infos, ref_infos, strict=True):
                assert info.keys() == ref.keys()
                if "terminal_observation" in info:
                    ends += 1
                    np.testing.assert_array_equal(
                        info["terminal_observation"], ref["terminal_observation"]
                    )
        assert ends >= 3  # 3 s episodes: 200 steps of 0.05 s cross at least one end per env
        assert workers.get_attr("settings", indices=[1])[0].map == "flat"
        assert workers.env_method("reset", indices=[2])[0][0].shape == (21,)
    finally:
        reference.close()


def test_the_workers_vec_env_returns_what_dummyvecenv_does_and_keeps_it() -> None:
    """WorkerVecEnv drops DummyVecEnv's deep copies: the same results, and none of them changed
    by the steps after it (the worker pickles a chunk of 64 steps at once)."""
    import copy

    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    from trainer.env import CloverPpmcEnv

    def fns() -> list[Any]:
        return [
            lambda s=s: Monitor(CloverPpmcEnv(s), info_keywords=("is_success",)) for s in SETTINGS
        ]

    ours, theirs = WorkerVecEnv(fns()), DummyVecEnv(fns())
    ours.seed(3)
    theirs.seed(3)
    np.testing.assert_array_equal(ours.reset(), theirs.reset())
    rng = np.random.default_rng(1)
    kept, snapshots, ends = [], [], 0
    for _ in range(150):
        actions = rng.uniform(-1, 1, (3, 2)).astype(np.float32)
        step, ref = ours.step(actions), theirs.step(actions)
        for a, b in zip(step[:3], ref[:3], strict=True):
            np.testing.assert_array_equal(a, b)
            assert a.dtype == b.dtype
        for info, ref_info in zip(step[3], ref[3], strict=True):
            ends += "terminal_observation" in info
            for info_ in (info, ref_info):  # Monitor's wall-clock episode time differs
                info_.get("episode", {}).pop("t", None)
            np.testing.assert_equal(info, ref_info)
        kept.append(step)
        snapshots.append(copy.deepcopy(step))
    assert ends >= 3
    for step, snapshot in zip(kept, snapshots, strict=True):
        np.testing.assert_equal(step, snapshot)
    ours.close()
    theirs.close()


def test_a_collected_rollout_fills_the_buffer_as_the_policy_would(workers: Any) -> None:
    n = 160  # three chunks of CHUNK_STEPS = 64: 64, 64 and 32
    model = new_model(replace(CONFIG, hyperparams={"n_steps": n, "batch_size": 96}), workers)
    model._setup_learn(n, callback=None)
    from stable_baselines3.common.callbacks import CallbackList

    callback = CallbackList([])
    callback.init_callback(model)
    assert model.collect_rollouts(model.env, callback, model.rollout_buffer, n_rollout_steps=n)
    buffer = model.rollout_buffer
    obs = torch.as_tensor(buffer.observations.reshape(n * 3, -1))
    actions = torch.as_tensor(buffer.actions.reshape(n * 3, -1))
    with torch.no_grad():
        values, log_probs, _ = model.policy.evaluate_actions(obs, actions)
        mean = model.policy.get_distribution(obs).distribution.mean.numpy()
    np.testing.assert_allclose(buffer.log_probs.ravel(), log_probs.numpy(), atol=1e-5)
    np.testing.assert_allclose(buffer.values.ravel(), values.numpy().ravel(), atol=1e-5)
    # The noise around the mean is the policy's: std exp(log_std) = 1 at the start.
    noise = buffer.actions.reshape(n * 3, -1) - mean
    assert abs(noise.std() - 1.0) < 0.15 and abs(noise.mean()) < 0.15
    assert model.num_timesteps == n * 3
    assert buffer.episode_starts[1:].any()  # episodes ended inside the rollout
    # The replay is used up: the next step steps the envs.
    assert not workers.replay


def test_a_replayed_step_refuses_other_actions(workers: Any) -> None:
    model = new_model(CONFIG, workers)
    workers.reset()
    assert len(list(workers.collect(Actor.of(model.policy), 4))) == 1
    with pytest.raises(RuntimeError, match="other actions"):
        workers.step(np.full((3, 2), 2.0, dtype=np.float32))
    assert not workers.replay
    obs, *_ = workers.step(np.zeros((3, 2), dtype=np.float32))  # steps the envs again
    assert obs.shape == (3, 21)


def test_a_rollout_comes_in_chunks_and_one_left_early_is_drained(workers: Any) -> None:
    actor = Actor.of(new_model(CONFIG, workers).policy)
    workers.reset()
    chunks = list(workers.collect(actor, 12, chunk_steps=5))
    assert [len(c.actions) for c in chunks] == [5, 5, 2] and len(workers.replay) == 12
    for chunk in chunks:
        for actions in np.clip(chunk.actions, -1, 1):
            workers.step(actions)
    assert not workers.replay
    chunk_iter = workers.collect(actor, 12, chunk_steps=5)
    first = next(chunk_iter)
    chunk_iter.close()  # the first chunk's steps are dropped, the two on their way drained
    assert not workers.replay
    obs = workers.reset()  # the pipes answer the next command, not the rollout's rest
    assert obs.shape == (3, 21) and first.obs.shape == (5, 3, 21)


@pytest.mark.parametrize("activation", ["tanh", "relu"])
def test_the_workers_actor_is_the_policys_actor(workers: Any, activation: str) -> None:
    model = new_model(replace(CONFIG, activation=activation, net_arch=(16, 8)), workers)
    obs = np.random.default_rng(1).normal(size=(100, 21)).astype(np.float32)
    with torch.no_grad():
        mean = model.policy.get_distribution(torch.as_tensor(obs)).distribution.mean.numpy()
    np.testing.assert_allclose(Actor.of(model.policy).mean(obs), mean, atol=1e-5)


def test_an_actor_the_workers_cannot_run_is_refused(workers: Any) -> None:
    config = replace(CONFIG, hyperparams={"n_steps": 64, "use_sde": True})
    with pytest.raises(ValueError, match="Gaussian MLP"):
        Actor.of(new_model(config, workers).policy)


@pytest.mark.parametrize(
    ("raw", "message"),
    [
        ({"algo": "sac", "rollout_workers": 2}, "on-policy"),
        ({"n_envs": 2, "rollout_workers": 3}, r"0\.\.2"),
        ({"rollout_workers": -1}, "rollout_workers"),
    ],
)
def test_bad_rollout_workers_are_refused(tmp_path: Path, raw: dict[str, Any], message: str) -> None:
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(raw))
    with pytest.raises(ValueError, match=message):
        TrainConfig.load(path)


def test_a_seed_gives_the_same_training_run(tmp_path: Path) -> None:
    config = replace(
        CONFIG,
        seed=4,
        total_timesteps=384,
        n_envs=2,
        eval_every_steps=10**6,
        hyperparams={"n_steps": 64, "batch_size": 64, "n_epochs": 1},
    )
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    from trainer.env import CloverPpmcEnv

    params = []
    for name in ("a", "b"):
        model = PPO.load(train(config, tmp_path / name, progress=False), device="cpu")
        params.append(torch.cat([p.flatten() for p in model.policy.parameters()]))
    assert torch.equal(params[0], params[1])
    start = new_model(config, DummyVecEnv([lambda: CloverPpmcEnv(ENV)])).policy.parameters()
    assert not torch.equal(params[0], torch.cat([p.flatten() for p in start]))


@pytest.mark.parametrize("algo", ["a2c", "acktr"])
def test_the_other_on_policy_algorithms_learn_from_worker_rollouts(workers: Any, algo: str) -> None:
    config = replace(CONFIG, algo=algo, hyperparams={"n_steps": 16})
    model = new_model(config, workers)
    before = Actor.of(model.policy).mean(np.zeros((1, 21), np.float32))
    collected: list[int] = []
    collect = workers.collect

    def counted(actor: Actor, n_steps: int) -> Any:
        collected.append(n_steps)
        yield from collect(actor, n_steps)

    workers.collect = counted
    try:
        model.learn(96)
    finally:
        del workers.collect
    assert collected == [16, 16] and model.num_timesteps == 96
    assert not np.array_equal(Actor.of(model.policy).mean(np.zeros((1, 21), np.float32)), before)


def test_a_run_stopped_inside_a_rollout_goes_on_from_a_reset(workers: Any) -> None:
    from stable_baselines3.common.callbacks import BaseCallback

    class StopAtTen(BaseCallback):
        def _on_step(self) -> bool:
            return self.n_calls < 10

    model = new_model(CONFIG, workers)
    model.learn(192, callback=StopAtTen())
    assert model.num_timesteps == 10 * 3 and not workers.replay
    model.learn(192, reset_num_timesteps=False)  # the workers' envs are 54 steps ahead
    assert model.num_timesteps == 10 * 3 + 192
