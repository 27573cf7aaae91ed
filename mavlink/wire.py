"""What the control loop's MAVLink fields can hold: the one place both ends encode and decode them.

Between the plant-server and the controller the loop's numbers travel in these fields
(common.xml), each with its resolution:

* DISTANCE_SENSOR.current_distance: uint16 centimetres, clamped to [0, max_distance]; a range
  at or beyond max_distance (or UINT16_MAX, "no reading") reads as max_distance: no echo, free to
  the maximum range (the plant-server's sonars: 20 m).
* MANUAL_CONTROL.x and .r: int16 per mille of full stick, -1000..1000 (ArduSub: x surge, r yaw).
* ATTITUDE (yaw, yawspeed) and LOCAL_POSITION_NED (x, y, vx, vy): float32; the yaw in
  [-pi, pi) and the velocity over ground in the local NED frame.

The batch path (`mapless eval` with the link modelled, mapless/evaluation/runner.py) passes its
numbers through the same functions, so an episode there and one flown over MAVLink can be
compared bit for bit (tests/test_sitl_equals_eval.py).
"""
from __future__ import annotations

import math

import numpy as np

from mapless.vehicle import SURGE_CMD_RANGE, YAW_CMD_RANGE

SONAR_MAX_CM = 2000  # the plant's sonar range, 20 m
NO_READING = 65535  # DISTANCE_SENSOR.current_distance UINT16_MAX: no valid reading
STICK_FULL = 1000  # MANUAL_CONTROL: full stick


def sonar_cm(range_m: float, max_cm: int = SONAR_MAX_CM) -> int:
    """DISTANCE_SENSOR.current_distance of a range (m): centimetres, rounded half to even."""
    if not math.isfinite(range_m):
        return NO_READING
    return int(round(min(max(range_m, 0.0), max_cm / 100.0) * 100.0))


def sonar_m(cm: int, max_cm: int = SONAR_MAX_CM) -> float:
    """The range (m) a DISTANCE_SENSOR reading means; at or past max_distance: max_distance."""
    if cm >= max_cm or cm == NO_READING:
        return max_cm / 100.0
    return cm / 100.0


def sonar_on_link(ranges, max_cm: int = SONAR_MAX_CM) -> np.ndarray:
    """Ranges (m, any shape) as the controller reads them after DISTANCE_SENSOR: sonar_m(sonar_cm(r)),
    element by element (np.round rounds half to even, as round() does)."""
    r = np.asarray(ranges, dtype=np.float64)
    cm = np.where(np.isfinite(r), np.round(np.clip(r, 0.0, max_cm / 100.0) * 100.0), NO_READING)
    return np.where(cm >= max_cm, max_cm / 100.0, cm / 100.0)


def stick(command: float) -> int:
    """MANUAL_CONTROL.x / .r of a command in -1..1: per mille, clamped to full stick."""
    return int(max(-STICK_FULL, min(STICK_FULL, round(command * STICK_FULL))))


def stick_command(value: int, limits: tuple[float, float]) -> float:
    """The command a MANUAL_CONTROL axis value gives the thrusters, clipped to their `limits`."""
    return min(max(value / STICK_FULL, limits[0]), limits[1])


def action_on_link(actions) -> np.ndarray:
    """Actions (..., 2) = (surge, yaw) as the vehicle applies them after MANUAL_CONTROL:
    stick_command(stick(a)) with the thrusters' command ranges, element by element (float64)."""
    a = np.asarray(actions, dtype=np.float64)
    q = np.clip(np.round(a * STICK_FULL), -STICK_FULL, STICK_FULL) / STICK_FULL
    lo = np.array([SURGE_CMD_RANGE[0], YAW_CMD_RANGE[0]])
    hi = np.array([SURGE_CMD_RANGE[1], YAW_CMD_RANGE[1]])
    return np.clip(q, lo, hi)


def wrap_pi(angle: float) -> float:
    """An angle in [-pi, pi) (ATTITUDE.yaw)."""
    return (angle + math.pi) % (2 * math.pi) - math.pi


def velocity_ne(psi: float, u: float, v: float) -> tuple[float, float]:
    """Body velocity (u forward, v starboard) turned into north/east (LOCAL_POSITION_NED.vx, vy)."""
    c, s = math.cos(psi), math.sin(psi)
    return u * c - v * s, u * s + v * c


def nav_on_link(ms: int, north: float, east: float, psi: float, u: float, v: float, r: float):
    """What LOCAL_POSITION_NED and ATTITUDE carry of an INS sample, as the controller holds them:
    (pos, att) = ((ms, x, y, vx, vy), (ms, yaw, yawspeed)), every value rounded to float32."""
    vn, ve = velocity_ne(psi, u, v)
    f32 = np.float32
    pos = (ms, float(f32(north)), float(f32(east)), float(f32(vn)), float(f32(ve)))
    return pos, (ms, float(f32(wrap_pi(psi))), float(f32(r)))
