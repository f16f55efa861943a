"""ACKTR: Actor-Critic using Kronecker-Factored Trust Region (Wu et al. 2017) for Stable-Baselines3.

Paper: https://arxiv.org/abs/1708.05144. Reference code: OpenAI Baselines ``baselines/acktr``
(``acktr.py``, ``kfac.py``) and ikostrikov's ``pytorch-a2c-ppo-acktr-gail`` (``algo/a2c_acktr.py``,
``algo/kfac.py``). SB3 dropped ACKTR and sb3-contrib has none; this plugs in beside PPO/A2C:
``collect_rollouts`` and ``learn`` are SB3's, only the update (:meth:`ACKTR.train`) and the
optimizer (:class:`trainer.kfac.KFAC`, see its module docstring for the equations) differ.

One update per rollout, as A2C, on the loss of Baselines' ``Model``::

    L = -mean(Â log π(a|s)) - ent_coef mean(H[π(.|s)]) + vf_coef mean((R - V(s))^2)

with K-FAC statistics from the *sampled* Fisher loss (Martens 2014; Baselines ``joint_fisher``)::

    L_F = mean(log π(ã|s)) - vf_fisher_coef mean((V(s) - sg(V(s) + ε))^2),  ã ~ π(.|s), ε ~ N(0, 1)

i.e. the actor's Fisher with actions drawn from the policy itself and the critic's Fisher of a
unit-variance Gaussian around its prediction (its gradient is ``2 ε``, as in both originals).

Defaults follow the paper's Table I / Baselines: learning rate 0.25 decaying linearly to 0
(Baselines ``lrschedule='linear'``), momentum 0.9, ``kl_clip`` 0.001, K-FAC damping 0.01,
``stat_decay`` 0.99, ent_coef 0.01, vf_coef 0.5, gamma 0.99, 40 steps per env and plain n-step
advantages (``gae_lambda`` 1.0: Baselines' ACKTR uses the A2C runner, ``advs = rewards - values``
with discounted n-step returns), ``max_grad_norm`` 0.5 for the ``cold_iter`` = 10 warm-up steps.
"""

from __future__ import annotations

from typing import Any, ClassVar, TypeVar

import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.distributions import Distribution
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm
from stable_baselines3.common.policies import (
    ActorCriticCnnPolicy,
    ActorCriticPolicy,
    BasePolicy,
    MultiInputActorCriticPolicy,
)
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, PyTorchObs, Schedule
from stable_baselines3.common.utils import FloatSchedule, LinearSchedule, explained_variance
from torch.nn import functional as F

from trainer.kfac import KFAC

SelfACKTR = TypeVar("SelfACKTR", bound="ACKTR")


class ACKTR(OnPolicyAlgorithm):
    """Actor-Critic using Kronecker-Factored Trust Region (ACKTR), on SB3's on-policy template.

    :param policy: the policy model to use (MlpPolicy, CnnPolicy, ...); K-FAC covers its
        ``nn.Linear`` layers, every other parameter (e.g. the Gaussian ``log_std``) gets the plain
        gradient inside the same trust region.
    :param env: the environment to learn from (if registered in Gym, can be str)
    :param learning_rate: the K-FAC learning rate; a float decays linearly to 0 over ``learn()``
        when ``linear_decay`` (Baselines' ``lrschedule='linear'``), a callable is used as given
    :param n_steps: steps per environment per update (batch = ``n_steps * n_envs``)
    :param gamma: discount factor
    :param gae_lambda: GAE λ; 1.0 gives the n-step advantage of the original
    :param ent_coef: entropy coefficient of the loss
    :param vf_coef: value-loss coefficient of the loss
    :param vf_fisher_coef: weight of the critic's term in the sampled-Fisher loss (Baselines 1.0)
    :param max_grad_norm: global gradient-norm clip of the cold-start SGD steps
    :param kl_clip: trust-region bound on ``dθ^T F dθ`` per update (Baselines ``kfac_clip``)
    :param damping: Tikhonov damping of the Kronecker factors (Baselines ``epsilon``)
    :param momentum: SGD momentum of the K-FAC step
    :param stat_decay: exponential decay of the running Kronecker factors
    :param kfac_update: recompute the factors' eigendecompositions every this many updates
    :param cold_iter: clipped momentum-SGD updates before K-FAC starts (Baselines ``cold_iter``)
    :param linear_decay: decay a float ``learning_rate`` linearly to 0
    :param normalize_advantage: standardize the advantages of each batch (not in the original)
    :param rollout_buffer_class: rollout buffer class to use (``None``: SB3's choice)
    :param rollout_buffer_kwargs: keyword arguments of the rollout buffer
    :param stats_window_size: episodes averaged in the rollout logs
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param policy_kwargs: additional arguments to be passed to the policy on creation
    :param verbose: verbosity level: 0 none, 1 info, 2 debug
    :param seed: seed for the pseudo random generators
    :param device: device (cpu, cuda, ...) on which the code should be run
    :param _init_setup_model: whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": ActorCriticPolicy,
        "CnnPolicy": ActorCriticCnnPolicy,
        "MultiInputPolicy": MultiInputActorCriticPolicy,
    }

    def __init__(
        self,
        policy: str | type[ActorCriticPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 0.25,
        n_steps: int = 40,
        gamma: float = 0.99,
        gae_lambda: float = 1.0,
        ent_coef: float = 0.01,
        vf_coef: float = 0.5,
        vf_fisher_coef: float = 1.0,
        max_grad_norm: float = 0.5,
        kl_clip: float = 0.001,
        damping: float = 0.01,
        momentum: float = 0.9,
        stat_decay: float = 0.99,
        kfac_update: int = 10,
        cold_iter: int = 10,
        linear_decay: bool = True,
        normalize_advantage: bool = False,
        rollout_buffer_class: type[RolloutBuffer] | None = None,
        rollout_buffer_kwargs: dict[str, Any] | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            n_steps=n_steps,
            gamma=gamma,
            gae_lambda=gae_lambda,
            ent_coef=ent_coef,
            vf_coef=vf_coef,
            max_grad_norm=max_grad_norm,
            use_sde=False,
            sde_sample_freq=-1,
            rollout_buffer_class=rollout_buffer_class,
            rollout_buffer_kwargs=rollout_buffer_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            device=device,
            seed=seed,
            _init_setup_model=False,
            supported_action_spaces=(
                spaces.Box,
                spaces.Discrete,
                spaces.MultiDiscrete,
                spaces.MultiBinary,
            ),
        )
        self.vf_fisher_coef = vf_fisher_coef
        self.kl_clip = kl_clip
        self.damping = damping
        self.momentum = momentum
        self.stat_decay = stat_decay
        self.kfac_update = kfac_update
        self.cold_iter = cold_iter
        self.linear_decay = linear_decay
        self.normalize_advantage = normalize_advantage
        if _init_setup_model:
            self._setup_model()

    def _setup_lr_schedule(self) -> None:
        """A float learning rate decays linearly to 0 (Baselines' ``Scheduler(..., 'linear')``)."""
        lr = self.learning_rate
        if self.linear_decay and isinstance(lr, int | float):
            self.lr_schedule = FloatSchedule(LinearSchedule(float(lr), 0.0, 1.0))
        else:
            self.lr_schedule = FloatSchedule(lr)

    def _setup_model(self) -> None:
        """SB3's policy and buffer, with the policy's optimizer replaced by K-FAC."""
        super()._setup_model()
        self.policy.optimizer = KFAC(
            self.policy,
            lr=self.lr_schedule(1.0),
            momentum=self.momentum,
            stat_decay=self.stat_decay,
            damping=self.damping,
            kl_clip=self.kl_clip,
            kfac_update=self.kfac_update,
            cold_iter=self.cold_iter,
            max_grad_norm=self.max_grad_norm,
        )

    def _forward(self, obs: PyTorchObs) -> tuple[Distribution, th.Tensor]:
        """The action distribution and value of ``obs`` (the body of SB3's ``evaluate_actions``).

        Kept as one pass that returns the distribution, so that the sampled-Fisher loss can draw
        actions from it and both losses share the recorded layer activations.
        """
        policy = self.policy
        features = policy.extract_features(obs)
        if policy.share_features_extractor:
            latent_pi, latent_vf = policy.mlp_extractor(features)
        else:
            pi_features, vf_features = features
            latent_pi = policy.mlp_extractor.forward_actor(pi_features)
            latent_vf = policy.mlp_extractor.forward_critic(vf_features)
        return policy._get_action_dist_from_latent(latent_pi), policy.value_net(latent_vf).flatten()

    def train(self) -> None:
        """One K-FAC update on the whole rollout (Baselines ``Model.train``)."""
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        kfac: KFAC = self.policy.optimizer  # type: ignore[assignment]

        for rollout_data in self.rollout_buffer.get(batch_size=None):
            actions = rollout_data.actions
            if isinstance(self.action_space, spaces.Discrete):
                actions = actions.long().flatten()
            with kfac.capture():
                distribution, values = self._forward(rollout_data.observations)
            log_prob = distribution.log_prob(actions)
            entropy = distribution.entropy()

            advantages = rollout_data.advantages
            if self.normalize_advantage:
                advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
            policy_loss = -(advantages * log_prob).mean()
            value_loss = F.mse_loss(rollout_data.returns, values)
            entropy_loss = -th.mean(-log_prob) if entropy is None else -th.mean(entropy)
            loss = policy_loss + self.ent_coef * entropy_loss + self.vf_coef * value_loss

            # Sampled Fisher (Martens 2014): targets drawn from the model's own predictions.
            sampled = distribution.get_actions(deterministic=False).detach()
            noisy_values = (values + th.randn_like(values)).detach()
            fisher_loss = distribution.log_prob(sampled).mean() - self.vf_fisher_coef * th.mean(
                (values - noisy_values) ** 2
            )
            kfac.update_stats(fisher_loss)

            kfac.zero_grad()
            loss.backward()  # type: ignore[no-untyped-call]
            kfac.step()

        explained_var = explained_variance(
            self.rollout_buffer.values.flatten(), self.rollout_buffer.returns.flatten()
        )
        self._n_updates += 1
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/explained_variance", explained_var)
        self.logger.record("train/entropy_loss", entropy_loss.item())
        self.logger.record("train/policy_loss", policy_loss.item())
        self.logger.record("train/value_loss", value_loss.item())
        self.logger.record("train/trust_region_scale", kfac.nu)
        if hasattr(self.policy, "log_std"):
            self.logger.record("train/std", th.exp(self.policy.log_std).mean().item())

    def learn(
        self: SelfACKTR,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 100,
        tb_log_name: str = "ACKTR",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfACKTR:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )
