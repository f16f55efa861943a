"""``ppmc-sweep``: Ray Tune over ``ppmc-train`` configs, each trial a normal run folder.

A sweep file (YAML; ``configs/sweeps/tiny.yaml`` is the shipped example) names the config every
trial starts from and the config keys to search over, dotted into nested settings::

    base: ../from_scratch.yaml         # a ppmc-train config, relative to this file
    overrides: {total_timesteps: 400000}   # merged over the base for every trial (optional)
    search:                            # dotted config key -> a space
      seed: {grid: [1, 2, 3]}          # every value, in every combination with the other grids
      hyperparams.learning_rate: {loguniform: [1.0e-4, 1.0e-3]}
      env.reward.fail: {choice: [0.0, 50.0]}
      hyperparams.n_epochs: {randint: [5, 20]}   # lower bound included, upper excluded
    algorithm: grid                    # grid (Tune's grid and random sampling) or optuna
    samples: 1                         # trials per grid combination (optuna: trials in all)
    metric: eval_success_rate          # what ranks the trials; mode: max (or min)
    asha: {grace_period_steps: 200000, reduction_factor: 2}   # optional early stopping
    cpus_per_trial: 2                  # what Ray reserves for one trial
    max_concurrent_trials: 0           # 0: as many as the CPUs allow
    search_seed: 0                     # the random and optuna sampling's seed

Every trial's config is written to ``OUT/trials/ID/sweep_trial.yaml`` as a ``ppmc-train`` config
(``base:`` the base file, the overrides and the trial's values), and trained by
``trainer.train.train`` into that folder, so ``ppmc-train --config .../sweep_trial.yaml``
reproduces it and ``ppmc-eval OUT/trials/ID`` evaluates it. At each periodic evaluation the run
reports to Tune (:class:`ReportEvaluations`: steps, training success, the held-out
evaluation); ASHA stops the worst trials at its rungs of ``steps``. A sweep file is validated
whole before anything runs: a bad key or value is one line naming the file and the key, and every
grid combination (with each end of every range) is built as a ``TrainConfig`` first.

``OUT/tune/`` is Tune's experiment, which ``--resume`` continues after an interruption (finished
trials stay; unfinished ones go on from their run folder's last checkpoint). At the end,
``OUT/summary.md`` and ``OUT/summary.json`` rank the trials by the metric (its best report), and
``OUT/best_trials.png`` plots the metric over steps for the best trials.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import tempfile
from collections.abc import Callable, Iterator, Mapping
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import yaml
from stable_baselines3.common.callbacks import BaseCallback

METRICS = ("eval_success_rate", "eval_mean_time_s", "train_success_rate")
"""What a sweep can rank by: the reports of ``trainer.callbacks.ReportEvaluations``."""
SPACES = ("grid", "choice", "uniform", "loguniform", "randint")
ALGORITHMS = ("grid", "optuna")
_KEYS = frozenset(
    {
        "base",
        "overrides",
        "search",
        "algorithm",
        "samples",
        "metric",
        "mode",
        "asha",
        "cpus_per_trial",
        "max_concurrent_trials",
        "search_seed",
    }
)
_ASHA_KEYS = frozenset({"grace_period_steps", "reduction_factor"})


@dataclass(frozen=True)
class Space:
    """One searched key's values: ``grid`` or ``choice`` of ``values``, or ``uniform``,
    ``loguniform`` or ``randint`` between ``values[0]`` and ``values[1]``."""

    kind: str
    values: tuple[Any, ...]

    def ends(self) -> tuple[Any, ...]:
        """The values a validation builds a config with: all of a grid or choice, each end of a
        range (a randint's upper bound is excluded)."""
        if self.kind == "randint":
            return (self.values[0], self.values[1] - 1)
        return self.values

    def to_tune(self) -> Any:
        from ray import tune

        if self.kind == "grid":
            return tune.grid_search(list(self.values))
        if self.kind == "choice":
            return tune.choice(list(self.values))
        sample = {"uniform": tune.uniform, "loguniform": tune.loguniform, "randint": tune.randint}
        return sample[self.kind](*self.values)


@dataclass(frozen=True)
class AshaSettings:
    """ASHA early stopping on ``steps``: a trial runs at least ``grace_period_steps``; at each
    rung (the grace period times a power of ``reduction_factor``) only the best
    1/``reduction_factor`` of the trials there go on."""

    grace_period_steps: int
    reduction_factor: float = 2.0

    def __post_init__(self) -> None:
        if not (isinstance(self.grace_period_steps, int) and self.grace_period_steps > 0):
            raise ValueError(f"asha: grace_period_steps must be > 0, got {self.grace_period_steps}")
        if not self.reduction_factor > 1:
            raise ValueError(f"asha: reduction_factor must be > 1, got {self.reduction_factor}")


@dataclass(frozen=True)
class SweepSettings:
    """A sweep file, validated (module docstring): the base config and the settings every trial
    shares, the spaces searched, how, and what ranks the trials."""

    base: Path
    overrides: dict[str, Any] = field(default_factory=dict)
    search: dict[str, Space] = field(default_factory=dict)
    algorithm: str = "grid"
    samples: int = 1
    metric: str = "eval_success_rate"
    mode: str = "max"
    asha: AshaSettings | None = None
    cpus_per_trial: float = 1.0
    max_concurrent_trials: int = 0
    search_seed: int = 0

    def __post_init__(self) -> None:
        if self.algorithm not in ALGORITHMS:
            raise ValueError(f"algorithm must be one of {', '.join(ALGORITHMS)}")
        if not (isinstance(self.samples, int) and self.samples >= 1):
            raise ValueError(f"samples must be an integer >= 1, got {self.samples!r}")
        if self.metric not in METRICS:
            raise ValueError(f"metric must be one of {', '.join(METRICS)}, got {self.metric!r}")
        if self.mode not in ("max", "min"):
            raise ValueError(f"mode must be max or min, got {self.mode!r}")
        if not self.cpus_per_trial > 0:
            raise ValueError(f"cpus_per_trial must be > 0, got {self.cpus_per_trial}")
        if self.max_concurrent_trials < 0:
            raise ValueError(
                f"max_concurrent_trials must be >= 0, got {self.max_concurrent_trials}"
            )
        if self.algorithm == "optuna" and any(s.kind == "grid" for s in self.search.values()):
            raise ValueError("algorithm optuna samples its own values: use choice, not grid")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["base"] = str(self.base)
        d["search"] = {k: {s.kind: list(s.values)} for k, s in self.search.items()}
        return dict(json.loads(json.dumps(d)))

    def trial_config(self, params: Mapping[str, Any]) -> dict[str, Any]:
        """The ``ppmc-train`` config of the trial with these searched values: ``base:`` (an
        absolute path), the overrides, then the values, dotted keys nested."""
        from trainer.config import _merge

        return {"base": str(self.base), **_merge(dict(self.overrides), _nest(params))}

    def grid(self) -> Iterator[dict[str, Any]]:
        """Every combination of each space's :meth:`Space.ends`: what validation builds."""
        keys = list(self.search)
        for values in itertools.product(*(self.search[k].ends() for k in keys)):
            yield dict(zip(keys, values, strict=True))


def _nest(flat: Mapping[str, Any]) -> dict[str, Any]:
    """``{"a.b": 1}`` -> ``{"a": {"b": 1}}``."""
    nested: dict[str, Any] = {}
    for key, value in flat.items():
        *parents, last = key.split(".")
        node = nested
        for part in parents:
            node = node.setdefault(part, {})
        node[last] = value
    return nested


def _space(key: str, raw: Any) -> Space:
    if not (isinstance(raw, dict) and len(raw) == 1 and next(iter(raw)) in SPACES):
        raise ValueError(f"search: {key}: give one of {', '.join(SPACES)}, e.g. {{grid: [1, 2]}}")
    kind, values = next(iter(raw.items()))
    if not isinstance(values, list) or not values:
        raise ValueError(f"search: {key}: {kind} takes a non-empty list")
    if kind in ("uniform", "loguniform", "randint"):
        numbers = len(values) == 2 and all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in values
        )
        if not numbers or not values[0] < values[1]:
            raise ValueError(f"search: {key}: {kind} takes [low, high] with low < high")
        if kind == "loguniform" and values[0] <= 0:
            raise ValueError(f"search: {key}: loguniform needs low > 0")
        if kind == "randint" and not all(isinstance(v, int) for v in values):
            raise ValueError(f"search: {key}: randint takes integers")
    return Space(kind, tuple(values))


def _check_key(key: str) -> None:
    """A dotted key must start with a ``TrainConfig`` field (and, under ``env``, a
    ``PpmcSettings`` field); what lies deeper is checked by building the configs."""
    from trainer.config import TrainConfig
    from trainer.env import PpmcSettings

    parts = key.split(".")
    top = {f.name for f in fields(TrainConfig)}
    if parts[0] not in top or not all(parts):
        raise ValueError(f"search: unknown config key {key!r} (not a ppmc-train setting)")
    if (
        parts[0] == "env"
        and len(parts) > 1
        and parts[1] not in {f.name for f in fields(PpmcSettings)}
    ):
        raise ValueError(f"search: unknown config key {key!r} (env has no {parts[1]!r})")


def load_sweep(path: Path) -> SweepSettings:
    """A sweep file, validated whole (every grid combination built as a ``TrainConfig``);
    ``ValueError`` of one line naming the file and what is wrong."""
    try:
        raw = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as error:
        first = str(error).splitlines()[0] if str(error) else type(error).__name__
        raise ValueError(f"cannot read sweep {path}: {first}") from None
    try:
        return _validated(path, raw)
    except ValueError as error:
        raise ValueError(f"sweep {path}: {error}") from None


def _validated(path: Path, raw: Any) -> SweepSettings:
    if not isinstance(raw, dict):
        raise ValueError("expected a mapping with base: and search:")
    unknown = set(raw) - _KEYS
    if unknown:
        raise ValueError(f"unknown key(s) {', '.join(sorted(unknown))}")
    if not isinstance(raw.get("base"), str):
        raise ValueError("base: must name the ppmc-train config the trials start from")
    base = (path.parent / raw["base"]).resolve()
    if not base.is_file():
        raise ValueError(f"base {raw['base']} is not a file ({base})")
    search = raw.get("search")
    if not isinstance(search, dict) or not search:
        raise ValueError("search: must map config keys to spaces")
    for key in search:
        _check_key(str(key))
    overrides = raw.get("overrides") or {}
    if not isinstance(overrides, dict):
        raise ValueError("overrides: must be a mapping of config settings")
    from trainer.config import _merge, resolve

    init_from = _merge(resolve(base), overrides).get("init_from")
    if isinstance(init_from, str) and not Path(init_from).is_absolute():
        # ppmc-train reads it from the folder it runs in; a trial runs in Tune's
        overrides = {**overrides, "init_from": str(Path.cwd() / init_from)}
    asha = raw.get("asha")
    if asha is not None and not (isinstance(asha, dict) and set(asha) <= _ASHA_KEYS):
        raise ValueError(f"asha: takes {' and '.join(sorted(_ASHA_KEYS))}")
    try:
        settings = SweepSettings(
            base=base,
            overrides=overrides,
            search={str(k): _space(str(k), v) for k, v in search.items()},
            algorithm=raw.get("algorithm", "grid"),
            samples=raw.get("samples", 1),
            metric=raw.get("metric", "eval_success_rate"),
            mode=raw.get("mode", "max"),
            asha=AshaSettings(**asha) if asha is not None else None,
            cpus_per_trial=float(raw.get("cpus_per_trial", 1.0)),
            max_concurrent_trials=int(raw.get("max_concurrent_trials", 0)),
            search_seed=int(raw.get("search_seed", 0)),
        )
    except TypeError as error:
        raise ValueError(str(error)) from None
    _build_every_config(settings)
    return settings


def _build_every_config(settings: SweepSettings) -> None:
    """Build every trial config the grid can make (ranges at both ends): an unknown nested key
    or a bad value fails here, before any trial."""
    from trainer.config import TrainConfig

    with tempfile.TemporaryDirectory() as folder:
        config = Path(folder) / "trial.yaml"
        for params in settings.grid():
            config.write_text(yaml.safe_dump(settings.trial_config(params)))
            try:
                built = TrainConfig.load(config)
            except (ValueError, TypeError) as error:  # TypeError: a nested record's unknown key
                message = str(error).replace(f"config {config}: ", "")
                shown = ", ".join(f"{k}={v}" for k, v in params.items())
                raise ValueError(f"trial {shown}: {message}") from None
            if built.total_timesteps < built.eval_every_steps:
                raise ValueError(
                    f"total_timesteps {built.total_timesteps} < eval_every_steps "
                    f"{built.eval_every_steps}: a trial would never report an evaluation"
                )


class ReportEvaluations(BaseCallback):
    """After each periodic evaluation (a new line in ``RUN/evaluations.jsonl``, written by
    :class:`trainer.callbacks.PeriodicEval`), calls ``report`` with the run's progress and
    appends it to ``RUN/sweep_progress.jsonl``: ``steps``, ``train_success_rate`` (the last 100
    training episodes; 0 until one has ended) and ``train_episodes``, and the evaluation's
    ``eval_success_rate`` and ``eval_mean_time_s``.

    ``ppmc-sweep`` reports to Ray Tune with it, so early stopping (ASHA) compares trials on the
    held-out evaluation while they train. It runs before the run's own callbacks, so it looks at
    the log at the end of each rollout and of training, after the evaluation of that step was
    written. Evaluations from ``final_steps`` on wait for :meth:`report_final`, called once the
    run has saved its final model: Tune may end a trial at any report (ASHA does at the last),
    and that one must find the run folder complete. A resumed run reports only the evaluations
    it adds.
    """

    def __init__(
        self, out: Path, report: Callable[[dict[str, Any]], None], final_steps: int
    ) -> None:
        super().__init__()
        self.log = out / "evaluations.jsonl"
        self.progress = out / "sweep_progress.jsonl"
        self.report = report
        self.final_steps = final_steps
        self.seen = len(self.log.read_text().splitlines()) if self.log.is_file() else 0

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        self._report_new()

    def _on_training_end(self) -> None:
        self._report_new()

    def report_final(self) -> None:
        """Report the evaluations held back until the end of training."""
        self._report_new(final=True)

    def _report_new(self, final: bool = False) -> None:
        if not self.log.is_file():
            return
        lines = self.log.read_text().splitlines()
        model = getattr(self, "model", None)  # None: a resumed run that had no steps left
        successes = list(model.ep_success_buffer or ()) if model is not None else []
        for line in lines[self.seen :]:
            evaluation = json.loads(line)
            if evaluation["steps"] >= self.final_steps and not final:
                return
            metrics = {
                "steps": int(evaluation["steps"]),
                "train_success_rate": sum(successes) / len(successes) if successes else 0.0,
                "train_episodes": len(successes),
                "eval_success_rate": float(evaluation["success_rate"]),
                "eval_mean_time_s": float(evaluation["mean_time_s"]),
            }
            with self.progress.open("a") as fh:
                fh.write(json.dumps(metrics) + "\n")
            self.seen += 1
            self.report(metrics)


def _trial(params: dict[str, Any], sweep: dict[str, Any], out: str) -> None:
    """One Tune trial: its config written into its run folder and trained there, reporting at
    each periodic evaluation; an interrupted one goes on from its last checkpoint."""
    from ray import tune

    from trainer.config import TrainConfig
    from trainer.train import checkpoints, train

    settings = _from_dict(sweep)
    run = Path(out) / "trials" / tune.get_context().get_trial_id()
    run.mkdir(parents=True, exist_ok=True)
    config_path = run / "sweep_trial.yaml"
    config_path.write_text(yaml.safe_dump(settings.trial_config(params), sort_keys=False))
    (run / "sweep_params.json").write_text(json.dumps(params))
    config = TrainConfig.load(config_path)
    report = ReportEvaluations(run, tune.report, config.total_timesteps)
    train(config, run, resume=bool(checkpoints(run)), progress=False, callbacks=[report])
    report.report_final()


def _from_dict(d: Mapping[str, Any]) -> SweepSettings:
    """A :class:`SweepSettings` from its :meth:`SweepSettings.to_dict`."""
    search = {k: Space(*next(iter(v.items()))) for k, v in d["search"].items()}
    search = {k: Space(s.kind, tuple(s.values)) for k, s in search.items()}
    asha = AshaSettings(**d["asha"]) if d["asha"] else None
    rest = {k: v for k, v in d.items() if k not in ("base", "search", "asha")}
    return SweepSettings(base=Path(d["base"]), search=search, asha=asha, **rest)


def run_sweep(settings: SweepSettings, out: Path, resume: bool, progress: bool) -> dict[str, str]:
    """The sweep's trials through Tune on the connected Ray, into ``out``; returns each trial's
    Tune status (``TERMINATED``, or ``PENDING``, ``RUNNING``, ``PAUSED`` after an interruption)
    or, for one that failed, its error, by trial id."""
    from ray import tune

    out = out.resolve()
    record = out / "sweep.json"
    experiment = out / "tune"
    if resume:
        if not tune.Tuner.can_restore(experiment):
            raise ValueError(f"--resume: no sweep to continue in {out}")
        if not record.is_file() or json.loads(record.read_text()) != settings.to_dict():
            raise ValueError(f"--resume: {out} holds another sweep (its sweep.json differs)")
    elif experiment.exists():
        raise ValueError(
            f"{out} holds a sweep already: --resume continues it, or use another --out"
        )
    out.mkdir(parents=True, exist_ok=True)
    record.write_text(json.dumps(settings.to_dict(), indent=1))
    trainable = tune.with_resources(
        tune.with_parameters(_trial, sweep=settings.to_dict(), out=str(out)),
        {"cpu": settings.cpus_per_trial},
    )
    if resume:
        tuner = tune.Tuner.restore(
            str(experiment), trainable, resume_unfinished=True, resume_errored=True
        )
    else:
        tuner = tune.Tuner(
            trainable,
            param_space={k: s.to_tune() for k, s in settings.search.items()},
            tune_config=_tune_config(settings),
            run_config=tune.RunConfig(
                name="tune",
                storage_path=str(out),
                verbose=1 if progress else 0,
                failure_config=tune.FailureConfig(max_failures=0),
            ),
        )
    grid = tuner.fit()
    states = {t.trial_id: t.status for t in tune.ExperimentAnalysis(str(experiment)).trials}
    for result in (grid[i] for i in range(len(grid))):
        if result.error is not None and result.path:
            states[Path(result.path).name] = str(result.error).strip().splitlines()[-1]
    return states


def _tune_config(settings: SweepSettings) -> Any:
    from ray import tune

    search_alg: Any = None
    if settings.algorithm == "optuna":
        from ray.tune.search.optuna import OptunaSearch

        search_alg = OptunaSearch(seed=settings.search_seed)
    else:
        from ray.tune.search.basic_variant import BasicVariantGenerator

        search_alg = BasicVariantGenerator(random_state=settings.search_seed)
    scheduler = None
    if settings.asha is not None:
        from ray.tune.schedulers import ASHAScheduler

        scheduler = ASHAScheduler(
            time_attr="steps",
            max_t=_total_steps(settings),
            grace_period=settings.asha.grace_period_steps,
            reduction_factor=settings.asha.reduction_factor,
        )
    return tune.TuneConfig(
        metric=settings.metric,
        mode=settings.mode,
        search_alg=search_alg,
        scheduler=scheduler,
        num_samples=settings.samples,
        max_concurrent_trials=settings.max_concurrent_trials or None,
        trial_dirname_creator=lambda trial: trial.trial_id,
    )


def _total_steps(settings: SweepSettings) -> int:
    """The longest trial's steps (ASHA's last rung)."""
    from trainer.config import TrainConfig

    longest = 0
    with tempfile.TemporaryDirectory() as folder:
        config = Path(folder) / "trial.yaml"
        for params in settings.grid():
            config.write_text(yaml.safe_dump(settings.trial_config(params)))
            longest = max(longest, TrainConfig.load(config).total_timesteps)
    return longest


def summarize(
    settings: SweepSettings, out: Path, states: Mapping[str, str] | None = None
) -> list[dict[str, Any]]:
    """``summary.json``, ``summary.md`` and ``best_trials.png`` from the trials' run folders
    (``states``: :func:`run_sweep`'s); returns the trials, best first."""
    states = states or {}
    rows = []
    for run in sorted((out / "trials").glob("*/")):
        progress = run / "sweep_progress.jsonl"
        reports = (
            [json.loads(x) for x in progress.read_text().splitlines()] if progress.exists() else []
        )
        config = (
            yaml.safe_load((run / "config.yaml").read_text())
            if (run / "config.yaml").exists()
            else {}
        )
        total = int(config.get("total_timesteps", 0))
        values = [r[settings.metric] for r in reports]
        best = (max if settings.mode == "max" else min)(values) if values else None
        last = reports[-1] if reports else {}
        finished = (run / "final_model.zip").is_file()
        rows.append(
            {
                "trial": run.name,
                "params": json.loads((run / "sweep_params.json").read_text()),
                "status": _status(states.get(run.name), finished, last.get("steps", 0), total),
                "steps": last.get("steps", 0),
                "best": best,
                "last": last,
                "reports": reports,
            }
        )
    sign = -1.0 if settings.mode == "max" else 1.0
    rows.sort(key=lambda r: (r["best"] is None, sign * (r["best"] or 0.0), r["trial"]))
    (out / "summary.json").write_text(
        json.dumps({"metric": settings.metric, "mode": settings.mode, "trials": rows}, indent=1)
    )
    (out / "summary.md").write_text(summary_table(settings, rows))
    _plot(out / "best_trials.png", settings, rows[:5])
    return rows


def _status(state: str | None, finished: bool, steps: int, total: int) -> str:
    """done; stopped early (by ASHA); unfinished (an interrupted sweep: --resume); error: ..."""
    if finished and steps >= total:
        return "done"
    if state == "TERMINATED":
        return "stopped early"
    if state in (None, "PENDING", "RUNNING", "PAUSED"):
        return "unfinished"
    return f"error: {state}"


def summary_table(settings: SweepSettings, rows: list[dict[str, Any]]) -> str:
    keys = list(settings.search)
    lines = [
        f"Trials ranked by their best {settings.metric} ({settings.mode})",
        "",
        "| rank | trial | " + " | ".join(keys) + " | status | steps | best "
        f"{settings.metric} | train success | eval success | eval mean time (s) |",
        "|---:|---|" + "---|" * len(keys) + "---|---:|---:|---:|---:|---:|",
    ]
    for i, r in enumerate(rows, start=1):
        last = r["last"]
        cells = [_fmt(r["params"].get(k)) for k in keys]
        lines.append(
            f"| {i} | {r['trial']} | " + " | ".join(cells) + f" | {r['status']} | {r['steps']} | "
            f"{_fmt(r['best'])} | {_fmt(last.get('train_success_rate'))} | "
            f"{_fmt(last.get('eval_success_rate'))} | {_fmt(last.get('eval_mean_time_s'))} |"
        )
    return "\n".join(lines) + "\n"


def _fmt(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def _plot(path: Path, settings: SweepSettings, rows: list[dict[str, Any]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    for r in rows:
        steps = [p["steps"] for p in r["reports"]]
        values = [p[settings.metric] for p in r["reports"]]
        label = r["trial"] + " " + ", ".join(f"{k}={_fmt(v)}" for k, v in r["params"].items())
        ax.plot(steps, values, marker="o", label=label)
    ax.set(xlabel="training steps", ylabel=settings.metric, title=f"The best {len(rows)} trials")
    if rows:
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="ppmc-sweep",
        description="Ray Tune over ppmc-train configs: a grid, random or Optuna search over "
        "config keys and seeds, each trial a run folder in OUT/trials, ASHA early stopping "
        "optional, a summary table and a plot of the best trials (see trainer/sweep.py).",
    )
    parser.add_argument("--config", required=True, type=Path, help="sweep file (configs/sweeps)")
    parser.add_argument(
        "--out", required=True, type=Path, help="sweep folder, e.g. runs/sweeps/NAME"
    )
    parser.add_argument(
        "--ray",
        metavar="ADDRESS",
        help="a running Ray cluster to join: auto or HOST:PORT (default: start Ray on this "
        "machine); with several machines OUT must lie on a file system they share "
        "(docs/cluster.md)",
    )
    parser.add_argument("--resume", action="store_true", help="continue the sweep in OUT")
    parser.add_argument("--no-progress", action="store_true", help="no progress table")
    args = parser.parse_args(argv)

    from trainer.cluster import RaySettings, ray_session, require_ray

    try:
        require_ray()
        session = RaySettings(args.ray)
        settings = load_sweep(args.config)
        with ray_session(session):
            states = run_sweep(settings, args.out, args.resume, not args.no_progress)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    rows = summarize(settings, args.out.resolve(), states)
    print((args.out / "summary.md").read_text())
    if rows:
        print(f"best trial: {args.out / 'trials' / rows[0]['trial']}")
    print(f"summary: {args.out / 'summary.json'}, plot: {args.out / 'best_trials.png'}")
    failed = sum(r["status"].startswith("error") for r in rows)
    unfinished = sum(r["status"] == "unfinished" for r in rows)
    if failed:
        print(f"error: {failed} trial(s) failed (see summary.md)", file=sys.stderr)
    if unfinished:
        print(f"interrupted with {unfinished} trial(s) unfinished: --resume continues the sweep",
              file=sys.stderr)  # fmt: skip
    return 1 if failed or unfinished else 0


if __name__ == "__main__":
    sys.exit(main())
