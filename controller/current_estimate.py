"""Water-current estimate: a Kalman filter with the current as a random walk, measured as the
velocity over ground less the velocity through the water.

State x = [w, c_n, c_e]: w the vehicle's surge through the water (m/s, body x), c = (c_n, c_e)
the current (m/s, earth frame NED). The current is the textbook slowly varying disturbance, a
random-walk state of the navigation filter, c' = w_c (Fossen, *Handbook of Marine Craft
Hydrodynamics and Motion Control*, 2011: ch. 8 for the current, ch. 11 for the filter).

Where the velocity through the water comes from. The vehicle reports none: the plant-server's
VFR_HUD airspeed is the INS surge over ground (mavlink/plant_server.py, send_slow) and there is
no DVL-like message (a vehicle with a speed-through-water sensor would measure w directly and
need no model; not done here). The onboard install has no plant, so the controller cannot run
the C core's Eq. (1)-(9). What it has is the
contract's steady state of the commanded surge (controller/contract.py, action_to_velocity:
the damping of Eq. (8)-(9), checked there against the C core). Steady state alone is wrong for
seconds after each change of command at low speed (the time constant is 4.7 s at rest, 0.25 s
at 2 m/s), so the surge is propagated by a first-order model of the vehicle relaxing towards it:

    T w' = s - a1 w - a2 w|w|,    T = (m - X_udot) / (2 F)

with (a1, a2) = contract.STEADY_SURGE_DAMPING, s = a1 w_ss + a2 w_ss|w_ss| the effective surge
command after the thrusters' allocation (w_ss = action_to_velocity(action), so s comes from the
contract too), and T the vehicle's surge inertia per unit of command: mass m = 45 kg, added
mass X_udot = -1.37 kg, thrust_max F = 98.0665 N (plant/csrc/auv_variables.h; the one constant
the contract lacks, checked against the C core by tests/test_current_estimate.py). This is the
surge row of Eq. (2) with the sway-yaw coupling of Eq. (6)-(7) dropped; the sway through the
water is taken as zero (no sway force: in steady turns the hull slips at up to 0.06 m/s in the
plant, which across_std carries as measurement noise). The model error along the heading is the process
noise of w (surge_std), so the filter corrects w from the measurements as well.

Measurement (each INS sample, 10 Hz): the velocity over ground in the body frame (u, v), from
LOCAL_POSITION_NED and ATTITUDE as filter.ins_measurement builds it:

    h(x) = [w + c_n cos psi + c_e sin psi,  -c_n sin psi + c_e cos psi],  H = dh/dx (linear in x)

Prediction: w through the model (RK4, steps of at most 0.05 s, the command held), its
Jacobian exp(-(a1 + 2 a2 |w|) dt / T); the current unchanged. The Kalman equations are
filter.py's (predict P = F P F' + Q; update in Joseph form).

The current along the heading and w are told apart by the model and by turns: on a long
straight leg only the model separates them, so an error in its steady state (a fouled hull, a
weaker thruster) shows up as a current along the heading. The estimate starts at still water
with initial_std, and the command is the one sent (zero while the vehicle is disarmed).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mapless.controller.contract import STEADY_SURGE_DAMPING, action_to_velocity
from mapless.mavlink import wire

# the vehicle's surge inertia per unit of normalised command, (m - X_udot) / (2 F), in s
SURGE_TIME_S = (45.0 + 1.37) / (2 * 98.0665)
MAX_STEP_S = 0.05  # the surge model's integration step


@dataclass(frozen=True)
class CurrentEstimateConfig:
    drift_std: float = 0.005  # m/s per sqrt(s): how fast the current may change (random walk)
    surge_std: float = 0.05  # m/s per sqrt(s): the surge model's error (process noise of w)
    along_std: float = 0.05  # m/s: noise of the measured surge over ground (the INS's ins_vel_std)
    across_std: float = 0.1  # m/s: of the sway over ground: the INS's 0.05 plus the hull's slip in turns
    initial_std: float = 0.5  # m/s: the current before any measurement (still water, this sure)
    max_gap_s: float = 2.0  # a longer gap between samples restarts w from the command's steady state


def _effective_surge(surge_cmd: float, yaw_cmd: float) -> tuple[float, float]:
    """(s, w_ss): the effective surge command after the allocation and its steady surge speed."""
    a1, a2 = STEADY_SURGE_DAMPING
    w_ss, _ = action_to_velocity(surge_cmd, yaw_cmd)
    return a1 * w_ss + a2 * w_ss * abs(w_ss), w_ss


def _surge_rate(w: float, s: float) -> float:
    a1, a2 = STEADY_SURGE_DAMPING
    return (s - a1 * w - a2 * w * abs(w)) / SURGE_TIME_S


class CurrentEstimator:
    """command(surge, yaw) when a command goes out; update(t, z) with each INS sample z =
    [north, east, psi, u, v, r] (u, v over ground, body frame); current() -> (north, east) m/s."""

    def __init__(self, config: CurrentEstimateConfig | None = None):
        self.config = config or CurrentEstimateConfig()
        self._s, self._w_ss = 0.0, 0.0  # the command held: effective surge and its steady speed
        self.x = np.zeros(3)
        self.P = np.diag([0.0, self.config.initial_std ** 2, self.config.initial_std ** 2])
        self.R = np.diag([self.config.along_std ** 2, self.config.across_std ** 2])  # of (u, v) over ground
        self.t: float | None = None
        self.updates = 0

    def command(self, surge_cmd: float, yaw_cmd: float) -> None:
        """The command applied from the last sample on (0, 0 while the vehicle is disarmed)."""
        if math.isfinite(surge_cmd) and math.isfinite(yaw_cmd):
            self._s, self._w_ss = _effective_surge(surge_cmd, yaw_cmd)

    def command_sent(self, x: int, r: int, armed: bool) -> None:
        """The command as MANUAL_CONTROL carries it (x, r per mille of full stick): what the
        thrusters do from the last sample on, nothing while the vehicle is disarmed. The
        controller's way of feeding command() (controller/runtime.py), and `mapless eval
        --mavlink`'s (mapless/evaluation/over_mavlink.py)."""
        if armed:
            self.command(x / wire.STICK_FULL, r / wire.STICK_FULL)
        else:
            self.command(0.0, 0.0)

    def _predict(self, dt: float) -> None:
        c = self.config
        n = max(1, int(math.ceil(dt / MAX_STEP_S)))
        h = dt / n
        w = float(self.x[0])
        for _ in range(n):  # classical RK4, the command held
            k1 = _surge_rate(w, self._s)
            k2 = _surge_rate(w + 0.5 * h * k1, self._s)
            k3 = _surge_rate(w + 0.5 * h * k2, self._s)
            k4 = _surge_rate(w + h * k3, self._s)
            w += h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        a1, a2 = STEADY_SURGE_DAMPING
        F = np.eye(3)
        F[0, 0] = math.exp(-(a1 + 2 * a2 * abs(0.5 * (w + self.x[0]))) * dt / SURGE_TIME_S)
        Q = np.diag([c.surge_std ** 2 * dt, c.drift_std ** 2 * dt, c.drift_std ** 2 * dt])
        self.x[0] = w
        self.P = F @ self.P @ F.T + Q

    def update(self, t: float, z) -> None:
        """One INS sample z = [north, east, psi, u, v, r] taken at time t (s)."""
        z = np.asarray(z, dtype=float).reshape(6)
        psi, u, v = z[2], z[3], z[4]
        if not (math.isfinite(psi) and math.isfinite(u) and math.isfinite(v)):
            return
        c = self.config
        if self.t is None or t - self.t > c.max_gap_s or t < self.t - 1e-9:
            # (re)start: w at the held command's steady state, with the model's uncertainty
            self.x[0] = self._w_ss
            self.P[0, :] = self.P[:, 0] = 0.0
            self.P[0, 0] = c.along_std ** 2 + (c.surge_std ** 2) * SURGE_TIME_S
        elif t > self.t:
            self._predict(t - self.t)
        self.t = t
        cp, sp = math.cos(psi), math.sin(psi)
        H = np.array([[1.0, cp, sp], [0.0, -sp, cp]])
        R = self.R
        y = np.array([u, v]) - H @ self.x
        PHT = self.P @ H.T
        K = PHT @ np.linalg.inv(H @ PHT + R)
        self.x = self.x + K @ y
        I_KH = np.eye(3) - K @ H
        self.P = I_KH @ self.P @ I_KH.T + K @ R @ K.T
        self.updates += 1

    def current(self) -> tuple[float, float]:
        """The current (north, east) in m/s; still water before the first sample."""
        return float(self.x[1]), float(self.x[2])

    def std(self) -> tuple[float, float]:
        """One standard deviation of the current's north and east components (m/s)."""
        return float(math.sqrt(max(self.P[1, 1], 0.0))), float(math.sqrt(max(self.P[2, 2], 0.0)))

    @property
    def surge_through_water(self) -> float:
        return float(self.x[0])

    def summary(self) -> dict:
        n, e = self.current()
        sn, se = self.std()
        return {"north": round(n, 4), "east": round(e, 4), "std_north": round(sn, 4), "std_east": round(se, 4),
                "speed_through_water": round(self.surge_through_water, 4), "updates": self.updates}
