"""Running an evaluation's trials: a policy of any MODEL form, on a pool of processes.

MODEL is a run folder, an SB3 zip, an exported ONNX file (run through onnxruntime by the same
``runtime.policy.Policy`` the vehicle flies) or ``scripted`` (the hand-written follower of
``trainer.scripted``, a baseline with a known outcome). Each worker process loads the policy
once and keeps one env per map, so a trial costs only its own steps. With ``ray=True`` the
trials are Ray tasks on the connected cluster instead (``trainer.cluster``), each computed by
the same ``run_task``.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterable, Iterator
from dataclasses import replace
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from trainer.env import CloverPpmcEnv, PpmcSettings
from trainer.evaluation.journal import open_journal, trial_record
from trainer.evaluation.protocol import (
    EvalSpec,
    Policy,
    TrialResult,
    evaluation_settings,
    run_trial,
)


def load_policy(model: str, recovery: bool = True) -> tuple[Policy, PpmcSettings, str]:
    """(policy, env settings it expects, a description) for any MODEL form. The settings hold
    the stall recovery the model was made with (its contract's, or its run's), unless
    ``recovery`` is False."""
    policy, settings, description = _load_policy(model)
    if settings.recovery and not recovery:
        return policy, replace(settings, recovery=None), description + " without its recovery"
    if settings.recovery:
        return policy, settings, description + " with its stall recovery"
    return policy, settings, description


def _load_policy(model: str) -> tuple[Policy, PpmcSettings, str]:
    if model == "scripted":
        from trainer.scripted import ego20_policy

        return ego20_policy, PpmcSettings(layout="ego-20"), "scripted heading follower"
    path = Path(model)
    if path.suffix == ".onnx":
        from runtime.policy import Policy as OnnxPolicy

        onnx_policy = OnnxPolicy(path)
        c = onnx_policy.contract
        settings = PpmcSettings(layout=c.layout_name, recovery=c.recovery)
        return onnx_policy.act, settings, f"ONNX {path.name}"
    import torch

    from trainer.export import deterministic_module, find_trained_model

    torch.set_num_threads(1)
    trained = find_trained_model(path)
    module = deterministic_module(trained)

    def act(obs: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
        with torch.no_grad():
            out: npt.NDArray[np.float32] = module(torch.as_tensor(obs[None]))[0].numpy()
        return out

    return act, trained.settings, f"SB3 {trained.algo} {trained.model_path}"


@contextlib.contextmanager
def _pool_runner(
    spec: EvalSpec, workers: int
) -> Iterator[Callable[[Iterable[Any]], Iterator[TrialResult]]]:
    """The local pool: ``run(tasks)`` yields trials as they end; leaving the block terminates
    the trials still running."""
    with get_context("forkserver").Pool(workers, _init_worker, (spec,)) as pool:
        yield lambda todo: pool.imap_unordered(_run_task, todo)


_worker: dict[str, Any] = {}
"""A worker process's policy, its env settings, the evaluation's spec and its env per map."""


def _init_worker(spec: EvalSpec) -> None:
    _worker["policy"], _worker["settings"], _ = load_policy(spec.model, spec.recovery)
    _worker["spec"] = spec
    _worker["envs"] = {}


def run_task(
    spec: EvalSpec, task: tuple[str, tuple[tuple[float, float], ...], str, int]
) -> TrialResult:
    """One trial of ``spec`` in this process, its policy and envs kept for the next (a Ray
    worker's way in: it may run trials of several evaluations)."""
    if _worker.get("spec") != spec:
        _init_worker(spec)
    return _run_task(task)


def _run_task(task: tuple[str, tuple[tuple[float, float], ...], str, int]) -> TrialResult:
    case, waypoints, map_name, seed = task
    envs = _worker["envs"]
    if map_name not in envs:
        spec = _worker["spec"]
        settings = evaluation_settings(
            _worker["settings"], map_name, spec.stuck_time_s, spec.sim_profile, spec.perturb
        )
        envs[map_name] = CloverPpmcEnv(settings)
    return run_trial(envs[map_name], _worker["policy"], case, waypoints, seed)


def evaluate(
    spec: EvalSpec,
    workers: int = 0,
    progress: bool = True,
    journal: Path | None = None,
    resume: bool = False,
    max_failures: int | None = None,
    desc: str = "trials",
    ray: bool = False,
) -> list[TrialResult]:
    """Run the spec's trials on ``workers`` processes; with ``journal``, append every trial to
    it as it ends, and with ``resume`` keep the trials it already holds. ``max_failures`` ends
    the evaluation once more trials than that have failed (or runs none if the kept ones
    already did): to screen checkpoints against a target such as 360/360 (0) or 358/360 (2),
    which that many failures decide, in minutes rather than the hour a full evaluation takes.
    Trials start in the spec's order (case, map, seed), so put the cells most likely to fail
    first. ``ray``: each trial a Ray task on the cluster this process is connected to
    (``trainer.cluster.ray_session``), ``workers`` then at most that many at once (0: as many
    as the cluster has CPUs)."""
    tasks = [
        (case, wps, m, spec.seed + i)
        for case, wps in spec.cases
        for m in spec.maps
        for i in range(spec.trials)
    ]
    load_policy(spec.model)  # fail here, with the reason, not inside a worker
    from tqdm import tqdm

    with open_journal(journal, spec, resume) as (log, results):
        held = {(r.case, r.map, r.seed) for r in results}
        todo = [t for t in tasks if (t[0], t[2], t[3]) not in held]
        failures = sum(not r.success for r in results)
        if max_failures is not None and failures > max_failures:
            todo = []
        kept = len(tasks) - len(todo)  # initial=: the rate and ETA count only this run's trials
        bar = tqdm(total=len(tasks), initial=kept, desc=desc, unit="trial", disable=not progress)
        if ray:
            from trainer.cluster import ray_trial_runner

            runner = ray_trial_runner(spec, workers)
        else:
            runner = _pool_runner(spec, workers or os.cpu_count() or 1)
        with runner as run_all:
            for result in run_all(todo):
                results.append(result)
                log.write(trial_record(result) + "\n")
                log.flush()
                done = sum(r.success for r in results)
                bar.set_postfix_str(f"{done}/{len(results)} successful")
                bar.update()
                failures += not result.success
                if max_failures is not None and failures > max_failures:
                    break  # leaving the runner's block ends the trials still running
        bar.close()
    order = {(c, m): i for i, (c, m) in enumerate((c, m) for c, _ in spec.cases for m in spec.maps)}
    results.sort(key=lambda r: (order[(r.case, r.map)], r.seed))
    return results
