"""Navigation filter: an extended Kalman filter over the INS measurements.

State x = [north, east, psi, u, v, r] (m, m, rad, m/s, m/s, rad/s), earth frame NED with psi
clockwise from north, u and v over ground in the body frame (the plant's convention).

Process model (constant body velocity, constant yaw rate between samples):
    north' = u cos psi - v sin psi,  east' = u sin psi + v cos psi,  psi' = r,
    u' = w_u, v' = w_v, r' = w_r   (white accelerations)
The INS measures the whole state (z = x + noise, H = I): position, heading, body velocities
and yaw rate, as LOCAL_POSITION_NED and ATTITUDE carry them.

Noise settings (NavFilterConfig, all one standard deviation):
  pos_std   0.5 m      INS position noise (the plant's ins_pos_std; real INS drift is larger)
  psi_std   0.02 rad   INS heading noise (ins_psi_std)
  vel_std   0.05 m/s   INS velocity noise (ins_vel_std)
  r_std     0.01 rad/s INS yaw-rate noise (ins_r_std)
  acc_std   0.3 m/s^2  surge/sway acceleration the model does not know (thrust changes,
                       current): the full thrust of 2 x 98 N on 46 kg gives ~4 m/s^2 at rest,
                       but within a 0.5 s control step under drag it averages well below 1
  yaw_acc_std 0.3 rad/s^2
Match pos/psi/vel/r to the INS data sheet on a real vehicle; the filter's advantage grows with
the INS noise (position is smoothed by the integrated velocity, heading by the yaw rate).

The Kalman equations are the textbook ones (Kalman 1960; Simon, *Optimal State Estimation*,
2006, ch. 5), in the same operations as filterpy's KalmanFilter, which this replaced
(tests/test_onboard_install.py checks the two give the same numbers):
    predict  P = F P F' + Q
    update   K = P H' (H P H' + R)^-1,  x = x + K (z - H x),
             P = (I - K H) P (I - K H)' + K R K'   (Joseph form: stays symmetric positive)
filterpy is not used onboard: it ships no wheel (its sdist needs a build step on the vehicle),
and importing it loads scipy.stats, which took 0.8 s and 80 MB of the controller's start.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

STATE_NAMES = ("north", "east", "psi", "u", "v", "r")


def wrap_pi(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def ins_measurement(pos, att) -> list[float] | None:
    """One INS sample z = [north, east, psi, u, v, r] from LOCAL_POSITION_NED `pos` = (time_boot_ms,
    x, y, vx, vy) and ATTITUDE `att` = (time_boot_ms, yaw, yawspeed), or None when they are more
    than 250 ms apart. The plant-server sends both with the same timestamp; ArduSub streams them
    separately, so the heading is carried over to the position's time with the yaw rate, and the
    velocity over ground is turned into the body frame."""
    ms, x, y, vx, vy = pos
    att_ms, yaw, r = att
    gap = (ms - att_ms) / 1000.0
    if abs(gap) > 0.25:
        return None
    yaw = yaw + r * gap
    c, s = math.cos(yaw), math.sin(yaw)
    return [x, y, yaw, vx * c + vy * s, -vx * s + vy * c, r]


@dataclass
class NavFilterConfig:
    pos_std: float = 0.5
    psi_std: float = 0.02
    vel_std: float = 0.05
    r_std: float = 0.01
    acc_std: float = 0.3
    yaw_acc_std: float = 0.3
    max_dt: float = 2.0  # a longer gap re-initialises the filter from the next measurement


class NavFilter:
    """predict(t) to a time, update(t, z) with one INS sample; estimate() -> (6,)."""

    def __init__(self, config: NavFilterConfig | None = None):
        self.config = config or NavFilterConfig()
        c = self.config
        self.x = np.zeros((6, 1))  # state estimate (column)
        self.P = np.eye(6)  # its covariance
        self.H = np.eye(6)  # the INS measures the whole state
        self.R = np.diag([c.pos_std ** 2, c.pos_std ** 2, c.psi_std ** 2, c.vel_std ** 2, c.vel_std ** 2, c.r_std ** 2])
        self.t: float | None = None
        self.initialised = False
        self.updates = 0

    def reset(self) -> None:
        self.t = None
        self.initialised = False

    def _Q(self, dt: float) -> np.ndarray:
        c = self.config
        # white-acceleration on (u, v, r), propagated into position/heading through the model
        qa, qr = c.acc_std ** 2, c.yaw_acc_std ** 2
        Q = np.zeros((6, 6))
        Q[3, 3] = Q[4, 4] = qa * dt
        Q[5, 5] = qr * dt
        Q[0, 0] = Q[1, 1] = qa * dt ** 3 / 3.0
        Q[2, 2] = qr * dt ** 3 / 3.0
        Q[0, 3] = Q[3, 0] = Q[1, 4] = Q[4, 1] = qa * dt ** 2 / 2.0  # approximately (frame rotation ignored)
        Q[2, 5] = Q[5, 2] = qr * dt ** 2 / 2.0
        return Q

    def _F(self, dt: float) -> np.ndarray:
        """The process model's Jacobian at the current estimate, over dt."""
        _, _, psi, u, v, _ = self.x[:, 0]
        c, s = math.cos(psi), math.sin(psi)
        F = np.eye(6)
        F[0, 2] = (-u * s - v * c) * dt
        F[0, 3] = c * dt
        F[0, 4] = -s * dt
        F[1, 2] = (u * c - v * s) * dt
        F[1, 3] = s * dt
        F[1, 4] = c * dt
        F[2, 5] = dt
        return F

    def predict(self, t: float) -> None:
        if not self.initialised or self.t is None:
            return
        dt = t - self.t
        if dt <= 0.0:
            return
        n, e, psi, u, v, r = self.x[:, 0]
        F = self._F(dt)
        # midpoint heading for the position propagation (the vehicle turns during dt)
        pm = psi + 0.5 * r * dt
        cm, sm = math.cos(pm), math.sin(pm)
        x_new = np.array([n + (u * cm - v * sm) * dt, e + (u * sm + v * cm) * dt, psi + r * dt, u, v, r])
        # the covariance through the linearised model; the state through the nonlinear one
        self.P = np.dot(np.dot(F, self.P), F.T) + self._Q(dt)
        self.x = x_new.reshape(6, 1)
        self.t = t

    def update(self, t: float, z) -> None:
        """One INS sample z = [north, east, psi, u, v, r] taken at time t (s)."""
        z = np.asarray(z, dtype=float).reshape(6)
        if not np.all(np.isfinite(z)):
            return  # the failsafe reports it; the filter keeps its estimate
        if not self.initialised or self.t is None or t - self.t > self.config.max_dt or t < self.t - 1e-9:
            self.x = z.reshape(6, 1).copy()
            self.P = self.R.copy()
            self.t = t
            self.initialised = True
            self.updates += 1
            return
        self.predict(t)
        z = z.copy()
        z[2] = self.x[2, 0] + wrap_pi(z[2] - self.x[2, 0])  # heading innovation on the circle
        self._correct(z.reshape(6, 1))
        self.x[2, 0] = wrap_pi(self.x[2, 0])
        self.updates += 1

    def _correct(self, z: np.ndarray) -> None:
        """The Kalman measurement update with z (6, 1), Joseph form."""
        H, R = self.H, self.R
        y = z - np.dot(H, self.x)
        PHT = np.dot(self.P, H.T)
        K = np.dot(PHT, np.linalg.inv(np.dot(H, PHT) + R))
        self.x = self.x + np.dot(K, y)
        I_KH = np.eye(6) - np.dot(K, H)
        self.P = np.dot(np.dot(I_KH, self.P), I_KH.T) + np.dot(np.dot(K, R), K.T)

    def estimate(self, t: float | None = None) -> np.ndarray:
        """The state, extrapolated to t if given (without changing the filter)."""
        x = self.x[:, 0].copy()
        if t is not None and self.t is not None and t > self.t:
            dt = t - self.t
            n, e, psi, u, v, r = x
            pm = psi + 0.5 * r * dt
            x[0] += (u * math.cos(pm) - v * math.sin(pm)) * dt
            x[1] += (u * math.sin(pm) + v * math.cos(pm)) * dt
            x[2] = wrap_pi(psi + r * dt)
        return x

    def std(self) -> np.ndarray:
        return np.sqrt(np.clip(np.diag(self.P), 0.0, None))
