"""The vehicle's own speed and heading controller, for GUIDED and AUTO (plant-server).

ArduSub flies GUIDED setpoints and AUTO missions with its own position and velocity
controllers. The plant is underactuated (two stern thrusters: surge force and yaw moment, the
FMU's `surge_cmd` and `yaw_cmd`), so a setpoint becomes a surge speed and a yaw rate:

* surge speed: PI on u (the INS's surge speed), anti-windup by clamping the integral;
* yaw rate: PI on r (the moment a rate needs grows faster than the rate: 0.1 yaw command gives
  0.056 rad/s, 0.3 gives 0.10, 1.0 gives 0.17 at 1 m/s; the integral takes the error out);
* a heading: P on the wrapped heading error gives the yaw rate (Fossen, *Handbook of Marine
  Craft Hydrodynamics and Motion Control*, 2011, Sec. 12.2: heading autopilot as a cascade);
* a position: line-of-sight guidance, the bearing to the point is the heading (Fossen, Sec.
  10.3.2), the speed is WPNAV_SPEED, slowed near the point and when the heading error is large.

The gains were tuned on the plant (tests/test_mavsdk.py's GUIDED case and
tests/test_mavlink.py's velocity step hold them).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from mapless.vehicle import SURGE_CMD_RANGE, YAW_CMD_RANGE

# the thrusters' command ranges as the FMU's modelDescription states them (as Python floats: the
# contract's float32 -0.2 is a hair below -0.2, which the FMU refuses as an input)
SURGE_LIMITS, YAW_LIMITS = SURGE_CMD_RANGE, YAW_CMD_RANGE
GUIDED_TIMEOUT_S = 3.0  # ArduSub (mode_guided.cpp, GUIDED_POSVEL_TIMEOUT_MS): no new velocity setpoint -> stop


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


@dataclass
class Gains:
    kp_u: float = 1.0  # surge command per m/s of speed error
    ki_u: float = 0.4  # per m of integrated speed error
    kp_r: float = 4.0  # yaw command per rad/s of rate error
    ki_r: float = 8.0  # per rad of integrated rate error
    kp_psi: float = 0.6  # rad/s of yaw rate per rad of heading error
    r_max: float = 0.15  # rad/s (1.0 yaw command holds 0.17 rad/s)
    slow_radius: float = 5.0  # m: the speed falls linearly to zero inside it


@dataclass
class Setpoint:
    """What the vehicle holds: a surge speed (m/s) and a yaw rate (rad/s) or a heading (rad), or a
    point (north, east) to go to at `speed`."""

    u: float = 0.0
    r: float | None = 0.0
    heading: float | None = None
    point: tuple[float, float] | None = None
    speed: float = 0.0
    t: float = 0.0  # simulated time it was set
    expires: bool = True  # velocity setpoints time out, positions do not (ArduSub)


class SpeedHeadingController:
    def __init__(self, gains: Gains | None = None):
        self.g = gains or Gains()
        self.integral = 0.0  # of the speed error
        self.integral_r = 0.0  # of the yaw-rate error

    def reset(self) -> None:
        self.integral = self.integral_r = 0.0

    @staticmethod
    def _pi(kp, ki, e, integral, h, lo, hi) -> tuple[float, float]:
        """A PI output clamped to [lo, hi] and its integral, which grows only while the output is
        not pinned against a limit in the error's direction (anti-windup by conditional integration)."""
        out = kp * e + ki * integral
        if lo < out < hi or (out >= hi and e < 0) or (out <= lo and e > 0):
            integral += e * h
        return max(lo, min(hi, kp * e + ki * integral)), integral

    def command(self, sp: Setpoint, out: dict, h: float) -> tuple[float, float]:
        """(surge_cmd, yaw_cmd) for the next `h` seconds from the INS outputs `out`."""
        g = self.g
        u, r, psi = out["ins_u"], out["ins_r"], out["ins_psi"]
        u_ref, r_ref = sp.u, sp.r
        if sp.point is not None:
            dn, de = sp.point[0] - out["ins_north"], sp.point[1] - out["ins_east"]
            dist = math.hypot(dn, de)
            err = wrap(math.atan2(de, dn) - psi)
            u_ref = sp.speed * min(1.0, dist / g.slow_radius) * max(0.0, math.cos(err))
            r_ref = g.kp_psi * err
        elif sp.heading is not None:
            r_ref = g.kp_psi * wrap(sp.heading - psi)
        r_ref = max(-g.r_max, min(g.r_max, r_ref or 0.0))
        surge, self.integral = self._pi(g.kp_u, g.ki_u, u_ref - u, self.integral, h, *SURGE_LIMITS)
        yaw, self.integral_r = self._pi(g.kp_r, g.ki_r, r_ref - r, self.integral_r, h, *YAW_LIMITS)
        return surge, yaw
