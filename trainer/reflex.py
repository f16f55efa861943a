"""A stall reflex fitted into an ``ego-21`` policy's weights: drive straight once stalled.

The deterministic policy's failures are stalls: pivot turns on two diagonal wheels that its own
action holds still, often with one wheel pair's mean far beyond the -1 clip (so training noise
cannot move it). Driving straight gets out of them (docs/experiments/shipped-policy.md). RL learns
to use the stall clock only slowly: it starts with zero weight and stalls are a few percent of the
training episodes.

The clock (``stalled_time``, the layout's last input) is 0 whenever the rover is not stalled,
so the weights of its column in the first layer change nothing else the policy does. Fitting
only that column, with the rest of the network frozen, puts in a reflex: the action goes to
``action`` once the clock reads ``after_s`` or more, and stays as it was for short stalls
(below ``keep_below_s``). RL fine-tuning then trains it like every other weight.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from protocols.contract import get_layout

FIRST_LAYER = "mlp_extractor.policy_net.0.weight"


@dataclass(frozen=True)
class StallReflex:
    """What the fitted policy does once stalled; a config's ``stall_reflex`` mapping."""

    action: tuple[float, float] = (1.0, 1.0)
    after_s: float = 1.0
    keep_below_s: float = 0.3
    steps: int = 2000
    at_steps: int = 0
    """When: 0, into the weights a run starts from (``init_from``); N, into the run's own weights
    at its first rollout from N steps on, so one run from random weights has the reflex too."""

    def __post_init__(self) -> None:
        if len(self.action) != 2 or not all(-1.0 <= a <= 1.0 for a in self.action):
            raise ValueError(
                f"stall_reflex action must be two values in [-1, 1], got {self.action}"
            )
        if not 0 < self.keep_below_s < self.after_s:
            raise ValueError(
                f"stall_reflex needs 0 < keep_below_s < after_s, got {self.keep_below_s}, "
                f"{self.after_s}"
            )
        if self.steps <= 0:
            raise ValueError(f"stall_reflex steps must be > 0, got {self.steps}")
        if self.at_steps < 0:
            raise ValueError(f"stall_reflex at_steps must be >= 0, got {self.at_steps}")


def has_stall_clock(layout_name: str) -> bool:
    """Whether the layout's last input is the stall clock a reflex is fitted on."""
    return get_layout(layout_name).fields[-1].name == "stalled_time"


def fit_stall_reflex(
    policy: Any, layout_name: str, observations: npt.NDArray[np.float32], reflex: StallReflex
) -> dict[str, float]:
    """Fit the stall clock's first-layer column of ``policy`` (an SB3 ActorCriticPolicy) on
    ``observations`` [n, size] (visited states; their clock is replaced). Returns mean absolute
    differences: from ``action`` at ``after_s`` (``error_after``) and with the clock saturated
    (``error_saturated``), and from the unfitted action at ``keep_below_s`` (``change_short``)."""
    import torch

    if not has_stall_clock(layout_name):
        raise ValueError(f"layout {layout_name!r} has no stall clock to fit a reflex on")
    layout = get_layout(layout_name)
    scale = layout.fields[-1].scale
    clock = layout.size - 1
    params = dict(policy.named_parameters())
    weight, bias = params[FIRST_LAYER], params[FIRST_LAYER.replace("weight", "bias")].detach()
    obs = torch.as_tensor(observations, dtype=torch.float32)
    target = torch.tensor(reflex.action, dtype=torch.float32)
    rng = torch.Generator().manual_seed(0)

    def actions(column: torch.Tensor, clock_obs: torch.Tensor) -> torch.Tensor:
        x = obs.clone()
        x[:, clock] = clock_obs
        w = torch.cat([weight[:, :clock].detach(), column[:, None]], dim=1)
        hidden = torch.nn.functional.linear(x, w, bias)
        for layer in list(policy.mlp_extractor.policy_net)[1:]:
            hidden = layer(hidden)
        return torch.clamp(policy.action_net(hidden), -1.0, 1.0)

    n = len(obs)
    with torch.no_grad():
        before = actions(weight[:, clock].detach(), torch.zeros(n))
    column = weight[:, clock].detach().clone().requires_grad_(True)
    optimizer = torch.optim.Adam([column], lr=0.05)
    hi = (reflex.after_s / scale, 1.0)
    lo = (0.0, reflex.keep_below_s / scale)
    for _ in range(reflex.steps):
        c_hi = hi[0] + (hi[1] - hi[0]) * torch.rand(n, generator=rng)
        c_lo = lo[0] + (lo[1] - lo[0]) * torch.rand(n, generator=rng)
        loss = ((actions(column, c_hi) - target) ** 2).mean()
        loss = loss + ((actions(column, c_lo) - before) ** 2).mean()
        optimizer.zero_grad()
        loss.backward()  # type: ignore[no-untyped-call]
        optimizer.step()
    policy.zero_grad(set_to_none=True)  # the frozen layers' gradients are not SB3's business
    with torch.no_grad():
        weight[:, clock] = column
        after = float((actions(column, torch.full((n,), hi[0])) - target).abs().mean())
        saturated = float((actions(column, torch.ones(n)) - target).abs().mean())
        kept = float((actions(column, torch.full((n,), lo[1])) - before).abs().mean())
    return {"error_after": after, "error_saturated": saturated, "change_short": kept}


def visited_observations(
    policy: Any, settings: Any, n: int, seed: int = 0
) -> npt.NDArray[np.float32]:
    """``n`` observations from deterministic rollouts of ``policy`` in the training env."""
    import torch

    from trainer.env import CloverPpmcEnv

    env = CloverPpmcEnv(settings)
    try:
        o, _ = env.reset(seed=seed)
        out: list[npt.NDArray[np.float32]] = []
        while len(out) < n:
            out.append(o)
            with torch.no_grad():
                action = policy._predict(torch.as_tensor(o[None]), deterministic=True)[0]
            o, _, terminated, truncated, _ = env.step(action.numpy())
            if terminated or truncated:
                o, _ = env.reset()
        return np.asarray(out, dtype=np.float32)
    finally:
        env.close()
