"""The stall reflex: fitted into the stall clock's column only, so nothing else changes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.trainer.helpers import fresh_policy
from trainer.reflex import StallReflex, fit_stall_reflex


def _policy(layout: str) -> object:
    policy = fresh_policy(layout)
    with torch.no_grad():  # SB3 starts the action layer near 0; a trained one reaches +-1
        policy.action_net.weight.mul_(100.0)
    return policy


def _act(policy: object, obs: np.ndarray, clock: float) -> np.ndarray:
    x = torch.as_tensor(obs.copy())
    x[:, -1] = clock
    with torch.no_grad():
        return policy._predict(x, deterministic=True).clamp(-1, 1).numpy()  # type: ignore[attr-defined]


def test_the_reflex_drives_as_told_once_stalled_and_changes_nothing_else() -> None:
    policy = _policy("ego-21")
    obs = np.random.default_rng(1).uniform(-1, 1, (300, 21)).astype(np.float32)
    obs[:, -1] = 0.0
    before = {k: v.clone() for k, v in policy.state_dict().items()}  # type: ignore[attr-defined]
    unstalled = _act(policy, obs, 0.0)
    reflex = StallReflex(action=(1.0, 1.0), after_s=1.0, keep_below_s=0.3, steps=1500)
    fit = fit_stall_reflex(policy, "ego-21", obs, reflex)
    after = policy.state_dict()  # type: ignore[attr-defined]
    changed = [k for k in after if not torch.equal(after[k], before[k])]
    assert changed == ["mlp_extractor.policy_net.0.weight"]
    column = after[changed[0]] != before[changed[0]]
    assert column[:, :20].sum() == 0 and column[:, 20].all()  # the clock's column only
    assert np.array_equal(_act(policy, obs, 0.0), unstalled)  # not stalled: as before
    assert np.abs(_act(policy, obs, 0.5) - 1.0).mean() < 0.1  # 1 s stalled: straight ahead
    assert np.abs(_act(policy, obs, 1.0) - 1.0).mean() < 0.1
    assert fit["error_after"] < 0.1 and fit["error_saturated"] < 0.1


def test_a_reflex_needs_a_stall_clock_and_sane_settings() -> None:
    with pytest.raises(ValueError, match="no stall clock"):
        fit_stall_reflex(_policy("ego-20"), "ego-20", np.zeros((1, 20), np.float32), StallReflex())
    with pytest.raises(ValueError, match="keep_below_s < after_s"):
        StallReflex(after_s=0.2, keep_below_s=0.3)
    with pytest.raises(ValueError, match="two values in"):
        StallReflex(action=(2.0, 0.0))
