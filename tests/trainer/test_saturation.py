"""Desaturating an actor: its means come inside the action bounds, its actions stay."""

from __future__ import annotations

import numpy as np
import torch

from tests.trainer.helpers import fresh_policy
from trainer.saturation import desaturate_actor


def _means(policy: object, obs: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        return policy._predict(torch.as_tensor(obs), deterministic=True).numpy()  # type: ignore[attr-defined]


def test_means_come_inside_the_bounds_and_the_clipped_actions_stay() -> None:
    policy = fresh_policy("ego-21")
    with torch.no_grad():  # far beyond the clip where a trained policy drives at full speed
        policy.action_net.weight.mul_(30.0)
        policy.action_net.bias.copy_(torch.tensor([3.0, -0.5]))
    obs = np.random.default_rng(2).uniform(-1, 1, (400, 21)).astype(np.float32)
    obs[:, -1] = 0.0
    before = _means(policy, obs)
    state = policy.state_dict()
    kept = {k: v.clone() for k, v in state.items() if "value_net" in k or k == "log_std"}
    assert (before[:, 0] > 1.1).all()  # the left pair's noise would never leave +1

    fit = desaturate_actor(policy, "ego-21", obs, steps=600)

    after = _means(policy, obs)
    assert fit["saturated_before"] >= 0.5 and fit["saturated_after"] < 0.02
    assert (np.abs(after) > 1.1).mean() < 0.02
    assert np.abs(np.clip(after, -1, 1) - np.clip(before, -1, 1)).mean() < 0.05
    state = policy.state_dict()
    assert len(kept) == 13  # the critic (value_net, mlp_extractor.value_net) and log_std
    assert all(torch.equal(state[k], v) for k, v in kept.items())
