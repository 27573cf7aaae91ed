"""GUIDED, both ways.

* A ground station's "go there" (`target_from_message`): SET_POSITION_TARGET_LOCAL_NED and
  SET_POSITION_TARGET_GLOBAL_INT with the position bits of the type mask in use,
  MAV_CMD_DO_REPOSITION (COMMAND_INT or COMMAND_LONG), and ArduPilot's guided waypoint (a
  MISSION_ITEM / MISSION_ITEM_INT with current = 2, what MAVProxy's `guided` and QGroundControl's
  "Go to location" send to ArduPilot), become the controller's target, in the local frame. Global
  positions are placed through the vehicle's HOME_POSITION (mission.Home); the offset frames
  (LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED) are taken from the navigation estimate. A value
  that is not finite, out of its range, or a frame it does not read raises `Refused` with the
  field named, for a COMMAND_ACK / MISSION_ACK refusal and a STATUSTEXT.

* The controller driving an autopilot in GUIDED (`VelocitySetpoints`, `--command guided`): the
  policy's action becomes a body-frame velocity and yaw-rate setpoint,
  SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_BODY_OFFSET_NED with the velocity + yaw-rate type
  mask (what ArduSub's GUIDED takes: it rotates body velocities by its heading). The speed and
  rate are the steady state the plant reaches under the action (contract.action_to_velocity).
  ArduSub stops a GUIDED vehicle 3 s after the last setpoint and PX4 leaves offboard below 2 Hz,
  so the current setpoint is sent again every `resend_s` (0.25 s: 4 Hz) between the 2 Hz
  decisions.
"""
from __future__ import annotations

import math

from mapless.controller.contract import action_to_velocity
from mapless.controller.mission import Home, geo_problem, target_problem
from mapless.mavlink.link import GLOBAL_FRAMES, mavlink

M = mavlink
POSITION_IGNORED = M.POSITION_TARGET_TYPEMASK_X_IGNORE | M.POSITION_TARGET_TYPEMASK_Y_IGNORE
# use vx, vy, vz and yaw_rate; ignore the position, the acceleration and the yaw
TYPE_MASK_VELOCITY_YAW_RATE = (M.POSITION_TARGET_TYPEMASK_X_IGNORE | M.POSITION_TARGET_TYPEMASK_Y_IGNORE
                               | M.POSITION_TARGET_TYPEMASK_Z_IGNORE | M.POSITION_TARGET_TYPEMASK_AX_IGNORE
                               | M.POSITION_TARGET_TYPEMASK_AY_IGNORE | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
                               | M.POSITION_TARGET_TYPEMASK_YAW_IGNORE)  # 0x5C7
GUIDED_WAYPOINT = 2  # MISSION_ITEM.current = 2: ArduPilot's "fly to this point in GUIDED"


class Refused(ValueError):
    """A GUIDED target that is refused; `param` is the 1-based command parameter at fault (for
    MAV_MISSION_INVALID_PARAMn), 0 when it is no one parameter."""

    def __init__(self, text: str, param: int = 0):
        super().__init__(text)
        self.param = param


def _finite(name: str, value, param: int = 0) -> float:
    if not isinstance(value, (int, float)) or not math.isfinite(value):
        raise Refused(f"{name} = {value!r} is not a finite number", param)
    return float(value)


def _local(north: float, east: float, what: str) -> tuple[float, float]:
    problem = target_problem(north, east)
    if problem:
        raise Refused(f"{what}: {problem}")
    return north, east


def _global(lat: float, lon: float, home: Home | None, what: str) -> tuple[float, float]:
    problem = geo_problem(lat, lon)
    if problem:
        raise Refused(f"{what}: {problem}", 5 if "latitude" in problem else 6)
    if home is None:
        raise Refused(f"{what}: no HOME_POSITION from the vehicle yet, so a latitude/longitude cannot be placed")
    return _local(*home.to_local(lat, lon), what)


def _offset(frame: int, x: float, y: float, estimate, what: str) -> tuple[float, float]:
    """An offset target: x, y from the vehicle, in the local (LOCAL_OFFSET_NED) or body frame."""
    if estimate is None:
        raise Refused(f"{what}: an offset target needs the position estimate, and there is none yet")
    north, east, psi = float(estimate[0]), float(estimate[1]), float(estimate[2])
    if frame == M.MAV_FRAME_LOCAL_OFFSET_NED:
        return _local(north + x, east + y, what)
    c, s = math.cos(psi), math.sin(psi)  # BODY_NED / BODY_OFFSET_NED: x forward, y to starboard
    return _local(north + c * x - s * y, east + s * x + c * y, what)


def target_from_message(msg, home: Home | None, estimate=None) -> tuple[float, float]:
    """(north, east) of a ground station's GUIDED target; raises Refused."""
    kind = msg.get_type()
    what = kind
    if kind == "SET_POSITION_TARGET_LOCAL_NED":
        # as ArduPilot reads the mask: the position is in use unless all of it is ignored; an
        # ignored axis of an offset is no offset (MAVProxy's `guided forward 10` sends x alone)
        ignored = msg.type_mask & POSITION_IGNORED
        if ignored == POSITION_IGNORED:
            raise Refused(f"{what}: type_mask 0x{msg.type_mask:x} ignores the position; the controller "
                          "takes position targets (it chooses the velocity itself)")
        x = 0.0 if ignored & M.POSITION_TARGET_TYPEMASK_X_IGNORE else _finite("x", msg.x)
        y = 0.0 if ignored & M.POSITION_TARGET_TYPEMASK_Y_IGNORE else _finite("y", msg.y)
        if msg.coordinate_frame == M.MAV_FRAME_LOCAL_NED:
            if ignored:
                raise Refused(f"{what}: type_mask 0x{msg.type_mask:x} ignores x or y of an absolute position")
            return _local(x, y, what)
        if msg.coordinate_frame in (M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED):
            return _offset(msg.coordinate_frame, x, y, estimate, what)
        raise Refused(f"{what}: coordinate_frame {msg.coordinate_frame}; the controller reads LOCAL_NED, "
                      "LOCAL_OFFSET_NED, BODY_NED and BODY_OFFSET_NED")
    if kind == "SET_POSITION_TARGET_GLOBAL_INT":
        if msg.type_mask & POSITION_IGNORED:  # a latitude without its longitude is no position
            raise Refused(f"{what}: type_mask 0x{msg.type_mask:x} ignores the position; the controller "
                          "takes position targets")
        if msg.coordinate_frame not in GLOBAL_FRAMES:
            raise Refused(f"{what}: coordinate_frame {msg.coordinate_frame}: not a global frame")
        return _global(msg.lat_int / 1e7, msg.lon_int / 1e7, home, what)
    if kind in ("COMMAND_INT", "COMMAND_LONG"):  # MAV_CMD_DO_REPOSITION: param5/x, param6/y
        what = f"DO_REPOSITION ({kind})"
        if kind == "COMMAND_INT":
            if msg.frame in GLOBAL_FRAMES:
                return _global(msg.x / 1e7, msg.y / 1e7, home, what)
            if msg.frame == M.MAV_FRAME_LOCAL_NED:
                return _local(msg.x / 1e4, msg.y / 1e4, what)
            raise Refused(f"{what}: frame {msg.frame}; the controller reads the global frames and LOCAL_NED")
        lat, lon = _finite("param5 (latitude)", msg.param5, 5), _finite("param6 (longitude)", msg.param6, 6)
        return _global(lat, lon, home, what)  # COMMAND_LONG carries no frame: global, as ArduPilot reads it
    if kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
        what = f"{kind} (guided waypoint)"
        if msg.command != M.MAV_CMD_NAV_WAYPOINT:
            raise Refused(f"{what}: command {msg.command}; a guided waypoint is NAV_WAYPOINT (16)")
        scale_g, scale_l = (1e7, 1e4) if kind == "MISSION_ITEM_INT" else (1.0, 1.0)
        x, y = _finite("x", msg.x, 5), _finite("y", msg.y, 6)
        if msg.frame in GLOBAL_FRAMES:
            return _global(x / scale_g, y / scale_g, home, what)
        if msg.frame == M.MAV_FRAME_LOCAL_NED:
            return _local(x / scale_l, y / scale_l, what)
        raise Refused(f"{what}: frame {msg.frame}; the controller reads the global frames and LOCAL_NED")
    raise Refused(f"{kind}: not a GUIDED target")


def is_guided_target(msg) -> bool:
    """Whether `msg` is one of the GUIDED target requests above."""
    kind = msg.get_type()
    if kind in ("SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT"):
        return True
    if kind in ("COMMAND_INT", "COMMAND_LONG"):
        return msg.command == M.MAV_CMD_DO_REPOSITION
    if kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
        return msg.current == GUIDED_WAYPOINT
    return False


class VelocitySetpoints:
    """The action as GUIDED velocity setpoints, sent at each tick and again every `resend_s`."""

    def __init__(self, conn, target_system: int, target_component: int, resend_s: float = 0.25):
        self.conn = conn
        self.target_system = target_system
        self.target_component = target_component
        self.resend_s = resend_s
        self.current = (0.0, 0.0)  # (surge m/s, yaw rate rad/s) now commanded
        self.last_wall = None
        self.sent = 0

    def message(self, surge_speed: float, yaw_rate: float, time_boot_ms: int):
        return M.MAVLink_set_position_target_local_ned_message(
            time_boot_ms & 0xFFFFFFFF, self.target_system, self.target_component, M.MAV_FRAME_BODY_OFFSET_NED,
            TYPE_MASK_VELOCITY_YAW_RATE, 0.0, 0.0, 0.0, surge_speed, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, yaw_rate)

    def send(self, surge_cmd: float, yaw_cmd: float, time_boot_ms: int, wall: float) -> tuple[float, float]:
        """A new decision: the action (surge, yaw commands) as a setpoint; returns (m/s, rad/s)."""
        self.current = action_to_velocity(surge_cmd, yaw_cmd)
        self._send(time_boot_ms, wall)
        return self.current

    def resend_due(self, wall: float) -> bool:
        return self.last_wall is not None and wall - self.last_wall >= self.resend_s

    def resend(self, time_boot_ms: int, wall: float) -> None:
        """The current setpoint again (between decisions, for the autopilot's setpoint timeout)."""
        self._send(time_boot_ms, wall)

    def _send(self, time_boot_ms: int, wall: float) -> None:
        self.conn.mav.send(self.message(*self.current, time_boot_ms))
        self.last_wall = wall
        self.sent += 1
