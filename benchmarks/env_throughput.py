"""Env throughput against raw PyBullet stepping of the same world, measured in one run.

    python benchmarks/env_throughput.py [--map 1] [--seconds 10]

Prints: raw physics steps/s of CloverWorld (and the control steps/s that implies at 20 physics
steps per control step), the env's control steps/s in one process, and a SubprocVecEnv over all
cores; then the ratios env/raw (target >= 0.90) and vectorized/single (target >= 1.8x on 2 cores).
All three run the same random-action workload on the same map with the default physics.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np


def raw_rate(map_name: str, seconds: float) -> float:
    from sim_vehicle.world import CloverWorld

    world = CloverWorld(map_name)
    rng = np.random.default_rng(0)
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        world.command(*rng.uniform(-2, 2, 2))
        world.step(20)
        steps += 20
        if steps % 20_000 == 0:
            world.reset(0.0, 0.0, float(rng.uniform(-3, 3)))
    rate = steps / (time.perf_counter() - start)
    world.close()
    return rate


def env_rate(map_name: str, seconds: float) -> float:
    from trainer.env import CloverPpmcEnv

    env = CloverPpmcEnv(map=map_name)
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


def vec_rate(map_name: str, seconds: float, n_envs: int) -> float:
    from stable_baselines3.common.vec_env import SubprocVecEnv

    from trainer.env import CloverPpmcEnv

    venv = SubprocVecEnv([lambda: CloverPpmcEnv(map=map_name)] * n_envs, "forkserver")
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
    parser.add_argument("--map", default="1")
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--envs", type=int, default=os.cpu_count() or 1, help="vectorized envs")
    args = parser.parse_args()
    raw = raw_rate(args.map, args.seconds)
    single = env_rate(args.map, args.seconds)
    vec = vec_rate(args.map, args.seconds, args.envs)
    from sim_vehicle.settings import SimSettings

    p = SimSettings()
    print(
        f"map {args.map}, {os.cpu_count()} cores, default physics ({1000 * p.physics_dt_s:g} ms, "
        f"{p.solver_iterations} solver iterations, threshold {p.solver_residual_threshold:g})"
    )
    print(f"raw PyBullet        {raw:9.0f} physics steps/s = {raw / 20:7.1f} control steps/s")
    print(f"env, 1 process      {single:9.1f} control steps/s")
    print(f"vectorized, {args.envs} envs  {vec:9.1f} control steps/s")
    print(f"env / raw           {single / (raw / 20):9.3f}  (target >= 0.90)")
    print(f"vectorized / single {vec / single:9.2f}x (target >= 1.8x)")


if __name__ == "__main__":
    main()
