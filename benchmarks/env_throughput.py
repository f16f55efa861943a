"""Env throughput against raw PyBullet stepping of the same world, measured in one run.

    python benchmarks/env_throughput.py [--map 1] [--seconds 10] [--config CONFIG]

Prints: raw physics steps/s of the env's world without its sensors (and the control steps/s
that implies), the env's control steps/s in one process, and a SubprocVecEnv over all cores;
then the ratios env/raw (target >= 0.90) and vectorized/single (target >= 1.8x on 2 cores).
All three run the same random-action workload on the same map and physics: by default the env's
defaults (the `field` profile, the evaluation's physics); with ``--config``, training env 0 of
that config (its profile, physics and map, nothing drawn per episode).
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import replace

import numpy as np

from sim_vehicle.settings import SimSettings
from trainer.env import CloverPpmcEnv, PpmcSettings


def raw_rate(map_name: str, settings: SimSettings, seconds: float) -> float:
    """Physics steps/s of a world of ``settings`` (the env's physics and motors), no sensors."""
    from sim_vehicle.world import CloverWorld

    world = CloverWorld(map_name, settings)
    n = settings.steps_per_control
    rng = np.random.default_rng(0)
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        world.command(*rng.uniform(-2, 2, 2))
        world.step(n)
        steps += n
        if steps % (1000 * n) == 0:
            world.reset(0.0, 0.0, float(rng.uniform(-3, 3)))
    rate = steps / (time.perf_counter() - start)
    world.close()
    return rate


def env_rate(env_settings: PpmcSettings, seconds: float) -> float:
    env = CloverPpmcEnv(env_settings)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        _, _, terminated, truncated, _ = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        steps += 1
        if terminated or truncated:
            env.reset()
    rate = steps / (time.perf_counter() - start)
    env.close()
    return rate


def vec_rate(env_settings: PpmcSettings, seconds: float, n_envs: int) -> float:
    from stable_baselines3.common.vec_env import SubprocVecEnv

    venv = SubprocVecEnv([lambda: CloverPpmcEnv(env_settings)] * n_envs, "forkserver")
    venv.reset()
    rng = np.random.default_rng(0)
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        venv.step(rng.uniform(-1, 1, (n_envs, 2)).astype(np.float32))
        steps += n_envs
    rate = steps / (time.perf_counter() - start)
    venv.close()
    return rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--map", help="the map (default: 1, or the config's env 0 map)")
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--envs", type=int, default=os.cpu_count() or 1, help="vectorized envs")
    parser.add_argument(
        "--config", help="time training env 0 of this training config, with nothing drawn"
    )
    args = parser.parse_args()
    if args.config:
        from trainer.config import TrainConfig

        settings = replace(TrainConfig.load(args.config).env_settings(0), randomize={})
    else:
        settings = PpmcSettings()
    if args.map:
        settings = replace(settings, map=args.map)
    p = settings.profile.sim_settings(settings.physics)  # the env's world, as it builds it
    n = p.steps_per_control
    raw = raw_rate(settings.map, p, args.seconds)
    single = env_rate(settings, args.seconds)
    vec = vec_rate(settings, args.seconds, args.envs)
    print(
        f"map {settings.map}, {os.cpu_count()} cores, profile {settings.sim_profile}, physics "
        f"{1000 * p.physics_dt_s:g} ms x {n}, {p.solver_iterations} solver iterations, "
        f"threshold {p.solver_residual_threshold:g}"
    )
    print(f"raw PyBullet        {raw:9.0f} physics steps/s = {raw / n:7.1f} control steps/s")
    print(f"env, 1 process      {single:9.1f} control steps/s")
    print(f"vectorized, {args.envs} envs  {vec:9.1f} control steps/s")
    print(f"env / raw           {single / (raw / n):9.3f}  (target >= 0.90)")
    print(f"vectorized / single {vec / single:9.2f}x (target >= 1.8x)")


if __name__ == "__main__":
    main()
