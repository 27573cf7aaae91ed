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

One implementation for one vehicle and for many: BatchCurrentEstimator holds N vehicles'
filters as arrays (x (N, 3), P (N, 3, 3)) and runs the equations above on all of them, or on a
subset (the vehicles whose sample arrived), at once, as the training environment does for its
128 vehicles (~6 us per vehicle and step against ~115 us with one Python filter each;
BENCHMARKS.md). CurrentEstimator, the controller's, is its one-lane case with scalar arguments.
A lane holds bit for bit what a one-lane filter fed the same holds, and what the filter in
full matrices (F P F' with the full F, one vehicle per object) holds: F P F' here scales row
and column 0, which rounds the same, and the rest is the same products, one per lane
(tests/test_current_estimate.py; to 1e-12 there, since numpy's exp, cos and sin need not round
as the C library's do on every CPU).
"""
from __future__ import annotations

import copy
import math
import operator
from dataclasses import dataclass

import numpy as np

from mapless.controller.contract import STEADY_SURGE_DAMPING, actions_to_velocities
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


def _effective_surge(surge_cmd, yaw_cmd) -> tuple[np.ndarray, np.ndarray]:
    """(s, w_ss): the effective surge command after the allocation and its steady surge speed,
    elementwise."""
    a1, a2 = STEADY_SURGE_DAMPING
    w_ss, _ = actions_to_velocities(surge_cmd, yaw_cmd)
    return a1 * w_ss + a2 * w_ss * np.abs(w_ss), w_ss


def _surge_rate(w, s):
    a1, a2 = STEADY_SURGE_DAMPING
    return (s - a1 * w - a2 * w * abs(w)) / SURGE_TIME_S


def _surge_rk4_step(w, s, h):
    """w after one classical RK4 step h of the surge model, the command s held (floats, or
    arrays elementwise)."""
    k1 = _surge_rate(w, s)
    k2 = _surge_rate(w + 0.5 * h * k1, s)
    k3 = _surge_rate(w + 0.5 * h * k2, s)
    k4 = _surge_rate(w + h * k3, s)
    return w + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


def _per_lane(values, k: int) -> np.ndarray:
    """(k,) float64: one value for all k lanes, or one per lane."""
    a = np.asarray(values, dtype=np.float64)
    return np.full(k, a) if a.ndim == 0 else a.reshape(k)


def _transposed(a: np.ndarray) -> np.ndarray:
    return a.transpose(0, 2, 1)


class BatchCurrentEstimator:
    """The filters of `n` vehicles ("lanes"), each the one of the module doc, as arrays: states x
    (n, 3) = [w, c_n, c_e], covariances P (n, 3, 3). Each method takes `lanes`, an index array of
    distinct lanes (None: all), and arrays over them: command(surge, yaw, lanes) when commands go
    out; update(t, z, lanes) with the INS samples z (k, 6) = [north, east, psi, u, v, r] taken at
    times t; current(lanes) -> (k, 2) north, east m/s. The lanes do not interact: every
    operation is elementwise or a stack of one matrix product per lane, so a lane's numbers are
    those of a one-lane filter fed the same."""

    def __init__(self, n: int, config: CurrentEstimateConfig | None = None):
        self.config = config or CurrentEstimateConfig()
        self.n = int(n)
        self.R = np.diag([self.config.along_std ** 2, self.config.across_std ** 2])  # of (u, v) over ground
        self.x = np.zeros((self.n, 3))
        self.P = np.zeros((self.n, 3, 3))
        self.s = np.zeros(self.n)  # the command held: effective surge
        self.w_ss = np.zeros(self.n)  # and its steady speed
        self.t = np.full(self.n, np.nan)  # each lane's last sample (NaN: none yet)
        self.updates = np.zeros(self.n, dtype=np.int64)
        self.reset()

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, lane: int) -> CurrentEstimator:
        """Lane `lane` as a one-vehicle filter on the same arrays (fed through either, it is one)."""
        i = operator.index(lane)
        if not -self.n <= i < self.n:
            raise IndexError(f"lane {i} of {self.n}")
        i %= self.n
        one = copy.copy(self)
        one.n = 1
        for name in ("x", "P", "s", "w_ss", "t", "updates"):
            setattr(one, name, getattr(self, name)[i:i + 1])  # views
        return CurrentEstimator.of(one)

    def _rows(self, lanes) -> np.ndarray:
        return np.arange(self.n) if lanes is None else np.asarray(lanes, dtype=np.intp).reshape(-1)

    def reset(self, lanes=None) -> None:
        """Lanes back to a new mission: still water with initial_std, no command, no sample."""
        rows = self._rows(lanes)
        var = self.config.initial_std ** 2
        self.x[rows] = 0.0
        self.P[rows] = np.diag([0.0, var, var])
        self.s[rows] = self.w_ss[rows] = 0.0
        self.t[rows] = np.nan
        self.updates[rows] = 0

    def command(self, surge_cmd, yaw_cmd, lanes=None) -> None:
        """The commands applied from each lane's last sample on (0, 0 while a vehicle is
        disarmed); a lane whose command is not finite keeps the one it had."""
        rows = self._rows(lanes)
        surge, yaw = _per_lane(surge_cmd, len(rows)), _per_lane(yaw_cmd, len(rows))
        ok = np.isfinite(surge) & np.isfinite(yaw)
        if not ok.all():
            rows, surge, yaw = rows[ok], surge[ok], yaw[ok]
        self.s[rows], self.w_ss[rows] = _effective_surge(surge, yaw)

    def _predict(self, rows: np.ndarray, dt: np.ndarray) -> None:
        """Lanes `rows` forward by dt (k,) > 0 s, each with its held command."""
        c = self.config
        steps = np.maximum(1, np.ceil(dt / MAX_STEP_S)).astype(np.int64)
        h = dt / steps
        s = self.s[rows]
        w0 = self.x[rows, 0]
        if len(rows) == 1:  # one lane (the controller's): in floats, where numpy's cost per call dominates
            w1, s1, h1 = float(w0[0]), float(s[0]), float(h[0])
            for _ in range(int(steps[0])):
                w1 = _surge_rk4_step(w1, s1, h1)
            w = np.array([w1])
        else:
            w, same = w0, bool((steps == steps[0]).all())
            for k in range(int(steps.max())):  # lane by lane its own number of steps
                stepped = _surge_rk4_step(w, s, h)
                w = stepped if same else np.where(k < steps, stepped, w)
        a1, a2 = STEADY_SURGE_DAMPING
        # F = diag(f, 1, 1), so F P F' scales row and column 0 by f
        f = np.exp(-(a1 + 2 * a2 * np.abs(0.5 * (w + w0))) * dt / SURGE_TIME_S)
        P = self.P[rows]
        P[:, 0, :] *= f[:, None]
        P[:, :, 0] *= f[:, None]
        P[:, 0, 0] += c.surge_std ** 2 * dt
        P[:, 1, 1] += c.drift_std ** 2 * dt
        P[:, 2, 2] += c.drift_std ** 2 * dt
        self.x[rows, 0] = w
        self.P[rows] = P

    def update(self, t, z, lanes=None) -> None:
        """INS samples z (k, 6) = [north, east, psi, u, v, r] of lanes `lanes`, taken at times t
        (s; one for all, or (k,)). A sample whose heading or velocity is not finite is ignored."""
        rows = self._rows(lanes)
        z = np.asarray(z, dtype=np.float64).reshape(len(rows), 6)
        t = _per_lane(t, len(rows))
        ok = np.isfinite(z[:, 2:5]).all(axis=1)
        if not ok.all():
            rows, z, t = rows[ok], z[ok], t[ok]
        if not len(rows):
            return
        c = self.config
        last = self.t[rows]
        restart = np.isnan(last) | (t - last > c.max_gap_s) | (t < last - 1e-9)
        ahead = ~restart & (t > last)
        if ahead.any():
            self._predict(rows[ahead], (t - last)[ahead])
        if restart.any():  # (re)start: w at the held command's steady state, with the model's uncertainty
            r = rows[restart]
            self.x[r, 0] = self.w_ss[r]
            self.P[r, 0, :] = 0.0
            self.P[r, :, 0] = 0.0
            self.P[r, 0, 0] = c.along_std ** 2 + (c.surge_std ** 2) * SURGE_TIME_S
        self.t[rows] = t
        cp, sp = np.cos(z[:, 2]), np.sin(z[:, 2])
        H = np.zeros((len(rows), 2, 3))
        H[:, 0, 0] = 1.0
        H[:, 0, 1], H[:, 0, 2] = cp, sp
        H[:, 1, 1], H[:, 1, 2] = -sp, cp
        x, P, R = self.x[rows], self.P[rows], self.R
        y = z[:, 3:5] - (H @ x[:, :, None])[:, :, 0]
        PHT = P @ _transposed(H)
        K = PHT @ np.linalg.inv(H @ PHT + R)
        self.x[rows] = x + (K @ y[:, :, None])[:, :, 0]
        I_KH = np.eye(3) - K @ H
        self.P[rows] = I_KH @ P @ _transposed(I_KH) + K @ R @ _transposed(K)
        self.updates[rows] += 1

    def current(self, lanes=None) -> np.ndarray:
        """The currents (k, 2) north, east in m/s; still water before a lane's first sample."""
        return self.x[self._rows(lanes), 1:3].copy()

    def std(self, lanes=None) -> np.ndarray:
        """One standard deviation (k, 2) of the currents' north and east components (m/s)."""
        rows = self._rows(lanes)
        return np.sqrt(np.maximum(self.P[rows][:, [1, 2], [1, 2]], 0.0))


class CurrentEstimator:
    """One vehicle's filter (the controller's): a BatchCurrentEstimator of one lane, with
    scalar arguments and results. command(surge, yaw) when a command goes out; update(t, z) with
    each INS sample z = [north, east, psi, u, v, r] (u, v over ground, body frame);
    current() -> (north, east) m/s."""

    def __init__(self, config: CurrentEstimateConfig | None = None):
        self.lane = BatchCurrentEstimator(1, config)

    @classmethod
    def of(cls, lane: BatchCurrentEstimator) -> CurrentEstimator:
        """The one-vehicle filter of a BatchCurrentEstimator of one lane."""
        if lane.n != 1:
            raise ValueError(f"a CurrentEstimator is one lane, got {lane.n}")
        est = cls.__new__(cls)
        est.lane = lane
        return est

    @property
    def config(self) -> CurrentEstimateConfig:
        return self.lane.config

    def command(self, surge_cmd: float, yaw_cmd: float) -> None:
        """The command applied from the last sample on (0, 0 while the vehicle is disarmed)."""
        self.lane.command(surge_cmd, yaw_cmd)

    def command_sent(self, x: int, r: int, armed: bool) -> None:
        """The command as MANUAL_CONTROL carries it (x, r per mille of full stick): what the
        thrusters do from the last sample on, nothing while the vehicle is disarmed. The
        controller's way of feeding command() (controller/runtime.py), and `mapless eval
        --mavlink`'s (mapless/evaluation/over_mavlink.py)."""
        if armed:
            self.command(x / wire.STICK_FULL, r / wire.STICK_FULL)
        else:
            self.command(0.0, 0.0)

    def update(self, t: float, z) -> None:
        """One INS sample z = [north, east, psi, u, v, r] taken at time t (s)."""
        self.lane.update(t, np.asarray(z, dtype=np.float64).reshape(1, 6))

    def current(self) -> tuple[float, float]:
        """The current (north, east) in m/s; still water before the first sample."""
        n, e = self.lane.x[0, 1:3]
        return float(n), float(e)

    def std(self) -> tuple[float, float]:
        """One standard deviation of the current's north and east components (m/s)."""
        sn, se = self.lane.std()[0]
        return float(sn), float(se)

    @property
    def x(self) -> np.ndarray:
        """The state [w, c_n, c_e] (a view of the lane's)."""
        return self.lane.x[0]

    @property
    def P(self) -> np.ndarray:
        return self.lane.P[0]

    @property
    def t(self) -> float | None:
        """The time of the last sample taken (None: none yet)."""
        t = float(self.lane.t[0])
        return None if math.isnan(t) else t

    @property
    def updates(self) -> int:
        return int(self.lane.updates[0])

    @property
    def surge_through_water(self) -> float:
        return float(self.lane.x[0, 0])

    def summary(self) -> dict:
        n, e = self.current()
        sn, se = self.std()
        return {"north": round(n, 4), "east": round(e, 4), "std_north": round(sn, 4), "std_east": round(se, 4),
                "speed_through_water": round(self.surge_through_water, 4), "updates": self.updates}
