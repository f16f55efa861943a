"""K-FAC: a Kronecker-factored natural-gradient optimizer for the ``nn.Linear`` layers of a model.

ACKTR (Wu et al. 2017, https://arxiv.org/abs/1708.05144) preconditions the actor-critic gradient
with K-FAC (Martens & Grosse 2015, https://arxiv.org/abs/1503.05671) and bounds each step with a
trust region. This module follows OpenAI Baselines' ``baselines/acktr/kfac.py`` (TensorFlow) and
ikostrikov's ``KFACOptimizer`` (``pytorch-a2c-ppo-acktr-gail/a2c_ppo_acktr/algo/kfac.py``); the
formulas below are theirs, the code is not.

For a layer ``s = W a`` (bias folded into ``W`` through a homogeneous 1 appended to ``a``) the
Fisher block of ``vec(W)`` (column-major) is approximated by ``A ⊗ G`` with

    A = E[a a^T]                          (layer inputs, (in+1) x (in+1))
    G = E[g g^T],  g = dlog p(y|x)/ds     (pre-activation gradients, out x out)

where ``y`` is *sampled from the model's own predictive distribution* (the "sampled Fisher",
Martens 2014): the caller provides that loss to :meth:`KFAC.update_stats`. Both factors are
running averages (uniform over the first ``cold_iter`` updates, then exponential with
``stat_decay``), and every ``kfac_update`` steps they are eigendecomposed, ``A = Q_A D_A Q_A^T``,
``G = Q_G D_G Q_G^T``, so that the damped natural gradient of the layer is

    V = (A ⊗ G + damping I)^-1 vec(∇W)
      = Q_G [ (Q_G^T ∇W Q_A) / (d_G d_A^T + damping) ] Q_A^T          (elementwise division)

(Baselines' non-factored damping ``coeffs = e_A e_G + epsilon``; ikostrikov's
``v1 / (d_g d_a^T + la)``). Parameters outside an ``nn.Linear`` (e.g. a Gaussian ``log_std``)
keep their plain gradient, i.e. an identity Fisher block.

Trust region (Baselines ``getKfacPrecondUpdates``: ``vg = sum(grad * g * lr^2)``,
``scaling = min(1, sqrt(clip_kl / vg))``; ikostrikov ``nu = min(1, sqrt(kl_clip / vg_sum))``):

    nu = min(1, sqrt(kl_clip / (lr^2 * sum_p V_p . ∇_p)))

and the step uses ``nu * V``. Since ``F V = ∇``, the step ``dθ = lr nu V`` has
``dθ^T F dθ = lr^2 nu^2 V^T ∇ <= kl_clip``: ``kl_clip`` bounds the quadratic model ``2 KL`` of
the step (so KL <= kl_clip / 2), exactly as in both originals.

The step itself is momentum SGD (momentum 0.9, learning rate ``lr (1 - momentum)``, as both
originals do). During the first ``cold_iter`` steps there are no usable factors yet, so, as in
Baselines' ``coldSGDstart``, the step is momentum SGD at ``lr`` on the gradient clipped to global
norm ``max_grad_norm``; the momentum buffer is restarted when K-FAC takes over.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import torch as th
from torch import nn


class KFAC(th.optim.Optimizer):
    """K-FAC with a KL trust region for every ``nn.Linear`` of ``model`` (see the module docstring).

    Use per update::

        with kfac.capture():              # records the Linear layers' inputs and outputs
            out = model(x)
        kfac.update_stats(fisher_loss(out))   # sampled-Fisher loss -> running A and G
        kfac.zero_grad(); loss(out).backward(); kfac.step()

    :param model: the module whose parameters are optimized; its ``nn.Linear`` layers get K-FAC.
    :param lr: learning rate (a schedule may overwrite ``param_groups[i]["lr"]``).
    :param momentum: SGD momentum (0.9 in both originals).
    :param stat_decay: exponential decay of the running factors (0.99 in Baselines' ACKTR).
    :param damping: Tikhonov damping added to the Kronecker product's eigenvalues (0.01).
    :param kl_clip: trust-region bound on ``dθ^T F dθ`` of one step (0.001).
    :param kfac_update: eigendecompose the factors every this many K-FAC steps.
    :param cold_iter: plain clipped momentum-SGD steps before K-FAC starts (10 in Baselines).
    :param max_grad_norm: global gradient-norm clip of the cold steps (0.5 in Baselines).
    """

    def __init__(
        self,
        model: nn.Module,
        lr: float = 0.25,
        momentum: float = 0.9,
        stat_decay: float = 0.99,
        damping: float = 1e-2,
        kl_clip: float = 1e-3,
        kfac_update: int = 10,
        cold_iter: int = 10,
        max_grad_norm: float = 0.5,
    ) -> None:
        if lr < 0 or not 0 <= momentum < 1 or not 0 <= stat_decay < 1:
            raise ValueError("need lr >= 0, 0 <= momentum < 1 and 0 <= stat_decay < 1")
        if damping <= 0 or kl_clip <= 0 or kfac_update < 1 or cold_iter < 0:
            raise ValueError("need damping > 0, kl_clip > 0, kfac_update >= 1, cold_iter >= 0")
        defaults = dict(
            lr=lr, momentum=momentum, stat_decay=stat_decay, damping=damping, kl_clip=kl_clip
        )
        super().__init__(model.parameters(), defaults)
        self.kfac_update, self.cold_iter, self.max_grad_norm = kfac_update, cold_iter, max_grad_norm
        self.layers: list[nn.Linear] = [m for m in model.modules() if isinstance(m, nn.Linear)]
        self.steps = 0  # optimizer steps taken, cold ones included
        self.nu = 1.0  # the last trust-region scale
        self._capturing = False
        self._records: dict[nn.Linear, list[tuple[th.Tensor, th.Tensor]]] = {}

    # --- statistics -------------------------------------------------------------------------

    @contextmanager
    def capture(self) -> Iterator[None]:
        """Record each Linear layer's input ``a`` and output ``s`` during the forward pass inside.

        The hooks live only inside the block, so the model carries none (exports stay clean).
        """
        self._records = {layer: [] for layer in self.layers}

        def hook(module: nn.Module, inputs: tuple[th.Tensor, ...], output: th.Tensor) -> None:
            self._records[module].append((inputs[0].detach(), output))  # type: ignore[index]

        handles = [layer.register_forward_hook(hook) for layer in self.layers]
        try:
            yield
        finally:
            for handle in handles:
                handle.remove()

    @staticmethod
    def _homogeneous(a: th.Tensor, layer: nn.Linear) -> th.Tensor:
        a = a.reshape(-1, a.shape[-1])
        if layer.bias is None:
            return a
        return th.cat([a, a.new_ones(a.shape[0], 1)], dim=1)

    @th.no_grad()
    def _accumulate(self, state: dict[str, Any], key: str, new: th.Tensor) -> None:
        """Uniform average over the first ``cold_iter`` updates, then the EMA of the originals."""
        if key not in state:
            state[key] = new.clone()
        elif self.steps < self.cold_iter:
            state[key] += (new - state[key]) / (self.steps + 1)
        else:
            decay = self.param_groups[0]["stat_decay"]
            state[key].mul_(decay).add_(new, alpha=1 - decay)

    def update_stats(self, fisher_loss: th.Tensor) -> None:
        """Fold the factors of the last :meth:`capture` into the running ``A`` and ``G``.

        ``fisher_loss`` must be a *batch mean* of ``log p(y|x)`` with ``y`` sampled from the model
        (any sign): its gradient with respect to a layer output is ``g_i / B`` per sample, so
        ``G = (B g)^T (B g) / B`` (Baselines: ``bpropFactor *= B``). The graph is kept for the
        training loss's backward pass.
        """
        layers = [layer for layer in self.layers if self._records.get(layer)]
        if not layers:
            raise RuntimeError("update_stats() needs a forward pass inside capture() first")
        outputs = [s for layer in layers for _, s in self._records[layer]]
        grads = th.autograd.grad(fisher_loss, outputs, retain_graph=True, allow_unused=True)
        grad_iter = iter(grads)
        for layer in layers:
            a = th.cat([self._homogeneous(a, layer) for a, _ in self._records[layer]])
            g = th.cat(
                [
                    (gs if gs is not None else th.zeros_like(s)).reshape(-1, s.shape[-1])
                    for (_, s), gs in zip(self._records[layer], grad_iter, strict=False)
                ]
            )
            batch = a.shape[0]
            g = g * batch
            state = self.state[layer.weight]
            self._accumulate(state, "A", a.T @ a / batch)
            self._accumulate(state, "G", g.T @ g / batch)
        self._records = {}

    @th.no_grad()
    def _update_inverses(self) -> None:
        """Eigendecompose every factor (in float64); tiny eigenvalues are zeroed (ikostrikov)."""
        for layer in self.layers:
            state = self.state[layer.weight]
            if "A" not in state:
                raise RuntimeError("K-FAC step without statistics: call update_stats() first")
            for key in ("A", "G"):
                d, q = th.linalg.eigh(state[key].double())
                d = d * (d > 1e-6)
                state["d" + key], state["Q" + key] = d.to(state[key]), q.to(state[key])

    # --- the step ---------------------------------------------------------------------------

    @th.no_grad()
    def precondition(self, layer: nn.Linear) -> th.Tensor:
        """``(A ⊗ G + damping I)^-1 vec([∇W, ∇b])`` as an ``out x (in [+1])`` matrix."""
        state = self.state[layer.weight]
        q_a: th.Tensor = state["QA"]
        q_g: th.Tensor = state["QG"]
        d_a: th.Tensor = state["dA"]
        d_g: th.Tensor = state["dG"]
        grad = _grad(layer.weight)
        if layer.bias is not None:
            grad = th.cat([grad, _grad(layer.bias).unsqueeze(1)], dim=1)
        damping = self.param_groups[0]["damping"]
        v = q_g.T @ grad @ q_a
        v = v / (d_g.unsqueeze(1) * d_a.unsqueeze(0) + damping)
        natural: th.Tensor = q_g @ v @ q_a.T
        return natural

    @th.no_grad()
    def natural_gradient(self) -> tuple[dict[th.Tensor, th.Tensor], float]:
        """Preconditioned gradients ``V_p`` of all parameters and ``sum_p V_p . ∇_p``."""
        updates: dict[th.Tensor, th.Tensor] = {}
        for layer in self.layers:
            if layer.weight.grad is None:
                continue
            v = self.precondition(layer)
            updates[layer.weight] = v[:, : layer.in_features]
            if layer.bias is not None:
                updates[layer.bias] = v[:, layer.in_features]
        for group in self.param_groups:
            for p in group["params"]:
                if p.grad is not None and p not in updates:
                    updates[p] = p.grad.clone()  # identity Fisher block (e.g. log_std)
        vg = 0.0
        for p, v in updates.items():
            vg += float((v * _grad(p)).sum())
        return updates, vg

    @staticmethod
    def trust_region_scale(vg: float, lr: float, kl_clip: float) -> float:
        """``nu = min(1, sqrt(kl_clip / (lr^2 V^T ∇)))``, Baselines' ``scaling`` (1 if it is 0)."""
        quad = lr * lr * vg
        return 1.0 if quad <= 0 else min(1.0, math.sqrt(kl_clip / quad))

    @th.no_grad()
    def step(self, closure: None = None) -> None:  # type: ignore[override]
        """One cold (clipped momentum SGD) or K-FAC (natural gradient, trust region) step."""
        if closure is not None:
            raise ValueError("KFAC.step() takes no closure")
        group = self.param_groups[0]
        params = [p for g in self.param_groups for p in g["params"] if p.grad is not None]
        if self.steps < self.cold_iter:
            if self.max_grad_norm is not None and math.isfinite(self.max_grad_norm):
                nn.utils.clip_grad_norm_(params, self.max_grad_norm)
            updates, lr = {p: _grad(p) for p in params}, group["lr"]
            self.nu = 1.0
        else:
            if self.steps == self.cold_iter:
                for p in params:
                    self.state[p].pop("momentum_buffer", None)  # Baselines: a fresh optimizer
            if (self.steps - self.cold_iter) % self.kfac_update == 0 or any(
                "QA" not in self.state[layer.weight] for layer in self.layers
            ):
                self._update_inverses()
            updates, vg = self.natural_gradient()
            self.nu = self.trust_region_scale(vg, group["lr"], group["kl_clip"])
            updates = {p: self.nu * v for p, v in updates.items()}
            lr = group["lr"] * (1 - group["momentum"])
        for p, u in updates.items():
            state = self.state[p]
            buf = state.get("momentum_buffer")
            if buf is None:
                buf = state["momentum_buffer"] = u.clone()
            else:
                buf.mul_(group["momentum"]).add_(u)
            p.add_(buf, alpha=-lr)
        self.steps += 1

    # --- persistence (SB3 saves ``policy.optimizer.state_dict()``) ----------------------------

    def state_dict(self) -> dict[str, Any]:
        """The torch state (factors, eigenbases, momentum) plus the step counter."""
        state = super().state_dict()
        state["kfac_steps"] = self.steps
        return state

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        state_dict = dict(state_dict)
        self.steps = int(state_dict.pop("kfac_steps", 0))
        super().load_state_dict(state_dict)


def _grad(p: th.Tensor) -> th.Tensor:
    if p.grad is None:
        raise RuntimeError("K-FAC needs the gradients of all Linear layers: call backward() first")
    return p.grad
