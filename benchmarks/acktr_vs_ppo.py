"""ACKTR (the paper's learner) against PPO on ``ppmc/Clover-v0``: success rate per env step and
per second of wall time, over several seeds.

Both algorithms train on the same env settings, network (5 x 80 tanh, separate actor and critic)
and reward normalization, taken from a ``ppmc-train`` YAML config (default: stage 1 of the
shipped policy, ``configs/shipped/1_map1.yaml``). PPO uses that config's hyperparameters; ACKTR
uses the paper's Table I defaults of :class:`trainer.acktr.ACKTR` (lr 0.25 linear decay, 40
steps per env, kl_clip 0.001, ent_coef 0.01) with the config's gamma, the settings
``configs/acktr.yaml`` spells out for ``ppmc-train``.

The success rate is that of the training episodes (Monitor ``info_keywords=('is_success',)``,
stochastic policy), as a running mean over the last ``--window`` episodes of a run. Written to
``--out``:

    episodes.csv   one row per finished training episode (algo, seed, steps, wall_s, success)
    runs.csv       one row per run (algo, seed, env steps, wall time of learn)
    runs/ALGO_seedN/  each run's final model as a run folder (``ppmc-eval`` takes it)
    summary.md     per run and per algorithm: steps, wall time, throughput, the env steps and
                   wall time to 50 % and 90 % success, the final success rate
    success.png    success rate against env steps (left) and wall time (right), mean of seeds
    eval/ALGO_seedN/  with ``--eval-trials N``: ``ppmc-eval``'s outputs for each final model on
                   the paper's protocol (4 cases x maps 1-2-3 x N trials), tabled in summary.md.
                   Training success saturates near 1 for both; the test cases (goals up to 14 m
                   away, outside the +-5 m training perimeter, on Maps 2 and 3 too) tell them
                   apart.

Usage (the first takes about 2 h on 2 cores; check the plumbing with a tiny budget)::

    .venv/bin/python benchmarks/acktr_vs_ppo.py --steps 300000 --eval-trials 3 --out runs/avp
    .venv/bin/python benchmarks/acktr_vs_ppo.py --steps 2000 --seeds 1 --n-envs 2 --out /tmp/avp
"""

from __future__ import annotations

import argparse
import csv
import json
import time
import warnings
from collections import Counter
from dataclasses import dataclass, replace
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import torch as th
import yaml
from stable_baselines3.common.callbacks import BaseCallback

import trainer  # noqa: F401  (registers ppmc/Clover-v0)
from trainer.config import TrainConfig
from trainer.evaluation.protocol import EvalSpec
from trainer.evaluation.report import write_outputs
from trainer.evaluation.trials import evaluate, load_policy
from trainer.train import make_vec_env, new_model

ALGOS = ("acktr", "ppo")


@dataclass(frozen=True)
class Episode:
    """One finished training episode."""

    algo: str
    seed: int
    steps: int
    wall_s: float
    success: bool


Results = dict[tuple[str, int], tuple[list[Episode], float, int]]
"""(algo, seed) -> (its episodes, wall time of learn in s, env steps)."""


class EpisodeRecorder(BaseCallback):
    """Collects (env steps, wall time, is_success) of every episode the Monitors report."""

    def __init__(self, algo: str, seed: int) -> None:
        super().__init__()
        self.algo, self.seed = algo, seed
        self.started = time.monotonic()
        self.episodes: list[Episode] = []

    def _on_step(self) -> bool:
        for info in self.locals["infos"]:
            if "episode" in info:
                success = bool(info["episode"].get("is_success", info.get("is_success", False)))
                self.episodes.append(
                    Episode(
                        self.algo,
                        self.seed,
                        self.num_timesteps,
                        time.monotonic() - self.started,
                        success,
                    )
                )
        return True


def run(
    algo: str, seed: int, config: TrainConfig, steps: int, n_envs: int, run_dir: Path
) -> tuple[list[Episode], float, int]:
    """Train one (algo, seed); returns its episodes, the wall time of ``learn`` and its steps.

    The final model is kept in ``run_dir`` as a run folder (``final_model.zip`` beside the
    ``config.yaml`` it was trained with), so ``ppmc-eval`` and ``ppmc-export`` take it."""
    if algo == "ppo":
        hyperparams = dict(config.hyperparams)
    else:  # ACKTR's defaults are Table I's; only the discount comes from the config
        hyperparams = {"gamma": float(config.hyperparams.get("gamma", 0.99))}
    resolved = replace(
        config, algo=algo, seed=seed, total_timesteps=steps, n_envs=n_envs, hyperparams=hyperparams
    )
    venv = make_vec_env([resolved.env_settings(i) for i in range(n_envs)], seed)
    model = new_model(resolved, venv)
    recorder = EpisodeRecorder(algo, seed)
    started = time.monotonic()
    model.learn(total_timesteps=steps, callback=recorder)
    wall = time.monotonic() - started
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.yaml").write_text(yaml.safe_dump(resolved.to_dict(), sort_keys=False))
    model.save(run_dir / "final_model.zip")
    venv.close()
    return recorder.episodes, wall, model.num_timesteps


def running_success(episodes: list[Episode], window: int) -> tuple[np.ndarray, ...]:
    """Steps, wall times and running success rate (last ``window`` episodes) per episode."""
    success = np.array([e.success for e in episodes], dtype=float)
    csum = np.concatenate([[0.0], np.cumsum(success)])
    idx = np.arange(1, len(success) + 1)
    lo = np.maximum(0, idx - window)
    rate = (csum[idx] - csum[lo]) / (idx - lo)
    return (np.array([e.steps for e in episodes]), np.array([e.wall_s for e in episodes]), rate)


def first_reaching(
    episodes: list[Episode], window: int, level: float
) -> tuple[float, float] | None:
    """(env steps, wall s) of the first episode whose running success over a full ``window``
    of episodes reaches ``level``; None if it never does. Final success rates saturate near 1
    for both algorithms, so how soon they get there is what tells them apart."""
    if len(episodes) < window:
        return None
    steps, wall, rate = running_success(episodes, window)
    hits = np.flatnonzero(rate[window - 1 :] >= level)
    return (
        (float(steps[hits[0] + window - 1]), float(wall[hits[0] + window - 1]))
        if hits.size
        else None
    )


LEVELS = (0.5, 0.9)


def write_summary(path: Path, results: Results, window: int) -> None:
    def cell(hit: tuple[float, float] | None) -> str:
        return "-" if hit is None else f"{hit[0] / 1000:.0f}k / {hit[1]:.0f} s"

    levels = " | ".join(f"to {level:.0%} (steps / wall)" for level in LEVELS)
    lines = [
        "# ACKTR vs PPO on ppmc/Clover-v0",
        "",
        f"Success rate: training episodes (stochastic policy), running mean of the last {window}.",
        "",
        f"| algo | seed | env steps | wall (s) | steps/s | episodes | {levels} | final success |",
        "|---|---|---|---|---|---|" + "---|" * len(LEVELS) + "---|",
    ]
    per_algo: dict[str, list[list[float]]] = {}
    for (algo, seed), (episodes, wall, steps) in results.items():
        final = float(np.mean([e.success for e in episodes[-window:]])) if episodes else np.nan
        hits = [first_reaching(episodes, window, level) for level in LEVELS]
        reached = [h if h is not None else (np.nan, np.nan) for h in hits]
        per_algo.setdefault(algo, []).append(
            [final, wall, steps / wall, *(v for h in reached for v in h)]
        )
        lines.append(
            f"| {algo} | {seed} | {steps} | {wall:.0f} | {steps / wall:.0f} | {len(episodes)} | "
            + " | ".join(cell(h) for h in hits)
            + f" | {final:.2f} |"
        )
    lines += [
        "",
        "Per algorithm, means over its seeds:",
        "",
        f"| algo | seeds | final success (mean ± std) | {levels} | wall (s) | steps/s |",
        "|---|---|---|" + "---|" * len(LEVELS) + "---|---|",
    ]
    for algo, rows in per_algo.items():
        table = np.array(rows)  # final, wall, steps/s, then (steps, wall) per level
        with warnings.catch_warnings():  # all-nan columns: no run got there
            warnings.simplefilter("ignore", RuntimeWarning)
            mean = np.nanmean(table, axis=0)
            std = np.nanstd(table[:, 0])
        hit = np.isfinite(table[:, 3::2])  # run x level: did it get there
        cells = [  # a mean over the runs that got there would flatter: count them instead
            cell((mean[3 + 2 * i], mean[4 + 2 * i]))
            if hit[:, i].all()
            else f"{hit[:, i].sum()} of {len(rows)} runs"
            for i in range(len(LEVELS))
        ]
        lines.append(
            f"| {algo} | {len(rows)} | {mean[0]:.2f} ± {std:.2f} | "
            + " | ".join(cells)
            + f" | {mean[1]:.0f} | {mean[2]:.0f} |"
        )
    lines += protocol_table(path.parent)
    path.write_text("\n".join(lines) + "\n")


def protocol_table(out: Path) -> list[str]:
    """Successes per map and SPL of each run's final model on the paper's protocol."""
    docs = {
        p.parent.name: json.loads(p.read_text()) for p in sorted(out.glob("eval/*/results.json"))
    }
    if not docs:
        return []
    maps = list(next(iter(docs.values()))["protocol"]["maps"])
    lines = [
        "",
        "Final models on the paper's protocol (`ppmc-eval`: 4 cases, deterministic actions, "
        "paper physics):",
        "",
        "| run | " + " | ".join(f"Map {m}" for m in maps) + " | total | SPL | failures |",
        "|---|" + "---|" * len(maps) + "---|---|---|",
    ]
    per_algo: dict[str, list[tuple[int, int, float]]] = {}
    for name, doc in docs.items():
        by_map = {m: [r for r in doc["rows"] if r["map"] == m] for m in maps}
        cells = [
            f"{sum(r['successes'] for r in rs)}/{sum(r['trials'] for r in rs)}"
            for rs in by_map.values()
        ]
        total = doc["total"]
        per_algo.setdefault(name.split("_seed")[0], []).append(
            (total["successes"], total["trials"], total["spl"])
        )
        failures = Counter(t["failure"] for t in doc["trials"] if not t["success"])
        lines.append(
            f"| {name} | " + " | ".join(cells) + f" | {total['successes']}/{total['trials']} | "
            f"{total['spl']:.3f} | "
            + (", ".join(f"{n} {why}" for why, n in failures.most_common()) or "-")
            + " |"
        )
    lines += ["", "| algo | runs | successes | SPL (mean) |", "|---|---|---|---|"]
    for algo, rows in per_algo.items():
        won, tried = sum(r[0] for r in rows), sum(r[1] for r in rows)
        lines.append(
            f"| {algo} | {len(rows)} | {won}/{tried} ({won / tried:.0%}) | "
            f"{np.mean([r[2] for r in rows]):.3f} |"
        )
    return lines


def evaluate_runs(out: Path, results: Results, trials: int) -> None:
    """``ppmc-eval`` of each run's final model, skipping those already evaluated."""
    for algo, seed in results:
        dest = out / "eval" / f"{algo}_seed{seed}"
        if (dest / "results.json").is_file():
            continue
        spec = EvalSpec(model=str(out / "runs" / f"{algo}_seed{seed}"), trials=trials)
        _, settings, description = load_policy(spec.model)
        write_outputs(spec, evaluate(spec), dest, description, settings)
        print(f"{algo} seed {seed}: evaluated, {dest / 'results.json'}")


def load_results(out: Path) -> Results:
    """The results of an earlier run of this benchmark, from its ``episodes.csv`` and
    ``runs.csv`` (to redraw the summary and the figure without training again)."""
    results: Results = {}
    with (out / "runs.csv").open() as fh:
        for row in csv.DictReader(fh):
            results[(row["algo"], int(row["seed"]))] = ([], float(row["wall_s"]), int(row["steps"]))
    with (out / "episodes.csv").open() as fh:
        for row in csv.DictReader(fh):
            key = (row["algo"], int(row["seed"]))
            results[key][0].append(
                Episode(
                    key[0], key[1], int(row["steps"]), float(row["wall_s"]), row["success"] == "1"
                )
            )
    return results


def plot(path: Path, results: Results, window: int) -> None:
    """Mean over seeds (thick) and each seed (thin), against env steps and wall time."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    colors = {"acktr": "tab:red", "ppo": "tab:blue"}
    for algo in sorted({a for a, _ in results}):
        runs = [results[k] for k in results if k[0] == algo]
        max_wall = max(wall for _, wall, _ in runs)
        max_steps = max(steps for _, _, steps in runs)
        for ax, column, grid in (
            (axes[0], 0, np.linspace(0, max_steps, 200)),
            (axes[1], 1, np.linspace(0, max_wall, 200)),
        ):
            curves = []
            for episodes, _, _ in runs:
                if not episodes:
                    continue
                curve = running_success(episodes, window)
                x, rate = curve[column], curve[2]
                ax.plot(x, rate, color=colors.get(algo), lw=0.6, alpha=0.35)
                curves.append(np.interp(grid, x, rate, left=np.nan, right=rate[-1]))
            if curves:
                with warnings.catch_warnings():  # grid points before any run's first episode
                    warnings.simplefilter("ignore", RuntimeWarning)
                    mean = np.nanmean(curves, axis=0)
                ax.plot(
                    grid, mean, color=colors.get(algo), lw=2, label=f"{algo} ({len(runs)} seeds)"
                )
    axes[0].set(xlabel="env steps", ylabel=f"success rate (last {window} episodes)")
    axes[1].set(xlabel="wall time (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlim(left=0)
    if any(ax.get_legend_handles_labels()[0] for ax in axes):
        axes[0].legend(loc="upper left")
    fig.suptitle("ppmc/Clover-v0: ACKTR vs PPO")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description="ACKTR (the paper's learner) against PPO on ppmc/Clover-v0: training success "
        "against env steps and wall time over seeds, and each final model on the paper's protocol."
    )
    parser.add_argument("--steps", type=int, help="env steps per run")
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3], help="default: 1 2 3")
    parser.add_argument("--algos", nargs="+", choices=sorted(ALGOS), default=["acktr", "ppo"])
    parser.add_argument(
        "--config",
        type=Path,
        default=Path("configs/shipped/1_map1.yaml"),
        help="env, network and PPO settings (default: configs/shipped/1_map1.yaml)",
    )
    parser.add_argument("--n-envs", type=int, default=0, help="0: the config's n_envs")
    parser.add_argument("--window", type=int, default=50, help="episodes in the running mean")
    parser.add_argument(
        "--summarize",
        action="store_true",
        help="train nothing: redraw summary.md and success.png from --out's CSV files "
        "(and evaluate the models not yet evaluated, with --eval-trials)",
    )
    parser.add_argument(
        "--eval-trials",
        type=int,
        default=0,
        metavar="N",
        help="evaluate each final model on the paper's protocol, N trials per case and map "
        "(default 0: none; about 5 minutes per model for N=3 on 2 cores)",
    )
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    args = parser.parse_args(argv)
    if args.eval_trials < 0:
        parser.error("--eval-trials must be >= 0")
    if args.summarize:
        try:
            results = load_results(args.out)
        except (OSError, KeyError, ValueError) as exc:
            parser.error(f"cannot read an earlier run from {args.out}: {exc}")
    elif args.steps is None or args.steps <= 0:
        parser.error("--steps N (> 0) is required unless --summarize")
    else:
        results = train_all(args)
    if args.eval_trials:
        try:
            evaluate_runs(args.out, results, args.eval_trials)
        except ValueError as exc:  # a run folder missing or not a model
            parser.error(str(exc))
    write_summary(args.out / "summary.md", results, args.window)
    plot(args.out / "success.png", results, args.window)
    print(f"wrote {args.out / 'summary.md'} and {args.out / 'success.png'}")


def train_all(args: argparse.Namespace) -> Results:
    """Every (seed, algo) run in turn, each written to the CSV files as soon as it ends."""
    th.set_num_threads(1)
    config = TrainConfig.load(args.config)
    n_envs = args.n_envs or config.num_envs
    args.out.mkdir(parents=True, exist_ok=True)
    results: Results = {}
    with (
        (args.out / "episodes.csv").open("w", newline="") as episodes_fh,
        (args.out / "runs.csv").open("w", newline="") as runs_fh,
    ):
        episodes_csv, runs_csv = csv.writer(episodes_fh), csv.writer(runs_fh)
        episodes_csv.writerow(["algo", "seed", "steps", "wall_s", "success"])
        runs_csv.writerow(["algo", "seed", "steps", "wall_s"])
        for seed in args.seeds:
            for algo in args.algos:
                run_dir = args.out / "runs" / f"{algo}_seed{seed}"
                episodes, wall, steps = run(algo, seed, config, args.steps, n_envs, run_dir)
                results[(algo, seed)] = (episodes, wall, steps)
                episodes_csv.writerows(
                    [e.algo, e.seed, e.steps, f"{e.wall_s:.2f}", int(e.success)] for e in episodes
                )
                runs_csv.writerow([algo, seed, steps, f"{wall:.2f}"])
                episodes_fh.flush()
                runs_fh.flush()
                print(
                    f"{algo} seed {seed}: {steps} steps in {wall:.0f} s, "
                    f"{len(episodes)} episodes, {sum(e.success for e in episodes)} successful"
                )
    return results


if __name__ == "__main__":
    main()
