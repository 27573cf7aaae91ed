"""What a ground station asks of the controller: GUIDED targets, AUTO, pause, the pilot's override.

The controller's --gcs link carries the ground station's messages; the ones that concern the
controller's job are taken here and not forwarded to the autopilot (whose own GUIDED and AUTO
would fly without the sonars), when they are addressed to the controller (its system and
component id) or to the vehicle while the controller has it (it hears the vehicle's heartbeat):

* GUIDED: SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT, DO_REPOSITION, a guided waypoint
  (MISSION_ITEM current = 2): the position becomes the controller's one target, flown by the
  policy through the route planner (controller/guided.py); mode GUIDED holds until one comes.
* AUTO: mode AUTO resumes the mission (at its current target; from the start once it ended),
  MISSION_START flies it from the start (or from the item in param1).
* DO_PAUSE_CONTINUE: param1 0 pauses (thrust zero, the mission and its current seq kept), 1
  continues.
* Any other mode (MANUAL, STABILIZE, ...) goes on to the vehicle and hands it to the pilot:
  the controller holds its thrust at zero and passes the pilot's input on, until AUTO, GUIDED or
  MISSION_START.
* RC_CHANNELS_OVERRIDE and the ground station's MANUAL_CONTROL: the pilot's override
  (controller/override.py), which has priority over the controller.

Commands get a COMMAND_ACK (SET_MODE too, as ArduPilot answers it), a guided waypoint a
MISSION_ACK, from the component the request was addressed to (the autopilot's ids for what the
controller takes on the vehicle's behalf); a refused request gets the refusal and a STATUSTEXT
that says why. The task the
controller is on is in its HEARTBEAT's custom_mode, in ArduSub's numbers (AUTO 3, GUIDED 4,
MANUAL 19 while the pilot has it or nothing is flown).
"""
from __future__ import annotations

import math
import time

from mapless.controller.guided import Refused, is_guided_target, target_from_message
from mapless.controller.mission import Mission
from mapless.controller.override import PilotOverride
from mapless.mavlink.link import ARDUSUB_MODES, MODE_NAMES, mavlink

M = mavlink
AUTO, GUIDED, MANUAL = ARDUSUB_MODES["AUTO"], ARDUSUB_MODES["GUIDED"], ARDUSUB_MODES["MANUAL"]
TASK_MODES = {"auto": AUTO, "guided": GUIDED, "pilot": MANUAL, "hold": MANUAL}


class GroundStation:
    """The ground station's requests (see the module doc) for `ctrl`, a runtime.Controller."""

    def __init__(self, ctrl, start: str = "mission", override_timeout: float = 3.0):
        self.ctrl = ctrl
        # "auto": fly the mission; "guided": fly the GUIDED target; "pilot": the pilot has it;
        # "hold": nothing to fly until a ground station asks (--start command)
        self.task = "auto" if start == "mission" else "hold"
        self.paused = False
        self.override = PilotOverride(override_timeout)
        self.auto_mission: Mission | None = None  # the mission AUTO flies, kept while something else is flown
        self.requests = {"guided": 0, "auto": 0, "pause": 0, "continue": 0, "pilot_mode": 0, "refused": 0}

    # -- what the loop asks --------------------------------------------------------------------
    @property
    def flying(self) -> bool:
        """Whether the policy flies now (not paused, not the pilot's)."""
        return self.task in ("auto", "guided") and not self.paused and not self.override.active

    @property
    def mode_number(self) -> int:
        return MANUAL if self.override.active else TASK_MODES[self.task]

    def command(self, surge: float, yaw: float) -> tuple[float, float, int]:
        """(surge, yaw, MANUAL_CONTROL z) to send: the pilot's while the pilot overrides, zero while
        paused or handed to the pilot, else the controller's."""
        if self.override.active:
            return self.override.command()
        if not self.flying:
            return 0.0, 0.0, 500
        return surge, yaw, 500

    def mission_arrived(self, m: Mission) -> bool:
        """A mission downloaded from the vehicle; True when it is to be flown now."""
        new = self.auto_mission is None or self.auto_mission.targets != m.targets or self.auto_mission.geo != m.geo
        self.auto_mission = m
        if self.task == "auto":
            return True
        if new:
            self.ctrl.log(f"mission from the vehicle: {m.total} targets; AUTO or MISSION_START flies it", status=True)
        return False

    def hold_initial(self) -> None:
        """--start command with a --mission file: keep it for AUTO / MISSION_START."""
        if self.task == "hold" and self.ctrl.mission.total:
            self.auto_mission, self.ctrl.mission = self.ctrl.mission, Mission()

    def periodic(self, wall: float) -> None:
        if self.override.expire(wall):
            self._pilot_change("timeout")

    def summary(self) -> dict:
        return {"task": self.task, "paused": self.paused, "requests": dict(self.requests),
                "pilot_takeovers": self.override.takeovers, "pilot_values_rejected": self.override.rejected}

    # -- the ground station's messages ---------------------------------------------------------
    def _addressee(self, msg) -> str | None:
        cfg = self.ctrl.cfg
        ts, tc = getattr(msg, "target_system", None), getattr(msg, "target_component", 0)
        if ts is None:
            return None
        if ts == cfg.sysid and tc == cfg.compid:
            return "controller"
        if ts in (cfg.target_system, 0) and tc in (cfg.target_component, 0):
            return "vehicle" if self.ctrl.v.heartbeat_wall is not None else None
        if ts == cfg.sysid and tc == 0 and cfg.sysid != cfg.target_system:
            return "controller"
        return None

    def handle(self, msg) -> bool:
        """Take `msg` if it is the controller's (True: not to be forwarded to the vehicle)."""
        kind = msg.get_type()
        wall = time.monotonic()
        cfg = self.ctrl.cfg
        if kind == "RC_CHANNELS_OVERRIDE":
            if self._addressee(msg) or msg.target_system in (cfg.target_system, 0):
                self._pilot_change(self.override.update_rc(msg, wall))
            return True  # never forwarded: the vehicle has one source of pilot input, the controller
        if kind == "MANUAL_CONTROL":
            if msg.target in (cfg.target_system, cfg.sysid):
                self._pilot_change(self.override.update_manual(msg, wall))
            return True
        who = self._addressee(msg)
        if who is None:
            return False
        if is_guided_target(msg):
            self._guided(msg)
            return True
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            if msg.command == M.MAV_CMD_MISSION_START:
                self._ack(msg, self._mission_start(msg))
                return True
            if msg.command == M.MAV_CMD_DO_PAUSE_CONTINUE:
                self._ack(msg, self._pause_continue(msg.param1))
                return True
            if msg.command == M.MAV_CMD_DO_SET_MODE:
                return self._set_mode(msg, msg.param1, msg.param2, who)
            return False
        if kind == "SET_MODE":
            return self._set_mode(msg, msg.base_mode, msg.custom_mode, who)
        return False

    # -- requests ----------------------------------------------------------------------------------
    def _guided(self, msg) -> None:
        ctrl = self.ctrl
        est = ctrl.filter.estimate() if ctrl.filter.initialised else None
        try:
            north, east = target_from_message(msg, ctrl.v.home, est)
            fence = (self.auto_mission or ctrl.mission).fence
            if fence and not (fence[0] < north < fence[1] and fence[2] < east < fence[3]):
                raise Refused(f"{msg.get_type()}: north {north:.1f} east {east:.1f} lies outside the mission's "
                              f"fence {list(fence)}")
        except Refused as exc:
            self._refuse(msg, exc)
            return
        if ctrl.mission.source != "guided" and ctrl.mission.total:
            self.auto_mission = ctrl.mission  # AUTO comes back to it
        radius = (self.auto_mission or ctrl.mission).radius
        ctrl.mission = Mission([(north, east)], radius, ctrl.cfg.max_steps_per_target, source="guided",
                               fence=(self.auto_mission or ctrl.mission).fence)
        ctrl._forget()  # a new target: the policy's state afresh
        self._fly("guided")
        self.requests["guided"] += 1
        away = f", {ctrl.mission.distance(est[0], est[1]):.0f} m away" if est is not None else ""
        ctrl.log(f"GUIDED: to north {north:.1f} east {east:.1f}{away}", status=True)
        if msg.get_type() in ("COMMAND_LONG", "COMMAND_INT"):
            self._ack(msg, M.MAV_RESULT_ACCEPTED)
        elif msg.get_type() in ("MISSION_ITEM", "MISSION_ITEM_INT"):
            self._mission_ack(msg, M.MAV_MISSION_ACCEPTED)

    def _auto(self, first_index: int | None) -> int:
        """Fly the mission (from `first_index`, or on from where it is); a MAV_RESULT."""
        ctrl = self.ctrl
        m = self.auto_mission if ctrl.mission.source == "guided" or not ctrl.mission.total else ctrl.mission
        if m is None or not m.total:
            ctrl.log("AUTO refused: there is no mission (upload one, or give --mission)", status=True,
                     severity=M.MAV_SEVERITY_WARNING)
            return M.MAV_RESULT_DENIED
        if m.needs_home and not self.place(m):
            return M.MAV_RESULT_TEMPORARILY_REJECTED
        if first_index is not None or m.done:
            m.restart(first_index or 0)
        ctrl.mission = m
        ctrl._forget()
        self._fly("auto")
        self.requests["auto"] += 1
        ctrl._set_vehicle_current(m.index)
        ctrl.log(f"AUTO: flying the mission from target {m.index + 1}/{m.total} (seq {m.seq_of(m.index)})",
                 status=True)
        return M.MAV_RESULT_ACCEPTED

    def _mission_start(self, msg) -> int:
        first = msg.param1
        if not (isinstance(first, (int, float)) and math.isfinite(first) and 0 <= first <= 65535):
            return self._refused_value(f"MISSION_START: param1 (first item) = {first!r}")
        m = self.auto_mission if self.ctrl.mission.source == "guided" or not self.ctrl.mission.total else self.ctrl.mission
        index = 0
        if m is not None and int(first) > 0:
            index = m.index_of(int(first))
            if index is None:
                return self._refused_value(f"MISSION_START: param1 = {int(first)} is not a waypoint of the mission")
        return self._auto(index)

    def _pause_continue(self, value) -> int:
        if value not in (0, 1):
            return self._refused_value(f"DO_PAUSE_CONTINUE: param1 = {value!r} (0 pauses, 1 continues)")
        ctrl = self.ctrl
        if self.task not in ("auto", "guided") or not ctrl.mission.active:
            return M.MAV_RESULT_DENIED
        pause = value == 0
        if pause != self.paused:
            self.paused = pause
            self.requests["pause" if pause else "continue"] += 1
            if not pause:
                ctrl.policy.reset_state()  # stopped meanwhile: the recurrent state afresh
            m = ctrl.mission
            ctrl.log(f"{'paused' if pause else 'continuing'} at target {m.index + 1}/{m.total} (seq {m.seq_of(m.index)})"
                     f"{': thrust zero' if pause else ''}", status=True)
        return M.MAV_RESULT_ACCEPTED

    def _set_mode(self, msg, base_mode, custom_mode, who: str) -> bool:
        values = (base_mode, custom_mode)
        if not all(isinstance(v, (int, float)) and math.isfinite(v) and 0 <= v <= 0xFFFFFFFF for v in values):
            self._ack(msg, self._refused_value(f"set mode: base {base_mode!r}, custom {custom_mode!r}"),
                      command=M.MAV_CMD_DO_SET_MODE)
            return True
        mode = int(custom_mode)
        if not int(base_mode) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return False  # not a custom mode: the vehicle's to answer
        if mode == AUTO:
            self._ack(msg, self._auto(None), command=M.MAV_CMD_DO_SET_MODE)
            return True
        if mode == GUIDED:
            if self.task != "guided":
                self.task, self.paused = "guided", False
                if self.ctrl.mission.source != "guided":
                    if self.ctrl.mission.total:
                        self.auto_mission = self.ctrl.mission
                    self.ctrl.mission = Mission()  # nothing to fly until a target comes
                self.ctrl.log("GUIDED: holding for a target", status=True)
            self._fly("guided")
            self._ack(msg, M.MAV_RESULT_ACCEPTED, command=M.MAV_CMD_DO_SET_MODE)
            return True
        # another mode: the pilot's; it goes on to the vehicle (answered by the controller when for it)
        if self.task != "pilot":
            self.task = "pilot"
            self.requests["pilot_mode"] += 1
            self.ctrl.log(f"mode {MODE_NAMES.get(mode, mode)} asked: the pilot has the vehicle, "
                          "the controller holds (AUTO or GUIDED gives it back)", status=True)
        if who == "controller":
            self._ack(msg, M.MAV_RESULT_ACCEPTED, command=M.MAV_CMD_DO_SET_MODE)
            return True
        return False

    def _fly(self, task: str) -> None:
        self.task, self.paused = task, False
        self.ctrl.need_mode = True  # the vehicle back into the controller's mode if it left it

    def place(self, m: Mission) -> bool:
        """Place a geographic mission at the vehicle's home; False while there is no home yet
        (asked for) or when a target is too far (the mission is then aborted with the reason)."""
        ctrl = self.ctrl
        if ctrl.v.home is None:
            ctrl.conn.mav.command_long_send(ctrl.cfg.target_system, ctrl.cfg.target_component,
                                            M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_HOME_POSITION,
                                            0, 0, 0, 0, 0, 0)
            return False
        name = "the vehicle's mission" if m.source == "vehicle" else f"mission {m.source}"
        problem = m.localise(ctrl.v.home)
        if problem:
            text = m.abort(f"{name}: {problem}")
            if text:
                ctrl.log(text, status=True, severity=M.MAV_SEVERITY_CRITICAL)
            return False
        ctrl.log(f"{name}: {m.total} waypoints placed at the vehicle's home "
                 f"({ctrl.v.home.lat:.7f}, {ctrl.v.home.lon:.7f})")
        return True

    def _pilot_change(self, change: str | None) -> None:
        if change is None:
            return
        ctrl = self.ctrl
        if change == "taken":
            ctrl.log("pilot override: the pilot has the vehicle, the controller holds", status=True,
                     severity=M.MAV_SEVERITY_WARNING)
        else:
            why = "released" if change == "released" else f"no pilot input for {self.override.timeout_s:g} s"
            ctrl.policy.reset_state()  # the vehicle moved under someone else's hand
            ctrl.log(f"pilot override ended ({why}): the controller flies again" if self.task in ("auto", "guided")
                     else f"pilot override ended ({why})", status=True)

    # -- answers -----------------------------------------------------------------------------------
    def _refused_value(self, text: str) -> int:
        self.requests["refused"] += 1
        self.ctrl.log(f"refused {text}", status=True, severity=M.MAV_SEVERITY_WARNING)
        return M.MAV_RESULT_DENIED

    def _refuse(self, msg, exc: Refused) -> None:
        self.requests["refused"] += 1
        self.ctrl.log(f"GUIDED target refused: {exc}", status=True, severity=M.MAV_SEVERITY_WARNING)
        kind = msg.get_type()
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            self._ack(msg, M.MAV_RESULT_DENIED)
        elif kind in ("MISSION_ITEM", "MISSION_ITEM_INT"):
            invalid = {5: M.MAV_MISSION_INVALID_PARAM5_X, 6: M.MAV_MISSION_INVALID_PARAM6_Y}
            self._mission_ack(msg, invalid.get(exc.param, M.MAV_MISSION_INVALID))

    def _answerer(self, msg):
        """The encoder an answer goes out with: from the component the request was addressed to
        (the vehicle's autopilot, when the controller takes a request for it: ground stations
        match an acknowledgement to the component they asked, and retry otherwise), else the
        controller's own ids."""
        gcs, cfg = self.ctrl.gcs, self.ctrl.cfg
        if gcs is None:
            return None
        if self._addressee(msg) != "vehicle":
            return gcs.mav
        return mavlink.MAVLink(gcs, srcSystem=cfg.target_system, srcComponent=cfg.target_component)

    def _ack(self, msg, result: int, command: int | None = None) -> None:
        mav = self._answerer(msg)
        if mav is not None:
            mav.command_ack_send(msg.command if command is None else command, result, 0, 0,
                                 msg.get_srcSystem(), msg.get_srcComponent())

    def _mission_ack(self, msg, result: int) -> None:
        mav = self._answerer(msg)
        if mav is not None:
            mav.mission_ack_send(msg.get_srcSystem(), msg.get_srcComponent(), result, getattr(msg, "mission_type", 0))
