"""ONNX export of a trained policy: what goes onboard.

The graph is the deterministic actor: raw observation (batch, 15) float32 -> running-mean/std
normalisation (constants from training, clipped like in training) -> the 3 x 512 Swish MLP ->
the Gaussian's mean -> clipped to the action ranges (surge [-0.2, 1], yaw [-1, 1]). The model's
metadata_props carry the contract (mapless.controller.contract.ONNX_METADATA: observation
layout, action names and ranges, control period) plus where the policy came from.
"""
from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn

from mapless.controller import contract
from mapless.errors import UserError
from mapless.training.ppo import Agent, PPOConfig, load_checkpoint

OPSET = 17


class DeterministicPolicy(nn.Module):
    """Normalisation, actor mean and clipping as one float32 module (constants baked in)."""

    def __init__(self, agent: Agent):
        super().__init__()
        rms = agent.obs_rms
        self.register_buffer("mean", rms.mean.detach().to(torch.float32).clone())
        self.register_buffer("inv_std", (1.0 / torch.sqrt(rms.var.detach() + 1e-8)).to(torch.float32).clone())
        self.clip = float(rms.clip)
        self.actor = agent.actor
        self.register_buffer("low", torch.as_tensor(contract.ACTION_LOW, dtype=torch.float32))
        self.register_buffer("high", torch.as_tensor(contract.ACTION_HIGH, dtype=torch.float32))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = torch.clamp((obs - self.mean) * self.inv_std, -self.clip, self.clip)
        return torch.minimum(torch.maximum(self.actor(x), self.low), self.high)


def resolve_checkpoint(source) -> Path:
    """A checkpoint file, or a run directory's checkpoints/final.pt (else latest.pt)."""
    p = Path(source)
    if p.is_dir():
        for name in ("final.pt", "latest.pt"):
            if (p / "checkpoints" / name).is_file():
                return p / "checkpoints" / name
        raise UserError(f"{p}: a directory without checkpoints/final.pt or checkpoints/latest.pt (not a run?)")
    if not p.is_file():
        raise UserError(f"{p}: no such run directory or checkpoint file")
    return p


def load_agent(checkpoint) -> tuple[Agent, dict]:
    import pickle

    try:
        state = load_checkpoint(checkpoint)
        cfg = PPOConfig.from_dict(state["config"])
        agent = Agent(cfg)
        agent.load_state_dict(state["agent"])
    except (KeyError, TypeError, RuntimeError, EOFError, OSError, ValueError, pickle.UnpicklingError) as exc:
        raise UserError(f"{checkpoint}: not a mapless training checkpoint ({type(exc).__name__}: {exc})") from None
    agent.eval()
    return agent, state


def export_onnx(checkpoint, out_path) -> Path:
    """Write the deterministic policy of `checkpoint` to `out_path`; checked with onnx.checker."""
    import onnx

    agent, state = load_agent(checkpoint)
    policy = DeterministicPolicy(agent).eval()
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    dummy = torch.zeros(1, contract.OBS_DIM)
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # the TorchScript exporter: stable, small graph
        torch.onnx.export(
            policy, (dummy,), str(out), input_names=[contract.ONNX_INPUT_NAME], output_names=[contract.ONNX_OUTPUT_NAME],
            dynamic_axes={contract.ONNX_INPUT_NAME: {0: "batch"}, contract.ONNX_OUTPUT_NAME: {0: "batch"}},
            opset_version=OPSET, dynamo=False,
        )
    model = onnx.load(str(out))
    cfg = state["config"]
    meta = dict(contract.ONNX_METADATA)
    meta.update({
        "mapless.source": "mapless train",
        "mapless.curriculum": str(cfg.get("curriculum")),
        "mapless.scenario": str(cfg.get("scenario")),
        "mapless.seed": str(cfg.get("seed")),
        "mapless.steps": str(state.get("global_step")),
        "mapless.random_current": repr(float(cfg.get("random_current", 0.0))),
        "mapless.config": json.dumps(cfg, sort_keys=True),
    })
    del model.metadata_props[:]
    for k, v in meta.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = k, v
    model.doc_string = "mapless deterministic policy: raw observation (15) -> clipped action (surge, yaw)"
    onnx.checker.check_model(model)
    onnx.save(model, str(out))
    return out


def torch_policy(checkpoint) -> DeterministicPolicy:
    agent, _ = load_agent(checkpoint)
    return DeterministicPolicy(agent).eval()


class OnnxPolicy:
    """An exported policy run with onnxruntime: __call__(obs (n, 15)) -> actions (n, 2)."""

    def __init__(self, path):
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1
        self.session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        self.metadata = self.session.get_modelmeta().custom_metadata_map

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float32).reshape(-1, contract.OBS_DIM)
        return self.session.run([contract.ONNX_OUTPUT_NAME], {contract.ONNX_INPUT_NAME: obs})[0]
