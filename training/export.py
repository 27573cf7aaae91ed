"""ONNX export of a trained policy: what goes onboard.

The graph is the deterministic actor: raw observation (batch, 15) float32 -> running-mean/std
normalisation (constants from training, clipped like in training) -> the 3 x 512 Swish MLP ->
the Gaussian's mean -> clipped to the action ranges (surge [-0.2, 1], yaw [-1, 1]). The model's
metadata_props carry the contract (mapless.controller.contract.ONNX_METADATA: observation
layout, action names and ranges, control period) plus where the policy came from.

A recurrent policy (PPOConfig.recurrent = "gru") carries its memory as explicit inputs and
outputs, which the controller feeds back each tick (controller/policy.py pairs X_in -> X_out):

    inputs   observation [batch, 15], h_in [batch, H]       (+ prev_action_in [batch, 2])
    outputs  action [batch, 2],       h_out [batch, H]      (+ prev_action_out [batch, 2])

A policy trained with the contract's optional inputs (PPOConfig.inputs: the current estimate,
the previous action; controller/contract.py OPTIONAL_INPUTS) takes a wider observation,
[batch, 15 + 2 per input], whose names mapless.observation lists, and names those inputs in
mapless.inputs (empty: the paper's 15), so that a controller which cannot supply them refuses
the policy at start (controller/policy.py).

A zero state is an episode's (mission's) start. With prev_action the previous action is a
second state (prev_action_out is the clipped action just output), so the observation contract
stays the 15 inputs of the paper. Metadata adds mapless.recurrent, mapless.recurrent_hidden,
mapless.prev_action and mapless.recurrent_state (the pairs, "h_in->h_out,...").
"""
from __future__ import annotations

import json
import warnings
from pathlib import Path

import torch
import torch.nn as nn

from mapless.controller import contract
from mapless.errors import UserError
from mapless.training.ppo import Agent, PPOConfig, load_checkpoint, make_agent

OPSET = 17


class _BakedContract(nn.Module):
    """The agent's observation normalisation and the contract's action clipping as float32
    constants of the graph: what every exported policy wraps around its network."""

    def __init__(self, agent):
        super().__init__()
        rms = agent.obs_rms
        self.register_buffer("mean", rms.mean.detach().to(torch.float32).clone())
        self.register_buffer("inv_std", (1.0 / torch.sqrt(rms.var.detach() + 1e-8)).to(torch.float32).clone())
        self.clip = float(rms.clip)
        self.register_buffer("low", torch.as_tensor(contract.ACTION_LOW, dtype=torch.float32))
        self.register_buffer("high", torch.as_tensor(contract.ACTION_HIGH, dtype=torch.float32))

    def normalise(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.clamp((obs - self.mean) * self.inv_std, -self.clip, self.clip)

    def clip_action(self, a: torch.Tensor) -> torch.Tensor:
        return torch.minimum(torch.maximum(a, self.low), self.high)


class DeterministicPolicy(_BakedContract):
    """Normalisation, actor mean and clipping as one float32 module (constants baked in)."""

    def __init__(self, agent: Agent):
        super().__init__(agent)
        self.actor = agent.actor

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.clip_action(self.actor(self.normalise(obs)))


class RecurrentDeterministicPolicy(_BakedContract):
    """One control step of a recurrent agent as a float32 module: (observation, h_in[, prev_action_in])
    -> (action, h_out[, prev_action_out]); normalisation and clipping as in DeterministicPolicy."""

    def __init__(self, agent):
        super().__init__(agent)
        self.prev_action = agent.prev_action
        self.hidden_size = agent.hidden_size
        self.encoder, self.gru, self.actor = agent.encoder, agent.gru, agent.actor

    def state_names(self) -> list[tuple[str, str, int]]:
        """(input, output, width) of each recurrent state, in the graph's order."""
        names = [("h_in", "h_out", self.hidden_size)]
        if self.prev_action:
            names.append(("prev_action_in", "prev_action_out", contract.ACTION_DIM))
        return names

    def forward(self, obs: torch.Tensor, h: torch.Tensor, prev_action: torch.Tensor | None = None):
        x = self.normalise(obs)
        if self.prev_action:
            x = torch.cat([x, prev_action], -1)
        y, h_out = self.gru(self.encoder(x).unsqueeze(0), h.unsqueeze(0))
        action = self.clip_action(self.actor(y[0]))
        if self.prev_action:
            return action, h_out[0], action.clone()
        return action, h_out[0]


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


def load_agent(checkpoint) -> tuple[nn.Module, dict]:
    import pickle

    try:
        state = load_checkpoint(checkpoint)
        cfg = PPOConfig.from_dict(state["config"])
        agent = make_agent(cfg)
        agent.load_state_dict(state["agent"])
    except (KeyError, TypeError, RuntimeError, EOFError, OSError, ValueError, pickle.UnpicklingError) as exc:
        raise UserError(f"{checkpoint}: not a mapless training checkpoint ({type(exc).__name__}: {exc})") from None
    agent.eval()
    return agent, state


def export_onnx(checkpoint, out_path) -> Path:
    """Write the deterministic policy of `checkpoint` to `out_path`; checked with onnx.checker."""
    import onnx

    agent, state = load_agent(checkpoint)
    policy = _deterministic(agent)
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    inputs, outputs = [contract.ONNX_INPUT_NAME], [contract.ONNX_OUTPUT_NAME]
    taken = contract.check_inputs(state["config"].get("inputs", ""))
    dummy = (torch.zeros(1, contract.observation_dim(taken)),)
    if isinstance(policy, RecurrentDeterministicPolicy):
        pairs = policy.state_names()
        inputs += [i for i, _, _ in pairs]
        outputs += [o for _, o, _ in pairs]
        dummy += tuple(torch.zeros(1, width) for _, _, width in pairs)
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # the TorchScript exporter: stable, small graph
        if len(inputs) > 1:  # the GRU's: its shape checks are traced as constants, and a note that an export at
            # batch 1 may fail at other sizes (tested: it does not, tests/test_training_recurrent.py)
            warnings.simplefilter("ignore", torch.jit.TracerWarning)
            warnings.filterwarnings("ignore", message=".*batch_size other than 1.*", category=UserWarning)
        torch.onnx.export(
            policy, dummy, str(out), input_names=inputs, output_names=outputs,
            dynamic_axes={name: {0: "batch"} for name in inputs + outputs},
            opset_version=OPSET, dynamo=False,
        )
    model = onnx.load(str(out))
    cfg = state["config"]
    meta = dict(contract.ONNX_METADATA)
    meta.update({
        "mapless.observation": ",".join(contract.observation_names(taken)),
        contract.ONNX_INPUTS_KEY: ",".join(taken),
        "mapless.source": "mapless train",
        "mapless.curriculum": str(cfg.get("curriculum")),
        "mapless.scenario": str(cfg.get("scenario")),
        "mapless.seed": str(cfg.get("seed")),
        "mapless.steps": str(state.get("global_step")),
        "mapless.random_current": repr(float(cfg.get("random_current", 0.0))),
        "mapless.config": json.dumps(cfg, sort_keys=True),
        # trained through the onboard route planner with these overrides ({}: its defaults), or "null"
        "mapless.route": json.dumps(cfg.get("route"), sort_keys=True),
        "mapless.navigation": str(cfg.get("navigation", "routing")) if cfg.get("route") is not None else "none",
    })
    doc = f"mapless deterministic policy: raw observation ({len(contract.observation_names(taken))}) -> clipped action (surge, yaw)"
    if isinstance(policy, RecurrentDeterministicPolicy):
        meta.update({
            "mapless.recurrent": str(cfg["recurrent"]),
            "mapless.recurrent_hidden": str(policy.hidden_size),
            "mapless.prev_action": "1" if policy.prev_action else "0",
            "mapless.recurrent_state": ",".join(f"{i}->{o}" for i, o, _ in policy.state_names()),
        })
        doc = (f"mapless deterministic recurrent policy ({cfg['recurrent'].upper()}): raw observation (15) and the "
               f"state ({meta['mapless.recurrent_state']}; zero at an episode start) -> clipped action (surge, yaw) "
               "and the next state")
    del model.metadata_props[:]
    for k, v in meta.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = k, v
    model.doc_string = doc
    onnx.checker.check_model(model)
    onnx.save(model, str(out))
    return out


def _deterministic(agent) -> nn.Module:
    if hasattr(agent, "gru"):
        return RecurrentDeterministicPolicy(agent).eval()
    return DeterministicPolicy(agent).eval()


def torch_policy(checkpoint) -> nn.Module:
    """The exported computation in PyTorch (DeterministicPolicy or RecurrentDeterministicPolicy)."""
    agent, _ = load_agent(checkpoint)
    return _deterministic(agent)
