"""Training throughput against the raw physics limit of all cores, measured in one run.

    python benchmarks/training_throughput.py [--config configs/clover_ppo.yaml] [--steps 40000]
        [--repeats 1]

1. The physics limit: one process per core steps the worlds of the config's training envs (its
   physics settings and training maps; core k those of envs k, k + cores, ..., switching every
   1000 steps; the same random-command workload) for ``--seconds``; the sum of their control
   steps/s is what the machine could do if training cost nothing but physics. It is measured
   before and after each training, and each ratio uses the mean of the two: this VM's speed
   drifts by 20 % within minutes, as much as the difference to measure.
2. Training: ``ppmc-train``'s own machinery (the config's algorithm, envs and hyperparameters)
   for ``--steps`` env steps, by default twice for an on-policy algorithm: with SB3's lockstep
   ``SubprocVecEnv`` (``rollout_workers: 0``) and with one rollout worker per core
   (``trainer.rollouts``; ``--rollout-workers 0 2 4`` for others); env steps/s = SB3's own
   ``time/fps`` at the end (steps / wall time of ``learn``, PPO updates included), read from
   the run's TensorBoard log. Starting the env
   processes (about 10 s for 8 envs: pybullet import and the heightfield) comes before ``learn``
   and is reported apart.
Prints each and its ratio to the limit (target >= 0.75), and where training's time goes: the
mean wall time of a rollout (the env workers stepping, the policy choosing actions) and of an
update, as the run logged them (``time/rollout_s``, ``time/update_s``). ``--repeats N`` runs the
trainings N times in turn, each with the limits around it, and ends with each setting's median
ratio: on a shared VM one ratio can be 10 % off its neighbour.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from dataclasses import replace
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np


def _raw_worker(args: tuple[list[str], dict[str, Any], float]) -> float:
    from sim_vehicle.settings import SimSettings
    from sim_vehicle.world import CloverWorld

    map_names, physics, seconds = args
    worlds = [CloverWorld(name, SimSettings(**physics)) for name in map_names]
    rng = np.random.default_rng(os.getpid())
    steps, start = 0, time.perf_counter()
    world = worlds[0]
    while time.perf_counter() - start < seconds:
        world.command(*rng.uniform(-2, 2, 2))
        world.step()
        steps += 1
        if steps % 1000 == 0:
            world = worlds[steps // 1000 % len(worlds)]
            world.reset(0.0, 0.0, float(rng.uniform(-3, 3)))
    return steps / (time.perf_counter() - start)


def _scalars(tb_dir: Path, tag: str) -> list[float]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    (run,) = [p for p in tb_dir.iterdir() if p.is_dir()]
    events = EventAccumulator(str(run))
    events.Reload()
    return [float(e.value) for e in events.Scalars(tag)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--config", type=Path, default=Path("configs/clover_ppo.yaml"))
    parser.add_argument("--steps", type=int, default=40_000)
    parser.add_argument("--seconds", type=float, default=15.0)
    parser.add_argument("--repeats", type=int, default=1, help="runs of each setting, in turn")
    parser.add_argument(
        "--rollout-workers",
        type=int,
        nargs="+",
        default=None,
        help="the rollout_workers settings to train with (default: 0 and one per core)",
    )
    args = parser.parse_args()

    from trainer.train import TrainConfig, train

    config = TrainConfig.load(args.config)
    cores = os.cpu_count() or 1
    physics = dict(vars(config.env.physics))
    maps = [config.env_settings(i).map for i in range(config.num_envs)]
    # core k steps the maps of envs k, k + cores, ...; with more cores than envs, env k mod n's
    maps_per_core = [maps[k::cores] or [maps[k % len(maps)]] for k in range(cores)]

    def physics_limit() -> float:
        with get_context("forkserver").Pool(cores) as pool:
            rates = pool.map(_raw_worker, [(m, physics, args.seconds) for m in maps_per_core])
        print(
            f"physics limit, {cores} processes  {sum(rates):8.1f} control steps/s "
            f"({', '.join(f'{r:.0f}' for r in rates)} per core)"
        )
        return sum(rates)

    print(
        f"config {args.config}: {config.algo}, {config.num_envs} envs, {cores} cores, "
        f"solver iterations {config.env.physics.solver_iterations}, maps {' '.join(maps)}"
    )
    config = replace(
        config, total_timesteps=args.steps, eval_every_steps=10**12, checkpoint_every_steps=10**12
    )
    on_policy = config.algo in ("ppo", "a2c", "acktr")
    iteration = int(config.hyperparams.get("n_steps", 0)) * config.num_envs
    if on_policy and args.steps < 2 * iteration:
        # SB3 logs an iteration's times with the next one: one iteration leaves none to read
        parser.error(f"--steps must cover 2 iterations of {iteration} env steps at least")
    if args.repeats < 1:
        parser.error("--repeats must be >= 1")
    settings = args.rollout_workers or ((0, cores) if on_policy else (0,))
    ratios: dict[int, list[float]] = {workers: [] for workers in settings}
    before = physics_limit()
    for workers in [w for _ in range(args.repeats) for w in settings]:
        how = f"rollout_workers {workers}" if workers else "lockstep (SubprocVecEnv)"
        with tempfile.TemporaryDirectory() as tmp:
            start = time.perf_counter()
            train(replace(config, rollout_workers=workers), Path(tmp) / "run", progress=False)
            wall = time.perf_counter() - start
            tb = Path(tmp) / "run" / "tb"
            rate = _scalars(tb, "time/fps")[-1]
            rollout_s = float(np.mean(_scalars(tb, "time/rollout_s")))
            update_s = float(np.mean(_scalars(tb, "time/update_s")))
        print(
            f"training, {how:24s} {rate:8.1f} env steps/s (SB3 fps, updates included; "
            f"{args.steps} steps in {wall:.0f} s with env start-up)"
        )
        print(
            f"  per iteration: rollout {rollout_s:.2f} s, update {update_s:.2f} s "
            f"({update_s / (rollout_s + update_s):.0%} of the time)"
        )
        after = physics_limit()
        limit = (before + after) / 2
        print(
            f"  training / physics limit   {rate / limit:8.3f} (target >= 0.75; the mean of "
            f"the limits before and after, {limit:.1f})"
        )
        ratios[workers].append(rate / limit)
        before = after
    if args.repeats > 1:
        for workers, runs in ratios.items():
            how = f"rollout_workers {workers}" if workers else "lockstep (SubprocVecEnv)"
            print(
                f"median of {len(runs)}, {how:24s} {float(np.median(runs)):.3f} "
                f"({', '.join(f'{r:.3f}' for r in runs)})"
            )


if __name__ == "__main__":
    main()
