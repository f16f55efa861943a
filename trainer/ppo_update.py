"""PPO's update with the actor's and the critic's gradients computed at the same time.

SB3's ``PPO.train`` runs each minibatch's forward and backward pass of both networks on one
thread (training sets torch to one thread, so that the update does not fight the env workers
during a rollout). During the update the workers wait, so on the 2-core training machine one core
idles for about an eighth of training (docs/benchmarks.md). With separate actor and critic
networks (the config's ``net_arch`` is ``{"pi": ..., "vf": ...}``) the two passes share no
parameter: the actor's gradient comes from the clipped surrogate (and the entropy term), the
critic's from the value loss alone. :meth:`ParallelUpdatePPO.train` runs the critic's pass on a
second thread while the actor's runs on this one (torch releases the GIL inside its ops; CPU
autograd runs each backward on the thread that calls it), then clips the gradient norm and steps
the optimizer as SB3 does.

Every op is the one SB3 runs, on the same tensors and in the same order within each network, and
the two gradients land in disjoint parameters: the parameters after an update are bitwise those of
``PPO.train`` (``tests/trainer/test_ppo_update.py``), so a seed's training run is unchanged.
Where that could not hold (shared parameters, a KL target that may stop an epoch half-way, a
discrete action space) it is SB3's own update that runs.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.preprocessing import preprocess_obs
from stable_baselines3.common.utils import explained_variance
from torch.nn import functional as F


def separate_networks(policy: Any) -> bool:
    """Whether an SB3 ``ActorCriticPolicy``'s parameters split into the actor's and the
    critic's, two disjoint sets that together make up all of them."""
    try:
        actor = [policy.pi_features_extractor, policy.mlp_extractor.policy_net, policy.action_net]
        critic = [policy.vf_features_extractor, policy.mlp_extractor.value_net, policy.value_net]
        log_std = policy.log_std
    except AttributeError:
        return False
    ids_actor = {id(p) for m in actor for p in m.parameters()} | {id(log_std)}
    ids_critic = {id(p) for m in critic for p in m.parameters()}
    every = {id(p) for p in policy.parameters()}
    return not ids_actor & ids_critic and ids_actor | ids_critic == every


def _backward(loss: th.Tensor) -> None:
    """``loss.backward()``, but nothing for a network whose parameters are all frozen (the
    critic warm-up freezes the actor): SB3's one backward pass leaves their gradients empty too."""
    if loss.requires_grad:
        loss.backward()  # type: ignore[no-untyped-call]


class ParallelUpdatePPO(PPO):
    """SB3's PPO whose update computes the actor's and the critic's gradients on two threads."""

    def _parallel(self) -> bool:
        return (
            self.target_kl is None
            and isinstance(self.action_space, spaces.Box)
            and not self.use_sde
            and separate_networks(self.policy)
        )

    def train(self) -> None:
        if not self._parallel():
            super().train()
            return
        with ThreadPoolExecutor(1, thread_name_prefix="critic") as critic_thread:
            self._train(critic_thread)

    def _train(self, critic_thread: ThreadPoolExecutor) -> None:
        """``PPO.train`` (stable-baselines3 2.x) with the value loss's forward and backward pass
        submitted to ``critic_thread``; the logging is SB3's."""
        policy = self.policy
        policy.set_training_mode(True)
        self._update_learning_rate(policy.optimizer)
        clip_range = self.clip_range(self._current_progress_remaining)  # type: ignore[operator]
        clip_range_vf = (
            None
            if self.clip_range_vf is None
            else self.clip_range_vf(self._current_progress_remaining)  # type: ignore[operator]
        )

        def features(obs: th.Tensor, extractor: Any) -> th.Tensor:
            # BasePolicy.extract_features, for a shared extractor and separate ones alike
            return extractor(  # type: ignore[no-any-return]
                preprocess_obs(obs, policy.observation_space, policy.normalize_images)
            )

        def critic(data: Any) -> th.Tensor:
            latent_vf = policy.mlp_extractor.forward_critic(
                features(data.observations, policy.vf_features_extractor)
            )
            values = policy.value_net(latent_vf).flatten()
            if clip_range_vf is not None:
                values = data.old_values + th.clamp(
                    values - data.old_values, -clip_range_vf, clip_range_vf
                )
            value_loss = F.mse_loss(data.returns, values)
            _backward(self.vf_coef * value_loss)
            return value_loss.detach()

        entropy_losses, pg_losses, value_losses, clip_fractions = [], [], [], []
        for _ in range(self.n_epochs):
            approx_kl_divs = []
            for data in self.rollout_buffer.get(self.batch_size):
                policy.optimizer.zero_grad()
                critic_done = critic_thread.submit(critic, data)
                latent_pi = policy.mlp_extractor.forward_actor(
                    features(data.observations, policy.pi_features_extractor)
                )
                distribution = policy._get_action_dist_from_latent(latent_pi)
                log_prob = distribution.log_prob(data.actions)
                entropy = distribution.entropy()
                advantages = data.advantages
                if self.normalize_advantage and len(advantages) > 1:
                    advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
                ratio = th.exp(log_prob - data.old_log_prob)
                policy_loss_1 = advantages * ratio
                policy_loss_2 = advantages * th.clamp(ratio, 1 - clip_range, 1 + clip_range)
                policy_loss = -th.min(policy_loss_1, policy_loss_2).mean()
                assert entropy is not None  # a Gaussian's is exact (SB3 approximates others)
                entropy_loss = -th.mean(entropy)
                _backward(policy_loss + self.ent_coef * entropy_loss)
                pg_losses.append(policy_loss.item())
                clip_fractions.append(th.mean((th.abs(ratio - 1) > clip_range).float()).item())
                entropy_losses.append(entropy_loss.item())
                with th.no_grad():
                    log_ratio = log_prob - data.old_log_prob
                    approx_kl_divs.append(
                        th.mean((th.exp(log_ratio) - 1) - log_ratio).cpu().numpy()
                    )
                value_loss = critic_done.result()
                value_losses.append(value_loss.item())
                th.nn.utils.clip_grad_norm_(policy.parameters(), self.max_grad_norm)
                policy.optimizer.step()
            self._n_updates += 1

        explained_var = explained_variance(
            self.rollout_buffer.values.flatten(), self.rollout_buffer.returns.flatten()
        )
        loss = policy_loss + self.ent_coef * entropy_loss + self.vf_coef * value_loss
        self.logger.record("train/entropy_loss", np.mean(entropy_losses))
        self.logger.record("train/policy_gradient_loss", np.mean(pg_losses))
        self.logger.record("train/value_loss", np.mean(value_losses))
        self.logger.record("train/approx_kl", np.mean(approx_kl_divs))
        self.logger.record("train/clip_fraction", np.mean(clip_fractions))
        self.logger.record("train/loss", loss.item())
        self.logger.record("train/explained_variance", explained_var)
        self.logger.record("train/std", th.exp(policy.log_std).mean().item())
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/clip_range", clip_range)
        if clip_range_vf is not None:
            self.logger.record("train/clip_range_vf", clip_range_vf)
