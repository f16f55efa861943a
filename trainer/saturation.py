"""Pull a Gaussian actor's means back inside the action bounds without changing what it does.

The env clips actions to [-1, 1]. PPO's means drift far beyond that where full speed is right: in
the shipped policy's visited states the left pair's mean was above 1 in magnitude in 94 % of them
and above 3 in 55 % (docs/experiments/shipped-policy.md). The deterministic policy does not care,
but fine-tuning does: with a std of 0.1, a mean of 3 never yields an action below 1, so in a stall
(a pivot the terrain holds still) RL never tries anything but what fails.

Fitting the actor to its own clipped means, ``clip(mean(obs), -1, 1)`` on visited states, keeps
the deterministic actions (to the fitting error) and puts every mean where noise moves the
action again.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from trainer.reflex import has_stall_clock


def _mean(policy: Any, obs: Any) -> Any:
    return policy.get_distribution(obs).distribution.mean


def desaturate_actor(
    policy: Any,
    layout_name: str,
    observations: npt.NDArray[np.float32],
    steps: int,
    seed: int = 0,
) -> dict[str, float]:
    """Fit ``policy``'s actor (an SB3 ActorCriticPolicy) so its means on ``observations``
    [n, size] equal their clipped values; the critic and the std stay as they are. With a layout
    whose last input is the stall clock (ego-21, ego-36), copies of the observations with the
    clock anywhere in its range keep the stall reflex too. Returns the share of means beyond
    +-1.1 before and after (``saturated_before``, ``saturated_after``) and the mean and largest
    change of the clipped action (``change_mean``, ``change_max``)."""
    import torch

    obs = torch.as_tensor(observations, dtype=torch.float32)
    if has_stall_clock(layout_name):
        rng = torch.Generator().manual_seed(seed)
        clocked = obs.clone()
        clocked[:, -1] = torch.rand(len(obs), generator=rng)
        obs = torch.cat([obs, clocked])
    actor = [
        p
        for name, p in policy.named_parameters()
        if name.startswith(("mlp_extractor.policy_net.", "action_net."))
    ]
    with torch.no_grad():
        before = _mean(policy, obs)
        target = before.clamp(-1.0, 1.0)
    optimizer = torch.optim.Adam(actor, lr=1e-3)
    for _ in range(steps):
        loss = ((_mean(policy, obs) - target) ** 2).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    policy.zero_grad(set_to_none=True)
    with torch.no_grad():
        after = _mean(policy, obs)
        change = (after.clamp(-1.0, 1.0) - target).abs()
    return {
        "saturated_before": float((before.abs() > 1.1).float().mean()),
        "saturated_after": float((after.abs() > 1.1).float().mean()),
        "change_mean": float(change.mean()),
        "change_max": float(change.max()),
    }
