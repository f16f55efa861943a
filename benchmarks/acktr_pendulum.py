"""ACKTR on Gymnasium's Pendulum-v1: the standard sanity check of a continuous-action learner.

Trains :class:`trainer.acktr.ACKTR` on ``--n-envs`` copies of Pendulum-v1 and prints the mean
return of the deterministic policy over 10 evaluation episodes (seeds 1000..1009).

Threshold: mean return >= -400 (``--threshold``), the usual "solved-ish" level for Pendulum (a
random policy scores about -1200, a good swing-up-and-balance policy -150 to -200). The script
exits with status 1 below it.

Pendulum settings, departing from the paper's Atari/robot defaults where Pendulum needs it
(as RL Zoo's tuned A2C/PPO Pendulum settings do): gamma 0.95 (a short effective horizon suits
its dense reward), GAE λ 0.95, advantages standardized per batch, rewards scaled by
VecNormalize (``norm_reward``, as ``trainer.train`` does), 2 x 64 tanh networks, 32 steps per
env; the K-FAC part keeps the paper's lr 0.25 (linear decay), kl_clip 0.001, damping 0.01.

Measured here (2 shared cores, 300k steps, 45-75 s each): seeds 0 / 1 / 2 scored -210 / -258 /
-190. With 16 steps per env, one seed of three stayed at -580; kl_clip 0.01 was worse.

Usage::

    .venv/bin/python benchmarks/acktr_pendulum.py                # 300k steps, 1-2 min on 2 cores
    .venv/bin/python benchmarks/acktr_pendulum.py --steps 50000  # a quicker look
"""

from __future__ import annotations

import argparse
import sys
import time

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

from trainer.acktr import ACKTR


def evaluate(model: ACKTR, episodes: int = 10) -> float:
    """Mean undiscounted return of the deterministic policy on fresh, seeded episodes."""
    env = gym.make("Pendulum-v1")
    returns = []
    for episode in range(episodes):
        obs, _ = env.reset(seed=1000 + episode)
        total, done = 0.0, False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    env.close()
    return float(np.mean(returns))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300_000, help="env steps of training")
    parser.add_argument("--n-envs", type=int, default=8)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--n-steps", type=int, default=32, help="steps per env per update")
    parser.add_argument("--lr", type=float, default=0.25, help="K-FAC lr, decays linearly to 0")
    parser.add_argument("--kl-clip", type=float, default=0.001)
    parser.add_argument("--gamma", type=float, default=0.95)
    parser.add_argument("--gae-lambda", type=float, default=0.95)
    parser.add_argument("--ent-coef", type=float, default=0.0)
    parser.add_argument("--threshold", type=float, default=-400.0)
    args = parser.parse_args(argv)

    th.set_num_threads(1)
    venv = VecNormalize(
        make_vec_env("Pendulum-v1", n_envs=args.n_envs, seed=args.seed),
        norm_obs=False,
        norm_reward=True,
        gamma=args.gamma,
    )
    model = ACKTR(
        "MlpPolicy",
        venv,
        learning_rate=args.lr,
        n_steps=args.n_steps,
        gamma=args.gamma,
        gae_lambda=args.gae_lambda,
        ent_coef=args.ent_coef,
        kl_clip=args.kl_clip,
        normalize_advantage=True,
        seed=args.seed,
        policy_kwargs={"activation_fn": th.nn.Tanh, "net_arch": {"pi": [64, 64], "vf": [64, 64]}},
    )
    started = time.monotonic()
    model.learn(total_timesteps=args.steps)
    wall = time.monotonic() - started
    score = evaluate(model)
    verdict = "PASS" if score >= args.threshold else "FAIL"
    print(
        f"ACKTR Pendulum-v1: {args.steps} steps in {wall:.0f} s; deterministic mean return "
        f"over 10 episodes {score:.1f} (threshold {args.threshold:.0f}) {verdict}"
    )
    return 0 if score >= args.threshold else 1


if __name__ == "__main__":
    sys.exit(main())
