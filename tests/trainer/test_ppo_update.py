"""PPO's update on two threads: bitwise SB3's update, and SB3's own where that could not hold."""

from __future__ import annotations

import copy
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.logger import configure
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.vec_env import DummyVecEnv

from trainer.config import TrainConfig
from trainer.env import CloverPpmcEnv, PpmcSettings
from trainer.finetune import ACTOR_PREFIXES
from trainer.ppo_update import ParallelUpdatePPO, separate_networks
from trainer.train import new_model

pytestmark = pytest.mark.slow

ENV = PpmcSettings(map="1", layout="ego-21", time_limit_s=3.0, time_extension_s=0.0)


def _model_with_a_rollout(**hyperparams: Any) -> Any:
    """The paper's network on two real envs, its buffer filled by a collected rollout."""
    config = TrainConfig(env=ENV, hyperparams={"n_steps": 64, "batch_size": 32, **hyperparams})
    model = new_model(config, DummyVecEnv([lambda: CloverPpmcEnv(ENV)] * 2))
    assert isinstance(model, ParallelUpdatePPO)
    model.set_logger(configure(None, []))
    model._setup_learn(total_timesteps=128, callback=None)
    callback = model._init_callback(None)
    assert model.env is not None
    assert model.collect_rollouts(model.env, callback, model.rollout_buffer, 64)
    return model


def _update(model: Any, train: Any) -> tuple[list[torch.Tensor], dict[str, Any]]:
    np.random.seed(3)  # the buffer's minibatch shuffle
    torch.manual_seed(3)
    train(model)
    logged = dict(model.logger.name_to_value)
    model.logger.name_to_value.clear()
    return [p.detach().clone() for p in model.policy.parameters()], logged


def _moved_by_both_updates(model: Any) -> tuple[dict[str, bool], dict[str, Any]]:
    """Runs this update and, from the same start, SB3's; asserts the two end bitwise equal (and
    log the same). Returns which parameters moved, by name, and what was logged."""
    start_policy = copy.deepcopy(model.policy.state_dict())
    start_optimizer = copy.deepcopy(model.policy.optimizer.state_dict())
    ours, ours_logged = _update(model, ParallelUpdatePPO.train)
    model.policy.load_state_dict(start_policy)
    model.policy.optimizer.load_state_dict(start_optimizer)
    model._n_updates = 0
    sb3, sb3_logged = _update(model, PPO.train)
    for a, b in zip(ours, sb3, strict=True):
        assert torch.equal(a, b)
    assert ours_logged == sb3_logged
    names = [name for name, _ in model.policy.named_parameters()]
    moved = {n: not torch.equal(a, start_policy[n]) for n, a in zip(names, ours, strict=True)}
    return moved, ours_logged


@pytest.mark.parametrize(
    "hyperparams",
    [{}, {"clip_range_vf": 0.1, "ent_coef": 0.01, "n_epochs": 3}, {"normalize_advantage": False}],
)
def test_the_update_is_bitwise_sb3s(hyperparams: dict[str, Any]) -> None:
    model = _model_with_a_rollout(**hyperparams)
    assert model._parallel()
    moved, logged = _moved_by_both_updates(model)
    assert all(moved.values())  # every parameter (the critic's too) took a step
    assert logged["train/n_updates"] == model.n_epochs


def test_a_frozen_actor_stays_put_as_in_sb3s_update() -> None:
    """The critic warm-up (``critic_warmup_steps``) freezes the actor's parameters."""
    model = _model_with_a_rollout()
    for name, param in model.policy.named_parameters():
        if name.startswith(ACTOR_PREFIXES):
            param.requires_grad_(False)
    moved, _ = _moved_by_both_updates(model)
    assert all(m != name.startswith(ACTOR_PREFIXES) for name, m in moved.items())


class _LinearFeatures(BaseFeaturesExtractor):
    """A features extractor with parameters: shared, it feeds both networks' gradients."""

    def __init__(self, observation_space: gym.spaces.Box) -> None:
        super().__init__(observation_space, features_dim=8)
        self.linear = torch.nn.Linear(observation_space.shape[0], 8)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.linear(obs)  # type: ignore[no-any-return]


def test_sb3s_update_runs_where_the_networks_share_parameters_or_kl_may_stop_an_epoch() -> None:
    venv = DummyVecEnv([lambda: CloverPpmcEnv(ENV)])
    shared = ParallelUpdatePPO(
        "MlpPolicy",
        venv,
        n_steps=8,
        batch_size=8,
        policy_kwargs={"features_extractor_class": _LinearFeatures},
    )
    assert not separate_networks(shared.policy) and not shared._parallel()
    separate = ParallelUpdatePPO(
        "MlpPolicy",
        venv,
        n_steps=8,
        batch_size=8,
        policy_kwargs={
            "features_extractor_class": _LinearFeatures,
            "share_features_extractor": False,
        },
    )
    assert separate._parallel()
    assert not ParallelUpdatePPO(
        "MlpPolicy", venv, n_steps=8, batch_size=8, target_kl=0.01
    )._parallel()
    assert not ParallelUpdatePPO(
        "MlpPolicy", venv, n_steps=8, batch_size=8, use_sde=True
    )._parallel()
