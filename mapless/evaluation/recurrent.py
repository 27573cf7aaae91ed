"""A checked ONNX policy run on a batch of vehicles, each carrying its own recurrent state.

`controller.policy.Policy` flies one vehicle: `act(obs)` feeds the hidden state back from the
previous call. Its `act_batch` is for probes: for a recurrent policy it runs the rows one
after another from a zero state and zeroes the state again, so it must not be used for a
batched rollout, where row i of every call is vehicle i at the next step.

`BatchedPolicy` is the rollout's version: it keeps one state per vehicle (lane), feeds the
whole batch with the batched state arrays (`observation` [B, 15], `h_in` [B, H] -> `action`,
`h_out` [B, H]) and zeroes the rows of the lanes that start a new episode (`reset(lanes)`).
A state's batch axis is its symbolic dimension (`[batch, H]`, or `[1, batch, H]` as
torch.nn.GRU exports); a graph whose observation or state has a fixed size instead is run one
lane at a time, each with its own state, which gives the same actions. A feed-forward policy
is run as before (one call on the batch).
"""
from __future__ import annotations

import numpy as np

from mapless.controller.contract import ACTION_DIM, ONNX_INPUT_NAME, ONNX_OUTPUT_NAME


def _batch_axis(shape) -> int | None:
    """The first symbolic dimension of an ONNX input shape (None when all are fixed)."""
    for k, d in enumerate(shape):
        if not isinstance(d, int):
            return k
    return None


class BatchedPolicy:
    """act(obs (B, 15)) -> (B, 2) float32 with a recurrent state per row; reset(lanes) zeroes rows."""

    def __init__(self, policy):
        self.policy = policy
        self.session = policy.session
        self.pairs = list(policy.state_pairs)  # (input name, output name, per-vehicle shape with batch 1)
        self.recurrent = bool(self.pairs)
        inputs = {i.name: i for i in self.session.get_inputs()}
        self._axes = {i: _batch_axis(inputs[i].shape) for i, _, _ in self.pairs}
        obs_axis = _batch_axis(inputs[ONNX_INPUT_NAME].shape)
        # one call on the whole batch needs a symbolic batch dimension everywhere (observation first)
        self.batched = obs_axis == 0 and all(a is not None for a in self._axes.values())
        self._fetch = [ONNX_OUTPUT_NAME] + [o for _, o, _ in self.pairs]
        self.state: dict | None = None  # batched: name -> array with B on its batch axis; else name -> list of B arrays
        self._b = 0

    # -- state ---------------------------------------------------------------------------
    def _zeros(self, b: int) -> dict:
        if self.batched:
            out = {}
            for name, _, shape in self.pairs:
                shp = list(shape)
                shp[self._axes[name]] = b
                out[name] = np.zeros(shp, dtype=np.float32)
            return out
        return {name: [np.zeros(shape, dtype=np.float32) for _ in range(b)] for name, _, shape in self.pairs}

    def reset(self, lanes=None) -> None:
        """Zero the state of `lanes` (all lanes when None): they start a new episode."""
        if self.state is None:
            return  # allocated as zeros at the first act()
        idx = range(self._b) if lanes is None else [int(i) for i in np.atleast_1d(np.asarray(lanes, dtype=int))]
        for name, _, shape in self.pairs:
            if self.batched:
                view = np.moveaxis(self.state[name], self._axes[name], 0)  # a view: writes go through
                view[list(idx)] = 0.0
            else:
                for i in idx:
                    self.state[name][i] = np.zeros(shape, dtype=np.float32)

    def lane_state(self, lane: int) -> dict:
        """The state of one lane as Policy.state holds it (batch 1), e.g. for a check against Policy.act."""
        if self.state is None:
            return {name: np.zeros(shape, dtype=np.float32) for name, _, shape in self.pairs}
        if self.batched:
            return {name: np.take(self.state[name], [lane], axis=self._axes[name]).copy() for name, _, _ in self.pairs}
        return {name: self.state[name][lane].copy() for name, _, _ in self.pairs}

    # -- inference -----------------------------------------------------------------------
    def act(self, obs) -> np.ndarray:
        obs = np.ascontiguousarray(obs, dtype=np.float32)
        if not self.recurrent:
            return np.asarray(self.policy.act_batch(obs), dtype=np.float32)
        b = obs.shape[0]
        if self.state is None or b != self._b:
            self.state, self._b = self._zeros(b), b
        if self.batched:
            outs = self.session.run(self._fetch, {ONNX_INPUT_NAME: obs, **self.state})
            for (name, _, _), value in zip(self.pairs, outs[1:]):
                self.state[name] = np.array(value, dtype=np.float32)  # a copy: the next run owns its inputs
            return np.asarray(outs[0], dtype=np.float32)
        actions = np.empty((b, ACTION_DIM), dtype=np.float32)
        for i in range(b):
            feeds = {ONNX_INPUT_NAME: obs[i : i + 1], **{name: self.state[name][i] for name, _, _ in self.pairs}}
            outs = self.session.run(self._fetch, feeds)
            for (name, _, _), value in zip(self.pairs, outs[1:]):
                self.state[name][i] = np.array(value, dtype=np.float32)
            actions[i] = np.asarray(outs[0], dtype=np.float32).reshape(-1)[:ACTION_DIM]
        return actions
