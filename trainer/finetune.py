"""Fine-tuning: starting a fresh model from trained weights (``TrainConfig.init_from``) and the
changes made to them before training (``init_action_std``, ``stall_reflex``,
``desaturate_steps``)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

from trainer.env import PpmcSettings
from trainer.reflex import FIRST_LAYER, fit_stall_reflex, visited_observations
from trainer.saturation import desaturate_actor

if TYPE_CHECKING:
    from trainer.config import TrainConfig

ACTOR_PREFIXES = ("mlp_extractor.policy_net.", "action_net.", "log_std")
"""The parameters of an SB3 ActorCriticPolicy that make up the actor (what ppmc-export keeps)."""


def init_model(model: Any, config: TrainConfig) -> None:
    """Start the fresh ``model`` from ``config.init_from`` and apply the config's fine-tuning
    settings, in this order: the weights (a whole SB3 model, or an ONNX actor), the action std,
    the stall reflex fitted in, the actor desaturated. Nothing without ``init_from``."""
    import torch

    if config.init_from is None:
        return
    if config.init_from.endswith(".onnx"):
        init_actor_from_onnx(model.policy, config.init_from, config.env)
    else:
        model.set_parameters(config.init_from, exact_match=True, device="cpu")
    print(f"initialized from {config.init_from}")
    if config.init_action_std is not None:
        with torch.no_grad():
            model.policy.log_std.fill_(math.log(config.init_action_std))
    if config.stall_reflex is not None and config.stall_reflex.at_steps == 0:
        fit_reflex(model.policy, config)
    if config.desaturate_steps:
        obs = visited_observations(model.policy, config.env, 10000, seed=config.seed + 1)
        steps = config.desaturate_steps
        fit = desaturate_actor(model.policy, config.env.layout, obs, steps)
        print("actor desaturated: " + ", ".join(f"{k} {v:.3g}" for k, v in fit.items()))


def fit_reflex(policy: Any, config: TrainConfig) -> None:
    """Fit ``config.stall_reflex`` into ``policy`` on 4000 states its deterministic policy visits
    in the training env, and say how well it fits."""
    assert config.stall_reflex is not None
    obs = visited_observations(policy, config.env, 4000, seed=config.seed)
    fit = fit_stall_reflex(policy, config.env.layout, obs, config.stall_reflex)
    print("stall reflex fitted: " + ", ".join(f"{k} {v:.3g}" for k, v in fit.items()))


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
