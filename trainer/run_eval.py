"""``ppmc-eval``: the evaluation protocol over test cases x maps x trials, on all cores.

MODEL is a run folder, an SB3 zip, an exported ONNX file (run through onnxruntime by the same
``runtime.policy.Policy`` the vehicle flies) or ``scripted`` (the hand-written follower of
``trainer.scripted``, a baseline with a known outcome). Writes ``results.json`` (``rows``: one per
(case, map); ``protocol``: the settings used; ``trials``: every trial), ``table.md`` in the layout
of the paper's Table II, and PNG figures: every trial's path per map (Fig. 5), the paths per case
and map (Fig. 6) and a 3D path over the terrain (Fig. 3).

A full evaluation takes most of an hour on two cores, so each trial is appended to
``trials.jsonl`` in the output folder as it ends, and ``--resume`` runs only the trials that the
file does not hold yet (after a crash, Ctrl-C or a killed job).
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import math
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, replace
from multiprocessing import get_context
from pathlib import Path
from typing import IO, Any

import numpy as np
import numpy.typing as npt

from sim_vehicle.settings import SimSettings
from sim_vehicle.terrain import map_params
from trainer.env import CloverPpmcEnv, PpmcSettings
from trainer.evaluate import (
    PAPER_CASES,
    STUCK_TIME_S,
    TrialResult,
    evaluation_settings,
    run_trial,
    summarize,
)

Policy = Callable[[npt.NDArray[np.float32]], npt.NDArray[np.float32]]
Cases = dict[str, tuple[tuple[float, float], ...]]


@dataclass(frozen=True)
class EvalSpec:
    model: str
    maps: tuple[str, ...] = ("1", "2", "3")
    trials: int = 30
    seed: int = 0
    cases: tuple[tuple[str, tuple[tuple[float, float], ...]], ...] = tuple(PAPER_CASES.items())
    stuck_time_s: float = STUCK_TIME_S
    recovery: bool = True  # run the stall recovery the model names; False: the policy alone

    def __post_init__(self) -> None:
        if self.trials < 1:
            raise ValueError(f"--trials must be >= 1, got {self.trials}")
        for m in self.maps:
            map_params(m)
        if not self.cases:
            raise ValueError("no test cases")
        if not (self.stuck_time_s >= 0 and math.isfinite(self.stuck_time_s)):
            raise ValueError(f"--stuck-time must be >= 0, got {self.stuck_time_s}")


def load_cases(path: Path) -> Cases:
    """A cases file: JSON ``{"name": [[x1, y1], [x2, y2], ...], ...}`` in metres ENU."""
    try:
        raw = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"cannot read cases file {path}: {exc}") from None
    if not isinstance(raw, dict) or not raw:
        raise ValueError(f"{path}: expected an object of case name -> list of [x, y] waypoints")
    cases: Cases = {}
    for name, wps in raw.items():
        try:
            pts = tuple((float(x), float(y)) for x, y in wps)
        except (TypeError, ValueError):
            raise ValueError(f"{path}: case {name!r} must be a list of [x, y] pairs") from None
        if not pts or not all(np.isfinite(pts).flatten()):
            raise ValueError(f"{path}: case {name!r} needs finite waypoints")
        cases[str(name)] = pts
    return cases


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


_worker: dict[str, Any] = {}


def _init_worker(model: str, stuck_time_s: float, recovery: bool) -> None:
    _worker["policy"], _worker["settings"], _ = load_policy(model, recovery)
    _worker["stuck_time_s"] = stuck_time_s
    _worker["envs"] = {}


def _run_task(task: tuple[str, tuple[tuple[float, float], ...], str, int]) -> TrialResult:
    case, waypoints, map_name, seed = task
    envs = _worker["envs"]
    if map_name not in envs:
        settings = evaluation_settings(_worker["settings"], map_name, _worker["stuck_time_s"])
        envs[map_name] = CloverPpmcEnv(settings)
    return run_trial(envs[map_name], _worker["policy"], case, waypoints, seed)


def _journal_header(spec: EvalSpec) -> dict[str, Any]:
    """What a journal's trials depend on: the spec, the evaluation physics and, for a model
    file, its content."""
    model = Path(spec.model)
    digest = hashlib.sha256(model.read_bytes()).hexdigest() if model.is_file() else None
    header = {"spec": asdict(spec), "physics": asdict(SimSettings()), "model_sha256": digest}
    return dict(json.loads(json.dumps(header)))


def _record(result: TrialResult) -> str:
    return json.dumps(asdict(result) | {"path_xyz_m": np.round(result.path_xyz_m, 4).tolist()})


def _read_journal(journal: Path, header: dict[str, Any]) -> list[TrialResult]:
    lines = journal.read_text().splitlines()
    if not lines or json.loads(lines[0]) != header:
        raise ValueError(
            f"{journal} holds the trials of another evaluation (model, maps, cases, trials, seed, "
            "stuck time, recovery or physics differ); use another --out, or leave out --resume "
            "to start afresh"
        )
    done = []
    for i, line in enumerate(lines[1:], start=2):
        try:
            record = json.loads(line)
            record["path_xyz_m"] = [tuple(p) for p in record["path_xyz_m"]]
            done.append(TrialResult(**record))
        except (ValueError, TypeError, KeyError):
            if i == len(lines):  # the last line of a killed run may be cut off
                break
            raise ValueError(f"{journal}:{i} is not a trial record") from None
    return done


def evaluate(
    spec: EvalSpec,
    workers: int = 0,
    progress: bool = True,
    journal: Path | None = None,
    resume: bool = False,
    stop_at_failure: bool = False,
) -> list[TrialResult]:
    """Run the spec's trials on ``workers`` processes; with ``journal``, append every trial to
    it as it ends, and with ``resume`` keep the trials it already holds. ``stop_at_failure``
    ends the evaluation at the first failed trial (or runs none if a kept one failed): to
    screen checkpoints against a 100 % target, where one failure decides, in minutes rather
    than the hour a full evaluation takes. Trials start in the spec's order (case, map, seed),
    so put the cells most likely to fail first."""
    tasks = [
        (case, wps, m, spec.seed + i)
        for case, wps in spec.cases
        for m in spec.maps
        for i in range(spec.trials)
    ]
    load_policy(spec.model)  # fail here, with the reason, not inside a worker
    from tqdm import tqdm

    with _open_journal(journal, spec, resume) as (log, results):
        held = {(r.case, r.map, r.seed) for r in results}
        todo = [t for t in tasks if (t[0], t[2], t[3]) not in held]
        if stop_at_failure and not all(r.success for r in results):
            todo = []
        workers = workers or os.cpu_count() or 1
        kept = len(tasks) - len(todo)  # initial=: the rate and ETA count only this run's trials
        bar = tqdm(
            total=len(tasks), initial=kept, desc="trials", unit="trial", disable=not progress
        )
        init_args = (spec.model, spec.stuck_time_s, spec.recovery)
        with get_context("forkserver").Pool(workers, _init_worker, init_args) as pool:
            for result in pool.imap_unordered(_run_task, todo):
                results.append(result)
                log.write(_record(result) + "\n")
                log.flush()
                done = sum(r.success for r in results)
                bar.set_postfix_str(f"{done}/{len(results)} successful")
                bar.update()
                if stop_at_failure and not result.success:
                    break  # leaving the pool's block terminates the trials still running
        bar.close()
    order = {(c, m): i for i, (c, m) in enumerate((c, m) for c, _ in spec.cases for m in spec.maps)}
    results.sort(key=lambda r: (order[(r.case, r.map)], r.seed))
    return results


@contextlib.contextmanager
def _open_journal(
    journal: Path | None, spec: EvalSpec, resume: bool
) -> Iterator[tuple[IO[str], list[TrialResult]]]:
    """The journal, locked and rewritten (header, then the trials kept with ``resume``, without
    a cut-off last line), and those trials. The lock refuses a second evaluation into the same
    folder, whose records would mix with this one's."""
    if journal is None:
        with open(os.devnull, "w") as log:
            yield log, []
        return
    journal.parent.mkdir(parents=True, exist_ok=True)
    had_trials = journal.exists() and journal.stat().st_size > 0
    with open(journal, "a") as log:
        try:
            fcntl.flock(log, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ValueError(
                f"{journal} is being written by another evaluation; wait for it to end or use "
                "another --out"
            ) from None
        header = _journal_header(spec)
        results = _read_journal(journal, header) if resume and had_trials else []
        log.truncate(0)
        log.write("".join(f"{line}\n" for line in [json.dumps(header), *map(_record, results)]))
        log.flush()
        yield log, results


def write_outputs(
    spec: EvalSpec,
    results: Sequence[TrialResult],
    out: Path,
    description: str,
    settings: PpmcSettings,
) -> dict[str, Any]:
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for case, _ in spec.cases:
        for m in spec.maps:
            rows.append(summarize([r for r in results if r.case == case and r.map == m]))
    protocol = {
        "model": spec.model,
        "policy": description,
        "maps": list(spec.maps),
        "trials_per_case_and_map": spec.trials,
        "base_seed": spec.seed,
        "cases": {c: [list(w) for w in wps] for c, wps in spec.cases},
        "env": evaluation_settings(settings, spec.maps[0], spec.stuck_time_s).to_dict()
        | {"map": list(spec.maps)},
        "start": "origin, heading uniform in [-pi, pi), jitter +-3 cm, seed = base_seed + trial",
        "time_budget": "each leg max(100 s, 2 x leg length / top speed)",
    }
    total = {
        "trials": len(results),
        "successes": sum(r.success for r in results),
        "spl": float(np.mean([r.spl for r in results])),
        "recoveries": sum(r.recoveries for r in results),
        "trials_with_recoveries": sum(r.recoveries > 0 for r in results),
    }
    trials = [
        {k: v for k, v in asdict(r).items() if k != "path_xyz_m"} | {"spl": r.spl} for r in results
    ]
    doc = {"protocol": protocol, "rows": rows, "total": total, "trials": trials}
    (out / "results.json").write_text(json.dumps(doc, indent=1))
    (out / "table.md").write_text(table_markdown(spec, rows, total))
    _figures(spec, results, out, settings)
    return doc


def table_markdown(spec: EvalSpec, rows: Sequence[dict[str, Any]], total: dict[str, Any]) -> str:
    """Table II of the paper (success per case and map), then SPL and mean time to finish."""
    by = {(r["case"], r["map"]): r for r in rows}
    head = "| Test Case | Goal Coordinates | " + " | ".join(f"Map {m}" for m in spec.maps) + " |"
    rule = "|---|---|" + "---:|" * len(spec.maps)
    lines = ["Success ratio (successes / trials)", "", head, rule]
    for case, wps in spec.cases:
        goal = " -> ".join(f"({x:g},{y:g})" for x, y in wps)
        cells = []
        for m in spec.maps:
            r = by[(case, m)]
            cells.append(f"{100 * r['success_rate']:.0f}% ({r['successes']}/{r['trials']})")
        lines.append(f"| {case} | {goal} | " + " | ".join(cells) + " |")
    lines += ["", "SPL / mean time to finish (s)", "", head, rule]
    for case, wps in spec.cases:
        goal = " -> ".join(f"({x:g},{y:g})" for x, y in wps)
        cells = []
        for m in spec.maps:
            r = by[(case, m)]
            t = f"{r['mean_time_s']:.1f}" if r["mean_time_s"] is not None else "-"
            cells.append(f"{r['spl']:.3f} / {t}")
        lines.append(f"| {case} | {goal} | " + " | ".join(cells) + " |")
    lines += [
        "",
        f"Total: {total['successes']}/{total['trials']} trials successful, "
        f"mean SPL {total['spl']:.3f}.",
        "",
    ]
    if total["recoveries"]:
        lines += [
            f"Stall recovery: {total['recoveries']} maneuvers in "
            f"{total['trials_with_recoveries']} of the {total['trials']} trials.",
            "",
        ]
    return "\n".join(lines)


def _figures(
    spec: EvalSpec, results: Sequence[TrialResult], out: Path, settings: PpmcSettings
) -> None:
    import matplotlib.pyplot as plt

    from sim_vehicle.terrain import load_terrain
    from trainer.plots import draw_mission, draw_terrain

    perimeter = settings.perimeter_half_m
    extent = max(14.0, *(abs(v) + 2 for _, wps in spec.cases for w in wps for v in w))
    for m in spec.maps:  # Fig. 5: every trial of every case on one map
        mine = [r for r in results if r.map == m]
        fig_path = out / f"fig5_all_trials_map{m.replace(':', '_')}.png"
        _fig5(fig_path, load_terrain(m), mine, spec, perimeter, extent)

    cases = [c for c, _ in spec.cases]
    fig, axes = plt.subplots(
        len(cases), len(spec.maps), squeeze=False, figsize=(4.2 * len(spec.maps), 3.8 * len(cases))
    )
    for i, (case, wps) in enumerate(spec.cases):  # Fig. 6: per case and map
        for j, m in enumerate(spec.maps):
            ax = axes[i][j]
            draw_terrain(ax, load_terrain(m), extent)
            draw_mission(ax, wps, perimeter)
            for r in results:
                if r.case == case and r.map == m:
                    xy = np.asarray(r.path_xyz_m)
                    ax.plot(xy[:, 0], xy[:, 1], lw=0.8, color="tab:blue", alpha=0.6)
            ax.set(title=f"case {case}, map {m}", aspect="equal")
    fig.tight_layout()
    fig.savefig(out / "fig6_paths_per_case_and_map.png", dpi=80)
    plt.close(fig)

    case, wps = spec.cases[0]  # Fig. 3: one path per map in 3D over the surface
    fig = plt.figure(figsize=(5.5 * len(spec.maps), 5))
    for j, m in enumerate(spec.maps):
        terrain = load_terrain(m)
        ax = fig.add_subplot(1, len(spec.maps), j + 1, projection="3d")
        trial = next(r for r in results if r.case == case and r.map == m)
        p = np.asarray(trial.path_xyz_m)
        pts = np.vstack([p[:, :2], np.asarray(wps)])
        lo_xy, hi_xy = pts.min(axis=0) - 1.5, pts.max(axis=0) + 1.5
        x0, x1 = np.searchsorted(terrain.axis_m, [lo_xy[0], hi_xy[0]])
        y0, y1 = np.searchsorted(terrain.axis_m, [lo_xy[1], hi_xy[1]])
        ix, iy = np.arange(int(x0), int(x1), 2), np.arange(int(y0), int(y1), 2)
        xx, yy = np.meshgrid(terrain.axis_m[ix], terrain.axis_m[iy])
        ax.plot_surface(
            xx,
            yy,
            terrain.heights_m[np.ix_(iy, ix)],
            cmap="terrain",
            alpha=0.5,
            linewidth=0,
            antialiased=False,
            zorder=1,
        )
        ax.plot(p[:, 0], p[:, 1], p[:, 2] + 0.05, color="red", lw=2.0, zorder=10)
        ax.set(title=f"case {case}, map {m}", xlabel="x (m)", ylabel="y (m)", zlabel="z (m)")
        ax.set_box_aspect((hi_xy[0] - lo_xy[0], hi_xy[1] - lo_xy[1], 4.0))
    fig.tight_layout()
    fig.savefig(out / f"fig3_3d_case{case}.png", dpi=80)
    plt.close(fig)


def _fig5(
    fig_path: Path,
    terrain: Any,
    mine: Sequence[TrialResult],
    spec: EvalSpec,
    perimeter: float,
    extent: float,
) -> None:
    """Every trial on one map over its terrain, with each case's waypoints; failures orange."""
    import matplotlib.pyplot as plt

    from trainer.plots import draw_mission, draw_terrain

    fig, ax = plt.subplots(figsize=(6.5, 5.5))
    draw_terrain(ax, terrain, extent)
    for _, wps in spec.cases:
        draw_mission(ax, wps, perimeter)
    for r in mine:
        xy = np.asarray(r.path_xyz_m)
        ax.plot(
            xy[:, 0], xy[:, 1], lw=0.7, color="tab:blue" if r.success else "tab:orange", alpha=0.6
        )
    ok = sum(r.success for r in mine)
    ax.set(
        xlabel="x east (m)",
        ylabel="y north (m)",
        aspect="equal",
        title=f"All trials, map {terrain.name} ({ok}/{len(mine)} successful)",
    )
    fig.tight_layout()
    fig.savefig(fig_path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    import argparse
    import sys

    parser = argparse.ArgumentParser(
        prog="ppmc-eval",
        description="Evaluate a policy with the protocol of DESIGN.md: each test case on each "
        "map, N trials (start heading and jitter from the trial seed), deterministic actions.",
    )
    parser.add_argument("model", help="run folder, SB3 .zip, exported .onnx, or 'scripted'")
    parser.add_argument(
        "--maps",
        nargs="+",
        default=["1", "2", "3"],
        help="maps: 1, 2, 3 or random:SEED (default: 1 2 3)",
    )
    parser.add_argument("--trials", type=int, default=30, help="trials per case and map")
    parser.add_argument(
        "--cases", type=Path, help="JSON file of cases (default: the paper's four test cases)"
    )
    parser.add_argument("--seed", type=int, default=0, help="base seed of the trials")
    parser.add_argument(
        "--stuck-time",
        type=float,
        default=STUCK_TIME_S,
        metavar="S",
        help="a trial stalled for S seconds fails, as the runtime's stuck failsafe would stop "
        f"the vehicle (default: {STUCK_TIME_S:g}; 0: off, DESIGN.md's protocol exactly)",
    )
    parser.add_argument(
        "--no-recovery",
        action="store_true",
        help="evaluate the policy alone, without the stall recovery (protocols.recovery) that "
        "its contract or run names",
    )
    parser.add_argument("--workers", type=int, default=0, help="processes (default: all cores)")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument(
        "--resume",
        action="store_true",
        help="keep the trials an interrupted run of the same evaluation left in "
        "OUT/trials.jsonl and run only the others",
    )
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    try:
        spec = EvalSpec(
            model=args.model,
            maps=tuple(args.maps),
            trials=args.trials,
            seed=args.seed,
            stuck_time_s=args.stuck_time,
            recovery=not args.no_recovery,
        )
        if args.cases:
            spec = replace(spec, cases=tuple(load_cases(args.cases).items()))
        _, settings, description = load_policy(spec.model, spec.recovery)
        results = evaluate(
            spec,
            args.workers,
            progress=not args.no_progress,
            journal=args.out / "trials.jsonl",
            resume=args.resume,
        )
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    write_outputs(spec, results, args.out, description, settings)
    print((args.out / "table.md").read_text())
    print(f"results: {args.out / 'results.json'}")
    return 0
