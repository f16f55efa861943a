"""``ppmc-eval MODEL --suite FILE``: the protocol under a matrix of worlds, one named cell each.

A suite file (YAML; ``configs/suites/robustness.yaml`` is the shipped one) names its cells and,
optionally, the maps they run on::

    maps: ["1", "2", "3"]            # optional; --maps given on the command line wins
    cells:
      field: {}                      # the default profile, nominal
      friction_0.3:
        perturb: {wheel_friction: 0.3}
      lunar:
        profile: lunar

Each cell is a profile (``profile:``, default ``field``) with ``perturb:``'s settings
(``sim_vehicle.profiles``); every cell is validated before any trial runs, and a bad key or
value is one line naming the cell and the key. Each cell runs the evaluation protocol (the
cases, ``--trials`` per case and map, the trial seeds) into ``OUT/cells/NAME/trials.jsonl``, so
``--resume`` continues an interrupted suite cell by cell. ``OUT/results.json`` holds every cell's
rows, trials (``trial_rows``, as ``ppmc-eval``'s ``trials``) and full settings, ``OUT/table.md``
the cells' success, SPL and mean time and the failed trials, and ``OUT/suite_heatmap.png`` the
success rate per cell and map.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from sim_vehicle.profiles import get_profile
from trainer.evaluation.protocol import EvalSpec, TrialResult, summarize
from trainer.evaluation.report import failed_trials_table, trial_row
from trainer.evaluation.trials import evaluate

_CELL_KEYS = frozenset({"profile", "perturb"})
SUITES = Path(__file__).resolve().parents[2] / "configs" / "suites"


def suite_path(name: str) -> Path:
    """A suite file as given, or ``configs/suites/NAME.yaml``."""
    path = Path(name)
    if path.is_file():
        return path
    shipped = SUITES / f"{name}.yaml"
    if shipped.is_file():
        return shipped
    known = ", ".join(sorted(p.stem for p in SUITES.glob("*.yaml")))
    raise ValueError(f"suite {name!r} is neither a file nor one of configs/suites ({known})")


def load_suite(path: Path) -> tuple[dict[str, dict[str, Any]], tuple[str, ...] | None]:
    """(cells by name: {"profile", "perturb"}, the file's maps or None); ValueError of one line
    naming the file, the cell and the key for anything it cannot run."""
    try:
        raw = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as error:
        raise ValueError(f"cannot read suite {path}: {error}") from None
    if not isinstance(raw, dict) or not isinstance(raw.get("cells"), dict) or not raw["cells"]:
        raise ValueError(f"suite {path}: expected a mapping with a non-empty 'cells' mapping")
    unknown = set(raw) - {"cells", "maps"}
    if unknown:
        raise ValueError(f"suite {path}: unknown key(s) {', '.join(sorted(unknown))}")
    maps = raw.get("maps")
    if maps is not None and not (isinstance(maps, list) and maps):
        raise ValueError(f"suite {path}: maps must be a non-empty list")
    cells: dict[str, dict[str, Any]] = {}
    for name, body in raw["cells"].items():
        body = body or {}
        where = f"suite {path}: cell {name!r}"
        if not isinstance(body, dict) or set(body) - _CELL_KEYS:
            raise ValueError(f"{where}: a cell holds only {' and '.join(sorted(_CELL_KEYS))}")
        perturb = body.get("perturb") or {}
        if not isinstance(perturb, Mapping):
            raise ValueError(f"{where}: perturb must be a mapping of KEY: VALUE")
        profile = str(body.get("profile", "field"))
        try:
            checked = get_profile(profile).apply(perturb)
        except ValueError as error:
            raise ValueError(f"{where}: {error}") from None
        cells[str(name)] = {"profile": profile, "perturb": dict(checked.perturbations)}
    return cells, tuple(str(m) for m in maps) if maps is not None else None


def cell_specs(base: EvalSpec, cells: Mapping[str, Mapping[str, Any]]) -> dict[str, EvalSpec]:
    """The protocol ``base`` under each cell's world."""
    return {
        name: replace(base, sim_profile=c["profile"], perturb=tuple(c["perturb"].items()))
        for name, c in cells.items()
    }


def run_suite(
    specs: Mapping[str, EvalSpec],
    out: Path,
    workers: int = 0,
    progress: bool = True,
    resume: bool = False,
    ray: bool = False,
) -> dict[str, list[TrialResult]]:
    """Every cell's trials, each journalled in ``out/cells/NAME/trials.jsonl`` (``ray``: as Ray
    tasks, see ``trials.evaluate``)."""
    results = {}
    for i, (name, spec) in enumerate(specs.items()):
        journal = out / "cells" / name / "trials.jsonl"
        desc = f"cell {i + 1}/{len(specs)} {name}"
        results[name] = evaluate(spec, workers, progress, journal, resume, desc=desc, ray=ray)
    return results


def write_suite(
    suite: Path,
    specs: Mapping[str, EvalSpec],
    results: Mapping[str, list[TrialResult]],
    out: Path,
    description: str,
) -> dict[str, Any]:
    """``results.json``, ``table.md`` and the heatmap; returns what results.json holds."""
    cells: list[dict[str, Any]] = []
    for name, spec in specs.items():
        trials = results[name]
        rows = [
            summarize([t for t in trials if t.case == case and t.map == m])
            for case, _ in spec.cases
            for m in spec.maps
        ]
        ok = [t for t in trials if t.success]
        cells.append(
            {
                "cell": name,
                "profile": spec.profile.to_dict(),
                "trials": len(trials),
                "successes": len(ok),
                "success_rate": len(ok) / len(trials),
                "spl": float(np.mean([t.spl for t in trials])),
                "mean_time_s": float(np.mean([t.time_s for t in ok])) if ok else None,
                "by_map": {
                    m: sum(t.success for t in trials if t.map == m)
                    / max(1, sum(t.map == m for t in trials))
                    for m in spec.maps
                },
                "rows": rows,
                "trial_rows": [trial_row(t) | {"cell": name} for t in trials],
            }
        )
    first = next(iter(specs.values()))
    doc = {
        "suite": str(suite),
        "model": first.model,
        "policy": description,
        "maps": list(first.maps),
        "trials_per_case_and_map": first.trials,
        "base_seed": first.seed,
        "cases": {c: [list(w) for w in wps] for c, wps in first.cases},
        "cells": cells,
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(doc, indent=1))
    failed = failed_trials_table([t for c in cells for t in c["trial_rows"]], cell=True)
    (out / "table.md").write_text("\n".join([suite_table(cells), *failed]))
    _heatmap(out / "suite_heatmap.png", cells, list(first.maps))
    return doc


def suite_table(cells: list[dict[str, Any]]) -> str:
    lines = [
        "| cell | settings | success | SPL | mean time (s) |",
        "|---|---|---:|---:|---:|",
    ]
    for c in cells:
        p = c["profile"]
        settings = ", ".join(f"{k}={v}" for k, v in p["perturbations"].items())
        settings = f"{p['name']}" + (f": {settings}" if settings else "")
        t = c["mean_time_s"]
        lines.append(
            f"| {c['cell']} | {settings} | {100 * c['success_rate']:.1f}% "
            f"({c['successes']}/{c['trials']}) | {c['spl']:.3f} | "
            f"{'-' if t is None else f'{t:.1f}'} |"
        )
    return "\n".join(lines) + "\n"


def _heatmap(path: Path, cells: list[dict[str, Any]], maps: list[str]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grid = np.array([[c["by_map"][m] for m in maps] for c in cells])
    fig, ax = plt.subplots(figsize=(3.5 + 1.1 * len(maps), 0.9 + 0.42 * len(cells)))
    image = ax.imshow(grid, vmin=0.0, vmax=1.0, cmap="RdYlGn", aspect="auto")
    ax.set_xticks(range(len(maps)), [f"Map {m}" for m in maps])
    ax.set_yticks(range(len(cells)), [c["cell"] for c in cells])
    for i in range(len(cells)):
        for j in range(len(maps)):
            ax.text(j, i, f"{100 * grid[i, j]:.0f}%", ha="center", va="center", fontsize=8)
    fig.colorbar(image, ax=ax, label="success rate")
    ax.set_title("Success per cell and map")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
