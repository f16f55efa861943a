"""Training throughput against the raw physics limit of all cores, measured in one run.

    python benchmarks/training_throughput.py [--config configs/shipped/1_map1.yaml] [--steps 40000]
        [--seconds 2] [--repeats 1] [--rollout-workers 0 2]

1. The physics limit: one process per core steps the worlds of the config's training envs (its
   physics settings and training maps; core k those of envs k, k + cores, ..., switching every
   1000 steps; random commands); the sum of their control steps/s is what the machine could do
   if training cost nothing but physics. It is measured in slices of ``--seconds`` between
   training's iterations, while training waits: before each rollout (on-policy algorithms; every
   4096 env steps for the others), so the limit and training share the same minutes. This VM's
   speed swings by a third within a minute: a limit measured only before and after a training
   (60-90 s apart) gave ratios of 1.03 and 0.65 in two runs in a row.
2. Training: ``ppmc-train``'s own machinery (the config's algorithm, envs and hyperparameters)
   for ``--steps`` env steps, by default twice for an on-policy algorithm: with SB3's lockstep
   ``SubprocVecEnv`` (``rollout_workers: 0``) and with one rollout worker per core
   (``trainer.rollouts``). Its rate counts the env steps and wall time between the first and
   the last slice (rollouts and updates; the slices themselves left out); the ratio divides it
   by the limit over the same windows (each window's time x the mean of the slices around it).
   Starting the env processes (about 10 s for 8 envs: pybullet import and the heightfield)
   comes before the first slice and is reported apart.
Prints each training's rate and ratio (target >= 0.75), the spread of the per-iteration ratios,
and where training's time goes: the mean wall time of a rollout (the env workers stepping, the
policy choosing actions) and of an update. ``--repeats N`` runs the trainings N times in turn
and ends with each setting's median ratio.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from dataclasses import dataclass, field, replace
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

SLICE_EVERY_STEPS = 4096
"""For an off-policy algorithm (whose "rollouts" are a few steps): env steps between slices."""


def _limit_worker(remote: Any, map_names: list[str], physics: dict[str, Any]) -> None:
    """Holds one core's worlds; steps them for the seconds it is sent and replies its rate."""
    from sim_vehicle.settings import SimSettings
    from sim_vehicle.world import CloverWorld

    worlds = [CloverWorld(name, SimSettings(**physics)) for name in map_names]
    rng = np.random.default_rng(os.getpid())
    steps = 0
    world = worlds[0]
    remote.send("ready")
    while (seconds := remote.recv()) is not None:
        done, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds:
            world.command(*rng.uniform(-2, 2, 2))
            world.step()
            steps += 1
            done += 1
            if steps % 1000 == 0:
                world = worlds[steps // 1000 % len(worlds)]
                world.reset(0.0, 0.0, float(rng.uniform(-3, 3)))
        remote.send(done / (time.perf_counter() - start))


class PhysicsLimit:
    """The limit's processes, one per core, started once and idle between slices."""

    def __init__(self, maps_per_core: list[list[str]], physics: dict[str, Any]) -> None:
        ctx = get_context("forkserver")
        self.remotes, self.processes = [], []
        for maps in maps_per_core:
            remote, child = ctx.Pipe()
            process = ctx.Process(target=_limit_worker, args=(child, maps, physics), daemon=True)
            process.start()
            child.close()
            self.remotes.append(remote)
            self.processes.append(process)
        for remote in self.remotes:
            remote.recv()

    def measure(self, seconds: float) -> list[float]:
        """Every core's control steps/s over the next ``seconds``, all at once."""
        for remote in self.remotes:
            remote.send(seconds)
        return [float(remote.recv()) for remote in self.remotes]

    def close(self) -> None:
        for remote in self.remotes:
            remote.send(None)
        for process in self.processes:
            process.join(timeout=10)


@dataclass
class Slices:
    """What the slicing callback saw: per slice (env steps so far, start, end, each core's
    control steps/s), and the end of every rollout."""

    marks: list[tuple[int, float, float, tuple[float, ...]]] = field(default_factory=list)
    rollout_ends: list[float] = field(default_factory=list)

    def limits(self) -> list[float]:
        """Each slice's limit: the sum of the cores' rates."""
        return [sum(rates) for *_, rates in self.marks]

    def windows(self) -> list[tuple[int, float, float]]:
        """Between consecutive slices: (env steps, wall s, the mean of the two limits)."""
        limits = self.limits()
        return [
            (b[0] - a[0], b[1] - a[2], (la + lb) / 2)
            for a, b, la, lb in zip(self.marks, self.marks[1:], limits, limits[1:], strict=False)
        ]

    def ratio(self) -> tuple[int, float, float, list[float]]:
        """The windows' env steps and seconds, their steps over the limit's steps in the same
        time (each window's seconds x its limit), and each window's own ratio."""
        windows = self.windows()
        steps, seconds = sum(n for n, _, _ in windows), sum(s for _, s, _ in windows)
        ratio = steps / sum(s * limit for _, s, limit in windows)
        return steps, seconds, ratio, [n / s / limit for n, s, limit in windows]

    def split_s(self) -> tuple[float, float]:
        """Mean rollout and update wall time of the windows (on-policy: one iteration each)."""
        rollouts, updates = [], []
        for (_, _, end, _), (_, start, _, _) in zip(self.marks, self.marks[1:], strict=False):
            ended = [t for t in self.rollout_ends if end < t < start]
            if len(ended) == 1:
                rollouts.append(ended[0] - end)
                updates.append(start - ended[0])
        return float(np.mean(rollouts)), float(np.mean(updates))


def slicing_callback(limit: PhysicsLimit, seconds: float, every: int, slices: Slices) -> Any:
    """An SB3 callback that measures a slice of the limit before a rollout (``every`` env steps
    at least after the last one) and notes when each rollout ends."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Slice(BaseCallback):
        def _on_rollout_start(self) -> None:
            if slices.marks and self.num_timesteps - slices.marks[-1][0] < every:
                return
            start = time.perf_counter()
            rates = tuple(limit.measure(seconds))
            slices.marks.append((self.num_timesteps, start, time.perf_counter(), rates))

        def _on_rollout_end(self) -> None:
            slices.rollout_ends.append(time.perf_counter())

        def _on_step(self) -> bool:
            return True

    return Slice()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--config", type=Path, default=Path("configs/shipped/1_map1.yaml"))
    parser.add_argument("--steps", type=int, default=40_000)
    parser.add_argument("--seconds", type=float, default=2.0, help="length of a limit slice")
    parser.add_argument("--repeats", type=int, default=1, help="runs of each setting, in turn")
    parser.add_argument(
        "--rollout-workers",
        type=int,
        nargs="+",
        default=None,
        help="the rollout_workers settings to train with (default: 0 and one per core)",
    )
    args = parser.parse_args()

    from trainer.config import TrainConfig
    from trainer.train import train

    config = TrainConfig.load(args.config)
    cores = os.cpu_count() or 1
    physics = dict(vars(config.env.physics))
    maps = [config.env_settings(i).map for i in range(config.num_envs)]
    # core k steps the maps of envs k, k + cores, ...; with more cores than envs, env k mod n's
    maps_per_core = [maps[k::cores] or [maps[k % len(maps)]] for k in range(cores)]
    print(
        f"config {args.config}: {config.algo}, {config.num_envs} envs, {cores} cores, "
        f"solver iterations {config.env.physics.solver_iterations}, maps {' '.join(maps)}"
    )
    config = replace(
        config, total_timesteps=args.steps, eval_every_steps=10**12, checkpoint_every_steps=10**12
    )
    on_policy = config.algo in ("ppo", "a2c", "acktr")
    every = int(config.hyperparams.get("n_steps", 0)) * config.num_envs if on_policy else 0
    every = every or SLICE_EVERY_STEPS
    if args.steps < 2 * every:
        parser.error(f"--steps must cover 2 iterations of {every} env steps at least")
    if args.repeats < 1 or args.seconds <= 0:
        parser.error("--repeats must be >= 1 and --seconds > 0")
    settings = args.rollout_workers or ((0, cores) if on_policy else (0,))
    ratios: dict[int, list[float]] = {workers: [] for workers in settings}
    limit = PhysicsLimit(maps_per_core, physics)
    try:
        for workers in [w for _ in range(args.repeats) for w in settings]:
            how = f"rollout_workers {workers}" if workers else "lockstep (SubprocVecEnv)"
            slices = Slices()
            with tempfile.TemporaryDirectory() as tmp:
                start = time.perf_counter()
                train(
                    replace(config, rollout_workers=workers),
                    Path(tmp) / "run",
                    progress=False,
                    callbacks=[slicing_callback(limit, args.seconds, every, slices)],
                )
                wall = time.perf_counter() - start
            steps, seconds, ratio, each = slices.ratio()
            limits = slices.limits()
            per_core = np.mean([rates for *_, rates in slices.marks], axis=0)
            print(
                f"training, {how:24s} {steps / seconds:8.1f} env steps/s ({steps} steps in "
                f"{seconds:.0f} s between the slices; {wall:.0f} s in all with env start-up and "
                "slices)"
            )
            print(
                f"  physics limit in {len(limits)} slices of {args.seconds:g} s: mean "
                f"{np.mean(limits):.1f} control steps/s ({min(limits):.0f}-{max(limits):.0f}; "
                f"per core {', '.join(f'{r:.0f}' for r in per_core)})"
            )
            if on_policy:
                rollout_s, update_s = slices.split_s()
                print(
                    f"  per iteration: rollout {rollout_s:.2f} s, update {update_s:.2f} s "
                    f"({update_s / (rollout_s + update_s):.0%} of the time)"
                )
            print(
                f"  training / physics limit   {ratio:8.3f} (target >= 0.75; per window "
                f"{min(each):.3f}-{max(each):.3f}, median {np.median(each):.3f})"
            )
            ratios[workers].append(ratio)
    finally:
        limit.close()
    if args.repeats > 1:
        for workers, runs in ratios.items():
            how = f"rollout_workers {workers}" if workers else "lockstep (SubprocVecEnv)"
            print(
                f"median of {len(runs)}, {how:24s} {float(np.median(runs)):.3f} "
                f"({', '.join(f'{r:.3f}' for r in runs)})"
            )


if __name__ == "__main__":
    main()
