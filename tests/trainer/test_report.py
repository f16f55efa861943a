"""The evaluation's report: every trial's row in results.json, the failed ones in table.md."""

from __future__ import annotations

from sim_vehicle.terrain import load_terrain
from trainer.evaluation.protocol import EvalSpec, TrialResult, summarize
from trainer.evaluation.report import table_markdown, trial_row


def trial(seed: int, success: bool, end_xy: tuple[float, float]) -> TrialResult:
    return TrialResult(
        case="1",
        map="3",
        seed=seed,
        success=success,
        failure=None if success else "stuck",
        time_s=42.25,
        path_length_m=5.0,
        shortest_m=4.0,
        waypoints_reached=1 if success else 0,
        path_xyz_m=[(0.0, 0.0, 0.0), (*end_xy, 0.1)],
    )


def test_the_table_lists_each_failed_trial_with_the_slope_where_it_ended() -> None:
    spec = EvalSpec(model="m.onnx", maps=("3",), trials=3, cases=(("1", ((12.0, 7.0),)),))
    results = [trial(0, True, (12.0, 7.0)), trial(1, False, (7.3, 5.1)), trial(2, False, (99, 0))]
    rows = [trial_row(r) for r in results]
    assert "path_xyz_m" not in rows[1] and rows[1]["end_xy_m"] == [7.3, 5.1]
    slope = load_terrain("3").slope(7.3, 5.1)
    assert rows[1]["end_ground_slope"] == round(slope, 3) and slope > 0.01
    assert rows[2]["end_ground_slope"] is None  # off the map
    total = {"trials": 3, "successes": 1, "spl": 0.27, "recoveries": 0}
    table = table_markdown(spec, [summarize(results)], total, rows)
    failed = table[table.index("Failed trials") :].splitlines()
    assert (
        f"| 1 | 3 | 1 | stuck | 42.2 | 0 | (7.30, 5.10) | {rows[1]['end_ground_slope']:.2f} |"
        in failed
    )
    assert "| 1 | 3 | 2 | stuck | 42.2 | 0 | (99.00, 0.00) | - |" in failed
    assert not any(line.startswith("| 1 | 3 | 0 |") for line in failed)  # a success
    assert "Failed trials" not in table_markdown(spec, [summarize(results)], total, rows[:1])
