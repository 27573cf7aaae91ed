"""One table of field rules for every MAVLink message the vehicle side handles.

A ground station, a forwarding controller or a fuzzer may put NaN, an infinity or the extreme of
a field's type into any field of a frame whose checksum is right. `check(msg, area)` looks at a
handled message before any handler reads it and returns None, or a `Refusal` that names the
field, its value and what is wrong. The plant-server answers a refusal as ArduPilot does:
COMMAND_ACK with MAV_RESULT_DENIED for a command, MISSION_ACK with MAV_MISSION_INVALID_PARAMn
(n = 1..7; x is 5, y is 6, z is 7) for a mission item, the parameter's value in force for a
PARAM_SET, and nothing for a stream message (MANUAL_CONTROL, setpoints), which is dropped and
counted. Only fields a handler reads have a rule: a field nobody reads cannot do harm.

The rules are physical and protocol bounds, not the vehicle's state (a mode it cannot fly, a
mission sequence number past the end are the handlers' business):

* WGS84: |lat| <= 90 deg, |lon| <= 180 deg; then the point must lie in the operating area
  (the scenario's world, `OperatingArea`), as must a local NED position;
* an id or index carried in a float must be a whole number in its field's range;
* MANUAL_CONTROL axes in -1000..1000, or INT16_MAX (the MAVLink value for "axis not used");
* NaN only where MAVLink gives it a meaning (a mission item's yaw: "keep the current heading").
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from mapless.mavlink.link import GLOBAL_FRAMES, LocalOrigin, mavlink

R = mavlink
MAX_MISSION_ITEMS = 1000  # the plant-server's own limit (ArduSub's depends on the board's storage)
MAX_DEPTH_M = 11000.0  # a z beyond the deepest ocean is no depth
MAX_SPEED_M_S = 10.0  # a velocity setpoint beyond it is not a speed this vehicle class has
MAX_YAW_RATE = 10.0  # rad/s


@dataclass(frozen=True)
class Rule:
    lo: float = -math.inf
    hi: float = math.inf
    whole: bool = False  # an id, an index or an enum carried in the field
    nan: bool = False  # NaN has a meaning here ("not set")
    special: tuple = ()  # accepted outside [lo, hi]

    def problem(self, v) -> str | None:
        if v in self.special:
            return None
        v = float(v)
        if math.isnan(v):
            return None if self.nan else "is NaN"
        if not math.isfinite(v):
            return "is infinite"
        if not self.lo <= v <= self.hi:
            return f"is outside [{self.lo:g}, {self.hi:g}]"
        if self.whole and v != math.floor(v):
            return "is not a whole number"
        return None


def whole(lo, hi) -> Rule:
    return Rule(lo, hi, whole=True)


FINITE = Rule()
AXIS_UNUSED = 32767  # INT16_MAX: "this axis is not used" (MANUAL_CONTROL)
AXIS = Rule(-1000, 1000, special=(AXIS_UNUSED,))
PWM = Rule(800, 2200, whole=True, special=(0, 65535))  # a servo pulse, us; 0 release, UINT16_MAX ignore


@dataclass(frozen=True)
class OperatingArea:
    """The local frame's extent the vehicle can be sent to (the scenario's world) and its origin."""

    origin: LocalOrigin
    north_max: float
    east_max: float
    north_min: float = 0.0
    east_min: float = 0.0

    @classmethod
    def of(cls, scenario, origin: LocalOrigin) -> "OperatingArea":
        return cls(origin, float(scenario.world_north), float(scenario.world_east))

    def problem(self, north: float, east: float) -> str | None:
        if not (self.north_min <= north <= self.north_max and self.east_min <= east <= self.east_max):
            return (f"({north:.1f}, {east:.1f}) m is outside the operating area "
                    f"north {self.north_min:g}..{self.north_max:g}, east {self.east_min:g}..{self.east_max:g} m")
        return None


@dataclass(frozen=True)
class Refusal:
    message: str
    field: str
    value: object
    reason: str
    param: int | None = None  # 1..7 for a command's or a mission item's parameter
    mission_result: int = R.MAV_MISSION_INVALID

    def __str__(self) -> str:
        return f"{self.message}.{self.field} = {self.value!r} {self.reason}"


# Commands: the rule of each parameter a handler reads (COMMAND_LONG param1..7; COMMAND_INT
# param1..4, then x, y, z as 5, 6, 7). A command without an entry is not handled (UNSUPPORTED).
COMMANDS: dict[int, dict[int, Rule]] = {
    R.MAV_CMD_COMPONENT_ARM_DISARM: {1: whole(0, 1)},  # 1 arm, 0 disarm; NaN is neither
    R.MAV_CMD_DO_SET_MODE: {1: whole(0, 255), 2: whole(0, 2 ** 32 - 1)},
    R.MAV_CMD_DO_SET_MISSION_CURRENT: {1: whole(-1, 65535)},  # -1: the current item
    R.MAV_CMD_MISSION_START: {1: whole(0, 65535), 2: whole(0, 65535)},
    R.MAV_CMD_DO_PAUSE_CONTINUE: {1: whole(0, 1)},  # 0 pause, 1 continue
    R.MAV_CMD_REQUEST_MESSAGE: {1: whole(0, 2 ** 24 - 1)},
    R.MAV_CMD_SET_MESSAGE_INTERVAL: {1: whole(0, 2 ** 24 - 1), 2: Rule(-1, 1e8)},
    R.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: {},
    R.MAV_CMD_REQUEST_PROTOCOL_VERSION: {},
    R.MAV_CMD_GET_HOME_POSITION: {},
    R.MAV_CMD_DO_REPOSITION: {2: whole(0, 2 ** 24)},  # flags (1: change to GUIDED); the position below
}

# Mission items: MAV_CMD_NAV_WAYPOINT's parameters (x, y, z checked by frame below)
WAYPOINT = {1: Rule(0, 3600),  # hold time, s
            2: Rule(0, 1000),  # acceptance radius, m (0: the default)
            3: FINITE,  # pass radius, m
            4: Rule(-360, 360, nan=True)}  # yaw, deg (NaN: keep the heading)


def _command(msg, name, area: OperatingArea | None = None):
    rules = COMMANDS.get(msg.command)
    if rules is None:
        return None
    if msg.command == R.MAV_CMD_DO_REPOSITION:
        why = _reposition(msg, name, area)
        if why:
            return why
    if name == "COMMAND_INT":
        values = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
    else:
        values = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
    for n, rule in rules.items():
        why = rule.problem(values[n - 1])
        if why:
            return Refusal(name, f"param{n}", values[n - 1], why, n)
    return None


def _reposition(msg, name, area: OperatingArea | None):
    """DO_REPOSITION's point: WGS84 degrees in COMMAND_LONG param5/6 (ArduPilot takes it as
    COMMAND_INT in MAV_FRAME_GLOBAL), degrees x 1e7 in COMMAND_INT x/y of a global frame; then in
    the operating area. NaN ("keep the current position") is refused, as ArduSub's check_latlng does."""
    if name == "COMMAND_INT":
        if msg.frame not in GLOBAL_FRAMES:
            return Refusal(name, "frame", msg.frame, "is not a global frame", 5)
        lat, lon, scale = msg.x, msg.y, 1e7
    else:
        lat, lon, scale = msg.param5, msg.param6, 1.0
    for n, v, limit, what in ((5, lat, 90.0, "latitude"), (6, lon, 180.0, "longitude")):
        why = Rule(-limit * scale, limit * scale).problem(v)
        if why:
            return Refusal(name, f"param{n}", v, f"{why} (WGS84 {what})", n)
    if area is not None:
        why = area.problem(*area.origin.to_local(lat / scale, lon / scale))
        if why:
            return Refusal(name, "param5/6", (lat, lon), why, 5)
    return None


def _mission_item(msg, name, area: OperatingArea | None):
    if msg.command != R.MAV_CMD_NAV_WAYPOINT:
        return None  # refused as unsupported by the handler
    for n, rule in WAYPOINT.items():
        v = getattr(msg, f"param{n}")
        why = rule.problem(v)
        if why:
            return Refusal(name, f"param{n}", v, why, n, getattr(R, f"MAV_MISSION_INVALID_PARAM{n}"))
    why = Rule(-MAX_DEPTH_M, MAX_DEPTH_M).problem(msg.z)
    if why:
        return Refusal(name, "z", msg.z, why, 7, R.MAV_MISSION_INVALID_PARAM7)
    if msg.frame in GLOBAL_FRAMES:
        scale = 1e7 if name == "MISSION_ITEM_INT" else 1.0  # degrees x 1e7, or degrees
        limits = {"x": ("WGS84 latitude", 90.0), "y": ("WGS84 longitude", 180.0)}
    elif msg.frame == R.MAV_FRAME_LOCAL_NED:
        scale = 1e4 if name == "MISSION_ITEM_INT" else 1.0  # m x 1e4, or m
        limits = {"x": ("north", math.inf), "y": ("east", math.inf)}
    else:
        return None  # refused as an unsupported frame by the handler
    for axis, (what, limit) in limits.items():
        v = getattr(msg, axis)
        why = Rule(-limit * scale, limit * scale).problem(v)
        if why:
            return Refusal(name, axis, v, f"{why} ({what})", *_XY_RESULT[axis])
    if area is None or msg.seq == 0:
        return None  # seq 0 is home: stored as sent, never flown (ArduPilot keeps its own home)
    if msg.frame in GLOBAL_FRAMES:
        north, east = area.origin.to_local(msg.x / scale, msg.y / scale)
    else:
        north, east = msg.x / scale, msg.y / scale
    why = area.problem(north, east)
    if why:
        axis = "y" if area.north_min <= north <= area.north_max else "x"
        return Refusal(name, axis, getattr(msg, axis), why, *_XY_RESULT[axis])
    return None


_XY_RESULT = {"x": (5, R.MAV_MISSION_INVALID_PARAM5_X), "y": (6, R.MAV_MISSION_INVALID_PARAM6_Y)}


# SET_POSITION_TARGET_*: the fields the type mask says are used
TM = {"x": 1, "y": 2, "z": 4, "vx": 8, "vy": 16, "vz": 32, "yaw": 1024, "yaw_rate": 2048}
SETPOINT_RULES = {"vx": Rule(-MAX_SPEED_M_S, MAX_SPEED_M_S), "vy": Rule(-MAX_SPEED_M_S, MAX_SPEED_M_S),
                  "vz": Rule(-MAX_SPEED_M_S, MAX_SPEED_M_S), "z": Rule(-MAX_DEPTH_M, MAX_DEPTH_M),
                  "yaw": Rule(-2 * math.pi, 2 * math.pi), "yaw_rate": Rule(-MAX_YAW_RATE, MAX_YAW_RATE)}


def _setpoint(msg, name, area: OperatingArea | None):
    for fld, bit in TM.items():
        if msg.type_mask & bit:
            continue  # ignored by the mask
        if fld in ("x", "y") and name == "SET_POSITION_TARGET_GLOBAL_INT":
            attr, limit = ("lat_int", 90e7) if fld == "x" else ("lon_int", 180e7)
            v = getattr(msg, attr)
            why = Rule(-limit, limit).problem(v)
            if why:
                return Refusal(name, attr, v, why)
            continue
        v = getattr(msg, "alt" if fld == "z" and name == "SET_POSITION_TARGET_GLOBAL_INT" else fld)
        why = SETPOINT_RULES.get(fld, FINITE).problem(v)
        if why:
            return Refusal(name, fld, v, why)
    if area is not None and not msg.type_mask & 3:
        if name == "SET_POSITION_TARGET_GLOBAL_INT":
            north, east = area.origin.to_local(msg.lat_int / 1e7, msg.lon_int / 1e7)
        elif msg.coordinate_frame == R.MAV_FRAME_LOCAL_NED:
            north, east = msg.x, msg.y
        else:
            return None
        why = area.problem(north, east)
        if why:
            return Refusal(name, "x/y", (msg.x, msg.y) if name.endswith("NED") else (msg.lat_int, msg.lon_int), why)
    return None


def _fields(rules: dict, mission_result: int = R.MAV_MISSION_INVALID):
    def check(msg, name, area):
        for fld, rule in rules.items():
            v = getattr(msg, fld)
            why = rule.problem(v)
            if why:
                return Refusal(name, fld, v, why, mission_result=mission_result)
        return None
    return check

# every message the vehicle side handles, with its check (an entry with no rule needs none:
# its fields are ids and sequence numbers the handler compares with its own state)
MESSAGES = {
    "MANUAL_CONTROL": _fields({"x": AXIS, "r": AXIS}),
    "COMMAND_LONG": _command,
    "COMMAND_INT": _command,
    # ArduSub's RCMAP: channel 4 yaw, 5 forward (mavlink/link.py); 0 releases, UINT16_MAX keeps
    "RC_CHANNELS_OVERRIDE": _fields({"chan4_raw": PWM, "chan5_raw": PWM}),
    "SET_MODE": _fields({}),
    "PARAM_SET": _fields({"param_value": FINITE}),  # then the parameter's own range (ArduSub's @Range)
    "PARAM_REQUEST_READ": _fields({}),
    "PARAM_REQUEST_LIST": _fields({}),
    "MISSION_COUNT": _fields({"count": whole(0, MAX_MISSION_ITEMS)}, R.MAV_MISSION_NO_SPACE),
    "MISSION_ITEM_INT": _mission_item,
    "MISSION_ITEM": _mission_item,
    "MISSION_REQUEST_LIST": _fields({}),
    "MISSION_REQUEST_INT": _fields({}),
    "MISSION_REQUEST": _fields({}),
    "MISSION_CLEAR_ALL": _fields({}),
    "MISSION_SET_CURRENT": _fields({}),
    "MISSION_ACK": _fields({}),
    "NAMED_VALUE_INT": _fields({}),
    "SET_POSITION_TARGET_LOCAL_NED": _setpoint,
    "SET_POSITION_TARGET_GLOBAL_INT": _setpoint,
}
HANDLED = tuple(MESSAGES)


def check(msg, area: OperatingArea | None = None) -> Refusal | None:
    """None when every field a handler reads is within its rule; else the first field that is not."""
    rule = MESSAGES.get(msg.get_type())
    return None if rule is None else rule(msg, msg.get_type(), area)
