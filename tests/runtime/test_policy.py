"""Loading policies: the runtime flies only models whose contract it knows exactly."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import helper

from protocols.contract import PAPER_29, PolicyContract
from runtime.policy import Policy, PolicyError
from sim_vehicle.stack import REPO
from sim_vehicle.stack import child_env as _env
from tests.policy_fixture import p_controller_model


def _save(model: onnx.ModelProto, path: Path, meta: dict[str, str] | None = None) -> Path:
    if meta is not None:
        helper.set_model_props(model, meta)
    onnx.save(model, str(path))
    return path


def test_fixture_loads_and_steers(p_controller_onnx: Path) -> None:
    policy = Policy(p_controller_onnx)
    assert policy.contract == PolicyContract()
    obs = np.zeros(20, dtype=np.float32)
    obs[12], obs[13] = 1.0, 0.0  # goal dead ahead: full speed
    assert policy.act(obs).tolist() == [1.0, 1.0]
    obs[12], obs[13] = 0.0, 1.0  # goal to the left: turn counter-clockwise in place
    assert policy.act(obs).tolist() == [-1.0, 1.0]
    obs[12], obs[13] = 0.99, -0.14  # slightly right: left side faster
    left, right = policy.act(obs)
    assert left > right


def test_refuses_a_model_without_ppmc_metadata(tmp_path: Path) -> None:
    path = _save(p_controller_model(), tmp_path / "bare.onnx", meta={})
    with pytest.raises(PolicyError, match="not a PPMC policy"):
        Policy(path)


def test_refuses_an_unknown_layout_version(tmp_path: Path) -> None:
    meta = PolicyContract().to_metadata() | {"ppmc.layout_version": "7"}
    path = _save(p_controller_model(), tmp_path / "v7.onnx", meta=meta)
    with pytest.raises(PolicyError, match="version 7 is not supported"):
        Policy(path)


def test_refuses_an_unknown_layout(tmp_path: Path) -> None:
    meta = PolicyContract().to_metadata() | {"ppmc.layout": "mystery-12"}
    path = _save(p_controller_model(), tmp_path / "mystery.onnx", meta=meta)
    with pytest.raises(PolicyError, match="unknown observation layout 'mystery-12'"):
        Policy(path)


def test_refuses_an_input_shape_that_does_not_fit_the_layout(tmp_path: Path) -> None:
    # ego-20 metadata on a graph that takes 29 values (a paper-29 network, mislabelled).
    path = _save(p_controller_model(obs_size=PAPER_29.size), tmp_path / "shape.onnx")
    with pytest.raises(PolicyError, match=r"needs \[batch, 20\]"):
        Policy(path)


def test_refuses_another_robot(tmp_path: Path) -> None:
    model = p_controller_model(contract=PolicyContract(robot="HUSKY"))
    with pytest.raises(PolicyError, match="made for robot 'HUSKY'"):
        Policy(_save(model, tmp_path / "husky.onnx"))


def test_refuses_files_that_are_not_models(tmp_path: Path) -> None:
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a protobuf at all")
    with pytest.raises(PolicyError, match="not a loadable ONNX model"):
        Policy(junk)
    with pytest.raises(PolicyError, match="does not exist"):
        Policy(tmp_path / "missing.onnx")


def test_runtime_cli_exits_with_one_clear_line_for_a_wrong_model(tmp_path: Path) -> None:
    meta = PolicyContract().to_metadata() | {"ppmc.layout_version": "7"}
    path = _save(p_controller_model(), tmp_path / "v7.onnx", meta=meta)
    proc = subprocess.run(
        [sys.executable, "-m", "runtime.cli", "--model", str(path)],
        capture_output=True, text=True, env=_env(), cwd=REPO, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ppmc-runtime: v7.onnx:"), proc.stderr


FORBIDDEN = ("torch", "pybullet", "pybullet_utils", "gymnasium", "trainer", "sim_vehicle")


def test_runtime_imports_nothing_that_a_small_onboard_computer_lacks() -> None:
    code = (
        "import json, sys\n"
        "import runtime.cli, runtime.policy, runtime.vehicle, runtime.executor\n"
        "import runtime.vehicle_link\n"
        "print(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=_env(), cwd=REPO,
        timeout=60, check=True,
    )  # fmt: skip
    top_level = set(json.loads(proc.stdout.strip().splitlines()[-1]))
    assert "onnxruntime" in top_level and "pymavlink" in top_level  # the check can see imports
    assert top_level.isdisjoint(FORBIDDEN), sorted(top_level & set(FORBIDDEN))


def test_refuses_a_model_whose_action_is_not_finite(tmp_path: Path) -> None:
    # NaN weights: NaN * 0 is NaN, so every observation, the zero one included, gives NaN.
    path = _save(p_controller_model(turn_gain=float("nan")), tmp_path / "nan.onnx")
    with pytest.raises(PolicyError, match="not finite"):
        Policy(path)
