"""A hand-built ONNX policy that honours the PPMC contract, for tests that need a model.

The real trained model is an artefact of a long training run; the closed-loop tests only need
a policy that (a) is a valid PPMC ONNX file with the exact I/O contract and metadata, and (b)
drives to waypoints, so that reaching every waypoint through the whole stack is a meaningful
check. A proportional controller on the ego-20 heading error does both, with no torch
(ego-20 indices 12 = cos(err), 13 = sin(err), err positive to the left):

    within the cone cos(err) > cone_cos:  (left, right) = clip(1 -+ turn_gain * sin(err), -1, 1)
    outside it, turn in place:            (left, right) = clip(-+ 50 * sin(err), -1, 1)

The jump at the cone edge is deliberate: a linear blend between "drive" and "turn in place"
passes through commands with one side stopped, and a pivot on one locked side stalls this
rigid four-wheel chassis (the same lesson as ``trainer.scripted``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from protocols.contract import EGO_20, ONNX_INPUT, ONNX_OUTPUT, PolicyContract
from protocols.recovery import RecoverySettings

COS_INDEX = 12
SIN_INDEX = 13
TURN_GAIN = 1.0
CONE_COS = 0.94  # cos(0.35 rad)


def _const(name: str, value: object) -> onnx.TensorProto:
    return numpy_helper.from_array(np.asarray(value, dtype=np.float32), name)


def p_controller_model(
    turn_gain: float = TURN_GAIN,
    cone_cos: float = CONE_COS,
    contract: PolicyContract | None = None,
    obs_size: int | None = None,
) -> onnx.ModelProto:
    """The controller as an ONNX model; ``obs_size``/``contract`` let tests build wrong ones."""
    contract = contract or PolicyContract()
    size = EGO_20.size if obs_size is None else obs_size
    w_drive = np.zeros((size, 2), dtype=np.float32)
    w_turn = np.zeros((size, 2), dtype=np.float32)
    w_cos = np.zeros((size, 1), dtype=np.float32)
    if size > SIN_INDEX:
        w_drive[SIN_INDEX] = (-turn_gain, turn_gain)
        w_turn[SIN_INDEX] = (-50.0, 50.0)
        w_cos[COS_INDEX] = 1.0
    node = helper.make_node
    graph = helper.make_graph(
        nodes=[
            node("MatMul", [ONNX_INPUT, "w_drive"], ["drive_raw"]),
            node("Add", ["drive_raw", "ones"], ["drive_biased"]),
            node("Clip", ["drive_biased", "low", "high"], ["drive"]),
            node("MatMul", [ONNX_INPUT, "w_turn"], ["turn_raw"]),
            node("Clip", ["turn_raw", "low", "high"], ["turn"]),
            node("MatMul", [ONNX_INPUT, "w_cos"], ["cos"]),
            node("Greater", ["cos", "cone_cos"], ["in_cone"]),
            node("Cast", ["in_cone"], ["mask"], to=TensorProto.FLOAT),
            node("Sub", ["drive", "turn"], ["delta"]),
            node("Mul", ["mask", "delta"], ["masked"]),
            node("Add", ["turn", "masked"], ["blend"]),
            node("Clip", ["blend", "low", "high"], [ONNX_OUTPUT]),
        ],
        name="ppmc_p_controller",
        inputs=[helper.make_tensor_value_info(ONNX_INPUT, TensorProto.FLOAT, ["batch", size])],
        outputs=[helper.make_tensor_value_info(ONNX_OUTPUT, TensorProto.FLOAT, ["batch", 2])],
        initializer=[
            numpy_helper.from_array(w_drive, "w_drive"),
            numpy_helper.from_array(w_turn, "w_turn"),
            numpy_helper.from_array(w_cos, "w_cos"),
            _const("ones", [1.0, 1.0]),
            _const("cone_cos", cone_cos),
            _const("low", -1.0),
            _const("high", 1.0),
        ],
    )
    model = helper.make_model(
        graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="ppmc-tests"
    )
    model.ir_version = 8  # readable by every onnxruntime >= 1.10
    helper.set_model_props(model, contract.to_metadata())
    onnx.checker.check_model(model)
    return model


def write_p_controller_onnx(path: str | Path, **kwargs: object) -> Path:
    """Write the controller to ``path`` and return it."""
    path = Path(path)
    onnx.save(p_controller_model(**kwargs), str(path))  # type: ignore[arg-type]
    return path


def write_linear_onnx(
    path: str | Path,
    contract: PolicyContract,
    gains: dict[int, tuple[float, float]],
    bias: tuple[float, float],
) -> Path:
    """A policy acting on nothing but a few inputs: (left, right) = clip(bias + sum of
    obs[i] x gains[i], -1, 1), as a contract-complete ONNX model at ``path``."""
    w = np.zeros((contract.layout.size, 2), dtype=np.float32)
    for i, gain in gains.items():
        w[i] = gain
    node = helper.make_node
    graph = helper.make_graph(
        nodes=[
            node("MatMul", [ONNX_INPUT, "w"], ["raw"]),
            node("Add", ["raw", "b"], ["biased"]),
            node("Clip", ["biased", "low", "high"], [ONNX_OUTPUT]),
        ],
        name="ppmc_linear",
        inputs=[
            helper.make_tensor_value_info(
                ONNX_INPUT, TensorProto.FLOAT, ["batch", contract.layout.size]
            )
        ],
        outputs=[helper.make_tensor_value_info(ONNX_OUTPUT, TensorProto.FLOAT, ["batch", 2])],
        initializer=[
            numpy_helper.from_array(w, "w"),
            _const("b", bias),
            _const("low", -1.0),
            _const("high", 1.0),
        ],
    )
    model = helper.make_model(
        graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="ppmc-tests"
    )
    model.ir_version = 8
    helper.set_model_props(model, contract.to_metadata())
    onnx.checker.check_model(model)
    path = Path(path)
    onnx.save(model, str(path))
    return path


def write_stall_escape_onnx(path: str | Path, recovery: RecoverySettings | None = None) -> Path:
    """An ``ego-21`` policy whose action hangs on the stall clock (index 20), no goal seeking:
    (left, right) = clip((0.5, 0) + clock x (0.5, 1), -1, 1). A pivot on a stopped side stalls
    this chassis; as the clock rises the command straightens until the rover moves, the clock
    drops to 0 and it stalls again. Its path is only right if the clock is. ``recovery``: the
    stall recovery its contract names."""
    contract = PolicyContract(layout_name="ego-21", recovery=recovery)
    return write_linear_onnx(path, contract, {20: (0.5, 1.0)}, (0.5, 0.0))


def write_ground_steer_onnx(path: str | Path) -> Path:
    """An ``ego-36`` policy whose steering hangs on the ground scan, no goal seeking: half speed
    ahead, turning away from the side whose ground 0.8 m out at 30 deg is higher (ego-36
    indices 26 and 28, heights / 0.5 m). Its path is only right if the scan is."""
    contract = PolicyContract(layout_name="ego-36")
    names = [f.name for f in contract.layout.fields]
    right, left = names.index("ground_0.8m_-30deg"), names.index("ground_0.8m_+30deg")
    return write_linear_onnx(path, contract, {left: (3.0, -3.0), right: (-3.0, 3.0)}, (0.5, 0.5))
