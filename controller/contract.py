"""The observation and action contract between the plant, the policy and the controller.

Defined once, here, on the controller side (numpy only: it runs onboard), and used by the
training environment, the ONNX export and the 2 Hz loop alike; the sensors and thrusters it
is built on are the vehicle's (mapless/vehicle.py), which the plant and its MAVLink side share. Paper, Section 3.1 and Eq. (11):
the observation is the ten sonar ranges, the target's position in the body frame and the
vehicle's velocity; the action is the normalised surge force and yaw moment.

Units are SI (metres, m/s, rad/s); the policy's own normalisation of these inputs is inside
the exported ONNX graph, so callers always pass raw values.
"""
from __future__ import annotations

import numpy as np

from mapless.vehicle import (N_SONARS, SONAR_BEARING_DEG, SONAR_CONE_DEG, SONAR_RANGE_M,  # noqa: F401 (the contract's)
                             SURGE_CMD_RANGE, YAW_CMD_RANGE)

CONTROL_PERIOD_S = 0.5  # the paper's step: "the planning system can output regularly at 0.5 s"

OBSERVATION_NAMES = (
    *(f"sonar_{i}" for i in range(1, N_SONARS + 1)),  # m, 1 = 90 deg to port ... 10 = 90 deg to starboard
    "target_x_body",  # m, ahead of the vehicle
    "target_y_body",  # m, to starboard
    "u",  # m/s, surge over ground
    "v",  # m/s, sway over ground
    "r",  # rad/s, yaw rate
)
OBS_DIM = len(OBSERVATION_NAMES)  # 15

ACTION_NAMES = ("surge_cmd", "yaw_cmd")
ACTION_DIM = 2
ACTION_LOW = np.array([SURGE_CMD_RANGE[0], YAW_CMD_RANGE[0]], dtype=np.float32)
ACTION_HIGH = np.array([SURGE_CMD_RANGE[1], YAW_CMD_RANGE[1]], dtype=np.float32)

# Physical bounds an observation must respect; the controller's failsafe refuses values
# outside them (a broken sensor, not a manoeuvre).
OBSERVATION_LIMITS = {
    "sonar": (0.0, SONAR_RANGE_M),
    "target_body": (-5000.0, 5000.0),
    "u": (-5.0, 5.0),
    "v": (-5.0, 5.0),
    "r": (-3.0, 3.0),
}


def target_in_body(north, east, psi, target_north, target_east):
    """The target's position in the body frame, R(psi)^T (p_target - p), Eq. (3)."""
    dn = np.asarray(target_north) - np.asarray(north)
    de = np.asarray(target_east) - np.asarray(east)
    c, s = np.cos(psi), np.sin(psi)
    return c * dn + s * de, -s * dn + c * de


def build_observation(sonar, north, east, psi, u, v, r, target_north, target_east) -> np.ndarray:
    """Observation(s) of Eq. (11): shape (..., 15), float32.

    `sonar` has shape (..., 10); the other arguments broadcast against its leading shape.
    """
    sonar = np.asarray(sonar, dtype=np.float64)
    if sonar.shape[-1] != N_SONARS:
        raise ValueError(f"sonar must have {N_SONARS} ranges in its last axis, got shape {sonar.shape}")
    x_b, y_b = target_in_body(north, east, psi, target_north, target_east)
    lead = sonar.shape[:-1]
    out = np.empty(lead + (OBS_DIM,), dtype=np.float32)
    out[..., :N_SONARS] = np.clip(sonar, 0.0, SONAR_RANGE_M)
    out[..., 10] = np.broadcast_to(x_b, lead)
    out[..., 11] = np.broadcast_to(y_b, lead)
    out[..., 12] = np.broadcast_to(u, lead)
    out[..., 13] = np.broadcast_to(v, lead)
    out[..., 14] = np.broadcast_to(r, lead)
    return out


def clip_action(action) -> np.ndarray:
    """Clip to the paper's ranges: surge in [-0.2, 1], yaw in [-1, 1]."""
    return np.clip(np.asarray(action, dtype=np.float32), ACTION_LOW, ACTION_HIGH)


def observation_problems(obs, inputs=()) -> list[str]:
    """What is wrong with one observation (NaN, out of physical range); empty if fine. `inputs`:
    the optional inputs it carries after the 15 (append_inputs clips them to their limits)."""
    obs = np.asarray(obs, dtype=np.float64).reshape(-1)
    names = observation_names(inputs)
    if obs.shape != (len(names),):
        return [f"observation has {obs.size} values, expected {len(names)}"]
    problems = [f"{names[i]} is not finite" for i in np.flatnonzero(~np.isfinite(obs))]
    if problems:
        return problems
    lo, hi = OBSERVATION_LIMITS["sonar"]
    for i in range(N_SONARS):
        if not lo <= obs[i] <= hi:
            problems.append(f"{OBSERVATION_NAMES[i]} = {obs[i]:.3g} m outside [{lo}, {hi}]")
    checks = [(10, "target_body"), (11, "target_body"), (12, "u"), (13, "v"), (14, "r")]
    for i, key in checks:
        lo, hi = OBSERVATION_LIMITS[key]
        if not lo <= obs[i] <= hi:
            problems.append(f"{OBSERVATION_NAMES[i]} = {obs[i]:.3g} outside [{lo}, {hi}]")
    return problems


# -- Optional inputs (issue 23) ------------------------------------------------------------------
# Beyond the paper's 15, a policy may take these, appended to the observation in this order. A
# policy names the ones it takes in its ONNX metadata (ONNX_INPUTS_KEY, e.g. "current_estimate,
# prev_action"; absent or empty: the paper's 15), its observation input is that much wider, and a
# controller that cannot supply one of them refuses the policy at start (unsupplied_inputs).
OPTIONAL_INPUTS = {
    # the water current's velocity [m/s] in the body frame (ahead, to starboard) as the navigation
    # estimates it (controller/current_estimate.py: the ground velocity against the commanded speed
    # through the water), turned into the body frame by the measured heading
    "current_estimate": ("current_x_body", "current_y_body"),
    # the action applied over the previous control step: zero from rest (an episode's start);
    # onboard the command last sent to the thrusters (zero also after a failsafe or a pause)
    "prev_action": ("prev_surge_cmd", "prev_yaw_cmd"),
}
OPTIONAL_INPUT_LIMITS = {"current_estimate": (-5.0, 5.0), "prev_action": (ACTION_LOW, ACTION_HIGH)}
ONNX_INPUTS_KEY = "mapless.inputs"
# the optional inputs the onboard tick supplies (controller/runtime.py policy_observation, and
# evaluation's run_block the same way): the current estimator's estimate and the command last sent
CONTROLLER_INPUTS = ("current_estimate", "prev_action")


def check_inputs(inputs) -> tuple[str, ...]:
    """The optional inputs `inputs` (names, or one comma-separated string) in the contract's
    order; ValueError naming one that is not an optional input or appears twice."""
    names = [x.strip() for x in inputs.split(",")] if isinstance(inputs, str) else [str(x) for x in inputs]
    names = [x for x in names if x]
    for x in names:
        if x not in OPTIONAL_INPUTS:
            raise ValueError(f"optional input '{x}': not one of the contract's ({', '.join(OPTIONAL_INPUTS)})")
    if len(set(names)) != len(names):
        raise ValueError(f"optional inputs {','.join(names)}: one is named twice")
    return tuple(x for x in OPTIONAL_INPUTS if x in names)


def observation_names(inputs=()) -> tuple[str, ...]:
    """The observation's names: the paper's 15, then those of the optional `inputs`."""
    return OBSERVATION_NAMES + tuple(n for x in check_inputs(inputs) for n in OPTIONAL_INPUTS[x])


def observation_dim(inputs=()) -> int:
    return len(observation_names(inputs))


def current_in_body(current_north, current_east, psi):
    """A current (north, east, earth frame) in the body frame: R(psi)^T v_c (as Eq. 3)."""
    c, s = np.cos(psi), np.sin(psi)
    return c * np.asarray(current_north) + s * np.asarray(current_east), -s * np.asarray(current_north) + c * np.asarray(current_east)


def append_inputs(obs, inputs=(), current_estimate=None, prev_action=None) -> np.ndarray:
    """The observation(s) (..., 15) with the optional `inputs` appended: `current_estimate`
    (..., 2) in the body frame [m/s], `prev_action` (..., 2). Shape (..., observation_dim), float32."""
    inputs = check_inputs(inputs)
    obs = np.asarray(obs, dtype=np.float32)
    if not inputs:
        return obs
    given = {"current_estimate": current_estimate, "prev_action": prev_action}
    parts = [obs]
    for x in inputs:
        if given[x] is None:
            raise ValueError(f"optional input '{x}' is taken but not given")
        lo, hi = OPTIONAL_INPUT_LIMITS[x]
        parts.append(np.clip(np.broadcast_to(np.asarray(given[x], dtype=np.float32), obs.shape[:-1] + (2,)), lo, hi))
    return np.concatenate(parts, axis=-1).astype(np.float32)


def add_optional_inputs(obs, inputs, psi, current=None, prev_action=None) -> np.ndarray:
    """The policy's observation: `obs` (..., 15) of build_observation with the optional `inputs`
    appended, from what the vehicle has: `current` (..., 2) the current estimate (north, east)
    [m/s] in the earth frame, as CurrentEstimator.current() gives it, turned into the body frame
    by the measured heading `psi` (...,) [rad]; `prev_action` (..., 2) the command applied over
    the previous control step. The one place the training environment and the controller build
    them (append_inputs for the layout)."""
    inputs = check_inputs(inputs)
    body = None
    if "current_estimate" in inputs and current is not None:
        c = np.asarray(current, dtype=np.float64)
        body = np.stack(current_in_body(c[..., 0], c[..., 1], psi), -1)
    return append_inputs(obs, inputs, body, prev_action)


def policy_inputs(metadata: dict) -> tuple[str, ...]:
    """The optional inputs a policy's ONNX metadata declares (none: the paper's 15); ValueError
    for one this contract does not know."""
    return check_inputs(metadata.get(ONNX_INPUTS_KEY, ""))


def unsupplied_inputs(inputs, supplies=()) -> list[str]:
    """Those of the optional `inputs` a caller that can feed `supplies` cannot feed."""
    have = set(check_inputs(supplies))
    return [x for x in check_inputs(inputs) if x not in have]


# Metadata keys written into the exported ONNX model and checked by the controller at start.
ONNX_INPUT_NAME = "observation"
ONNX_OUTPUT_NAME = "action"
ONNX_METADATA = {
    "mapless.contract": "1",
    "mapless.observation": ",".join(OBSERVATION_NAMES),
    "mapless.action": ",".join(ACTION_NAMES),
    "mapless.action_low": ",".join(repr(float(x)) for x in ACTION_LOW),
    "mapless.action_high": ",".join(repr(float(x)) for x in ACTION_HIGH),
    "mapless.control_period_s": repr(CONTROL_PERIOD_S),
}


# -- GUIDED: the action as velocity and yaw-rate setpoints ----------------------------------------
# An autopilot in GUIDED (ArduSub; PX4 offboard) takes velocity setpoints, not forces. The action
# stands for the steady state the plant reaches with it held (Eq. (2) with nu_dot = 0, v = 0):
#   surge alone: tau_u = 2 F s_eff = -(X_u + X_|u|u |u|) u,    Eq. (8)-(9)
#   yaw alone:   tau_r = 2 F d y_eff = -(N_r + N_|r|r |r|) r,
# where s_eff, y_eff are the command after the propeller allocation of plant/csrc/auv_model.c
# (T_port = F (s + y), T_starboard = F (s - y), each within +-F). Per unit of command, the linear
# and quadratic damping are, from the C core's parameters (plant/csrc/auv_variables.h: thrust_max
# F = 98.0665 N, prop_offset d = 0.2 m, X_u = -9.8 kg/s, X_|u|u = -44.1 kg/m, N_r = -40 kg.m2/s,
# N_|r|r = -980 kg.m2): these constants are computed from those values here, once, since the
# onboard controller does not load the plant; tests/test_controller_guided.py checks them against
# the C core's table and the plant's simulated steady state.
_F, _D = 98.0665, 0.2
STEADY_SURGE_DAMPING = (9.8 / (2 * _F), 44.1 / (2 * _F))  # s_eff = a1 u + a2 u |u|   (1/(m/s), 1/(m/s)^2)
STEADY_YAW_DAMPING = (40.0 / (2 * _F * _D), 980.0 / (2 * _F * _D))  # y_eff = b1 r + b2 r |r|  (1/(rad/s), ...)


def _steady(command: np.ndarray, damping: tuple[float, float]) -> np.ndarray:
    """The root x of a1 x + a2 x|x| = command (the damping's steady state), elementwise."""
    a1, a2 = damping
    c = np.abs(command)
    return np.copysign((-a1 + np.sqrt(a1 * a1 + 4.0 * a2 * c)) / (2.0 * a2), command)


def actions_to_velocities(surge_cmd, yaw_cmd) -> tuple[np.ndarray, np.ndarray]:
    """action_to_velocity elementwise over arrays of commands (arrays of their shape, in their precision)."""
    cmd = np.array(np.broadcast_arrays(surge_cmd, yaw_cmd))  # (2, ...)
    lim = (2,) + (1,) * (cmd.ndim - 1)
    s, y = np.clip(cmd, ACTION_LOW.reshape(lim), ACTION_HIGH.reshape(lim))
    port, starboard = np.clip(s + y, -1.0, 1.0), np.clip(s - y, -1.0, 1.0)  # the allocation's saturation
    return _steady(0.5 * (port + starboard), STEADY_SURGE_DAMPING), _steady(0.5 * (port - starboard), STEADY_YAW_DAMPING)


def action_to_velocity(surge_cmd: float, yaw_cmd: float) -> tuple[float, float]:
    """The action as (surge speed m/s, yaw rate rad/s): the steady state the plant reaches under it
    (see above; the full forward command is 2.0 m/s, the full yaw command 0.18 rad/s)."""
    u, r = actions_to_velocities(surge_cmd, yaw_cmd)
    return float(u), float(r)


def velocity_to_action(surge_speed: float, yaw_rate: float) -> tuple[float, float]:
    """The inverse of action_to_velocity, within the action's ranges: the command that holds the
    plant at this surge speed and yaw rate (a velocity controller's feed-forward)."""
    a1, a2 = STEADY_SURGE_DAMPING
    b1, b2 = STEADY_YAW_DAMPING
    s = a1 * surge_speed + a2 * surge_speed * abs(surge_speed)
    y = b1 * yaw_rate + b2 * yaw_rate * abs(yaw_rate)
    s, y = np.clip([s, y], ACTION_LOW, ACTION_HIGH)
    return float(s), float(y)
