"""Stand-in ONNX policies for the controller and MAVLink tests (built with onnx.helper).

No tests here: helpers that test_controller*.py, test_mavlink*.py and test_sitl*.py import.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from mapless.controller.contract import (ACTION_HIGH, ACTION_LOW, ONNX_INPUT_NAME, ONNX_METADATA,
                                         ONNX_OUTPUT_NAME)


def _model(nodes, inits, in_shape=("batch", 15), out_shape=("batch", 2), metadata=None, in_name=ONNX_INPUT_NAME,
           out_name=ONNX_OUTPUT_NAME):
    import onnx
    from onnx import TensorProto, helper

    graph = helper.make_graph(
        nodes, "standin",
        [helper.make_tensor_value_info(in_name, TensorProto.FLOAT, list(in_shape))],
        [helper.make_tensor_value_info(out_name, TensorProto.FLOAT, list(out_shape))],
        initializer=[onnx.numpy_helper.from_array(
            v if isinstance(v, np.ndarray) and v.dtype == np.int64 else np.asarray(v, dtype=np.float32), k)
            for k, v in inits.items()],
    )
    return finished_model(graph, metadata)


from mapless.hil.standin import finished_model, steer_model  # noqa: E402,F401  (the one stand-in steering policy)


def constant_model(action=(2.0, 0.0), clip=False, in_shape=("batch", 15), out_shape=("batch", 2), metadata=None):
    """An action that ignores the observation (2.0 surge: outside the contract unless clipped)."""
    from onnx import helper

    nodes = [helper.make_node("ReduceSum", [ONNX_INPUT_NAME, "ax1"], ["s"], keepdims=1),
             helper.make_node("Mul", ["s", "zero"], ["z"]),
             helper.make_node("Add", ["z", "act"], ["a" if clip else ONNX_OUTPUT_NAME])]
    inits = {"ax1": np.array([1], np.int64), "zero": [0.0], "act": np.asarray(action, np.float32).reshape(1, -1)}
    if clip:
        nodes += [helper.make_node("Max", ["a", "low"], ["b"]), helper.make_node("Min", ["b", "high"], [ONNX_OUTPUT_NAME])]
        inits.update(low=ACTION_LOW, high=ACTION_HIGH)
    return _model(nodes, inits, in_shape=in_shape, out_shape=out_shape, metadata=metadata)


def save(model, path) -> str:
    import onnx

    onnx.save(model, str(path))
    return str(path)


def recurrent_model(state_shape=(1, "batch", 4), in_name="h_in", out_name="h_out"):
    """A counter as hidden state: h_out = h_in + 1; surge = clip(0.1 * h_in[0, 0, 0]), yaw 0."""
    from onnx import TensorProto, helper

    nodes = [
        helper.make_node("Add", [in_name, "one"], [out_name]),
        helper.make_node("ReduceMean", [in_name], ["m"], axes=[0, 2], keepdims=0),  # [batch]
        helper.make_node("Unsqueeze", ["m", "ax1"], ["m2"]),  # [batch, 1]
        helper.make_node("Mul", ["m2", "tenth"], ["surge"]),
        helper.make_node("ReduceSum", [ONNX_INPUT_NAME, "ax1"], ["s"], keepdims=1),
        helper.make_node("Mul", ["s", "zero"], ["yaw"]),
        helper.make_node("Concat", ["surge", "yaw"], ["a"], axis=1),
        helper.make_node("Max", ["a", "low"], ["b"]),
        helper.make_node("Min", ["b", "high"], [ONNX_OUTPUT_NAME]),
    ]
    inits = {"one": [1.0], "tenth": [0.1], "zero": [0.0], "low": ACTION_LOW, "high": ACTION_HIGH,
             "ax1": np.array([1], np.int64)}
    import onnx

    graph = helper.make_graph(
        nodes, "recurrent_standin",
        [helper.make_tensor_value_info(ONNX_INPUT_NAME, TensorProto.FLOAT, ["batch", 15]),
         helper.make_tensor_value_info(in_name, TensorProto.FLOAT, list(state_shape))],
        [helper.make_tensor_value_info(ONNX_OUTPUT_NAME, TensorProto.FLOAT, ["batch", 2]),
         helper.make_tensor_value_info(out_name, TensorProto.FLOAT, list(state_shape))],
        initializer=[onnx.numpy_helper.from_array(
            v if isinstance(v, np.ndarray) and v.dtype == np.int64 else np.asarray(v, dtype=np.float32), k)
            for k, v in inits.items()])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    for k, v in ONNX_METADATA.items():
        p = model.metadata_props.add()
        p.key, p.value = k, v
    onnx.checker.check_model(model)
    return model


def write_tiny_gru(path, hidden: int = 8, seed: int = 0):
    """A tiny recurrent policy as a training export would write it: GRU cell + linear head,
    inputs observation [B, 15] and h_in [B, H], outputs action [B, 2] (inside the contract's
    ranges) and h_out [B, H], dynamic batch, the contract's metadata."""
    import warnings

    import onnx
    import torch

    from mapless.controller import contract

    nn = torch.nn

    class TinyGRU(nn.Module):
        def __init__(self):
            super().__init__()
            torch.manual_seed(seed)
            self.cell = nn.GRUCell(contract.OBS_DIM, hidden)
            self.head = nn.Linear(hidden, 2)
            scale = torch.ones(contract.OBS_DIM)
            scale[:10] = 1 / 20.0
            scale[10:12] = 1 / 50.0
            self.register_buffer("scale", scale)

        def forward(self, observation, h_in):
            h = self.cell(observation * self.scale, h_in)
            a = torch.tanh(self.head(3.0 * h))
            return torch.stack([0.4 + 0.6 * a[:, 0], a[:, 1]], dim=1), h

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(TinyGRU().eval(), (torch.zeros(1, contract.OBS_DIM), torch.zeros(1, hidden)), str(path),
                          input_names=["observation", "h_in"], output_names=["action", "h_out"],
                          dynamic_axes={k: {0: "batch"} for k in ("observation", "h_in", "action", "h_out")},
                          opset_version=17, dynamo=False)
    model = onnx.load(str(path))
    for k, v in contract.ONNX_METADATA.items():
        e = model.metadata_props.add()
        e.key, e.value = k, v
    onnx.save(model, str(path))
    return path
