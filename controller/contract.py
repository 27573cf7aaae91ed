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


def observation_problems(obs) -> list[str]:
    """What is wrong with one observation (NaN, out of physical range); empty if fine."""
    obs = np.asarray(obs, dtype=np.float64).reshape(-1)
    if obs.shape != (OBS_DIM,):
        return [f"observation has {obs.size} values, expected {OBS_DIM}"]
    problems = [f"{OBSERVATION_NAMES[i]} is not finite" for i in np.flatnonzero(~np.isfinite(obs))]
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


def _steady(command: float, damping: tuple[float, float]) -> float:
    """The root x of a1 x + a2 x|x| = command (the damping's steady state)."""
    a1, a2 = damping
    c = abs(command)
    return float(np.copysign((-a1 + np.sqrt(a1 * a1 + 4.0 * a2 * c)) / (2.0 * a2), command))


def action_to_velocity(surge_cmd: float, yaw_cmd: float) -> tuple[float, float]:
    """The action as (surge speed m/s, yaw rate rad/s): the steady state the plant reaches under it
    (see above; the full forward command is 2.0 m/s, the full yaw command 0.18 rad/s)."""
    s, y = np.clip([surge_cmd, yaw_cmd], ACTION_LOW, ACTION_HIGH)
    port, starboard = np.clip(s + y, -1.0, 1.0), np.clip(s - y, -1.0, 1.0)  # the allocation's saturation
    return _steady(0.5 * (port + starboard), STEADY_SURGE_DAMPING), _steady(0.5 * (port - starboard), STEADY_YAW_DAMPING)


def velocity_to_action(surge_speed: float, yaw_rate: float) -> tuple[float, float]:
    """The inverse of action_to_velocity, within the action's ranges: the command that holds the
    plant at this surge speed and yaw rate (a velocity controller's feed-forward)."""
    a1, a2 = STEADY_SURGE_DAMPING
    b1, b2 = STEADY_YAW_DAMPING
    s = a1 * surge_speed + a2 * surge_speed * abs(surge_speed)
    y = b1 * yaw_rate + b2 * yaw_rate * abs(yaw_rate)
    s, y = np.clip([s, y], ACTION_LOW, ACTION_HIGH)
    return float(s), float(y)
