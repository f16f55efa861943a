"""Training: starting from an ONNX actor, the low-noise phase, resuming, checkpoint times."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.trainer.helpers import EGO20_MODEL, PAPER_MODEL, fresh_policy
from trainer.config import TrainConfig
from trainer.train import checkpoint_wall_times

pytestmark = pytest.mark.slow


@pytest.mark.parametrize(("model", "layout"), [(EGO20_MODEL, "ego-21"), (PAPER_MODEL, "ego-36")])
def test_an_onnx_actor_starts_a_run_with_a_wider_layout_acting_as_before(
    model: Path, layout: str
) -> None:
    """The inputs a layout adds (ego-21's stall clock; ego-36's ground scan, before the clock)
    start at zero weight and the others keep theirs, wherever the new layout puts them."""
    import torch

    from protocols.contract import get_layout
    from runtime.policy import Policy
    from trainer.env import PpmcSettings
    from trainer.finetune import init_actor_from_onnx

    policy = fresh_policy(layout)
    init_actor_from_onnx(policy, model, PpmcSettings(map="flat", layout=layout))
    before = Policy(model)
    names = [f.name for f in get_layout(layout).fields]
    kept = [names.index(f.name) for f in before.contract.layout.fields]
    added = [i for i in range(len(names)) if i not in kept]
    obs = np.random.default_rng(0).uniform(-1, 1, (500, len(names))).astype(np.float32)
    with torch.no_grad():
        ours = policy._predict(torch.as_tensor(obs), deterministic=True).clamp(-1, 1).numpy()
    theirs = np.stack([before.act(o[kept]) for o in obs])
    assert np.max(np.abs(ours - theirs)) < 1e-5
    first = policy.state_dict()["mlp_extractor.policy_net.0.weight"]
    assert torch.count_nonzero(first[:, added]) == 0 and torch.count_nonzero(first[:, kept]) > 0


@pytest.mark.parametrize(
    ("layout", "net_arch", "message"),
    [
        ("paper-29", (80,) * 5, "lacks input"),  # ego-20's inputs are not all in paper-29
        ("ego-20", (64, 64), "shape"),
    ],
)
def test_an_onnx_actor_that_does_not_fit_is_refused(
    layout: str, net_arch: tuple[int, ...], message: str
) -> None:
    from trainer.env import PpmcSettings
    from trainer.finetune import init_actor_from_onnx

    policy = fresh_policy(layout, net_arch)
    before = {k: v.clone() for k, v in policy.state_dict().items()}
    with pytest.raises(ValueError, match=message):
        init_actor_from_onnx(policy, EGO20_MODEL, PpmcSettings(map="flat", layout=layout))
    assert all((before[k] == v).all() for k, v in policy.state_dict().items())  # untouched


@pytest.mark.parametrize(("low_noise_from_steps", "std"), [(0, 1.0), (128, 0.1)])
def test_the_low_noise_phase_sets_the_action_std(
    tmp_path: Path, low_noise_from_steps: int, std: float
) -> None:
    """Three rollouts of 128 steps: the std is 0.1 from the second on; learning moves it by
    much less than 1 % in four small Adam steps, so what the run ends with is what was set."""
    from stable_baselines3 import PPO

    from trainer.env import PpmcSettings
    from trainer.train import train

    config = TrainConfig(
        env=PpmcSettings(map="flat", layout="ego-21"),
        total_timesteps=384,
        n_envs=2,
        eval_every_steps=10**6,
        low_noise_from_steps=low_noise_from_steps,
        hyperparams={"n_steps": 64, "batch_size": 64, "n_epochs": 1, "learning_rate": 1e-5},
    )
    model = PPO.load(train(config, tmp_path / "run", progress=False), device="cpu")
    np.testing.assert_allclose(model.policy.log_std.exp().detach().numpy(), std, rtol=0.01)


def test_a_run_resumed_where_the_low_noise_phase_begins_gets_it(tmp_path: Path) -> None:
    """The checkpoint at exactly ``low_noise_from_steps`` was written before the phase's first
    rollout, so the resumed run must still set the std (it once took the checkpoint for one past
    the phase, and trained on at the old std)."""
    from stable_baselines3 import PPO

    from trainer.env import PpmcSettings
    from trainer.train import train

    common = {
        "env": PpmcSettings(map="flat", layout="ego-21"),
        "n_envs": 2,
        "eval_every_steps": 10**6,
        "checkpoint_every_steps": 128,
        "low_noise_from_steps": 128,
        "hyperparams": {"n_steps": 64, "batch_size": 64, "n_epochs": 1, "learning_rate": 1e-5},
    }
    run = tmp_path / "run"
    first = PPO.load(train(TrainConfig(total_timesteps=128, **common), run, progress=False))
    np.testing.assert_allclose(first.policy.log_std.exp().detach().numpy(), 1.0, rtol=0.01)
    assert (run / "checkpoints" / "model_128_steps.zip").is_file()
    resumed = train(TrainConfig(total_timesteps=384, **common), run, resume=True, progress=False)
    model = PPO.load(resumed, device="cpu")
    np.testing.assert_allclose(model.policy.log_std.exp().detach().numpy(), 0.1, rtol=0.01)
    # Each checkpoint's training wall time, the resumed ones going on from the first's.
    times = checkpoint_wall_times(run)
    assert sorted(times) == [128, 256, 384]
    assert 0 < times[128] < times[256] < times[384]  # type: ignore[operator]


def test_a_stall_reflex_at_steps_is_fitted_then_and_once(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``stall_reflex: {at_steps: 128}``: fitted once, at the rollout that starts at 128 steps,
    into the weights the run has then (here the ego-20 model's actor, which a fresh network's
    near-zero action layer would not let it fit): the checkpoint at 128 steps does not back up
    once stalled 1 s, the final model does (RL at a learning rate of 1e-5 hardly moves it after),
    and a run resumed past 128 steps does not fit it again."""
    import torch
    from stable_baselines3 import PPO

    from trainer.env import PpmcSettings
    from trainer.reflex import StallReflex, visited_observations
    from trainer.train import train

    common: dict[str, Any] = {
        "env": PpmcSettings(map="flat", layout="ego-21"),
        "n_envs": 2,
        "eval_every_steps": 10**6,
        "checkpoint_every_steps": 128,
        "init_from": str(EGO20_MODEL),
        "stall_reflex": StallReflex(action=(-1.0, -1.0), at_steps=128),
        "hyperparams": {"n_steps": 64, "batch_size": 64, "n_epochs": 1, "learning_rate": 1e-5},
    }

    def backs_up(model_path: Path) -> float:
        """Mean distance from (-1, -1) on states the policy visits, its stall clock at 1 s."""
        policy = PPO.load(model_path, device="cpu").policy
        obs = visited_observations(policy, common["env"], 300, seed=5)
        obs[:, -1] = 0.5
        with torch.no_grad():
            action = policy._predict(torch.as_tensor(obs), deterministic=True).clamp(-1, 1)
        return float((action + 1.0).abs().mean())

    run = tmp_path / "run"
    final = train(TrainConfig(total_timesteps=256, **common), run, progress=False)
    assert capsys.readouterr().out.count("at 128 steps: stall reflex fitted") == 1
    assert backs_up(run / "checkpoints" / "model_128_steps.zip") > 0.5
    assert backs_up(final) < 0.15
    resumed = train(TrainConfig(total_timesteps=384, **common), run, resume=True, progress=False)
    assert "stall reflex fitted" not in capsys.readouterr().out
    assert backs_up(resumed) < 0.15
