"""The onboard controller: the 2 Hz loop between the vehicle's sensors and its thrusters.

    mapless controller --connect udpin:0.0.0.0:14551 [--policy FILE] [--mission FILE] [--rate HZ]

Start-up: load and check the policy (refused before anything moves), connect, wait for the
vehicle's HEARTBEAT, get the mission (--mission FILE, or download it from the vehicle with the
mission protocol, and its fence as the navigation layer's operating area: mavlink/fence.py),
set MANUAL mode, arm, then every tick:

    INS samples -> Kalman filter (every sample, as it arrives) -> estimate
    mission: reach detection on the estimate, next target
    observation (controller.contract.build_observation, the code training uses)
    failsafes (stale data, lost link, NaN / out of range) -> zero thrust, STATUSTEXT, log
    ONNX policy -> action -> MANUAL_CONTROL (x = surge, r = yaw, -1000..1000, z = 500 neutral)

MANUAL_CONTROL goes out every tick, changed or not (ArduSub's pilot-input failsafe wants a
steady stream). The vehicle's messages are forwarded to --gcs with the controller's own
status, and everything sent and received is written to a .tlog.

In real time the loop's clock starts just after a sonar frame arrives (the sonars are sampled
at the control rate), so every tick uses a fresh sample; the deadlines are absolute from there.
In lockstep (SITL) the loop ticks on the vehicle's simulated frames instead of the monotonic
clock: the vehicle advances one control step per command, so the run is as fast as both ends.
"""
from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mapless.controller.autonomy import build_autonomy
from mapless.controller.contract import (CONTROL_PERIOD_S, CONTROLLER_INPUTS, N_SONARS, add_optional_inputs,
                                        observation_problems)
from mapless.controller.current_estimate import CurrentEstimator
from mapless.controller.failsafe import Failsafe, FailsafeConfig, VehicleFailsafe, check_ages, ins_problems
from mapless.controller.filter import NavFilter, NavFilterConfig, ins_measurement
from mapless.controller.loop import FixedRateLoop, LoopStats, TickRecord
from mapless.controller.gcs_links import GcsLinks, param_name, takes_vehicle_away
from mapless.controller.ground_station import GroundStation
from mapless.controller.guided import VelocitySetpoints
from mapless.controller.mission import Home, Mission
from mapless.controller.mission_files import load_mission_file, mission_from_items
from mapless.controller.navigation.grid import OPEN_EXTENT_M
from mapless.controller.policy import load_policy
from mapless.errors import UserError
from mapless.mavlink import fence, link, mission_protocol, wire
from mapless.mavlink.link import ARDUSUB_MODES, MODE_NAMES, LocalOrigin, mavlink, statustext
from mapless.signals import Stopped, StopSignals

log = logging.getLogger(__name__)

@dataclass
class ControllerConfig:
    connect: str = "udpin:0.0.0.0:14551"
    policy: str | None = None
    mission: str | None = None
    rate: float = 1.0 / CONTROL_PERIOD_S
    baud: int | None = None
    sysid: int | None = None  # None: the vehicle's (target_system): a companion computer is a component of its system
    compid: int = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
    target_system: int = 1
    target_component: int = 1
    signing_key: bytes | None = None
    gcs: list[str] | str | None = None  # ground-station endpoints (controller/gcs_links.py)
    gcs_takeover_params: bool = False  # forward a ground station's SYSID_MYGCS & co. writes (gcs_links.TAKEOVER_PARAMS)
    tlog: str | None = None
    lockstep: bool = False
    sensor_timeout: float = 1.5
    link_timeout: float = 1.0
    exit_when_done: bool = False
    max_time: float | None = None  # controller-clock seconds of flying, then stop
    heartbeat_wait: float = 30.0
    max_steps_per_target: int | None = None
    abort_on_collision: bool = True
    json_out: str | None = None
    quiet: bool = False
    filter: NavFilterConfig = field(default_factory=NavFilterConfig)
    sonar_id_base: int = 1  # DISTANCE_SENSOR.id of sonar 1 (the plant-server: 1; ArduSub: rangefinder instance, 0)
    timing_csv: str | None = None  # per-tick timing records, written at the end
    mode: str = "MANUAL"  # ArduSub flight mode to fly in (MANUAL; ALT_HOLD to let the autopilot hold depth)
    request_streams: bool = True  # SET_MESSAGE_INTERVAL for what the loop needs (ArduSub streams)
    status_period: float = 1.0  # wall seconds between status messages to the ground station
    route: bool = True  # fly through the route planner (controller/routing.py): a way out of dead ends
    route_set: dict = field(default_factory=dict)  # ... with these of its parameters changed (RouteConfig)
    navigation: str = "routing"  # the navigation layer: "routing" (controller/routing.py) or "stack" (controller/navigation/)
    command: str = "manual"  # "manual": MANUAL_CONTROL; "guided": velocity setpoints in GUIDED (controller/guided.py)
    start: str = "mission"  # "mission": fly a mission as soon as there is one; "command": wait for AUTO, MISSION_START or a GUIDED target
    override_timeout: float = 3.0  # s without pilot input before a pilot override hands back (ArduPilot's RC_OVERRIDE_TIME)


def _rss_mb() -> float | None:
    """Peak resident memory of this process (MB)."""
    try:
        import resource
        import sys

        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        return peak / (1024.0 * 1024.0) if sys.platform == "darwin" else peak / 1024.0
    except Exception:
        return None


class VehicleState:
    """What the controller knows from the vehicle's messages."""

    def __init__(self):
        self.heartbeat_wall = None
        self.armed = False
        self.mode = None
        self.rx_wall = None  # wall (monotonic) time of the last message from the vehicle
        self.att = None  # (ms, yaw, yawspeed)
        self.pos = None  # (ms, x, y, vx, vy)
        self.last_ins_ms = None
        self.ins_t = None  # vehicle time (s) of the last INS sample
        self.ins_rx = None  # monotonic time it arrived
        self.ins_z = None
        self.ins_problem = None  # what was wrong with the last INS sample (NaN, out of range)
        self.sonar = np.full(N_SONARS, np.nan)
        self.sonar_ms = np.full(N_SONARS, -1, dtype=np.int64)
        self.sonar_rx = np.full(N_SONARS, np.nan)
        self.origin = None  # (lat, lon, alt)
        self.home = None  # mission.Home from HOME_POSITION: places geographic targets
        self.frame_ms = None  # last SYSTEM_TIME (end of a telemetry frame)
        self.frame_unix = None
        self.frame_new = False
        self.mission_total = None
        self.mission_seq = None
        self.mission_state = None
        self.reached = []
        self.collision = None


class Controller:
    def __init__(self, cfg: ControllerConfig):
        self.cfg = cfg
        if cfg.sysid is None:
            cfg.sysid = cfg.target_system  # MAVProxy and QGC show a component of the vehicle's own system
        # the policy first: a wrong model is refused before a connection is even opened
        self.policy = load_policy(cfg.policy, supplies=CONTROLLER_INPUTS)

        if cfg.mode not in ARDUSUB_MODES:
            raise UserError(f"--mode {cfg.mode}: not an ArduSub mode ({', '.join(ARDUSUB_MODES)})")
        self._mode_number = ARDUSUB_MODES[cfg.mode]
        if cfg.command not in ("manual", "guided") or (cfg.command == "guided") != (cfg.mode == "GUIDED"):
            raise UserError(f"--command {cfg.command} with mode {cfg.mode}: velocity setpoints (guided) go with "
                            "mode GUIDED, MANUAL_CONTROL (manual) with MANUAL, STABILIZE or ALT_HOLD")
        if cfg.start not in ("mission", "command"):
            raise UserError(f"--start {cfg.start}: expected mission or command")
        self._period_note = None
        try:
            trained = float(self.policy.metadata.get("mapless.control_period_s", "nan"))
            if math.isfinite(trained) and abs(trained - 1.0 / cfg.rate) > 1e-6:
                self._period_note = (f"note: the policy was trained for a {trained:g} s step, the loop runs at "
                                     f"{cfg.rate:g} Hz ({1.0 / cfg.rate:g} s)")
        except ValueError:
            pass
        self.mission = load_mission_file(cfg.mission) if cfg.mission else Mission()
        self.mission_from_file = bool(cfg.mission)
        # the operating area's origin and extent, as the --json summary reports it (download_fence)
        self.fence_report = {"source": "file" if cfg.mission else None,
                             "box": list(self.mission.fence) if self.mission.fence is not None else None}
        if cfg.max_steps_per_target and not self.mission.max_steps_per_target:
            self.mission.max_steps_per_target = cfg.max_steps_per_target
        self.filter = NavFilter(cfg.filter)
        self.current_estimate = CurrentEstimator()  # the water current, from every INS sample and command
        # the decision tick around the policy (controller/autonomy.py), built as `mapless eval`
        # builds it; its one vehicle's route planner is self.router, or its navigation stack
        # self.nav_stack (both None: flown straight at the target). The stack's safety filter
        # takes self.current_estimate each tick, where `mapless eval` gives it the scenario's current.
        try:
            self.autonomy = build_autonomy(cfg.route_set if cfg.route else None, fence=self.mission.fence,
                                           navigation=cfg.navigation)
        except ValueError as e:
            raise UserError(f"--nav {cfg.navigation}: {e}") from None
        navigator = self.autonomy.navigators[0] if self.autonomy.routed else None
        stacked = cfg.route and cfg.navigation == "stack"
        self.router = None if stacked else navigator
        self.nav_stack = navigator if stacked else None
        self._nav_reported = 0  # the stack's transitions already sent as STATUSTEXT
        self.failsafe = Failsafe(FailsafeConfig(cfg.sensor_timeout, cfg.link_timeout))
        self.vehicle_fs = VehicleFailsafe(cfg.sysid)  # the vehicle's own failsafes: it ignores us
        self.v = VehicleState()
        self.events: list[dict] = []
        self.conn = None
        self.gcs = None
        self.tlog = None
        self.rx_count = 0
        self.tx_count = 0
        self.last_action = np.zeros(2, dtype=np.float32)
        self.last_cmd = (0, 0)
        self.last_cmd_wall = 0.0
        self.armed_by_us = False
        self.need_download = not self.mission_from_file
        self._last_download_try = -1e9
        self._last_arm_try = -1e9
        self._next_hb = 0.0
        self._next_status = 0.0
        self.reasons = {}
        self.loop_stats = LoopStats(1.0 / cfg.rate)
        self.t_start = None
        self.signing = None
        self._pending_acks = {}
        self.commanded_current = None
        self._mission_rx = None  # collects mission-protocol replies while downloading
        self._filter_s = 0.0  # filter time spent on INS samples since the last tick
        self.takeover_refused = 0  # ground-station writes of SYSID_MYGCS & co. not passed on
        self._loop = None  # the fixed-rate loop (real time), once it runs: _hold_stream keeps its deadlines
        self.stop_signals = StopSignals(deferred=True)  # SIGTERM / SIGINT: raised at the next pump
        self.stopped_by = None  # the signal's name, when one stopped the run
        self.setpoints = None  # GUIDED velocity setpoints (controller/guided.py), with --command guided
        self.need_mode = False  # a ground station asked for AUTO / GUIDED: the vehicle back into our mode

        self.station = GroundStation(self, cfg.start, cfg.override_timeout)  # GUIDED, AUTO, pause, the pilot
        self.station.hold_initial()

    # -- logging ----------------------------------------------------------------------------
    def now(self) -> float:
        """The controller clock: monotonic, or the vehicle's simulated time in lockstep."""
        if self.cfg.lockstep:
            return (self.v.frame_ms or 0) / 1000.0
        return time.monotonic()

    def clock_since_start(self) -> float:
        return self.now() - self.t_start if self.t_start is not None else 0.0

    def log(self, text: str, status: bool = False, severity: int | None = None) -> None:
        t = self.clock_since_start()
        self.events.append({"t": round(t, 3), "wall": time.time(), "text": text})
        if not self.cfg.quiet:
            log.info("[controller t=%8.1fs] %s", t, text)
        if status and self.conn is not None:

            sev = mavlink.MAV_SEVERITY_INFO if severity is None else severity
            statustext(self.conn, text, sev)
            if self.gcs is not None:
                statustext(self.gcs, text, sev)

    # -- link -------------------------------------------------------------------------------
    def _tlog_time(self) -> float:
        if self.cfg.lockstep and self.v.frame_unix is not None:
            return self.v.frame_unix
        return time.time()

    def open(self) -> None:

        self.conn = link.connect(self.cfg.connect, self.cfg.sysid, self.cfg.compid, self.cfg.baud)
        if self.cfg.signing_key:
            self.signing = link.enable_signing(self.conn, self.cfg.signing_key)
        urls = [self.cfg.gcs] if isinstance(self.cfg.gcs, str) else list(self.cfg.gcs or [])
        if urls:

            self.gcs = GcsLinks(urls, self.cfg.sysid, self.cfg.compid)
            self.gcs_batch = link.Batch(self.gcs)
        if self.cfg.tlog:
            self.tlog = link.Tlog(self.cfg.tlog, clock=self._tlog_time)
        # every message we send goes to the tlog too
        mav = self.conn.mav
        orig_send = mav.send

        def send(msg, force_mavlink1=False):
            orig_send(msg, force_mavlink1=force_mavlink1)
            self.tx_count += 1
            if self.tlog is not None:
                self.tlog.write(msg.get_msgbuf())

        mav.send = send
        self.batch = link.Batch(self.conn)  # the tag and MANUAL_CONTROL in one datagram
        if self.cfg.command == "guided":

            self.setpoints = VelocitySetpoints(self.conn, self.cfg.target_system, self.cfg.target_component)

    def pump(self, timeout: float = 0.0) -> int:


        self.stop_signals.check()  # a stop request ends the loop here, between messages
        if timeout > 0:
            link.wait_readable([self.conn] + (self.gcs.conns if self.gcs is not None else []), timeout)
        msgs = link.recv_messages(self.conn)
        if self.gcs is not None and msgs:
            with self.gcs_batch:  # the forwarded telemetry in as few datagrams as it fits
                for msg in msgs:
                    self._handle(msg)
        else:
            for msg in msgs:
                self._handle(msg)
        n = len(msgs)
        if self.gcs is not None:
            # the ground station's messages go on to the vehicle (as a companion computer's router
            # does: mission upload, commands, parameter requests), except the pilot input, which is ours
            for _, msg in self.gcs.receive():
                kind = msg.get_type()
                if kind != "BAD_DATA" and self.station.handle(msg):  # GUIDED, AUTO, pause, the pilot's input
                    if self.tlog is not None:
                        self.tlog.write(msg.get_msgbuf())
                    continue
                if kind in ("BAD_DATA", "MANUAL_CONTROL", "RC_CHANNELS_OVERRIDE"):
                    continue
                if (getattr(msg, "target_system", None) == self.cfg.sysid
                        and getattr(msg, "target_component", None) == self.cfg.compid):
                    continue  # addressed to us (the vehicle is the same system, component target_component)
                if not self.cfg.gcs_takeover_params and takes_vehicle_away(msg):
                    self._refuse_takeover(msg)
                    continue
                buf = msg.get_msgbuf()
                self.conn.write(buf)
                if self.tlog is not None:
                    self.tlog.write(buf)
        self._periodic()
        return n

    def _refuse_takeover(self, msg) -> None:
        """A ground station's write of SYSID_MYGCS & co. (gcs_links.TAKEOVER_PARAMS) is not passed on:
        it is read instead, so the ground station gets the value in force, and told why."""

        name = param_name(msg)
        self.takeover_refused += 1
        self.conn.mav.param_request_read_send(self.cfg.target_system, self.cfg.target_component, name.encode(), -1)
        text = f"refused PARAM_SET {name}: it takes the vehicle from the controller (--gcs-takeover-params)"
        self.log(text)

        statustext(self.gcs, text, mavlink.MAV_SEVERITY_WARNING)

    def _periodic(self) -> None:

        wall = time.monotonic()
        if wall >= self._next_hb:
            self._next_hb = wall + 1.0
            state = mavlink.MAV_STATE_CRITICAL if self.failsafe.engaged else mavlink.MAV_STATE_ACTIVE
            self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, state)
            if self.gcs is not None:
                self.gcs.mav.heartbeat_send(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                            state)
        if self.gcs is not None and wall >= self._next_status:
            self._next_status = wall + self.cfg.status_period
            self._send_status()
        self.station.periodic(wall)
        if self.setpoints is not None and self.armed_by_us and self.setpoints.resend_due(wall):
            # 4 Hz between the 2 Hz decisions: ArduSub's 3 s GUIDED timeout, PX4's 2 Hz offboard rule
            self.setpoints.resend(int(self.clock_since_start() * 1000), wall)
        # link loss between ticks: engage at once, not at the next tick
        if self.t_start is not None and self.v.rx_wall is not None and "link" not in self.failsafe.active:
            if wall - self.v.rx_wall > self.cfg.link_timeout:
                reasons = dict(self.failsafe.active)
                reasons["link"] = f"link lost (vehicle silent {wall - self.v.rx_wall:.1f} s)"
                self._failsafe_events(self.failsafe.update(self.clock_since_start(), reasons))
                self._send_manual(0.0, 0.0)

    def _send_status(self) -> None:
        s = self.loop_stats
        recs = s.records[-20:]
        ms = int(self.clock_since_start() * 1000) & 0xFFFFFFFF
        nav = self.router if self.router is not None else self.nav_stack
        values = {
            "loop_hz": ((len(recs) - 1) / (recs[-1].t - recs[0].t)) if len(recs) > 1 and recs[-1].t > recs[0].t else 0.0,
            "overruns": float(s.overruns),
            "infer_ms": float(np.median([r.inference_s for r in recs]) * 1000) if recs else 0.0,
            "target": float(self.mission.index + 1 if self.mission.active else 0),
            "reached": float(len(self.mission.reached)),
            "dist_m": float(self._target_distance()),
            "failsafe": float(len(self.failsafe.active)),
            "task": float(self.station.mode_number),  # ArduSub's numbers: 3 AUTO, 4 GUIDED, 19 the pilot's / holding
            # 0: flying at the target, 1: at a route's subgoal, 2: the tracker flies the route; -1: no planner
            "route": (2.0 if nav.tracking else float(nav.using_route)) if nav is not None else -1.0,
            "cur_n": self.current_estimate.current()[0],  # the current's estimate, m/s north
            "cur_e": self.current_estimate.current()[1],  # and east
        }
        for name, value in values.items():
            self.gcs.mav.named_value_float_send(ms, name.encode(), value if math.isfinite(value) else -1.0)
        if self.nav_stack is not None:
            self.gcs.mav.named_value_int_send(ms, b"NAV_STATE", int(self.nav_stack.state))

    def _forget(self) -> None:
        """Mission start or a failsafe: the recurrent policy's state and the route planner's
        obstacle memory start afresh."""
        self.policy.reset_state()
        self.autonomy.start(fence=self.mission.fence)
        self._nav_reported = 0  # a fresh behaviour log

    def _target_distance(self) -> float:
        if not self.filter.initialised or not self.mission.active:
            return float("nan")
        x = self.filter.estimate()
        return self.mission.distance(x[0], x[1])

    def _handle(self, msg) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            return
        if msg.get_srcSystem() != self.cfg.target_system:
            return
        if msg.get_srcComponent() != self.cfg.target_component:
            # another component of the vehicle's system (a camera, a gimbal) goes on to the ground
            # station; our own messages echoed by a router are dropped: neither is the autopilot
            if msg.get_srcComponent() != self.cfg.compid and self.gcs is not None:
                self.gcs_batch.write(msg.get_msgbuf())
            return
        wall = time.monotonic()
        self.v.rx_wall = wall
        self.rx_count += 1
        buf = msg.get_msgbuf()
        if self.tlog is not None:
            self.tlog.write(buf)
        if self.gcs is not None:
            self.gcs_batch.write(buf)
        v = self.v
        if kind == "HEARTBEAT":
            if msg.get_srcComponent() != self.cfg.target_component:
                return

            v.heartbeat_wall = wall
            v.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            v.mode = msg.custom_mode
            self.vehicle_fs.heartbeat(msg.system_status, wall)
        elif kind == "SYS_STATUS":
            self.vehicle_fs.sys_status(msg.onboard_control_sensors_present, msg.onboard_control_sensors_enabled,
                                       msg.onboard_control_sensors_health)
        elif kind == "PARAM_VALUE":

            self.vehicle_fs.param(param_name(msg), msg.param_value)
        elif kind == "ATTITUDE":
            v.att = (msg.time_boot_ms, msg.yaw, msg.yawspeed)
        elif kind == "LOCAL_POSITION_NED":
            v.pos = (msg.time_boot_ms, msg.x, msg.y, msg.vx, msg.vy)
            self._ins_sample(wall)
        elif kind == "DISTANCE_SENSOR":
            i = msg.id - self.cfg.sonar_id_base
            if 0 <= i < N_SONARS:
                v.sonar[i] = wire.sonar_m(msg.current_distance, msg.max_distance)  # no echo: the maximum range
                v.sonar_ms[i] = msg.time_boot_ms
                v.sonar_rx[i] = wall
        elif kind == "SYSTEM_TIME":
            v.frame_ms = msg.time_boot_ms
            v.frame_unix = msg.time_unix_usec / 1e6
            v.frame_new = True
        elif kind == "HOME_POSITION":

            v.home = Home.from_message(msg) or v.home
        elif kind == "GPS_GLOBAL_ORIGIN":
            v.origin = (msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0)
        elif kind == "MISSION_CURRENT":
            if not self.mission_from_file and v.mission_total is not None:
                changed = (msg.total != v.mission_total  # a new mission on the vehicle
                           or (msg.seq == 0 and v.mission_seq not in (None, 0))  # restarted
                           or (v.mission_state == 5 and msg.mission_state in (2, 3)))  # complete -> new
                if changed:
                    self.need_download = True
            if (self.mission.state == "idle" and msg.total > 0 and not self.mission_from_file
                    and self.station.auto_mission is None):
                self.need_download = True
            v.mission_total, v.mission_seq, v.mission_state = msg.total, msg.seq, msg.mission_state
            # the vehicle moved past our target (it saw the arrival; its MISSION_ITEM_REACHED may be lost)
            if self.mission.active and self.mission.source == "vehicle" and msg.total == self.mission.total:
                passed = self.mission.total if msg.mission_state == 5 else self.mission.index_of(msg.seq)  # 5: COMPLETE
                while self.mission.active and passed is not None and passed > self.mission.index:
                    text = self.mission.mark_reached(self.mission.index, by="vehicle")
                    if text:
                        self.log(text, status=True)
        elif kind == "MISSION_ITEM_REACHED":
            v.reached.append(msg.seq)
            index = self.mission.index_of(msg.seq) if self.mission.source != "guided" else None
            text = self.mission.mark_reached(index, by="vehicle") if index is not None else ""
            if text:
                self.log(text, status=True)
        elif kind == "STATUSTEXT":
            text = msg.text
            self.vehicle_fs.statustext(msg.severity, text, wall)
            if msg.severity <= 2 and "COLLISION" in text.upper():
                v.collision = text
                if self.cfg.abort_on_collision and self.mission.active:
                    self.log(self.mission.abort(f"vehicle reports: {text}"), status=True)
        elif kind == "COMMAND_ACK":
            self._pending_acks[msg.command] = msg.result
        elif kind in ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ACK"):
            if self._mission_rx is not None:
                self._mission_rx.append(msg)

    def _ins_sample(self, wall: float) -> None:
        """One INS sample per LOCAL_POSITION_NED, with the latest ATTITUDE (filter.ins_measurement)."""
        v = self.v
        if v.att is None or v.pos is None or v.pos[0] == v.last_ins_ms:
            return
        z = ins_measurement(v.pos, v.att)
        if z is None:
            return
        ms = v.pos[0]
        v.last_ins_ms = ms
        problem = ins_problems(z)
        if problem:
            v.ins_problem = problem  # not used: the failsafe holds thrust at zero until good data returns
            return
        v.ins_problem = None
        v.ins_t = ms / 1000.0
        v.ins_rx = wall
        v.ins_z = z
        t0 = time.perf_counter()
        self.filter.update(v.ins_t, z)
        self.current_estimate.update(v.ins_t, z)
        self._filter_s += time.perf_counter() - t0

    # -- commands ---------------------------------------------------------------------------
    def command(self, cmd: int, params=(0, 0, 0, 0, 0, 0, 0), timeout: float = 1.0, tries: int = 3) -> int | None:
        """COMMAND_LONG with retries; returns the COMMAND_ACK result, or None without one."""
        for attempt in range(tries):
            self._pending_acks.pop(cmd, None)
            self.conn.mav.command_long_send(self.cfg.target_system, self.cfg.target_component, cmd, attempt, *params)
            end = time.monotonic() + timeout
            while time.monotonic() < end:
                self.pump(0.02)
                self._hold_stream()
                if cmd in self._pending_acks:
                    return self._pending_acks.pop(cmd)
        return None

    def wait_vehicle(self) -> None:
        end = time.monotonic() + self.cfg.heartbeat_wait
        self.log(f"waiting for the vehicle {self.cfg.target_system}:{self.cfg.target_component} on {self.cfg.connect}")
        while self.v.heartbeat_wall is None:
            if time.monotonic() > end:
                raise UserError(f"no HEARTBEAT from system {self.cfg.target_system} component "
                                f"{self.cfg.target_component} on {self.cfg.connect} within {self.cfg.heartbeat_wait:g} s "
                                "(is the vehicle running, the URL right, the signing key the same?)")
            self.pump(0.05)

        self.log(f"vehicle found: mode {MODE_NAMES.get(self.v.mode, self.v.mode)}, "
                 f"{'armed' if self.v.armed else 'disarmed'}")
        # whose MANUAL_CONTROL it takes (ArduSub: SYSID_MYGCS); the answer, if any, is read in _handle
        self.conn.mav.param_request_read_send(self.cfg.target_system, self.cfg.target_component, b"SYSID_MYGCS", -1)

    def _mission_reply(self, pred, seconds: float):
        """The first mission-protocol message from the vehicle that satisfies `pred` within
        `seconds` (None if none came), the loop's duties kept meanwhile (download's wait_for)."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.pump(0.02)
            self._hold_stream()
            for i, m in enumerate(self._mission_rx):
                if pred(m):
                    del self._mission_rx[: i + 1]
                    return m
        return None

    def _download(self, mission_type: int, timeout: float = 1.0):
        """The vehicle's plan of that type: the asking end of the mission protocol
        (mavlink/mission_protocol.py): items, Refused, or None without an answer."""
        self._mission_rx = []
        try:
            return mission_protocol.download(self.conn, (self.cfg.target_system, self.cfg.target_component),
                                             self._mission_reply, timeout, mission_type=mission_type)
        finally:
            self._mission_rx = None

    def download_mission(self, timeout: float = 1.0) -> Mission | None:
        """The vehicle's mission (MISSION_REQUEST_LIST ... MISSION_ACK) and, when it has targets,
        its fence as the navigation layer's operating area; None if the mission's download fails."""

        items = self._download(mission_protocol.MISSION, timeout)
        if not isinstance(items, list):
            return None

        try:  # seq 0 is the home (ArduPilot, QGC, MAVProxy), not a target; global items wait for HOME_POSITION
            m = mission_from_items(items, "vehicle")
        except UserError as exc:
            self.log(f"the vehicle's mission is refused: {exc}", status=True, severity=mavlink.MAV_SEVERITY_WARNING)
            return Mission()
        m.max_steps_per_target = self.cfg.max_steps_per_target
        if m.needs_home:
            self.station.place(m)  # at the vehicle's HOME_POSITION now, or asked for and placed before flying
        if m.total:
            m.fence = self.download_fence()
        return m

    def download_fence(self) -> tuple[float, float, float, float] | None:
        """The vehicle's fence (MAV_MISSION_TYPE_FENCE) as the navigation layer's box, or None: no
        fence, one the layer cannot take (mavlink/fence.py says which), or a vehicle that refuses
        the type or does not answer for it (then it is not asked again). Logged, and the --json
        summary's "fence"."""

        if self.fence_report.get("answer") in ("refused", "no answer"):
            return None
        got = self._download(mission_protocol.FENCE)
        if isinstance(got, list):
            # the layer's grid spans its fence: one larger than its open grid would cost more than flying without
            # (a 1000 m square: about 300 MB traced, grid, costmap and D* Lite, measured in the stack)
            result = fence.navigation_fence(got, self._local_frame() if got else None, OPEN_EXTENT_M ** 2)
        elif got is None:
            result = fence.NavigationFence(None, "the vehicle does not answer for its fence: flying without one",
                                           answer="no answer")
        else:
            result = fence.NavigationFence(None, f"the vehicle refuses the fence (MISSION_ACK result {got.result}): "
                                                 "flying without one", answer="refused")
        self.fence_report = result.report()
        unused = result.box is None and result.items > 0
        self.log(result.text, status=result.items > 0,
                 severity=mavlink.MAV_SEVERITY_WARNING if unused else mavlink.MAV_SEVERITY_INFO)
        return result.box

    def _local_frame(self):
        """(lat, lon) -> (north, east) in the vehicle's local frame: from its GPS_GLOBAL_ORIGIN (the
        origin of ArduPilot's LOCAL_POSITION_NED), asked for when not heard yet, else from its
        HOME_POSITION (whose x, y are the home's local position); None when neither is known."""

        if self.v.origin is None:
            self.command(mavlink.MAV_CMD_REQUEST_MESSAGE, (mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, 0, 0, 0, 0, 0, 0),
                         timeout=0.5, tries=1)
            end = time.monotonic() + 0.3  # the message follows its COMMAND_ACK
            while self.v.origin is None and time.monotonic() < end:
                self.pump(0.02)
                self._hold_stream()
        if self.v.origin is not None:
            return LocalOrigin(self.v.origin[0], self.v.origin[1]).to_local
        return self.v.home.to_local if self.v.home is not None else None

    # -- the loop ---------------------------------------------------------------------------
    def _send_manual(self, surge: float, yaw: float, z: int = 500) -> None:
        """The command: MANUAL_CONTROL, or with --command guided the GUIDED velocity setpoint."""
        x, r = wire.stick(surge), wire.stick(yaw)
        with self.batch:
            if self.cfg.lockstep and self.v.frame_ms is not None:
                self.conn.mav.named_value_int_send(self.v.frame_ms & 0xFFFFFFFF, b"lockstep", int(self.v.frame_ms))
            if self.nav_stack is not None:
                # the behaviour's state (NavState's value) with each command, in the tlog beside it
                ms = int(self.clock_since_start() * 1000) & 0xFFFFFFFF
                self.conn.mav.named_value_int_send(ms, b"NAV_STATE", int(self.nav_stack.state))
            if self.setpoints is not None:
                self.setpoints.send(surge, yaw, int(self.clock_since_start() * 1000), time.monotonic())
            else:
                self.conn.mav.manual_control_send(self.cfg.target_system, x, 0, int(max(0, min(1000, z))), r, 0)
        self.last_cmd = (x, r)
        # what the thrusters do from now on (nothing while disarmed), for the current's estimate
        self.current_estimate.command_sent(x, r, self.v.armed)
        self.last_cmd_wall = time.monotonic()

    def _hold_stream(self) -> None:
        """Inside an exchange that waits for the vehicle (a command's acknowledgement, the mission
        download, the disarm at the end), the loop's deadlines still get their MANUAL_CONTROL,
        with zero thrust: no control slot goes empty on the wire, and the autopilot's pilot-input
        failsafe never sees a gap that the exchange made."""
        loop = self._loop
        if loop is None or loop.t0 is None or self.conn is None or loop.clock() < loop.deadline():
            return
        t0 = time.perf_counter()
        self._send_manual(0.0, 0.0)
        send_s = time.perf_counter() - t0
        self.loop_stats.add(TickRecord(loop.k, self.now(), loop.clock() - loop.deadline(), float("nan"), 0.0, 0.0,
                                       send_s, send_s, held=True))
        loop.end_tick()

    def _failsafe_events(self, events) -> None:

        for kind, text in events:
            sev = mavlink.MAV_SEVERITY_CRITICAL if kind == "engaged" else mavlink.MAV_SEVERITY_NOTICE
            self.log(text, status=True, severity=sev)

    def tick(self, k: int, lateness: float) -> None:
        t_work0 = time.perf_counter()
        cfg, v = self.cfg, self.v
        now = self.now()
        wall = time.monotonic()
        if cfg.lockstep:
            ins_t, sonar_t = v.ins_t, (float(v.sonar_ms.min()) / 1000.0 if v.sonar_ms.min() >= 0 else None)
            # the sonar is sampled at 2 Hz and held: its timestamp is the sample's time
        else:
            ins_t = v.ins_rx
            sonar_t = float(np.nanmin(v.sonar_rx)) if not np.any(np.isnan(v.sonar_rx)) else None
        reasons = check_ages(now, ins_t, sonar_t, v.rx_wall, wall, self.failsafe.config)
        reasons.update(self.vehicle_fs.reasons())
        if v.ins_problem:
            reasons["ins_values"] = v.ins_problem
        if self.armed_by_us and v.mode is not None and v.mode != self._mode_number:

            # someone (the pilot, an autopilot failsafe) changed the mode: theirs wins, we hold zero
            reasons["mode"] = f"vehicle in mode {MODE_NAMES.get(v.mode, v.mode)}, not {self.cfg.mode}"
        sensor_age = now - ins_t if ins_t is not None else float("nan")

        t_f0 = time.perf_counter()
        if self.filter.initialised:
            t_vehicle = v.ins_t if cfg.lockstep else v.ins_t + (wall - v.ins_rx)
            est = self.filter.estimate(t_vehicle)
        else:
            est = None
        filter_s = time.perf_counter() - t_f0 + self._filter_s
        self._filter_s = 0.0

        if self.mission.active and self.armed_by_us and not v.armed and v.heartbeat_wall is not None:
            self.log(self.mission.abort("the vehicle is disarmed"), status=True)
        if self.mission.active and est is not None and not reasons and self.station.flying:
            for text in self.mission.step(est[0], est[1]):
                self.log(text, status=True)
                if self.mission.active:
                    self._set_vehicle_current(self.mission.index)
                elif self.mission.state == "complete":
                    self._set_vehicle_current(self.mission.total)

        surge = yaw = 0.0
        infer_s = 0.0
        target = self.mission.current() if self.station.flying else None  # paused, or the pilot's: no policy
        if target is not None and est is not None and not reasons:
            if self.policy.recurrent and self.failsafe.engaged:
                self.policy.reset_state()  # the first tick after a failsafe: from a zero state
            tracks = self.router.tracks if self.router is not None else 0
            # the target, or a route's subgoal, and the ranges as the policy is to see them
            obs = self.policy_observation(self.autonomy.observe_one(v.sonar, *est[:6], target), est[2])
            if self.router is not None and self.router.tracks > tracks:
                secs = self.router.cfg.track_after_ticks * CONTROL_PERIOD_S
                self.log(f"route: no progress in {secs:.0f} s, the tracker flies", status=True)
            self._report_transitions()
            problems = observation_problems(obs, self.policy.inputs)
            if problems:
                reasons["observation"] = "bad observation: " + "; ".join(problems[:3])
            else:
                action = self.policy.act(obs)
                infer_s = self.policy.last_inference_s
                if not np.all(np.isfinite(action)):
                    reasons["action"] = "the policy returned a non-finite action"
                else:
                    # the tracker's action while it flies, else the policy's with no backing into a remembered return
                    self.autonomy.set_current(self.current_estimate.current())
                    action = self.autonomy.command_one(action, est[0], est[1], est[2], est[3])
                    surge, yaw = float(action[0]), float(action[1])
                    self.last_action = action
        if reasons and not self.mission.active:
            # idle, complete or aborted: stale data is not a failsafe while we hold zero thrust
            reasons = {k2: t for k2, t in reasons.items() if k2 in ("link", "vehicle", "vehicle_gcs")}
        events = self.failsafe.update(self.clock_since_start(), reasons)
        if any(kind == "engaged" for kind, _ in events):
            self._forget()  # after a failsafe: the estimate may have jumped
        if reasons:
            surge = yaw = 0.0
        surge, yaw, z = self.station.command(surge, yaw)  # the pilot's while overriding, zero while paused
        t_s0 = time.perf_counter()
        self._send_manual(surge, yaw, z)
        send_s = time.perf_counter() - t_s0
        self._failsafe_events(events)
        work = time.perf_counter() - t_work0
        self.loop_stats.add(TickRecord(k, now, lateness, sensor_age, filter_s, infer_s, send_s, work))

    def policy_observation(self, obs, psi: float) -> np.ndarray:
        """The tick's observation (15,) with the optional inputs the policy takes, as training
        builds them (contract.add_optional_inputs): the current estimator's estimate, turned
        into the body frame by the heading `psi` the observation was built with, and the
        command sent at the last tick as the thrusters got it (zero after a failsafe or pause)."""
        if not self.policy.inputs:
            return obs
        prev = np.array(self.last_cmd, dtype=np.float64) / wire.STICK_FULL
        return add_optional_inputs(obs, self.policy.inputs, psi, self.current_estimate.current(), prev)

    def _report_transitions(self) -> None:
        """Each new transition of the navigation stack's behaviour: one STATUSTEXT."""
        if self.nav_stack is None:
            return
        log = self.nav_stack.transitions
        for t in log[self._nav_reported:]:
            self.log(t.statustext(), status=True)
        self._nav_reported = len(log)

    def _sonar_phase(self, wait: float = 1.0, margin: float = 0.08) -> float:
        """Start of the loop's clock: just after a sonar frame arrives, so each tick finds the
        sonar sample at its freshest (the sonars are sampled at the control rate). Falls back to
        now when no complete frame comes within `wait`."""
        end = time.monotonic() + wait
        last = np.nanmax(self.v.sonar_rx) if not np.all(np.isnan(self.v.sonar_rx)) else None
        while time.monotonic() < end:
            self.pump(0.01)
            rx = self.v.sonar_rx
            if not np.any(np.isnan(rx)) and (last is None or rx.min() > last) and rx.max() - rx.min() < 0.4:
                return float(rx.max()) + margin
        return time.monotonic()

    def _set_vehicle_current(self, seq: int) -> None:
        """Tell the vehicle which target we fly to now (it then watches for that one)."""

        # `seq` is the target's index; past the last target there is no seq to send: the vehicle's
        # own reach detection ends its mission
        if self.v.mission_seq is not None and self.mission.source == "vehicle" and 0 <= seq < self.mission.total:
            self.conn.mav.command_long_send(self.cfg.target_system, self.cfg.target_component,
                                            mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, 0, self.mission.seq_of(seq),
                                            0, 0, 0, 0, 0, 0)

    def _prepare(self) -> bool:
        """Mission and arming; True when armed with an active mission."""

        if self.need_download and time.monotonic() - self._last_download_try > 2.0:
            self._last_download_try = time.monotonic()
            m = self.download_mission()
            if m is not None:
                self.need_download = False
                if m.total and self.station.mission_arrived(m):  # flown now, else kept for AUTO (ground_station.py)
                    m.max_steps_per_target = m.max_steps_per_target or self.cfg.max_steps_per_target
                    self.mission = m
                    self._forget()  # a new mission
                    self.log(f"mission from the vehicle: {m.total} targets", status=True)
                elif not m.total and self.mission.state == "idle":
                    self.log("the vehicle has no mission: waiting for one (upload it from the ground station)")
        if self.mission.needs_home and not self.mission.done and not self.station.place(self.mission):
            return False  # geographic targets wait for the vehicle's HOME_POSITION
        if not self.mission.active:
            return False
        if self.cfg.request_streams and not getattr(self, "_streams_requested", False):
            self._streams_requested = True
            for mid, hz in ((mavlink.MAVLINK_MSG_ID_ATTITUDE, 10), (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10),
                            (mavlink.MAVLINK_MSG_ID_DISTANCE_SENSOR, 4), (mavlink.MAVLINK_MSG_ID_SYSTEM_TIME, 2),
                            (mavlink.MAVLINK_MSG_ID_MISSION_CURRENT, 1)):
                self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (mid, 1e6 / hz, 0, 0, 0, 0, 0), timeout=0.3, tries=1)
        if self.need_mode and self.v.mode == self._mode_number:
            self.need_mode = False  # a ground station's AUTO / GUIDED found the vehicle in our mode
        if not self.armed_by_us or not self.v.armed or self.need_mode:
            refusal = self.vehicle_fs.reasons().get("vehicle_gcs")
            if refusal:  # it would ignore every command we send: say so, and do not arm
                if time.monotonic() - self._last_arm_try >= 5.0:
                    self._last_arm_try = time.monotonic()
                    self.log(f"not arming: {refusal}; set SYSID_MYGCS to {self.cfg.sysid} on the autopilot",
                             status=True, severity=mavlink.MAV_SEVERITY_WARNING)
                return False
            if time.monotonic() - self._last_arm_try < 5.0:
                return False  # refused a moment ago: try again in a while, the loop keeps ticking
            self._last_arm_try = time.monotonic()
            res = self.command(mavlink.MAV_CMD_DO_SET_MODE,
                               (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, ARDUSUB_MODES[self.cfg.mode], 0, 0, 0, 0, 0))
            if res != mavlink.MAV_RESULT_ACCEPTED:
                self.log(f"set mode {self.cfg.mode}: {'no answer' if res is None else f'refused ({res})'}", status=True)
                return False
            res = self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0, 0, 0, 0, 0, 0))
            if res != mavlink.MAV_RESULT_ACCEPTED:
                self.log(f"arm: {'no answer' if res is None else f'refused ({res})'}", status=True)
                return False
            self.armed_by_us = True
            self.need_mode = False
            self.v.armed = True
            self._forget()
            self.log(f"armed; flying {self.mission.total} targets from {self.mission.source or 'file'}", status=True)
        return True

    def disarm(self) -> None:

        if self.conn is None:
            return  # never connected: nothing to stop
        self._send_manual(0.0, 0.0)
        if self.armed_by_us:
            res = self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (0, 0, 0, 0, 0, 0, 0), timeout=0.5, tries=3)
            self.log("disarmed" if res == mavlink.MAV_RESULT_ACCEPTED else "disarm not acknowledged")
            self.armed_by_us = False

    def run(self) -> dict:
        t_wall0 = time.monotonic()
        with self.stop_signals:
            try:
                self.open()
                if self._period_note:
                    self.log(self._period_note)
                self.wait_vehicle()
                self._run_loop()
            except KeyboardInterrupt as exc:  # Ctrl-C, or SIGINT / SIGTERM through stop_signals
                self.stopped_by = exc.name if isinstance(exc, Stopped) else "SIGINT"
                self.log(f"stopped by {self.stopped_by}: thrust zero, disarming", status=True)
            finally:
                try:
                    self._shut_down(time.monotonic() - t_wall0)
                finally:
                    self.close()
        return self.final_summary

    def _shut_down(self, wall: float) -> None:
        """Zero thrust, disarm, then the summary and the timing, however the run ended (signals
        that come meanwhile are ignored, so this runs to its end)."""
        try:
            self.disarm()
        except Exception as exc:  # noqa: BLE001 - a dead link must not cost the summary
            self.log(f"disarm failed: {exc}")
        self.final_summary = self.summary(wall)
        if self.cfg.json_out:
            Path(self.cfg.json_out).parent.mkdir(parents=True, exist_ok=True)
            Path(self.cfg.json_out).write_text(json.dumps(self.final_summary, indent=1))
        if self.cfg.timing_csv:
            self.write_timing(self.cfg.timing_csv)

    def _run_loop(self) -> None:
        cfg = self.cfg
        loop = FixedRateLoop(cfg.rate)
        loop.stats = self.loop_stats
        self._loop = loop
        last_state = self.mission.state
        flying_since = None
        k = 0
        while True:
            ready = self._prepare() if (self.need_download or not self.mission.done) else False
            if ready and flying_since is None:
                flying_since = self.now()
                if self.t_start is None:
                    self.t_start = self.now()
            if self.t_start is None and (self.mission.done or not ready):
                self.t_start = self.now()
            # wait for the tick
            if cfg.lockstep:
                lateness = 0.0
                end = time.monotonic() + max(2.0, 4 * cfg.link_timeout)
                while not self.v.frame_new:
                    self.pump(0.05)
                    if time.monotonic() > end:
                        break
                if self.v.frame_new:
                    self.v.frame_new = False
                    if self.loop_stats.records and self.v.frame_ms / 1000.0 <= self.loop_stats.records[-1].t + 1e-6:
                        # the vehicle repeated a frame we answered: our command was lost, send it again
                        if time.monotonic() - self.last_cmd_wall > 0.1:
                            self._send_manual(*(c / 1000.0 for c in self.last_cmd))
                        continue
                else:
                    self.tick(k, 0.0)  # nothing from the vehicle: the failsafe decides
                    k += 1
                    continue
                self.tick(k, lateness)
                k += 1
            else:
                if loop.t0 is None:
                    loop.start(self._sonar_phase())
                k, due, lateness = loop.wait_next(lambda t: self.pump(t))
                self.pump()
                self.tick(k, lateness)
                loop.end_tick()
            if self.mission.state != last_state:
                if self.mission.done:
                    done_text = (f"mission complete: {len(self.mission.reached)}/{self.mission.total} targets, thrust zero"
                                 if self.mission.state == "complete" else
                                 f"mission aborted ({self.mission.abort_reason}): thrust zero")
                    self.log(done_text, status=True)
                last_state = self.mission.state
            if self.mission.done and cfg.exit_when_done and self.mission.source != "guided":
                return
            if cfg.max_time is not None and flying_since is not None and self.now() - flying_since >= cfg.max_time:
                self.log(f"max time {cfg.max_time:.0f} s reached: stopping")
                return
            if (not ready and self.mission.state == "idle" and not self.need_download and not self.mission_from_file
                    and self.station.auto_mission is None
                    and time.monotonic() - self._last_download_try > 5.0):
                self.need_download = True  # poll the vehicle for a new mission

    def summary(self, wall: float) -> dict:
        elapsed = self.clock_since_start()
        s = self.loop_stats.summary()  # rate from the ticks themselves: n / (t_last - t_first + period)
        return {
            "targets_total": self.mission.total,
            "targets_reached_estimate": len(self.mission.reached),
            "vehicle_reached": sorted(set(self.v.reached)),
            "mission_state": self.mission.state,
            "abort_reason": self.mission.abort_reason,
            "stopped_by": self.stopped_by,  # SIGTERM / SIGINT, when a signal ended the run
            "time_s": elapsed,
            "wall_s": wall,
            "lockstep": self.cfg.lockstep,
            **s,
            "route": ({"used_ticks": self.router.route_ticks, "replans": self.router.replans,
                       "unsticks": self.router.unsticks, "tracks": self.router.tracks,
                       "tracked_ticks": self.router.tracked_ticks}
                      if self.router is not None else None),
            # the stack's last state, ticks per state and transitions (None: not flown through it)
            "navigation": self.nav_stack.summary() if self.nav_stack is not None else None,
            "fence": self.fence_report,  # the operating area the navigation layer was given, and from where
            # the water current (north, east m/s) as estimated onboard, and its standard deviations
            "current_estimate": self.current_estimate.summary(),
            "command": self.cfg.command,
            "setpoints_sent": self.setpoints.sent if self.setpoints is not None else None,
            "ground_station": self.station.summary(),
            "failsafe_engaged": self.failsafe.engaged_count,
            "failsafe_history": [{"t": t, "kind": k, "text": x} for t, k, x in self.failsafe.history],
            "events": self.events,
            "rx_messages": self.rx_count,
            "takeover_refused": self.takeover_refused,  # ground-station writes of SYSID_MYGCS & co. not passed on
            "receive_errors": self.conn.mav.total_receive_errors if self.conn is not None else None,
            "tx_messages": self.tx_count,
            "signing": self.signing.as_dict(self.conn) if self.signing else None,
            "tlog": self.cfg.tlog,
            "policy": self.policy.path,
            "rss_mb": _rss_mb(),
        }

    def write_timing(self, path) -> None:
        """Per-tick timing: tick, clock, lateness (jitter), sensor age, filter, inference, send, work."""
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        with open(path, "w") as f:
            f.write("k,t_s,lateness_ms,sensor_age_ms,filter_ms,inference_ms,send_ms,work_ms,held\n")
            for r in self.loop_stats.records:
                f.write(f"{r.k},{r.t:.3f},{r.lateness_s * 1e3:.4f},{r.sensor_age_s * 1e3:.2f},{r.filter_s * 1e3:.4f},"
                        f"{r.inference_s * 1e3:.4f},{r.send_s * 1e3:.4f},{r.work_s * 1e3:.4f},{int(r.held)}\n")

    def close(self) -> None:
        for c in (self.conn, self.gcs):  # GcsLinks.close closes every ground-station endpoint
            try:
                if c is not None:
                    c.close()
            except Exception:
                pass
        if self.tlog is not None:
            self.tlog.close()
