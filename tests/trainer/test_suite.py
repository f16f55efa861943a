"""``ppmc-eval --suite``: the suite file's validation and a small suite through the real CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from sim_vehicle.settings import EARTH_GRAVITY_M_S2, SimSettings
from trainer.evaluation.suite import load_suite

REPO = Path(__file__).resolve().parents[2]


def _suite(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "suite.yaml"
    path.write_text(text)
    return path


def test_the_shipped_robustness_suite_holds_the_cells_it_promises() -> None:
    cells, maps = load_suite(REPO / "configs" / "suites" / "robustness.yaml")
    assert maps == ("1", "2", "3")
    assert cells["field"] == {"profile": "field", "perturb": {}}
    assert cells["friction_0.3"]["perturb"] == {"wheel_friction": 0.3}
    assert cells["lunar"]["profile"] == "lunar"
    assert cells["lunar_gravity"] == {"profile": "field", "perturb": {"gravity_m_s2": 1.62}}
    # 0.8 of a motor sized to the wheels' grip (friction x weight x radius / 4), as a share of
    # the paper's torque limit
    rover = SimSettings()
    grip_nm = rover.wheel_friction * rover.total_mass_kg * EARTH_GRAVITY_M_S2 * rover.wheel_radius_m
    weak_nm = cells["motor_torque_0.74Nm"]["perturb"]["motor_strength"] * rover.max_wheel_torque_nm
    assert weak_nm == pytest.approx(0.8 * grip_nm / 4, rel=1e-3)
    assert len(cells["combined"]["perturb"]) >= 6 and len(cells) == 14


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("cells: {a: {perturb: {wheel_frction: 0.3}}}", "cell 'a'.*wheel_frction"),
        ("cells: {a: {perturb: {mass_scale: -1}}}", "cell 'a'.*mass_scale"),
        ("cells: {a: {profile: moon}}", "cell 'a'.*profile 'moon' is unknown"),
        ("cells: {a: {perturbs: {}}}", "cell 'a': a cell holds only perturb and profile"),
        ("cells: {}", "non-empty 'cells'"),
        ("cells: {a: {}}\nmap: [1]", "unknown key"),
        ("cells: [", "cannot read suite"),
    ],
)
def test_a_bad_suite_is_refused_naming_the_cell_and_key(
    tmp_path: Path, text: str, message: str
) -> None:
    with pytest.raises(ValueError, match=message):
        load_suite(_suite(tmp_path, text))


def _eval(*args: str) -> subprocess.CompletedProcess[str]:
    code = "import sys; from trainer.evaluation.cli import main; sys.exit(main(sys.argv[1:]))"
    return subprocess.run(
        [sys.executable, "-c", code, *args], capture_output=True, text=True, cwd=REPO, check=False
    )


@pytest.mark.sim
def test_a_suite_runs_every_cell_writes_its_outputs_and_resumes(tmp_path: Path) -> None:
    suite = _suite(
        tmp_path,
        "maps: [flat]\ncells:\n  nominal: {}\n  slippery: {perturb: {wheel_friction: 0.3}}\n"
        "  ice: {perturb: {wheel_friction: 0.02}}\n",
    )
    cases = tmp_path / "cases.json"
    cases.write_text(json.dumps({"short": [[1.0, 0.5]]}))
    out = tmp_path / "out"
    args = ("scripted", "--suite", str(suite), "--trials", "2", "--cases", str(cases))
    done = _eval(*args, "--out", str(out), "--no-progress")
    assert done.returncode == 0, done.stderr
    doc = json.loads((out / "results.json").read_text())
    assert [c["cell"] for c in doc["cells"]] == ["nominal", "slippery", "ice"]
    slippery, ice = doc["cells"][1:]
    assert slippery["profile"]["perturbations"] == {"wheel_friction": 0.3}
    assert slippery["trials"] == 2 and set(slippery["by_map"]) == {"flat"}
    # every trial is in results.json, with where it ended; on ice the wheels cannot pull
    for cell in doc["cells"]:
        rows = cell["trial_rows"]
        assert [(r["cell"], r["seed"]) for r in rows] == [(cell["cell"], 0), (cell["cell"], 1)]
        assert all(r["end_ground_slope"] == 0.0 and "path_xyz_m" not in r for r in rows)
    assert ice["successes"] == 0 and {r["failure"] for r in ice["trial_rows"]} == {"stuck"}
    table = (out / "table.md").read_text()
    assert "| slippery | field: wheel_friction=0.3 |" in table
    failed = table[table.index("Failed trials") :]
    assert failed.count("| ice | short | flat |") == 2 and "| slippery |" not in failed
    assert (out / "suite_heatmap.png").stat().st_size > 5_000
    journal = out / "cells" / "slippery" / "trials.jsonl"
    before = journal.read_text()
    again = _eval(*args, "--out", str(out), "--no-progress", "--resume")
    assert again.returncode == 0, again.stderr
    assert journal.read_text() == before  # nothing ran twice
    bad = _eval("scripted", "--suite", str(suite), "--perturb", "mass_scale=2", "--out", str(out))
    assert bad.returncode == 2 and "--suite" in bad.stderr
