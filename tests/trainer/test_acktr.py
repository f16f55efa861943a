"""ACKTR and its K-FAC optimizer: the factors, the preconditioner and the trust region against
their definitions on tiny layers, then SB3 integration (learn, save/load, resume) on Pendulum."""

from __future__ import annotations

import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from torch import nn

from trainer.acktr import ACKTR
from trainer.kfac import KFAC

pytestmark = pytest.mark.slow

TINY = {"net_arch": {"pi": [8], "vf": [8]}, "activation_fn": nn.Tanh}


def spd(n: int, gen: th.Generator) -> th.Tensor:
    m = th.randn(n, n, generator=gen, dtype=th.float64)
    return (m @ m.T / n + 0.1 * th.eye(n, dtype=th.float64)).float()


def homogeneous(x: th.Tensor) -> th.Tensor:
    return th.cat([x, th.ones(x.shape[0], 1)], dim=1)


def gaussian_fisher_loss(out: th.Tensor, y: th.Tensor) -> th.Tensor:
    """Batch mean of log N(y | out, I) with fixed targets ``y``: a stand-in sampled-Fisher loss."""
    return (-0.5 * ((y - out) ** 2).sum(dim=1)).mean()


def test_factors_match_definitions() -> None:
    gen = th.Generator().manual_seed(0)
    first, second = nn.Linear(3, 4), nn.Linear(4, 2)
    model = nn.Sequential(first, nn.Tanh(), second)
    kfac = KFAC(model, cold_iter=0, stat_decay=0.9)
    x, y = th.randn(6, 3, generator=gen), th.randn(6, 2, generator=gen)
    with kfac.capture():
        out = model(x)
    kfac.update_stats(gaussian_fisher_loss(out, y))

    # Direct: A = mean a a^T, G = mean g g^T with g the per-sample gradient of log p(y_i | x_i)
    # with respect to the layer's pre-activation, each sample on its own.
    hidden = th.tanh(first(x)).detach()
    g1, g2 = [], []
    for i in range(x.shape[0]):
        s1 = first(x[i : i + 1]).detach().requires_grad_()
        s2 = second(th.tanh(s1))
        s2.retain_grad()
        (-0.5 * ((y[i] - s2) ** 2).sum()).backward()
        g1.append(s1.grad[0])
        g2.append(s2.grad[0])
    expected = {
        first: (homogeneous(x).T @ homogeneous(x) / 6, th.stack(g1).T @ th.stack(g1) / 6),
        second: (
            homogeneous(hidden).T @ homogeneous(hidden) / 6,
            th.stack(g2).T @ th.stack(g2) / 6,
        ),
    }
    for layer, (a, g) in expected.items():
        th.testing.assert_close(kfac.state[layer.weight]["A"], a)
        th.testing.assert_close(kfac.state[layer.weight]["G"], g)

    # The next batch folds in as an exponential moving average (stat_decay 0.9).
    before = kfac.state[first.weight]["A"].clone()
    x2 = th.randn(5, 3, generator=gen)
    with kfac.capture():
        out = model(x2)
    kfac.update_stats(gaussian_fisher_loss(out, th.zeros(5, 2)))
    th.testing.assert_close(
        kfac.state[first.weight]["A"], 0.9 * before + 0.1 * homogeneous(x2).T @ homogeneous(x2) / 5
    )


def test_factors_are_uniform_means_during_cold_start() -> None:
    layer = nn.Linear(2, 1)
    kfac = KFAC(layer, cold_iter=5)
    batches = [th.randn(4, 2) for _ in range(3)]
    for x in batches:
        with kfac.capture():
            out = layer(x)
        kfac.update_stats(out.mean())
        layer.zero_grad()
        out.sum().backward()
        kfac.step()
    mean_a = sum(homogeneous(x).T @ homogeneous(x) / 4 for x in batches) / 3
    th.testing.assert_close(kfac.state[layer.weight]["A"], mean_a)


def dense_natural_gradient(
    a: th.Tensor, g: th.Tensor, grad: th.Tensor, damping: float
) -> tuple[th.Tensor, th.Tensor]:
    """``(A ⊗ G + damping I)^-1 vec(grad)`` with column-major vec, and the damped Fisher."""
    fisher = th.kron(a.double(), g.double()) + damping * th.eye(a.shape[0] * g.shape[0]).double()
    v = th.linalg.solve(fisher, grad.double().T.reshape(-1))
    return v.reshape(grad.shape[1], grad.shape[0]).T.to(grad.dtype), fisher


def set_factors(kfac: KFAC, layer: nn.Linear, gen: th.Generator) -> tuple[th.Tensor, th.Tensor]:
    dtype = layer.weight.dtype
    a, g = spd(layer.in_features + 1, gen).to(dtype), spd(layer.out_features, gen).to(dtype)
    kfac.state[layer.weight]["A"], kfac.state[layer.weight]["G"] = a.clone(), g.clone()
    return a, g


def test_preconditioned_gradient_matches_dense_block_solve() -> None:
    gen = th.Generator().manual_seed(1)
    layer = nn.Linear(3, 2)
    kfac = KFAC(layer, damping=0.05)
    a, g = set_factors(kfac, layer, gen)
    layer.weight.grad = th.randn(2, 3, generator=gen)
    layer.bias.grad = th.randn(2, generator=gen)
    kfac._update_inverses()
    grad = th.cat([layer.weight.grad, layer.bias.grad[:, None]], dim=1)
    expected, _ = dense_natural_gradient(a, g, grad, damping=0.05)
    th.testing.assert_close(kfac.precondition(layer), expected, rtol=1e-4, atol=1e-5)


class LinearWithLogStd(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.linear = nn.Linear(3, 2)
        self.log_std = nn.Parameter(th.zeros(2))


@pytest.mark.parametrize("grad_scale", [1e-4, 10.0])
def test_step_is_natural_gradient_inside_the_trust_region(grad_scale: float) -> None:
    gen = th.Generator().manual_seed(2)
    model = LinearWithLogStd().double()  # float64: the test divides the tiny steps back out
    lr, kl_clip, momentum, damping = 0.25, 1e-3, 0.9, 0.01
    kfac = KFAC(model, lr=lr, kl_clip=kl_clip, momentum=momentum, damping=damping, cold_iter=0)
    a, g = set_factors(kfac, model.linear, gen)
    ps = [model.linear.weight, model.linear.bias, model.log_std]
    grads = [th.randn(p.shape, generator=gen, dtype=p.dtype) * grad_scale for p in ps]
    for p, gr in zip(ps, grads, strict=True):
        p.grad = gr.clone()
    before = [p.detach().clone() for p in ps]
    kfac.step()

    # Expected: v = F^-1 grad (dense solve; identity block for log_std), then Baselines'
    # nu = min(1, sqrt(kl_clip / (lr^2 v.grad))), applied by momentum SGD at lr (1 - momentum).
    w_grad = th.cat([grads[0], grads[1][:, None]], dim=1)
    v_lin, fisher = dense_natural_gradient(a, g, w_grad, damping)
    vg = float((v_lin * w_grad).sum() + (grads[2] ** 2).sum())
    nu = min(1.0, math.sqrt(kl_clip / (lr**2 * vg)))
    assert kfac.nu == pytest.approx(nu, rel=1e-4)
    assert (nu < 1.0) == (grad_scale > 1.0)
    step = [(p.detach() - b) / -(lr * (1 - momentum)) for p, b in zip(ps, before, strict=True)]
    for got, want in zip(step, [v_lin[:, :3], v_lin[:, 3], grads[2]], strict=True):
        th.testing.assert_close(got, nu * want, rtol=1e-6, atol=1e-9 * grad_scale)
    # A clipped step of lr * nu * v has a quadratic KL model dθ^T F dθ of exactly kl_clip.
    if nu < 1.0:
        d_lin = lr * nu * v_lin.double().T.reshape(-1)
        quad = float(d_lin @ fisher @ d_lin) + float(((lr * nu * grads[2].double()) ** 2).sum())
        assert quad == pytest.approx(kl_clip, rel=1e-3)


def test_cold_steps_are_clipped_momentum_sgd() -> None:
    layer = nn.Linear(2, 1)
    kfac = KFAC(layer, lr=0.1, cold_iter=1, max_grad_norm=0.5)
    layer.weight.grad, layer.bias.grad = th.tensor([[3.0, 4.0]]), th.tensor([0.0])
    before = layer.weight.detach().clone()
    kfac.step()
    th.testing.assert_close(layer.weight.detach(), before - 0.1 * th.tensor([[0.3, 0.4]]))


def params(model: ACKTR) -> list[th.Tensor]:
    return [p.detach().clone() for p in model.policy.parameters()]


def test_learn_on_pendulum_changes_parameters() -> None:
    env = make_vec_env("Pendulum-v1", n_envs=2, seed=0)
    model = ACKTR("MlpPolicy", env, n_steps=8, seed=0, policy_kwargs=TINY)
    before = params(model)
    model.learn(320)  # 20 updates: the 10 cold ones, then K-FAC
    kfac = model.policy.optimizer
    assert isinstance(kfac, KFAC) and kfac.steps == 20
    assert 0.0 < kfac.nu <= 1.0
    assert all(th.isfinite(p).all() for p in params(model))
    assert all(not th.equal(b, p) for b, p in zip(before, params(model), strict=True))


def test_save_load_round_trip_and_resume(tmp_path: Path) -> None:
    env = make_vec_env("Pendulum-v1", n_envs=2, seed=0)
    model = ACKTR("MlpPolicy", env, n_steps=8, seed=0, cold_iter=2, policy_kwargs=TINY)
    model.learn(160)
    model.save(tmp_path / "acktr.zip")
    loaded = ACKTR.load(tmp_path / "acktr.zip", env=env)

    obs = np.random.default_rng(0).uniform(-1, 1, size=(16, 3)).astype(np.float32)
    np.testing.assert_array_equal(
        model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0]
    )
    kfac, kfac2 = model.policy.optimizer, loaded.policy.optimizer
    assert isinstance(kfac, KFAC) and isinstance(kfac2, KFAC)
    assert kfac2.steps == kfac.steps == 10
    layer, layer2 = kfac.layers[0], kfac2.layers[0]
    th.testing.assert_close(kfac2.state[layer2.weight]["A"], kfac.state[layer.weight]["A"])
    assert loaded.kl_clip == model.kl_clip and loaded.cold_iter == 2

    loaded.learn(32, reset_num_timesteps=False)
    assert loaded.num_timesteps == 192 and kfac2.steps == 12


def test_discrete_actions() -> None:
    model = ACKTR(
        "MlpPolicy", gym.make("CartPole-v1"), n_steps=16, seed=0, cold_iter=2, policy_kwargs=TINY
    )
    before = params(model)
    model.learn(96)
    assert all(not th.equal(b, p) for b, p in zip(before, params(model), strict=True))


def test_learning_rate_decays_linearly_from_the_given_float() -> None:
    model = ACKTR("MlpPolicy", "Pendulum-v1", learning_rate=0.2, policy_kwargs=TINY)
    assert model.lr_schedule(1.0) == pytest.approx(0.2)
    assert model.lr_schedule(0.25) == pytest.approx(0.05)
    constant = ACKTR(
        "MlpPolicy", "Pendulum-v1", learning_rate=0.2, linear_decay=False, policy_kwargs=TINY
    )
    assert constant.lr_schedule(0.25) == pytest.approx(0.2)
