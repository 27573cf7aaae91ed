"""A stand-in policy for HIL runs while the shipped controller/policies/default.onnx is absent.

The contract's ONNX interface (input "observation" [N, 15], output "action" [N, 2], the
metadata of controller.contract.ONNX_METADATA) with a simple rule: constant surge, yaw
proportional to the target's bearing (y_body / distance), clipped to the action ranges. It flies
to targets in open water, which is all a timing run needs. Building it needs the onnx package
(the [train] or [dev] extra); the controller only runs it with onnxruntime.
"""
from __future__ import annotations

import numpy as np

from mapless.controller.contract import ACTION_HIGH, ACTION_LOW, ONNX_INPUT_NAME, ONNX_METADATA, ONNX_OUTPUT_NAME


def steer_model(surge: float = 0.7, gain: float = 4.0, out_name: str = ONNX_OUTPUT_NAME, metadata=None):
    """The stand-in as an onnx ModelProto: surge constant, yaw = clip(gain * y_body / (|target| + 1e-3)).

    `out_name` and `metadata` exist so that tests can build deliberately wrong models from it."""
    try:
        from onnx import TensorProto, helper, numpy_helper
    except ImportError:
        from mapless.errors import UserError

        raise UserError("no policy: controller/policies/default.onnx is not there and building a stand-in needs "
                        "the onnx package (pip install 'mapless[dev]'); pass --policy FILE.onnx") from None
    nodes = [
        helper.make_node("Slice", [ONNX_INPUT_NAME, "s10", "s12", "ax1"], ["tb"]),  # [N, 2] target in body
        helper.make_node("Mul", ["tb", "tb"], ["tb2"]),
        helper.make_node("ReduceSum", ["tb2", "ax1"], ["r2"], keepdims=1),
        helper.make_node("Sqrt", ["r2"], ["r"]),
        helper.make_node("Add", ["r", "eps"], ["re"]),
        helper.make_node("Slice", ["tb", "s1", "s2", "ax1"], ["y"]),
        helper.make_node("Div", ["y", "re"], ["yn"]),
        helper.make_node("Mul", ["yn", "gain"], ["yaw_raw"]),
        helper.make_node("Mul", ["yn", "zero"], ["z"]),
        helper.make_node("Add", ["z", "surge"], ["surge_col"]),
        helper.make_node("Concat", ["surge_col", "yaw_raw"], ["act_raw"], axis=1),
        helper.make_node("Max", ["act_raw", "low"], ["act_lo"]),
        helper.make_node("Min", ["act_lo", "high"], [out_name]),
    ]
    consts = {"s10": np.array([10], np.int64), "s12": np.array([12], np.int64), "ax1": np.array([1], np.int64),
              "s1": np.array([1], np.int64), "s2": np.array([2], np.int64),
              "eps": np.array([1e-3], np.float32), "gain": np.array([gain], np.float32),
              "zero": np.array([0.0], np.float32), "surge": np.array([surge], np.float32),
              "low": ACTION_LOW.astype(np.float32), "high": ACTION_HIGH.astype(np.float32)}
    graph = helper.make_graph(nodes, "standin",
                              [helper.make_tensor_value_info(ONNX_INPUT_NAME, TensorProto.FLOAT, ["batch", 15])],
                              [helper.make_tensor_value_info(out_name, TensorProto.FLOAT, ["batch", 2])],
                              initializer=[numpy_helper.from_array(v, k) for k, v in consts.items()])
    return finished_model(graph, metadata)


def finished_model(graph, metadata=None):
    """`graph` as a checked opset-17 ModelProto carrying the contract's metadata (or `metadata`):
    the stand-in's, and the tests' hand-built policies'."""
    import onnx  # the onnx package is a dev dependency: only building a stand-in needs it
    from onnx import helper

    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    for k, v in (ONNX_METADATA if metadata is None else metadata).items():
        p = model.metadata_props.add()
        p.key, p.value = k, v
    onnx.checker.check_model(model)
    return model


def steer_policy(path, surge: float = 0.7, gain: float = 4.0) -> str:
    """Write the stand-in to `path` and return the path."""
    import onnx

    onnx.save(steer_model(surge, gain), str(path))
    return str(path)


def default_policy(tmp_dir) -> str:
    """The shipped policy if there is one, else the stand-in written into tmp_dir."""
    from pathlib import Path

    from mapless.controller.policy import DEFAULT_POLICY

    if DEFAULT_POLICY.exists():
        return str(DEFAULT_POLICY)
    return steer_policy(Path(tmp_dir) / "hil-standin.onnx")
