"""The ONNX policy, loaded and checked before the vehicle moves.

`load_policy(path)` refuses, with one clear line, a file that is missing, not ONNX, or not a
policy of our contract: the input and output names, their shapes and element types, the
metadata every exported policy carries (controller.contract.ONNX_METADATA), and the action
ranges (probe observations must give finite actions inside ACTION_LOW..ACTION_HIGH).
Recurrent policies (hidden state as extra inputs and outputs) are carried across ticks (Policy).

onnxruntime only: the onboard runtime needs neither torch nor the onnx package.
"""
from __future__ import annotations

import math
import os
import time
from pathlib import Path

import numpy as np

from mapless.controller.contract import (ACTION_DIM, ACTION_HIGH, ACTION_LOW, N_SONARS, OBS_DIM, ONNX_INPUT_NAME,
                                         ONNX_INPUTS_KEY, ONNX_METADATA, ONNX_OUTPUT_NAME, SONAR_BEARING_DEG,
                                         SONAR_CONE_DEG, SONAR_RANGE_M, append_inputs, observation_names,
                                         policy_inputs, unsupplied_inputs, velocity_to_action)
from mapless.errors import UserError

DEFAULT_POLICY = Path(__file__).resolve().parent / "policies" / "default.onnx"
_TOL = 1e-5


class PolicyError(UserError):
    """The policy file cannot be used; the message names the file and what is wrong."""


def _dim_ok(dim, want: int) -> bool:
    """A symbolic (batch) dimension or the exact size."""
    return isinstance(dim, str) or dim is None or dim == want


def probe_observations(n: int = 64, seed: int = 0) -> np.ndarray:
    """Observations across the physical range (used to check the action ranges)."""
    rng = np.random.default_rng(seed)
    obs = np.zeros((n, OBS_DIM), dtype=np.float32)
    obs[:, :N_SONARS] = rng.uniform(0.5, SONAR_RANGE_M, (n, N_SONARS))
    obs[:, 10:12] = rng.uniform(-300.0, 300.0, (n, 2))
    obs[:, 12] = rng.uniform(-0.5, 2.5, n)
    obs[:, 13] = rng.uniform(-0.5, 0.5, n)
    obs[:, 14] = rng.uniform(-0.5, 0.5, n)
    obs[0] = 0.0
    obs[0, :N_SONARS] = SONAR_RANGE_M
    obs[1, :N_SONARS] = 0.5
    return obs


def _wall_ranges(distance_m: float, bearing_deg: float) -> np.ndarray:
    """The ten ranges to a straight wall `distance_m` away, square to `bearing_deg` from the bow:
    a cone of half-width w at bearing b first meets it at the offset max(0, |b - bearing| - w),
    range distance / cos(offset), no return (the full range) once that reaches 90 deg."""
    half = SONAR_CONE_DEG / 2
    ranges = np.full(N_SONARS, SONAR_RANGE_M)
    for i, b in enumerate(SONAR_BEARING_DEG):
        off = math.radians(max(0.0, abs(b - bearing_deg) - half))
        if off < math.pi / 2:
            ranges[i] = min(SONAR_RANGE_M, distance_m / math.cos(off))
    return ranges


def probe_situations(speed: float = 0.5, inputs=()) -> list[tuple[str, np.ndarray]]:
    """Named observations that say what a policy does (`mapless check-policy` prints its action
    in each): the target ahead, astern, to port, to starboard and close, a wall ahead and beside;
    the vehicle moving ahead at `speed` m/s, no sway or yaw rate. With the optional `inputs`:
    still water, and the previous action the command that holds `speed` (velocity_to_action)."""
    clear = np.full(N_SONARS, SONAR_RANGE_M)
    cases = [
        ("open water, target 50 m ahead", clear, 50.0, 0.0),
        ("open water, target 50 m astern", clear, -50.0, 0.0),
        ("open water, target 50 m to port", clear, 0.0, -50.0),
        ("open water, target 50 m to starboard", clear, 0.0, 50.0),
        ("open water, target 5 m ahead", clear, 5.0, 0.0),
        ("wall 4 m ahead, target 50 m beyond it", _wall_ranges(4.0, 0.0), 50.0, 0.0),
        ("wall 3 m to port, target 50 m ahead", _wall_ranges(3.0, -90.0), 50.0, 0.0),
        ("wall 3 m to starboard, target 50 m ahead", _wall_ranges(3.0, 90.0), 50.0, 0.0),
    ]
    out = []
    for name, sonar, x, y in cases:
        obs = np.zeros(OBS_DIM, dtype=np.float32)
        obs[:N_SONARS], obs[10], obs[11], obs[12] = sonar, x, y, speed
        out.append((name, append_inputs(obs, inputs, np.zeros(2), velocity_to_action(speed, 0.0))))
    return out


def _batch_axis(shape) -> int | None:
    """The first symbolic dimension of an ONNX input shape (None when all are fixed)."""
    for k, d in enumerate(shape):
        if not isinstance(d, int):
            return k
    return None


class Policy:
    """A checked ONNX policy run on a batch of vehicles (lanes), each with its own recurrent state.

    Observations are the contract's (15,), or wider by the optional inputs the policy takes
    (``inputs``; contract.add_optional_inputs builds them, ``obs_dim`` is the width).

    * ``act(obs (15,)) -> (2,)``: one vehicle, as onboard (lane 0 of a batch of one; the time of
      the inference in ``last_inference_s``);
    * ``run(obs (B, 15)) -> (B, 2)`` (also ``policy(obs)``): row i of every call is lane i at its
      next step: `mapless eval`, the training environment's evaluation;
    * ``reset_state(lanes=None)`` zeroes the state of `lanes` (all without it): they start a new
      episode (mission). A change of the batch size starts every lane afresh.
    * ``act_batch(obs (B, 15))``: a probe, not a rollout: the rows one after another as one
      vehicle's sequence from a zero state, which is zero again afterwards.

    Recurrent policies carry their hidden state as explicit inputs and outputs: every input
    besides `observation` is a state, fed back from the output of the same name with `_in`
    replaced by `_out` (h_in -> h_out), or else from the remaining outputs in order
    (_state_pairs: the one rule). A state's batch axis is its first symbolic dimension
    (`[batch, H]`, or `[1, batch, H]` as torch.nn.GRU exports); a graph whose observation or
    state has a fixed size instead is run one lane at a time, each with its own state, which
    gives the same actions. The actions are clipped by the graph (load_policy checks that).
    """

    def __init__(self, path, session, metadata: dict, state_pairs=(), batch_one: bool = False):
        self.path = str(path)
        self.session = session
        self.metadata = metadata
        self.inputs = policy_inputs(metadata)  # the contract's optional inputs it takes (checked by load_policy)
        self.batch_one = batch_one  # the graph's batch is fixed at 1: one observation per run, as onboard
        self.last_inference_s = 0.0
        self.state_pairs = list(state_pairs)  # (input name, output name, shape with batch 1)
        self._fetch = [ONNX_OUTPUT_NAME] + [o for _, o, _ in self.state_pairs]
        inputs = {i.name: i for i in session.get_inputs()}
        # the paper's 15, or more with the contract's optional inputs (mapless.inputs)
        self.obs_dim = int(inputs[ONNX_INPUT_NAME].shape[1])
        self._axes = {name: _batch_axis(inputs[name].shape) for name, _, _ in self.state_pairs}
        # one call on the whole batch needs a symbolic batch dimension everywhere (observation first)
        self.batched = (_batch_axis(inputs[ONNX_INPUT_NAME].shape) == 0 and not batch_one
                        and all(a is not None for a in self._axes.values()))
        # batched: name -> array with the lanes on its batch axis; else name -> list of per-lane arrays
        self.state: dict | None = None
        self._lanes = 0

    @property
    def recurrent(self) -> bool:
        return bool(self.state_pairs)

    # -- state ---------------------------------------------------------------------------
    def _zeros(self, lanes: int) -> dict:
        if self.batched:
            out = {}
            for name, _, shape in self.state_pairs:
                shp = list(shape)
                shp[self._axes[name]] = lanes
                out[name] = np.zeros(shp, dtype=np.float32)
            return out
        return {name: [np.zeros(shape, dtype=np.float32) for _ in range(lanes)] for name, _, shape in self.state_pairs}

    def reset_state(self, lanes=None) -> None:
        """Zero the state of `lanes` (all lanes when None): they start a new episode (mission)."""
        if self.state is None or lanes is None:
            self.state = None  # zeros at the next call
            return
        idx = [int(i) for i in np.atleast_1d(np.asarray(lanes, dtype=int))]
        for name, _, shape in self.state_pairs:
            if self.batched:
                np.moveaxis(self.state[name], self._axes[name], 0)[idx] = 0.0  # a view: writes go through
            else:
                for i in idx:
                    self.state[name][i] = np.zeros(shape, dtype=np.float32)

    def lane_state(self, lane: int) -> dict:
        """The state of one lane with batch 1, e.g. for a check against act()."""
        if self.state is None:
            return {name: np.zeros(shape, dtype=np.float32) for name, _, shape in self.state_pairs}
        if self.batched:
            return {name: np.take(self.state[name], [lane], axis=self._axes[name]).copy()
                    for name, _, _ in self.state_pairs}
        return {name: self.state[name][lane].copy() for name, _, _ in self.state_pairs}

    # -- inference -----------------------------------------------------------------------
    def run(self, obs) -> np.ndarray:
        """Actions (B, 2) float32 for the observations (B, 15) of B lanes, one step each."""
        obs = np.ascontiguousarray(obs, dtype=np.float32)
        if obs.shape[-1] != self.obs_dim:  # a row of another width would be cut into wrong rows
            taken = ", ".join(self.inputs) or "none"
            raise ValueError(f"policy {self.path}: observations of {obs.shape[-1]} values, it takes {self.obs_dim} "
                             f"(optional inputs: {taken})")
        obs = obs.reshape(-1, self.obs_dim)
        b = obs.shape[0]
        if not self.state_pairs and not self.batch_one:
            return np.asarray(self.session.run([ONNX_OUTPUT_NAME], {ONNX_INPUT_NAME: obs})[0], dtype=np.float32)
        if self.state is None or b != self._lanes:
            self.state, self._lanes = self._zeros(b), b
        if self.batched:
            outs = self.session.run(self._fetch, {ONNX_INPUT_NAME: obs, **self.state})
            for (name, _, _), value in zip(self.state_pairs, outs[1:]):
                self.state[name] = np.array(value, dtype=np.float32)  # a copy: the next run owns its inputs
            return np.asarray(outs[0], dtype=np.float32)
        actions = np.empty((b, ACTION_DIM), dtype=np.float32)
        for i in range(b):
            feeds = {ONNX_INPUT_NAME: obs[i : i + 1], **{name: self.state[name][i] for name, _, _ in self.state_pairs}}
            outs = self.session.run(self._fetch, feeds)
            for (name, _, _), value in zip(self.state_pairs, outs[1:]):
                self.state[name][i] = np.array(value, dtype=np.float32)
            actions[i] = np.asarray(outs[0], dtype=np.float32).reshape(-1)[:ACTION_DIM]
        return actions

    __call__ = run

    def act(self, obs) -> np.ndarray:
        """One vehicle's action (2,) float32 for its observation (15,)."""
        t0 = time.perf_counter()
        action = self.run(np.asarray(obs, dtype=np.float32).reshape(1, self.obs_dim))[0]
        self.last_inference_s = time.perf_counter() - t0
        return action

    def act_batch(self, obs) -> np.ndarray:
        """A probe: for a recurrent (or fixed-batch) graph the rows as one vehicle's sequence from
        a zero state (zeroed again afterwards); a feed-forward graph runs the batch at once."""
        obs = np.asarray(obs, dtype=np.float32)
        if self.state_pairs or self.batch_one:
            self.reset_state()
            out = np.stack([self.act(o) for o in obs])
            self.reset_state()
            return out
        return self.run(obs)

    def describe(self) -> str:
        extra = {k: v for k, v in self.metadata.items() if k not in ONNX_METADATA}
        info = ", ".join(f"{k}={v if len(v) <= 40 else v[:37] + '...'}" for k, v in sorted(extra.items())[:6])
        if self.recurrent:
            info = (info + ", " if info else "") + "recurrent: " + ", ".join(f"{i}{list(sh)}" for i, _, sh in self.state_pairs)
        return f"{self.path} (contract {self.metadata.get('mapless.contract')}{', ' + info if info else ''})"


def _runtime_message(exc: Exception) -> str:
    """onnxruntime's message on one line, whole (its details follow on later lines)."""
    text = " ".join(str(exc).split())
    return (text[:600] + " ...") if len(text) > 600 else (text or type(exc).__name__)


def _state_pairs(name: str, extra_in, extra_out) -> list:
    """(input, output, shape) of a recurrent policy's hidden states; PolicyError if they do not pair."""
    outs = {o.name: o for o in extra_out}
    unmatched = [o.name for o in extra_out]
    pairs = []
    for i in extra_in:
        twin = i.name[:-3] + "_out" if i.name.endswith("_in") else None
        o = twin if twin in outs and twin in unmatched else (unmatched[0] if unmatched else None)
        if o is None:
            raise PolicyError(f"policy {name}: input '{i.name}' is not the observation and no output carries it "
                              "back (a recurrent state needs a matching output, e.g. h_in -> h_out)")
        unmatched.remove(o)
        shape = [1 if not isinstance(d, int) else d for d in i.shape]
        oshape = [1 if not isinstance(d, int) else d for d in outs[o].shape]
        if shape != oshape or i.type != "tensor(float)" or outs[o].type != "tensor(float)":
            raise PolicyError(f"policy {name}: recurrent state '{i.name}' {list(i.shape)} {i.type} does not match "
                              f"output '{o}' {list(outs[o].shape)} {outs[o].type}")
        pairs.append((i.name, o, tuple(shape)))
    return pairs


def load_policy(path=None, intra_threads: int = 1, supplies=()) -> Policy:
    """Load and check a policy; raise PolicyError with a clear message if it is unusable.
    `supplies`: the contract's optional inputs the caller can feed (controller/contract.py
    OPTIONAL_INPUTS); a policy that takes another is refused."""
    path = Path(path) if path is not None else DEFAULT_POLICY
    name = str(path)
    if not path.exists():
        hint = " (the shipped policy is trained by `mapless train`)" if path == DEFAULT_POLICY else ""
        raise PolicyError(f"policy {name}: no such file{hint}")
    if path.stat().st_size == 0:
        raise PolicyError(f"policy {name}: the file is empty, not an ONNX model")
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = intra_threads
    opts.inter_op_num_threads = 1
    opts.log_severity_level = 3
    try:
        session = ort.InferenceSession(name, sess_options=opts, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own exception types
        raise PolicyError(f"policy {name}: not a valid ONNX model ({_runtime_message(exc)})") from None

    metadata = dict(session.get_modelmeta().custom_metadata_map)
    try:
        taken = policy_inputs(metadata)
    except ValueError as e:
        raise PolicyError(f"policy {name}: metadata {ONNX_INPUTS_KEY}: {e}") from None
    lacking = unsupplied_inputs(taken, supplies)
    if lacking:
        raise PolicyError(f"policy {name}: it takes the optional input(s) {', '.join(lacking)} ({ONNX_INPUTS_KEY}), "
                          f"which this controller cannot supply (it supplies {', '.join(supplies) or 'none'}): "
                          "fly a policy trained without them")
    obs_dim = len(observation_names(taken))
    inputs, outputs = session.get_inputs(), session.get_outputs()
    if not any(i.name == ONNX_INPUT_NAME for i in inputs):
        raise PolicyError(f"policy {name}: expected an input named '{ONNX_INPUT_NAME}', "
                          f"found {[i.name for i in inputs]}")
    if not any(o.name == ONNX_OUTPUT_NAME for o in outputs):
        raise PolicyError(f"policy {name}: expected an output named '{ONNX_OUTPUT_NAME}', "
                          f"found {[o.name for o in outputs]}")
    inp = next(i for i in inputs if i.name == ONNX_INPUT_NAME)
    out = next(o for o in outputs if o.name == ONNX_OUTPUT_NAME)
    pairs = _state_pairs(name, [i for i in inputs if i.name != ONNX_INPUT_NAME],
                         [o for o in outputs if o.name != ONNX_OUTPUT_NAME])
    for what, arg, want in (("input", inp, obs_dim), ("output", out, ACTION_DIM)):
        shape = list(arg.shape)
        if len(shape) != 2 or not _dim_ok(shape[0], 1) or shape[1] != want:
            raise PolicyError(f"policy {name}: {what} '{arg.name}' has shape {shape}, expected [batch, {want}] "
                              "(batch symbolic, or 1 as onboard)")
        if arg.type != "tensor(float)":
            raise PolicyError(f"policy {name}: {what} '{arg.name}' is {arg.type}, expected tensor(float) (float32)")

    missing = [k for k in ONNX_METADATA if k not in metadata]
    if missing:
        raise PolicyError(f"policy {name}: metadata key(s) {', '.join(missing)} missing: not a mapless policy "
                          "(export it with `mapless export RUN --out FILE.onnx`)")
    expected = {**ONNX_METADATA, "mapless.observation": ",".join(observation_names(taken))}
    wrong = [k for k, v in expected.items() if k not in ("mapless.control_period_s",) and metadata[k] != v]
    if wrong:
        k = wrong[0]
        raise PolicyError(f"policy {name}: metadata {k} = '{metadata[k]}', this controller expects '{expected[k]}'")

    batch_one = isinstance(inp.shape[0], int) or isinstance(out.shape[0], int)  # fixed at 1 by the check above
    policy = Policy(path, session, metadata, pairs, batch_one=batch_one)
    try:
        probe = probe_observations()
        if taken:  # the optional inputs at zero: still water, no previous action
            probe = append_inputs(probe, taken, np.zeros(2), np.zeros(2))
        actions = np.asarray(policy.act_batch(probe))
    except Exception as exc:
        raise PolicyError(f"policy {name}: inference failed on the probe observations ({_runtime_message(exc)})") from None
    if actions.shape != (len(probe), ACTION_DIM):
        raise PolicyError(f"policy {name}: a batch of {len(probe)} observations gave actions of shape "
                          f"{list(actions.shape)}, expected [{len(probe)}, {ACTION_DIM}]")
    if not np.all(np.isfinite(actions)):
        raise PolicyError(f"policy {name}: non-finite actions on probe observations")
    lo, hi = actions.min(axis=0), actions.max(axis=0)
    if np.any(lo < ACTION_LOW - _TOL) or np.any(hi > ACTION_HIGH + _TOL):
        raise PolicyError(f"policy {name}: actions outside the contract's ranges (surge {lo[0]:.3g}..{hi[0]:.3g}, "
                          f"yaw {lo[1]:.3g}..{hi[1]:.3g}; expected [-0.2, -1]..[1, 1]): "
                          "the clip must be inside the graph")
    return policy


def policy_path_from_env(path=None):
    return path or os.environ.get("MAPLESS_POLICY") or DEFAULT_POLICY
