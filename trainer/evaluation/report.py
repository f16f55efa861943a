"""An evaluation's outputs: ``results.json``, ``table.md`` and PNG figures.

``results.json`` holds ``rows`` (one per (case, map)), ``protocol`` (the settings used),
``total`` and ``trials`` (every trial, without its path); ``table.md`` is in the layout of the
paper's Table II. The figures: every trial's path per map (Fig. 5), the paths per case and map
(Fig. 6) and a 3D path over the terrain (Fig. 3).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from trainer.env import PpmcSettings
from trainer.evaluation.protocol import EvalSpec, TrialResult, evaluation_settings, summarize


def write_outputs(
    spec: EvalSpec,
    results: Sequence[TrialResult],
    out: Path,
    description: str,
    settings: PpmcSettings,
) -> dict[str, Any]:
    """Write ``results.json``, ``table.md`` and the figures of ``results`` into ``out``; returns
    what ``results.json`` holds. ``description`` names the policy, ``settings`` are the env
    settings it expects (the protocol's are made from them)."""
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
        "env": evaluation_settings(
            settings, spec.maps[0], spec.stuck_time_s, spec.sim_profile, spec.perturb
        ).to_dict()
        | {"map": list(spec.maps)},
        "profile": spec.profile.to_dict(),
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
    trials = [trial_row(r) for r in results]
    doc = {"protocol": protocol, "rows": rows, "total": total, "trials": trials}
    (out / "results.json").write_text(json.dumps(doc, indent=1))
    (out / "table.md").write_text(table_markdown(spec, rows, total, trials))
    _figures(spec, results, out, settings)
    return doc


def trial_row(result: TrialResult) -> dict[str, Any]:
    """One trial as ``results.json`` holds it: every field but the path, its SPL, where it ended
    and the ground's slope there (``Terrain.slope``): a rover stuck on a slope steeper than its
    wheels' friction could not have climbed it."""
    from sim_vehicle.terrain import load_terrain

    x, y, _ = result.path_xyz_m[-1]
    terrain = load_terrain(result.map)
    slope = round(terrain.slope(x, y), 3) if terrain.contains(x, y) else None
    return {k: v for k, v in asdict(result).items() if k != "path_xyz_m"} | {
        "spl": result.spl,
        "end_xy_m": [round(x, 3), round(y, 3)],
        "end_ground_slope": slope,  # None: off the map
    }


def table_markdown(
    spec: EvalSpec,
    rows: Sequence[dict[str, Any]],
    total: dict[str, Any],
    trials: Sequence[dict[str, Any]],
) -> str:
    """Table II of the paper (success per case and map), then SPL and mean time to finish, then
    the failed ``trials`` (``trial_row``), one line each."""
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
    lines += failed_trials_table(trials)
    return "\n".join(lines)


def _figures(
    spec: EvalSpec, results: Sequence[TrialResult], out: Path, settings: PpmcSettings
) -> None:
    import matplotlib.pyplot as plt

    from sim_vehicle.terrain import load_terrain
    from trainer.evaluation.plots import draw_mission, draw_terrain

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

    from trainer.evaluation.plots import draw_mission, draw_terrain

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


def failed_trials_table(trials: Sequence[dict[str, Any]], cell: bool = False) -> list[str]:
    """The failed ones of ``trials`` (``trial_row``s) as Markdown lines, one trial each, with
    where it ended and the ground's slope there; none if none failed. ``cell``: a first column
    with each trial's suite cell."""
    failed = [t for t in trials if not t["success"]]
    if not failed:
        return []
    first, rule = ("| Cell ", "|---") if cell else ("", "")
    lines = [
        "Failed trials",
        "",
        f"{first}| Test Case | Map | Seed | Failure | Time (s) | Waypoints reached "
        "| Ended at (x, y) m | Ground slope there |",
        f"{rule}|---|---|---:|---|---:|---:|---|---:|",
    ]
    for trial in failed:
        (x, y), slope = trial["end_xy_m"], trial["end_ground_slope"]
        lead = f"| {trial['cell']} " if cell else ""
        lines.append(
            f"{lead}| {trial['case']} | {trial['map']} | {trial['seed']} | {trial['failure']} "
            f"| {trial['time_s']:.1f} | {trial['waypoints_reached']} | ({x:.2f}, {y:.2f}) "
            f"| {'-' if slope is None else f'{slope:.2f}'} |"
        )
    return [*lines, ""]
