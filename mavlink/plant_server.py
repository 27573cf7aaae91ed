"""The FMU plant as a MAVLink vehicle (`mapless plant-server`).

It behaves, for the parts the controller and a ground station use, like ArduSub in MANUAL:

* HEARTBEAT from system 1 component 1 (MAV_TYPE_SUBMARINE, MAV_AUTOPILOT_ARDUPILOTMEGA,
  custom_mode 19 = MANUAL, the armed flag in base_mode) once per second.
* ATTITUDE and LOCAL_POSITION_NED (the INS outputs), GLOBAL_POSITION_INT around a geographic
  origin, one DISTANCE_SENSOR per sonar (cm, id = sonar index 1..10, MAV_SENSOR_ROTATION_CUSTOM
  with the bearing in the quaternion), SYS_STATUS, HOME_POSITION, GPS_GLOBAL_ORIGIN,
  MISSION_CURRENT, SYSTEM_TIME (the end of each telemetry frame).
* MANUAL_CONTROL as ArduSub takes it: only from the ground-station system id (SYSID_MYGCS,
  255 by default) with target = this vehicle; x = surge and r = yaw in -1000..1000 (x/1000 is
  the surge command, r/1000 the yaw command, clipped to the contract's ranges). A pilot-input
  failsafe zeroes the thrust when no MANUAL_CONTROL arrives for `pilot_timeout` seconds.
* COMMAND_LONG: arm/disarm, set mode (MANUAL, STABILIZE), set mission current, request
  message / home position; a COMMAND_ACK for every command (UNSUPPORTED for the rest).
* The mission protocol (upload and download, clear), MISSION_CURRENT and MISSION_ITEM_REACHED
  as the true vehicle reaches the targets (the FMU's target detection).
* A few ArduSub parameters for ground stations (PARAM_REQUEST_LIST / _READ / PARAM_SET):
  SYSID_THISMAV, SYSID_MYGCS, FS_PILOT_INPUT, FS_PILOT_TIMEOUT (settable), JS_GAIN_DEFAULT, ...

Timing: real time (the plant advances every `telemetry_period` on the monotonic clock) or
lockstep (the plant advances one control step when the controller's MANUAL_CONTROL for the
current frame has arrived; timestamps are simulated time, so it runs as fast as both ends can).
"""
from __future__ import annotations

import json
import logging
import math
import os
import signal
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from mapless.plant.scenario import scenario_fence
from mapless.errors import UserError
from mapless.mavlink import fence, link, validate, wire
from mapless.mavlink.guided import GUIDED_TIMEOUT_S, SURGE_LIMITS, YAW_LIMITS, Setpoint, SpeedHeadingController
from mapless.mavlink.link import LocalOrigin, mavlink
from mapless.mavlink.mission_protocol import SERVER_KINDS, MissionServer
from mapless.vehicle import N_SONARS

logger = logging.getLogger(__name__)

MANUAL = link.ARDUSUB_MODES["MANUAL"]
GUIDED = link.ARDUSUB_MODES["GUIDED"]
AUTO = link.ARDUSUB_MODES["AUTO"]
# the planar plant flies these alike from MANUAL_CONTROL (no depth, roll or pitch to hold)
PILOT_MODES = (link.ARDUSUB_MODES["MANUAL"], link.ARDUSUB_MODES["STABILIZE"], link.ARDUSUB_MODES["ALT_HOLD"])
ACCEPTED_MODES = PILOT_MODES + (GUIDED, AUTO)  # GUIDED, AUTO: the vehicle's own controller (mavlink/guided.py)
PILOT_INPUT_DISABLED, PILOT_INPUT_WARN, PILOT_INPUT_DISARM = 0, 1, 2  # FS_PILOT_INPUT's values
S = mavlink
# SYS_STATUS: present and enabled; healthy unless said otherwise in send_slow (ArduSub's
# MAVLINK_SENSOR_PRESENT_DEFAULT and GCS_Sub::update_vehicle_sensor_status_flags, with the INS
# position as the GPS: a DVL-aided fix, as ArduSub with GPS_TYPE 14 reports one)
SENSORS = (S.MAV_SYS_STATUS_SENSOR_3D_GYRO | S.MAV_SYS_STATUS_SENSOR_3D_ACCEL | S.MAV_SYS_STATUS_SENSOR_3D_MAG
           | S.MAV_SYS_STATUS_SENSOR_GPS | S.MAV_SYS_STATUS_SENSOR_LASER_POSITION
           | S.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | S.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
           | S.MAV_SYS_STATUS_SENSOR_YAW_POSITION | S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | S.MAV_SYS_STATUS_AHRS
           | S.MAV_SYS_STATUS_SENSOR_BATTERY | S.MAV_SYS_STATUS_SENSOR_RC_RECEIVER | S.MAV_SYS_STATUS_PREARM_CHECK)
POSITION_CONTROL = S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | S.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
CAPABILITIES = (S.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | S.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | S.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | S.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
                | S.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | S.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | S.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | S.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT)
BATTERY_V = 16.0  # the plant models no battery: a full 4S pack, so battery failsafes stay quiet


def _version_word() -> int:
    """mapless's version in AUTOPILOT_VERSION's flight_sw_version layout (major, minor, patch, type)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        parts = [int(x) for x in version("mapless").split(".")[:3] if x.isdigit()]
    except PackageNotFoundError:
        parts = []
    major, minor, patch = (parts + [0, 0, 0])[:3]
    return (major << 24) | (minor << 16) | (patch << 8) | S.FIRMWARE_VERSION_TYPE_OFFICIAL


@dataclass
class PlantServerConfig:
    connect: str = "udpout:127.0.0.1:14551"
    realtime: bool = False
    step: float = 0.5  # lockstep: plant time per command (the control period)
    telemetry_period: float = 0.1  # real time: plant step and ATTITUDE/LOCAL_POSITION_NED period
    sysid: int = link.VEHICLE_SYSID
    compid: int = link.VEHICLE_COMPID
    gcs_sysid: int = link.GCS_SYSID  # SYSID_MYGCS
    origin: LocalOrigin = field(default_factory=LocalOrigin)
    depth: float = 2.0  # m, reported (the plant is planar)
    signing_key: bytes | None = None
    pilot_timeout: float = 1.5  # s without MANUAL_CONTROL -> zero thrust (ArduSub FS_PILOT_TIMEOUT)
    pilot_input_action: int = PILOT_INPUT_WARN  # FS_PILOT_INPUT
    guided_speed: float = 1.5  # m/s, WPNAV_SPEED
    wp_radius: float | None = None  # m, WPNAV_RADIUS (None: the scenario's target radius)
    preload_mission: bool = True  # the scenario's targets are the vehicle's mission
    ins_noise: dict = field(default_factory=dict)  # FMU parameters ins_pos_std, ... (and seed)
    result_json: str | None = None
    exit_on_disarm: bool = False  # SITL: end after the controller disarms
    max_time: float | None = None  # simulated seconds
    wait_timeout: float = 0.2  # lockstep: resend the frame when no command came in this (wall) time
    idle_timeout: float | None = None  # exit after this long (wall) without any message
    quiet: bool = False


@dataclass(frozen=True)
class Param:
    """An ArduSub parameter: its @Range (and whole-number rule), where the server keeps its value,
    and whether a PARAM_SET may change it here."""

    attr: str | None  # PlantServerConfig field holding the value (None: a constant)
    lo: float
    hi: float
    value: float = 0.0  # a constant's value
    whole: bool = False
    settable: bool = True
    scale: float = 1.0  # the parameter's unit over the field's (cm per m: 100)

    def get(self, srv) -> float:
        return float(getattr(srv.cfg, self.attr) * self.scale if self.attr else self.value)

    def problem(self, v: float) -> str | None:
        if not self.settable or self.attr is None:
            return "read-only on this vehicle"
        return validate.Rule(self.lo, self.hi, whole=self.whole).problem(v)

    def set(self, srv, v: float) -> None:
        setattr(srv.cfg, self.attr, int(v) if self.whole else float(v) / self.scale)


# ArduSub's parameters that mean something on this vehicle, with ArduSub's @Range
# (ArduSub/Parameters.cpp; WPNAV_* from AC_WPNav). Read-only ones report what the plant does.
PARAMS = {
    "SYSID_THISMAV": Param("sysid", 1, 255, whole=True, settable=False),
    "SYSID_MYGCS": Param("gcs_sysid", 1, 255, whole=True),  # MANUAL_CONTROL only from this system
    "FS_PILOT_INPUT": Param("pilot_input_action", 0, 2, whole=True),  # 0 disabled, 1 warn (neutral), 2 disarm
    "FS_PILOT_TIMEOUT": Param("pilot_timeout", 0.1, 3.0),  # s
    "JS_GAIN_DEFAULT": Param(None, 0.1, 1.0, 1.0),  # MANUAL_CONTROL x/1000 is the command itself
    "JS_GAIN_MAX": Param(None, 0.2, 1.0, 1.0),
    "RNGFND1_MAX_CM": Param(None, 0, 10000, 2000.0),  # the sonars' 20 m
    "WPNAV_SPEED": Param("guided_speed", 20, 2000, scale=100.0),  # cm/s: GUIDED and AUTO speed limit
    "WPNAV_RADIUS": Param("wp_radius", 5, 1000, scale=100.0),  # cm: a waypoint's radius when its param2 is 0
}


_norm_angle = wire.wrap_pi


class PlantServer:
    def __init__(self, scenario, config: PlantServerConfig, fmu_path: str | None = None):
        from mapless.plant.fmu import FmuPlant, build_fmu

        self.cfg = config
        self.scenario = scenario
        for name in ("step", "telemetry_period"):
            h = getattr(config, name)
            if not (h > 0 and abs(round(h / 0.02) * 0.02 - h) < 1e-9):
                raise UserError(f"--{name.replace('_', '-')} {h}: must be a positive multiple of the plant's "
                                "0.02 s internal step")
        for flag, v, lo, hi in (("--sysid", config.sysid, 1, 255), ("--gcs-sysid", config.gcs_sysid, 1, 255),
                                ("--pilot-timeout", config.pilot_timeout, 0.1, 3.0)):
            why = validate.Rule(lo, hi).problem(v)
            if why:
                raise UserError(f"{flag} {v}: {why} (ArduSub's range)")
        if config.wp_radius is None:
            config.wp_radius = float(getattr(scenario, "target_radius", 3.0))
        self.area = validate.OperatingArea.of(scenario, config.origin)
        self.param_specs = PARAMS
        self._handlers = {"MANUAL_CONTROL": self.handle_manual, "NAMED_VALUE_INT": self.handle_named_value,
                          "RC_CHANNELS_OVERRIDE": self.handle_rc_override,
                          "COMMAND_LONG": self.handle_command, "COMMAND_INT": self.handle_command,
                          "SET_MODE": self.handle_set_mode,
                          "SET_POSITION_TARGET_LOCAL_NED": self.handle_setpoint,
                          "SET_POSITION_TARGET_GLOBAL_INT": self.handle_setpoint}
        for kind in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            self._handlers[kind] = self.handle_param
        for kind in SERVER_KINDS:
            self._handlers[kind] = self.handle_mission
        self.refused: dict[str, int] = {}  # messages refused by their field rules, by type
        self.handler_errors = 0  # exceptions caught while handling one message (each logged)
        self._tmpdir = None
        if fmu_path is None:
            self._tmpdir = tempfile.TemporaryDirectory(prefix="mapless-plant-")
            fmu_path = build_fmu(os.path.join(self._tmpdir.name, "AUV.fmu"), scenario)
        params = dict(scenario.plant_parameters())
        params.update(config.ins_noise or {})
        self.plant = FmuPlant(fmu_path, parameters=params)
        self.conn = link.connect(config.connect, config.sysid, config.compid)
        self.signing = link.enable_signing(self.conn, config.signing_key) if config.signing_key else None
        self.batch = link.Batch(self.conn)  # a frame's messages go out as one datagram
        self.t = 0.0  # simulated time, s
        self.t_unix0 = time.time()
        self.armed = False
        self.was_armed = False
        self.mode = MANUAL
        self.surge = 0.0
        self.yaw = 0.0
        self.last_manual_t = None  # simulated time of the last MANUAL_CONTROL
        self.manual_count = 0
        self.manual_ignored = 0
        self.rc_overrides = 0  # RC_CHANNELS_OVERRIDE taken from SYSID_MYGCS
        self.pilot_failsafe = False
        self.pilot_failsafes = 0  # how often it tripped
        self.guided = SpeedHeadingController()
        self.setpoint: Setpoint | None = None  # GUIDED: the last SET_POSITION_TARGET_*
        self.paused = False  # DO_PAUSE_CONTINUE 0: hold (thrust zero) until continued
        self.setpoints = 0
        self.commands = {}
        self.pending_command = False  # lockstep: a MANUAL_CONTROL arrived for this frame
        self._tag_ms = None  # lockstep: the frame time the controller's last command answered
        # mission
        # The mission as ArduSub keeps it: seq 0 is home (never flown), the targets are seq 1..N.
        # Inside, mission_current is the index of the target flown to (0..N-1; N: complete).
        self.mission: list[tuple[float, float, float]] = []  # the targets: (north, east, radius)
        self.mission_items: list = []  # their MISSION_ITEM_INT, seq 1..N
        self.mission_current = 0
        self.reached: list[int] = []
        self.skipped: list[int] = []
        # the fence (MAV_MISSION_TYPE_FENCE, mavlink/fence.py): the operating area the navigation
        # layer is given (scenario_fence: a walled world's boundary; an open world has none)
        area = scenario_fence(scenario)
        self.fence = fence.StoredFence(fence.box_items(area, config.origin) if area is not None else ())
        self.mission_server = MissionServer(self.conn, self, self.fence)  # the mission protocol's vehicle end
        radius = getattr(scenario, "target_radius", 3.0)
        if config.preload_mission and scenario.target_points:
            for n, e in scenario.target_points:
                self._add_item(n, e, radius)
        self.mission_complete = False
        # truth
        out = self.plant.outputs()
        self.truth_n = [out["north"]]
        self.truth_e = [out["east"]]
        self._last_out = out
        self.surge_applied = 0.0  # the surge command the thrusters got last (VFR_HUD throttle)
        self.distance = 0.0
        self.collided = False
        self.collision_t = None
        self.steps = 0
        self.frames = 0
        self.last_rx_wall = time.monotonic()
        self._armed_wall = None
        self._armed_t = None
        self._next_hb = 0.0
        self._next_slow = 0.0
        self._next_home = 0.0
        self._stop = False
        self._set_target_inputs()
        self._apply_current()

    # -- mission helpers ------------------------------------------------------------------
    def _add_item(self, north, east, radius, item=None):
        seq = len(self.mission) + 1
        if item is None:
            item = link.waypoint_item(seq, north, east, radius, self.cfg.origin, self.cfg.gcs_sysid, 0, True,
                                      self.cfg.depth)
        item.seq = seq
        self.mission.append((float(north), float(east), float(radius)))
        self.mission_items.append(item)

    def _home_item(self):
        """Mission seq 0: home (where the vehicle started), as ArduPilot reports it on download."""
        return link.waypoint_item(0, self.truth_n[0], self.truth_e[0], 0.0, self.cfg.origin, self.cfg.gcs_sysid, 0,
                                  True, 0.0)

    def _index_of_seq(self, seq: int) -> int | None:
        """The target index a DO_SET_MISSION_CURRENT / MISSION_SET_CURRENT seq means, or None:
        -1 the current one, 0 (home) restarts at the first target as ArduPilot does, 1..N."""
        if seq == -1:
            return self.mission_current
        if seq == 0:
            return 0
        return seq - 1 if 1 <= seq <= len(self.mission) else None

    def _set_target_inputs(self):
        if self.mission and self.mission_current < len(self.mission):
            n, e, r = self.mission[self.mission_current]
            self.plant.set_inputs(target_north=n, target_east=e, target_radius=r)
        else:
            self.plant.set_inputs(target_radius=0.0)

    def _apply_current(self):
        self.plant.set_inputs(current_north=float(getattr(self.scenario, "current_north", 0.0) or 0.0),
                              current_east=float(getattr(self.scenario, "current_east", 0.0) or 0.0))

    def _mission_state(self):
        if not self.mission:
            return mavlink.MISSION_STATE_NO_MISSION
        if self.mission_current >= len(self.mission):
            return mavlink.MISSION_STATE_COMPLETE
        if self.paused:
            return mavlink.MISSION_STATE_PAUSED
        return mavlink.MISSION_STATE_ACTIVE if self.armed else mavlink.MISSION_STATE_NOT_STARTED

    # -- output ---------------------------------------------------------------------------
    def log(self, text):
        if not self.cfg.quiet:
            logger.info("[plant-server t=%8.1fs] %s", self.t, text)

    def status(self, text, severity=mavlink.MAV_SEVERITY_INFO):
        self.log(text)
        link.statustext(self.conn, text, severity)

    def _ms(self) -> int:
        return int(round(self.t * 1000.0))

    def send_heartbeat(self):
        """system_status as ArduSub's vehicle_system_status(): CRITICAL while a failsafe holds
        (here the pilot-input failsafe, or a collision), else ACTIVE armed, STANDBY disarmed."""
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if self.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if self.mode in (GUIDED, AUTO):
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.mode == AUTO:
            base |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED
        state = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
        if self.collided or (self.armed and self.pilot_failsafe):
            state = mavlink.MAV_STATE_CRITICAL
        self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, base,
                                     self.mode, state)

    def send_slow(self):
        """Once a second: SYS_STATUS, GPS_GLOBAL_ORIGIN, GPS_RAW_INT, BATTERY_STATUS, VFR_HUD
        (MISSION_CURRENT goes with the sonar frames)."""
        R = mavlink
        health = SENSORS
        if self.collided:
            health &= ~R.MAV_SYS_STATUS_SENSOR_LASER_POSITION
        if self.pilot_failsafe:
            health &= ~R.MAV_SYS_STATUS_SENSOR_RC_RECEIVER  # the pilot's input is lost
        if not self._armable():
            health &= ~R.MAV_SYS_STATUS_PREARM_CHECK
        enabled = SENSORS | (POSITION_CONTROL if self.mode in (GUIDED, AUTO) else 0)
        health |= R.MAV_SYS_STATUS_GEOFENCE | (enabled & POSITION_CONTROL)  # no fence: healthy, as ArduPilot
        rejected = self.signing.rejected if self.signing else 0
        present = SENSORS | POSITION_CONTROL | (R.MAV_SYS_STATUS_GEOFENCE if self.fence.items else 0)  # held, not enforced
        self.conn.mav.sys_status_send(present, enabled, health, 100, int(BATTERY_V * 1000), -1, 100,
                                      0, 0, min(rejected, 65535), 0, 0, 0, 0)
        o = self.cfg.origin
        self.conn.mav.gps_global_origin_send(int(round(o.lat * 1e7)), int(round(o.lon * 1e7)),
                                             int(round(o.alt * 1000)), int(self.t_unix0 * 1e6))
        out = self._last_out
        if out is None:
            return
        lat, lon = o.to_global(out["ins_north"], out["ins_east"])
        vn, ve = self._velocity_ne(out)
        speed = math.hypot(vn, ve)
        cog = int(round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100)) % 36000 if speed > 0.05 else 65535
        self.conn.mav.gps_raw_int_send(int((self.t_unix0 + self.t) * 1e6), R.GPS_FIX_TYPE_3D_FIX,
                                       int(round(lat * 1e7)), int(round(lon * 1e7)),
                                       int(round((o.alt - self.cfg.depth) * 1000)), 100, 100, int(round(speed * 100)),
                                       cog, 12)
        self.conn.mav.battery_status_send(0, R.MAV_BATTERY_FUNCTION_ALL, R.MAV_BATTERY_TYPE_LIPO, 32767,
                                          [int(BATTERY_V * 250)] * 4 + [65535] * 6, -1, -1, -1, 100)
        # VFR_HUD.throttle is an unsigned percentage: astern reads as its magnitude (as ArduPilot Rover reports it)
        throttle = min(100, int(round(100 * abs(self.surge_applied if self.armed else 0.0))))
        self.conn.mav.vfr_hud_send(float(out["ins_u"]), float(speed), int(round(math.degrees(out["ins_psi"]) % 360)) % 360,
                                   throttle, float(o.alt - self.cfg.depth), 0.0)

    def _armable(self) -> bool:
        """ArduSub's pre-arm checks as far as they mean something here: a mode it can arm in."""
        return self.mode in ACCEPTED_MODES and not self.collided

    def send_autopilot_version(self):
        v = _version_word()
        self.conn.mav.autopilot_version_send(CAPABILITIES, v, 0, 0, 0, bytes(8), bytes(8), bytes(8), 0, 0,
                                             self.cfg.sysid, bytes(18))

    def send_home(self):
        o = self.cfg.origin
        n, e = self.truth_n[0], self.truth_e[0]
        lat, lon = o.to_global(n, e)
        self.conn.mav.home_position_send(int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(o.alt * 1000)),
                                         n, e, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                         int((self.t_unix0 + self.t) * 1e6))

    @staticmethod
    def _velocity_ne(out) -> tuple[float, float]:
        return wire.velocity_ne(out["ins_psi"], out["ins_u"], out["ins_v"])

    def send_nav(self, out):
        ms = self._ms()
        psi = _norm_angle(out["ins_psi"])
        vn, ve = self._velocity_ne(out)
        self.conn.mav.attitude_send(ms, 0.0, 0.0, psi, 0.0, 0.0, out["ins_r"])
        self.conn.mav.local_position_ned_send(ms, out["ins_north"], out["ins_east"], self.cfg.depth, vn, ve, 0.0)

    def send_sonar_and_global(self, out):
        ms = self._ms()
        sonar_ms = int(round(math.floor(self.t / 0.5 + 1e-9) * 500))
        max_cm = wire.SONAR_MAX_CM
        for i in range(1, N_SONARS + 1):
            rng = out[f"sonar_range[{i}]"]
            cm = wire.sonar_cm(rng, max_cm)
            b = math.radians(self.bearings[i - 1])
            q = [math.cos(b / 2), 0.0, 0.0, math.sin(b / 2)]
            self.conn.mav.distance_sensor_send(sonar_ms, 10, max_cm, cm, mavlink.MAV_DISTANCE_SENSOR_ULTRASOUND, i,
                                               mavlink.MAV_SENSOR_ROTATION_CUSTOM, 255, math.radians(20.0),
                                               math.radians(20.0), q, 0)
        self.send_mission_current()  # with every sonar frame: a lost MISSION_ITEM_REACHED is made good
        o = self.cfg.origin
        lat, lon = o.to_global(out["ins_north"], out["ins_east"])
        vn, ve = self._velocity_ne(out)
        hdg = int(round(math.degrees(out["ins_psi"]) % 360.0 * 100)) % 36000
        self.conn.mav.global_position_int_send(ms, int(round(lat * 1e7)), int(round(lon * 1e7)),
                                               int(round((o.alt - self.cfg.depth) * 1000)),
                                               int(round(-self.cfg.depth * 1000)), int(round(vn * 100)),
                                               int(round(ve * 100)), 0, hdg)

    def send_mission_current(self):
        """seq 1..N (on the last target and after it, seq == total), total = N: home is not counted
        (MAVLink's MISSION_CURRENT; ArduPilot's send_mission_current)."""
        total = len(self.mission)
        seq = min(self.mission_current + 1, total) if total else 0
        self.conn.mav.mission_current_send(seq, total, self._mission_state(), 1 if self.mode == AUTO else 2)

    def send_frame_end(self):
        self.conn.mav.system_time_send(int((self.t_unix0 + self.t) * 1e6), self._ms())
        self.frames += 1

    def send_periodic(self, now):
        if now >= self._next_hb:
            self.send_heartbeat()
            self._next_hb = now + 1.0
        if now >= self._next_slow:
            self.send_slow()
            self._next_slow = now + 1.0
        if now >= self._next_home:
            self.send_home()
            self._next_home = now + 10.0

    # -- input ----------------------------------------------------------------------------
    def pump(self, on_command=None) -> int:
        """Handle every message waiting on the link; returns how many. With `on_command` (lockstep)
        the frame's command steps the plant before the next message is handled: a later command
        tagged for the same frame (the controller's zero at a stop) then finds the frame gone,
        whether it came in the same datagram batch or after the step."""
        msgs = link.recv_messages(self.conn)
        if msgs:
            self.last_rx_wall = time.monotonic()
        for msg in msgs:
            try:
                self.handle(msg)
            except UserError as exc:
                self.log(f"refused {msg.get_type()}: {exc}")
            except Exception:  # noqa: BLE001 - the last line of defence: one message never ends the vehicle
                logger.exception("plant-server: error while handling %s", msg)
                self.handler_errors += 1  # after the log record: a watcher of the count finds the record
            if on_command is not None and self.pending_command:
                self.pending_command = False
                on_command()
        return len(msgs)

    def _for_me(self, msg, field_sys="target_system", field_comp="target_component") -> bool:
        ts = getattr(msg, field_sys, self.cfg.sysid)
        tc = getattr(msg, field_comp, 0) if field_comp else 0
        return ts in (self.cfg.sysid, 0) and tc in (self.cfg.compid, 0)

    def _addressed(self, msg) -> bool:
        kind = msg.get_type()
        if kind == "MANUAL_CONTROL":
            return True  # counted as ignored in handle_manual when it is not ours
        if kind == "NAMED_VALUE_INT":
            return msg.get_srcSystem() == self.cfg.gcs_sysid
        if kind == "SET_MODE":
            return msg.target_system == self.cfg.sysid
        return self._for_me(msg)

    def handle(self, msg):
        kind = msg.get_type()
        handler = self._handlers.get(kind)
        if handler is None or not self._addressed(msg):
            return
        refusal = validate.check(msg, self.area)
        if refusal is not None:
            self.refuse(msg, refusal)
            return
        handler(msg)

    def refuse(self, msg, r: validate.Refusal):
        """Answer a message whose field breaks its rule (mavlink/validate.py) and carry on."""
        kind = msg.get_type()
        self.refused[kind] = self.refused.get(kind, 0) + 1
        self.log(f"refused {r}")
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            self.ack(msg, mavlink.MAV_RESULT_DENIED)
        elif kind in ("MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_COUNT"):
            # as ArduPilot: an error ends the transaction
            self.mission_server.end_upload(peer, r.mission_result, getattr(msg, "mission_type", 0))
        elif kind == "PARAM_SET":
            if msg.param_id in self.param_specs:
                self._param_value(msg.param_id)  # the value in force: the ground station sees its write did not take

    def handle_manual(self, msg):
        if msg.get_srcSystem() != self.cfg.gcs_sysid or msg.target != self.cfg.sysid:
            self.manual_ignored += 1
            return
        self.manual_count += 1
        self.last_manual_t = self.t
        self._manual_wall = time.monotonic()
        if self.pilot_failsafe:
            self.pilot_failsafe = False
            self.status("pilot input restored")
        x = 0 if msg.x == validate.AXIS_UNUSED else msg.x
        r = 0 if msg.r == validate.AXIS_UNUSED else msg.r
        if self.armed:
            self.surge = wire.stick_command(x, SURGE_LIMITS)  # see guided.SURGE_LIMITS
            self.yaw = wire.stick_command(r, YAW_LIMITS)
        else:
            self.surge = self.yaw = 0.0
        # lockstep: the command counts for this frame only when the controller tagged it with
        # the frame's time (NAMED_VALUE_INT "lockstep" just before); untagged senders are taken as is
        if self._tag_ms is None or self._tag_ms == self._ms():
            self.pending_command = True

    def handle_rc_override(self, msg):
        """RC_CHANNELS_OVERRIDE as ArduSub takes it: only from SYSID_MYGCS, pilot input for the
        failsafe as MANUAL_CONTROL is, and both set the same RC overrides, the last one in wins
        (ArduSub turns MANUAL_CONTROL into RC overrides): channel 5 forward, 4 yaw (RCMAP,
        mavlink/link.py). 0 releases a channel (neutral: there is no RC receiver behind
        it), UINT16_MAX leaves it as it is."""
        if msg.get_srcSystem() != self.cfg.gcs_sysid:
            self.manual_ignored += 1
            return
        self.rc_overrides += 1
        self._manual_wall = time.monotonic()
        if self.pilot_failsafe:
            self.pilot_failsafe = False
            self.status("pilot input restored")
        for channel, axis, limits in ((link.RC_FORWARD, "surge", SURGE_LIMITS), (link.RC_YAW, "yaw", YAW_LIMITS)):
            pwm = getattr(msg, f"chan{channel}_raw")
            if pwm != link.RC_IGNORE:
                v = 0.0 if pwm == link.RC_RELEASE or not self.armed else link.rc_stick(pwm)
                setattr(self, axis, min(max(v, limits[0]), limits[1]))
        if self._tag_ms is None or self._tag_ms == self._ms():  # lockstep: the frame's command, as MANUAL_CONTROL
            self.pending_command = True

    def handle_named_value(self, msg):
        if msg.name.rstrip("\x00") == "lockstep":
            self._tag_ms = int(msg.value)

    def handle_set_mode(self, msg):
        """SET_MODE (deprecated, still what MAVProxy's `mode` sends): answered as ArduPilot does,
        with a COMMAND_ACK for MAV_CMD_DO_SET_MODE."""
        ok = msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and msg.custom_mode in ACCEPTED_MODES
        if ok:
            self.mode = msg.custom_mode
        self.conn.mav.command_ack_send(mavlink.MAV_CMD_DO_SET_MODE,
                                       mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_UNSUPPORTED, 0, 0,
                                       msg.get_srcSystem(), msg.get_srcComponent())
        if ok:
            self.send_heartbeat()

    def handle_setpoint(self, msg):
        """SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT in GUIDED, as ArduSub takes them (ignored in
        other modes). Position (x, y not masked) -> go there at WPNAV_SPEED; else velocity
        (vx not masked) -> surge speed: body frames (BODY_NED, BODY_OFFSET_NED, BODY_FRD) give it
        directly, local NED the speed along the vehicle's heading, turning it toward the
        velocity; yaw rate, or else yaw, steers. Lockstep: a setpoint counts as the frame's command."""
        if self.mode != GUIDED:
            return
        tm = msg.type_mask
        speed = self.cfg.guided_speed
        sp = None
        if not tm & 3:
            if msg.get_type() == "SET_POSITION_TARGET_GLOBAL_INT":
                point = self.cfg.origin.to_local(msg.lat_int / 1e7, msg.lon_int / 1e7)
            elif msg.coordinate_frame in (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_OFFSET_NED):
                point = (msg.x, msg.y)
                if msg.coordinate_frame == mavlink.MAV_FRAME_LOCAL_OFFSET_NED:
                    point = (self._last_out["ins_north"] + msg.x, self._last_out["ins_east"] + msg.y)
            else:
                return  # a body-frame position: not taken
            sp = Setpoint(point=point, speed=speed, expires=False)
        elif not tm & 8:
            vy = 0.0 if tm & 16 else msg.vy
            body = msg.coordinate_frame in (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED,
                                            mavlink.MAV_FRAME_BODY_FRD)
            heading = None
            if body:
                u = msg.vx
            else:
                psi = self._last_out["ins_psi"]
                u = msg.vx * math.cos(psi) + vy * math.sin(psi)
                if math.hypot(msg.vx, vy) > 0.05:
                    heading = math.atan2(vy, msg.vx)
            sp = Setpoint(u=max(-speed, min(speed, u)), r=0.0, heading=heading)
        else:
            sp = Setpoint()  # yaw only: hold still, turn as told
        if not tm & 2048:
            sp.r, sp.heading = msg.yaw_rate, None
        elif not tm & 1024 and sp.point is None:
            sp.heading = msg.yaw
        sp.t = self.t
        self.setpoint = sp
        self.setpoints += 1
        if self._tag_ms is None or self._tag_ms == self._ms():
            self.pending_command = True

    # -- parameters (ArduSub's names and @Range, for those that have a meaning here) ----------
    def params(self) -> dict:
        return {name: spec.get(self) for name, spec in self.param_specs.items()}

    def _param_value(self, name, index=None):
        names = list(self.param_specs)
        self.conn.mav.param_value_send(name.encode(), self.param_specs[name].get(self), mavlink.MAV_PARAM_TYPE_REAL32,
                                       len(names), names.index(name) if index is None else index)

    def handle_param(self, msg):
        kind = msg.get_type()
        names = list(self.param_specs)
        if kind == "PARAM_REQUEST_LIST":
            with self.batch:
                for i, name in enumerate(names):
                    self._param_value(name, i)
        elif kind == "PARAM_REQUEST_READ":
            idx = msg.param_index
            name = msg.param_id if idx < 0 else (names[idx] if idx < len(names) else "")
            if name in self.param_specs:
                self._param_value(name)
        elif kind == "PARAM_SET":
            spec = self.param_specs.get(msg.param_id)
            if spec is None:
                return  # as ArduPilot: an unknown name gets no answer
            why = spec.problem(msg.param_value)
            if why:
                self.refused["PARAM_SET"] = self.refused.get("PARAM_SET", 0) + 1
                self.status(f"{msg.param_id} {msg.param_value:g} refused: {why}", mavlink.MAV_SEVERITY_WARNING)
            else:
                spec.set(self, msg.param_value)
            self._param_value(msg.param_id)  # the value now in force

    # -- commands -------------------------------------------------------------------------
    def ack(self, msg, result):
        self.conn.mav.command_ack_send(msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())

    def handle_command(self, msg):
        """COMMAND_LONG and COMMAND_INT alike (their params 1..4 are the same; only DO_REPOSITION
        reads x and y, its position)."""
        cmd = msg.command
        self.commands[cmd] = self.commands.get(cmd, 0) + 1
        R = mavlink
        if cmd == R.MAV_CMD_COMPONENT_ARM_DISARM:
            arm = msg.param1 == 1
            if arm and self.mode not in ACCEPTED_MODES:
                self.ack(msg, R.MAV_RESULT_DENIED)
                return
            self.ack(msg, R.MAV_RESULT_ACCEPTED)
            self._set_armed(arm)
        elif cmd == R.MAV_CMD_DO_SET_MODE:
            custom = int(msg.param2)
            if int(msg.param1) & R.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and custom in ACCEPTED_MODES:
                self.mode = custom
                self.ack(msg, R.MAV_RESULT_ACCEPTED)
                self.send_heartbeat()
            else:
                self.ack(msg, R.MAV_RESULT_UNSUPPORTED)
        elif cmd == R.MAV_CMD_DO_SET_MISSION_CURRENT:
            index = self._index_of_seq(int(msg.param1))
            if index is not None:
                self._set_current(index, skipped=True)
                self.ack(msg, R.MAV_RESULT_ACCEPTED)
            else:
                self.ack(msg, R.MAV_RESULT_DENIED)
        elif cmd == R.MAV_CMD_GET_HOME_POSITION:
            self.ack(msg, R.MAV_RESULT_ACCEPTED)
            self.send_home()
        elif cmd == R.MAV_CMD_REQUEST_MESSAGE:
            mid = int(msg.param1)
            senders = {R.MAVLINK_MSG_ID_HOME_POSITION: self.send_home, R.MAVLINK_MSG_ID_HEARTBEAT: self.send_heartbeat,
                       R.MAVLINK_MSG_ID_SYS_STATUS: self.send_slow, R.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: self.send_slow,
                       R.MAVLINK_MSG_ID_GPS_RAW_INT: self.send_slow, R.MAVLINK_MSG_ID_BATTERY_STATUS: self.send_slow,
                       R.MAVLINK_MSG_ID_VFR_HUD: self.send_slow, R.MAVLINK_MSG_ID_MISSION_CURRENT: self.send_mission_current,
                       R.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self.send_autopilot_version}
            if mid in senders:
                self.ack(msg, R.MAV_RESULT_ACCEPTED)
                senders[mid]()
            else:
                self.ack(msg, R.MAV_RESULT_UNSUPPORTED)
        elif cmd == R.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self.ack(msg, R.MAV_RESULT_ACCEPTED)
            self.send_autopilot_version()
        elif cmd == R.MAV_CMD_SET_MESSAGE_INTERVAL:
            self.ack(msg, R.MAV_RESULT_ACCEPTED)
        elif cmd == R.MAV_CMD_MISSION_START:
            first = int(msg.param1)
            if not self.mission or first > len(self.mission):
                self.ack(msg, R.MAV_RESULT_DENIED)
                return
            self.mode = AUTO
            self.paused = False
            self._set_current(max(first, 1) - 1 if first else 0, skipped=True)
            self.ack(msg, R.MAV_RESULT_ACCEPTED)
            self.send_heartbeat()
            self.status(f"mission started at waypoint {self.mission_current + 1}")
        elif cmd == R.MAV_CMD_DO_REPOSITION:
            # ArduSub (handle_command_int_do_reposition): in GUIDED, or with the change-mode flag;
            # the point (checked in mavlink/validate.py) becomes GUIDED's position target
            if self.mode != GUIDED and not int(msg.param2) & R.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE:
                self.ack(msg, R.MAV_RESULT_DENIED)
                return
            lat, lon = (msg.x / 1e7, msg.y / 1e7) if msg.get_type() == "COMMAND_INT" else (msg.param5, msg.param6)
            self.setpoint = Setpoint(point=self.cfg.origin.to_local(lat, lon), speed=self.cfg.guided_speed,
                                     expires=False)
            self.setpoint.t = self.t
            self.setpoints += 1
            changed, self.mode = self.mode != GUIDED, GUIDED
            self.ack(msg, R.MAV_RESULT_ACCEPTED)
            if changed:
                self.send_heartbeat()
        elif cmd == R.MAV_CMD_DO_PAUSE_CONTINUE:
            if not self.mission:
                self.ack(msg, R.MAV_RESULT_DENIED)
                return
            self.paused = msg.param1 == 0
            self.ack(msg, R.MAV_RESULT_ACCEPTED)
            self.send_mission_current()
            self.status("mission paused: holding" if self.paused else "mission continued")
        else:
            self.ack(msg, R.MAV_RESULT_UNSUPPORTED)

    def _set_armed(self, arm: bool):
        if arm != self.armed:
            self.armed = arm
            if arm:
                self.was_armed = True
                if self._armed_t is None:
                    self._armed_t = self.t
            else:
                self._disarmed_wall = time.monotonic()
                self._disarmed_t = self.t
            self.surge = self.yaw = 0.0
            self.status("ARMED" if arm else "DISARMED")
        self.send_heartbeat()
        if not arm and self.cfg.exit_on_disarm and self.was_armed:
            self._stop = True

    def _set_current(self, index, skipped=False):
        if skipped and index > self.mission_current:
            self.skipped.extend(range(self.mission_current, min(index, len(self.mission))))
        self.mission_current = index
        self._set_target_inputs()
        self.send_mission_current()

    def handle_mission(self, msg):
        self.mission_server.handle(msg)

    # -- the mission as the protocol's server sees it (mission_protocol.MissionStore) --------
    def mission_count(self) -> int:
        return len(self.mission_items) + 1  # + home

    def mission_item(self, seq: int):
        if not 0 <= seq <= len(self.mission_items):
            return None
        return self.mission_items[seq - 1] if seq else self._home_item()

    def mission_current_seq(self) -> int:
        return self.mission_current + 1

    def mission_item_problem(self, item) -> int | None:
        if item.command != mavlink.MAV_CMD_NAV_WAYPOINT:
            self.status(f"mission refused: item {item.seq} command {item.command} (only NAV_WAYPOINT)",
                        mavlink.MAV_SEVERITY_WARNING)
            return mavlink.MAV_MISSION_UNSUPPORTED
        if link.item_to_local(item, self.cfg.origin) is None:
            return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
        return None

    def mission_uploaded(self, items: list) -> None:
        self._clear_mission()
        for item in items[1:]:  # seq 0 is home: the vehicle keeps its own, as ArduPilot
            n, e = link.item_to_local(item, self.cfg.origin)
            self._add_item(n, e, item.param2 if item.param2 > 0 else self.cfg.wp_radius, item)
        self._set_current(0)
        self.status(f"mission received: {len(self.mission)} waypoints")

    def mission_cleared(self) -> None:
        self._clear_mission()

    def mission_set_current(self, seq: int) -> None:
        index = self._index_of_seq(seq)
        if index is not None:
            self._set_current(index, skipped=True)

    def mission_status(self, text: str, severity: int) -> None:
        self.status(text, severity)

    def _clear_mission(self):
        self.mission, self.mission_items = [], []
        self.mission_current = 0
        self.reached, self.skipped = [], []
        self.mission_complete = False
        self._set_target_inputs()

    def _check_upload_timeout(self):
        self.mission_server.check_timeout()

    # -- plant ------------------------------------------------------------------------------
    def _thrust(self, out, h: float) -> tuple[float, float]:
        """(surge_cmd, yaw_cmd) for the next h seconds: zero when disarmed, in the pilot-input
        failsafe or paused; the pilot's MANUAL_CONTROL in MANUAL/STABILIZE/ALT_HOLD; the
        vehicle's own controller in GUIDED (the last setpoint, stop after ArduSub's 3 s without
        a velocity setpoint) and AUTO (to the current target at WPNAV_SPEED, in a straight line)."""
        if not self.armed or self.pilot_failsafe or self.paused:
            self.guided.reset()
            return 0.0, 0.0
        if self.mode in PILOT_MODES:
            return self.surge, self.yaw
        sp = None
        if self.mode == GUIDED:
            sp = self.setpoint
            if sp is not None and sp.expires and self.t - sp.t > GUIDED_TIMEOUT_S:
                self.setpoint = sp = None
                self.status("GUIDED: no setpoint for 3 s, stopping", mavlink.MAV_SEVERITY_WARNING)
        elif self.mode == AUTO and self.mission_current < len(self.mission):
            n, e, _ = self.mission[self.mission_current]
            sp = Setpoint(point=(n, e), speed=self.cfg.guided_speed, expires=False)
        return self.guided.command(sp or Setpoint(), out, h)

    def advance(self, h: float):
        """Step the FMU by h with the current command; check reach and collision. The vehicle's
        own controller (GUIDED, AUTO) runs at 10 Hz inside the step, as an autopilot's inner loop."""
        if self.armed and self._armed_wall is None:
            self._armed_wall = time.monotonic()  # the flight starts: the realtime factor counts from here
        own = self.mode in (GUIDED, AUTO)
        n_sub = max(1, int(round(h / 0.1))) if own else 1
        sub = round(h / n_sub, 9)
        out = self._last_out
        for _ in range(n_sub):
            surge, yaw = self._thrust(out, sub)
            self.surge_applied = surge
            self.plant.set_inputs(surge_cmd=surge, yaw_cmd=yaw)
            self.plant.step(sub)
            self.t = round(self.t + sub, 9)
            out = self.plant.outputs()
            self._last_out = out
            self._after_step(out)
        self.steps += 1
        return out

    def _after_step(self, out):
        self.distance += math.hypot(out["north"] - self.truth_n[-1], out["east"] - self.truth_e[-1])
        self.truth_n.append(out["north"])
        self.truth_e.append(out["east"])
        if out["collided"] and not self.collided:
            self.collided = True
            self.collision_t = self.t
            self.status(f"COLLISION at north {out['north']:.1f} east {out['east']:.1f}", mavlink.MAV_SEVERITY_EMERGENCY)
        if out["target_reached"] and self.mission and self.mission_current < len(self.mission):
            index = self.mission_current
            self.reached.append(index)
            self.conn.mav.mission_item_reached_send(index + 1)  # the target's mission seq (home is 0)
            self.status(f"reached waypoint {index + 1}/{len(self.mission)}")
            self._set_current(index + 1)
            if self.mission_current >= len(self.mission):
                self.mission_complete = True

    def check_pilot_timeout(self, now_wall):
        """ArduSub's pilot-input failsafe (failsafe_pilot_input_check): no MANUAL_CONTROL for
        FS_PILOT_TIMEOUT -> neutral controls, STATUSTEXT "Lost manual control" (CRITICAL), HEARTBEAT
        MAV_STATE_CRITICAL until input returns; FS_PILOT_INPUT 2 disarms as well, 0 turns it off."""
        action = self.cfg.pilot_input_action
        if not self.armed or self.pilot_failsafe or action == PILOT_INPUT_DISABLED:
            return
        last = getattr(self, "_manual_wall", None)
        if last is None:
            self._manual_wall = now_wall
            return
        if now_wall - last > self.cfg.pilot_timeout:
            self.pilot_failsafe = True
            self.pilot_failsafes += 1
            self.log(f"pilot input failsafe: no MANUAL_CONTROL for {self.cfg.pilot_timeout:g} s, thrust zero")
            link.statustext(self.conn, "Lost manual control", mavlink.MAV_SEVERITY_CRITICAL)
            self.send_heartbeat()
            self.send_slow()
            if action == PILOT_INPUT_DISARM:
                self._set_armed(False)

    # -- run --------------------------------------------------------------------------------
    def stop(self, *args):
        self._stop = True

    def run(self) -> dict:
        if hasattr(signal, "SIGTERM"):
            try:
                signal.signal(signal.SIGTERM, self.stop)
            except ValueError:
                pass  # not the main thread
        self.bearings = [float(self.plant.get(f"sonar_bearing_deg[{i}]")) for i in range(1, N_SONARS + 1)]
        self.log(f"{self.scenario.name}: vehicle {self.cfg.sysid}:{self.cfg.compid} on {self.cfg.connect}, "
                 f"{'real time' if self.cfg.realtime else 'lockstep'}, {len(self.mission)} waypoints"
                 f"{', signed' if self.signing else ''}")
        t_wall0 = time.monotonic()
        try:
            if self.cfg.realtime:
                self._run_realtime()
            else:
                self._run_lockstep()
        except KeyboardInterrupt:
            pass
        finally:
            wall = time.monotonic() - t_wall0
            result = self.result(wall)
            if self.cfg.result_json:
                Path(self.cfg.result_json).parent.mkdir(parents=True, exist_ok=True)
                Path(self.cfg.result_json).write_text(json.dumps(result))
            self.close()
        return result

    def _done(self) -> bool:
        if self._stop:
            return True
        if self.cfg.max_time is not None and self.t >= self.cfg.max_time:
            return True
        if self.cfg.idle_timeout and time.monotonic() - self.last_rx_wall > self.cfg.idle_timeout:
            self.log(f"no message for {self.cfg.idle_timeout:.0f} s: exiting")
            return True
        return False

    def _send_frame(self, out):
        with self.batch:
            self.send_periodic(self.t)
            self.send_nav(out)
            self.send_sonar_and_global(out)
            self.send_frame_end()

    def _run_lockstep(self):
        out = self.plant.outputs()
        self._send_frame(out)
        last_send = time.monotonic()
        last_hb_wall = last_send

        def step():  # one frame per command tagged for it, in the order the commands came
            nonlocal out, last_send
            out = self.advance(self.cfg.step)
            self._send_frame(out)
            last_send = time.monotonic()

        while not self._done():
            link.wait_readable([self.conn], 0.02)
            sent = last_send
            self.pump(on_command=step)
            self._check_upload_timeout()
            if last_send != sent:
                continue
            now = time.monotonic()
            if now - last_send > self.cfg.wait_timeout:  # nobody commanded this frame: send it again
                with self.batch:
                    if now - last_hb_wall > 1.0:
                        self.send_heartbeat()
                        self.send_slow()
                        self.send_home()
                        last_hb_wall = now
                    self.send_nav(out)
                    self.send_sonar_and_global(out)
                    self.send_frame_end()
                last_send = now

    def _run_realtime(self):
        dt = self.cfg.telemetry_period
        n_sub = max(1, int(round(0.5 / dt)))
        t0 = time.monotonic()
        k = 0
        out = self.plant.outputs()
        self._send_frame(out)
        while not self._done():
            k += 1
            deadline = t0 + k * dt
            while True:
                now = time.monotonic()
                if now >= deadline:
                    break
                link.wait_readable([self.conn], min(deadline - now, 0.02))
                self.pump()
            self.pump()
            self._check_upload_timeout()
            self.check_pilot_timeout(time.monotonic())
            out = self.advance(dt)
            with self.batch:
                self.send_periodic(self.t)
                self.send_nav(out)
                if k % n_sub == 0:
                    self.send_sonar_and_global(out)
                self.send_frame_end()
            behind = time.monotonic() - (t0 + k * dt)
            if behind > 5 * dt:  # far behind (suspended?): do not catch up in a burst
                t0 += behind
        return

    def result(self, wall: float) -> dict:
        flight_wall = flight_t = None
        if self._armed_wall is not None:
            end_wall = getattr(self, "_disarmed_wall", None) or time.monotonic()
            flight_wall = end_wall - self._armed_wall
            flight_t = (getattr(self, "_disarmed_t", None) or self.t) - (self._armed_t or 0.0)
        return {
            "flight_s": flight_t,
            "flight_wall_s": flight_wall,
            "flight_realtime_factor": flight_t / flight_wall if flight_wall else None,
            "scenario": self.scenario.name,
            "time_s": self.t,
            "wall_s": wall,
            "realtime_factor": self.t / wall if wall > 0 else None,
            "steps": self.steps,
            "frames": self.frames,
            "targets_total": len(self.mission),
            "targets_reached": len(self.reached),
            "reached": self.reached,
            "skipped": self.skipped,
            "mission_complete": self.mission_complete,
            "collided": self.collided,
            "collision_t": self.collision_t,
            "distance_m": self.distance,
            "manual_control": self.manual_count,
            "receive_errors": self.conn.mav.total_receive_errors,
            "manual_control_ignored": self.manual_ignored,
            "rc_overrides": self.rc_overrides,
            "pilot_failsafes": self.pilot_failsafes,
            "refused": dict(self.refused),
            "handler_errors": self.handler_errors,
            "commands": {str(k): v for k, v in self.commands.items()},
            "signing": self.signing.as_dict(self.conn) if self.signing else None,
            "trajectory": {"north": self.truth_n, "east": self.truth_e},
        }

    def close(self):
        try:
            self.conn.close()
        except Exception:
            pass
        try:
            self.plant.close()
        except Exception:
            pass
        if self._tmpdir is not None:
            self._tmpdir.cleanup()
            self._tmpdir = None
