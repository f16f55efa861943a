"""The policy as the onboard computer runs it: an ONNX model in onnxruntime, contract-checked.

A model is only useful with the exact observation layout, scaling and action mapping it was
trained with; feeding it a different vector silently gives a wrong, often dangerous, driver. So
loading refuses anything whose metadata (``protocols.contract.PolicyContract``) or I/O signature
this build does not know, saying what is wrong, before the vehicle can arm.

onnxruntime runs with one intra-op and one inter-op thread: the graph is tiny, and a small
onboard computer has the MAVLink link and telemetry to serve on its other cores.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt
import onnxruntime as ort

from protocols.contract import ONNX_INPUT, ONNX_OUTPUT, PolicyContract


class PolicyError(ValueError):
    """A model the runtime must not fly, with the reason."""


def _static_dims(shape: list[object]) -> list[int | None]:
    return [d if isinstance(d, int) else None for d in shape]


class Policy:
    """A loaded, checked policy: ``act(obs) -> action`` in [-1, 1]^2."""

    def __init__(self, path: str | Path, robot: str | None = "CLOVER") -> None:
        """``robot``: the robot this runtime drives; a model made for another is refused."""
        path = Path(path)
        if not path.is_file():
            raise PolicyError(f"model file {str(path)!r} does not exist")
        options = ort.SessionOptions()
        options.intra_op_num_threads = 1
        options.inter_op_num_threads = 1
        try:
            session = ort.InferenceSession(
                str(path), sess_options=options, providers=["CPUExecutionProvider"]
            )
        except Exception as error:  # onnxruntime raises its own untyped errors
            raise PolicyError(f"{path.name} is not a loadable ONNX model: {error}") from None
        meta = dict(session.get_modelmeta().custom_metadata_map)
        try:
            contract = PolicyContract.from_metadata(meta)
        except ValueError as error:
            raise PolicyError(f"{path.name}: {error}") from None
        if robot is not None and contract.robot != robot:
            raise PolicyError(
                f"{path.name} was made for robot {contract.robot!r}, this vehicle is {robot!r}"
            )
        size = contract.layout.size
        inputs, outputs = session.get_inputs(), session.get_outputs()
        if [i.name for i in inputs] != [ONNX_INPUT]:
            raise PolicyError(
                f"{path.name}: inputs are {[i.name for i in inputs]}, expected [{ONNX_INPUT!r}]"
            )
        if ONNX_OUTPUT not in [o.name for o in outputs]:
            raise PolicyError(
                f"{path.name}: outputs are {[o.name for o in outputs]}, "
                f"expected one named {ONNX_OUTPUT!r}"
            )
        in_dims = _static_dims(list(inputs[0].shape))
        if len(in_dims) != 2 or in_dims[1] != size:
            raise PolicyError(
                f"{path.name}: input {ONNX_INPUT!r} has shape {inputs[0].shape}, but layout "
                f"{contract.layout_name!r} needs [batch, {size}]"
            )
        if inputs[0].type != "tensor(float)":
            raise PolicyError(f"{path.name}: input type is {inputs[0].type}, expected float32")
        out = next(o for o in outputs if o.name == ONNX_OUTPUT)
        out_dims = _static_dims(list(out.shape))
        if len(out_dims) != 2 or out_dims[1] not in (2, None):
            raise PolicyError(
                f"{path.name}: output {ONNX_OUTPUT!r} has shape {out.shape}, expected [batch, 2]"
            )
        self.path = path
        self.contract = contract
        self._session = session
        # Run once now: a graph that fails on a real input must fail before arming, not in AUTO.
        action = self.act(np.zeros(size, dtype=np.float32))
        if action.shape != (2,):
            raise PolicyError(f"{path.name}: action has shape {action.shape}, expected (2,)")
        if not np.all(np.isfinite(action)):
            raise PolicyError(
                f"{path.name}: action {action.tolist()} on a zero observation is not finite"
            )

    def act(self, obs: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
        """The deterministic action for one observation, clipped to [-1, 1]."""
        batch = np.asarray(obs, dtype=np.float32).reshape(1, -1)
        (result,) = self._session.run([ONNX_OUTPUT], {ONNX_INPUT: batch})
        action = np.asarray(result, dtype=np.float32).reshape(-1)
        clipped: npt.NDArray[np.float32] = np.clip(action, -1.0, 1.0)
        return clipped
