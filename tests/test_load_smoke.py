"""Short runs of benchmarks/flood.py and benchmarks/soak.py against the real processes.

Each benchmark runs as a script (as a user runs it) with ``--json``, and the figures are
checked. The bounds are the benchmarks' own targets except where this 2-core machine, shared
with other work, makes a figure noisy; each such case says why.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from sim_vehicle.stack import REPO, child_env

pytestmark = [pytest.mark.slow, pytest.mark.sim]

MODEL = REPO / "models" / "clover_ppmc.onnx"


def run_benchmark(script: str, tmp_path: Path, *args: str, timeout_s: float) -> dict[str, Any]:
    out = tmp_path / "figures.json"
    result = subprocess.run(
        [sys.executable, str(REPO / "benchmarks" / script), "--model", str(MODEL), *args,
         "--json", str(out)],
        capture_output=True, text=True, timeout=timeout_s, cwd=REPO, env=child_env(), check=False,
    )  # fmt: skip
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    figures: dict[str, Any] = json.loads(out.read_text())
    return figures


def test_the_operator_keeps_control_under_a_short_flood(tmp_path: Path) -> None:
    """1 000 frames/s for 3 s (half valid requests, half garbage) at the runtime's udpout socket."""
    figures = run_benchmark(
        "flood.py", tmp_path, "--rate", "1000", "--seconds", "3", "--baseline-seconds", "2",
        "--gcs-mode", "udpout", timeout_s=180,
    )["modes"][0]  # fmt: skip
    flood = figures["flood"]
    assert figures["runtime_alive"], figures["runtime_stderr_tail"]
    # The flooder really flooded: at least 80 % of the asked rate (it shares 2 cores).
    assert figures["flooder"]["sent_rate"] >= 800
    # The vehicle beats at 1 Hz on its own clock; 1.5 s is the benchmark's target.
    assert figures["heartbeat_gap_max_s"] <= 1.5
    # The operator's requests are answered. PARAM_VALUE names no recipient and the flood's
    # replies reach the operator too, so a PARAM_REQUEST_READ can look answered by the flood's
    # PARAM_VALUE of the same name; the COMMAND_LONG probes' acks are addressed to the operator
    # and cannot. Loose (half, each within 5 s): 3 s of flood hold only ~3 command probes.
    assert flood["param"]["sent"] >= 10
    assert flood["param"]["answered_share"] >= 0.5, flood["param"]
    assert flood["command"]["answered_share"] >= 0.5, flood["command"]
    # And the operator flies: upload, arm, AUTO, HOLD, disarm, each accepted within 10 tries.
    assert all(c["ok"] for c in figures["control"].values()), figures["control"]
    # Telemetry keeps its rate: 70 % of the baseline's (the benchmark's target is 90 %; a 3 s
    # window holds ~45 messages, so scheduling noise of a few messages moves it by 10 %).
    assert flood["telemetry_per_s"] >= 0.7 * figures["baseline"]["telemetry_per_s"]
    assert figures["rss_end_mb"] - figures["rss_start_mb"] < 20


def test_three_missions_back_to_back_without_a_stack_failure(tmp_path: Path) -> None:
    """Three missions on three random maps, one runtime, a fresh simulator for each."""
    figures = run_benchmark("soak.py", tmp_path, "--missions", "3", timeout_s=240)
    assert figures["missions"] == 3
    assert figures["stack_failures"] == [], figures["stack_failures"]
    # A policy failure (stuck, timeout) is not the stack's; on 2-4 m legs it is rare, and the
    # mission still has to end in an accepted HOLD and disarm, which fly_one checks.
    assert figures["completed"] + len(figures["policy_failures"]) == 3
    assert figures["runtime_alive_at_end"]
    rss = [r for r in figures["rss_mb"] if r is not None]
    assert len(rss) == 3 and rss[-1] - rss[0] < 10


def test_bad_arguments_are_refused_with_a_reason() -> None:
    for script, args in (("flood.py", ["--seconds", "1"]), ("soak.py", ["--missions", "0"])):
        result = subprocess.run(
            [sys.executable, str(REPO / "benchmarks" / script), *args],
            capture_output=True, text=True, timeout=60, cwd=REPO, check=False,
        )  # fmt: skip
        assert result.returncode == 2
        assert "must be" in result.stderr.splitlines()[-1]
