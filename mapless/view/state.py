"""What the view shows, decoded from a MAVLink stream: one frame per control period.

ViewState.feed(msg, t) takes the messages of a live link or a tlog in order and returns the
frames they complete. A frame closes at the vehicle's SYSTEM_TIME (the end of a telemetry frame)
once CONTROL_PERIOD_S of vehicle time has passed since the last one; in lockstep SITL that is
every frame, in real time every fifth of the plant-server's 10 Hz frames.

The navigation layer is run again here, with the controller's own code: the INS samples go
through controller.filter.NavFilter as runtime.py feeds it (ATTITUDE + LOCAL_POSITION_NED, one
sample per position), the mission advances on that estimate (controller.mission.Mission.step),
and each frame steps a controller.routing.RoutePlanner with the estimate, the sonar ranges and
the current target, as Controller.tick does; it is reset where the controller resets it
(arming, a failsafe engaging, a new mission). The grid, route, subgoal and behaviour shown are
that planner's, so a replay shows them deterministically without their being recorded. The
controller's own telemetry (NAMED_VALUE_FLOAT: loop_hz, route, failsafe ...) is shown as it
came, beside the re-run's.

A controller flying with `--nav stack` (controller/navigation/) says so: it sends its
behaviour's state as NAMED_VALUE_INT "NAV_STATE" (NavState's value) with every command, and
every transition as a STATUSTEXT "nav STATE: reason". From the first NAV_STATE on, the view
shows that reported state as the behaviour and the transitions on the timeline, and stops the
route planner's re-run (it is not what flies; its cells are taken back): no grid, route or
subgoal is drawn, since the stack sends none of them. A command follows the frame it answers,
so a frame shows the state of the tick before it.
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np

from mapless.controller.contract import CONTROL_PERIOD_S, N_SONARS, SONAR_RANGE_M
from mapless.controller.filter import NavFilter, ins_measurement
from mapless.controller.mission import Home, Mission
from mapless.controller.navigation.behaviour import NavState
from mapless.controller.routing import RoutePlanner

CONTROLLER_COMPID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER: the controller's messages
MAV_STATE_CRITICAL = 5  # the controller's HEARTBEAT system_status while a failsafe is engaged
MAV_MODE_FLAG_SAFETY_ARMED = 128
LOOP_WINDOW = 20  # controller commands over which the loop rate and jitter are measured


def _mode_name(number: int) -> str:
    from mapless.mavlink.link import MODE_NAMES

    return MODE_NAMES.get(number, str(number))


class ViewState:
    """Decodes a vehicle's (and its controller's) messages into view frames (plain dicts, JSON-ready).

    `mission`: the targets when the stream does not carry the mission (a --scenario's); a mission
    downloaded in the stream (MISSION_COUNT / MISSION_ITEM_INT) replaces it, as the controller flies that one.
    """

    def __init__(self, mission: Mission | None = None, vehicle=(1, 1), sonar_id_base: int = 1):
        self.vehicle = tuple(vehicle)
        self.sonar_id_base = sonar_id_base
        self.mission = mission or Mission()
        self.filter = NavFilter()
        self.planner = RoutePlanner(fence=self.mission.fence)
        self.n_cells = self.planner.n_cells
        self.cell_m = self.planner.cfg.cell_m
        self._hits = np.zeros((self.n_cells, self.n_cells), dtype=bool)
        self._grid_fresh = True  # the next frame carries the grid's origin (first frame, after a reset)
        self.sonar = np.full(N_SONARS, SONAR_RANGE_M)
        self.att = None  # (ms, yaw, yawspeed)
        self.pos = None  # (ms, north, east, vx, vy)
        self.ins_t = None
        self.pose = None  # the last INS sample [north, east, psi, u, v, r]
        self.vt = 0.0  # vehicle time (s since its boot) of the last timed message
        self.mode = None
        self.armed = False
        self.failsafe = False  # the controller's HEARTBEAT says CRITICAL
        self.home = None
        self._items = {}
        self._item_count = None
        self.telemetry = {}  # the controller's NAMED_VALUE_FLOATs, latest value each
        self._commands = deque(maxlen=LOOP_WINDOW)  # timestamps of the controller's commands (tlog time)
        self.vehicle_reached: set[int] = set()
        self._events = []  # timeline entries since the last frame
        self.timeline = []  # every timeline entry
        self._chunks = {}  # (who, STATUSTEXT id) -> the entry of its first chunk
        self._last_frame_vt = None
        self.frames = 0
        self.messages = 0
        self._behaviour = "idle"
        self._subgoal = None
        self.nav_state = None  # the flown stack's state as last reported (NAV_STATE); None: no stack reported

    # -- timeline -----------------------------------------------------------------------------
    def _event(self, kind: str, text: str) -> None:
        e = {"t": round(self.vt, 3), "kind": kind, "text": text}
        self._events.append(e)
        self.timeline.append(e)

    def _reset_planner(self) -> None:
        """Where the controller calls _forget(): the obstacle memory starts afresh."""
        self.planner.reset()
        self.planner.fence = self.mission.fence
        self._grid_fresh = True  # the cells still shown are taken back by the next frame's delta

    # -- messages -----------------------------------------------------------------------------
    def feed(self, msg, t: float) -> list[dict]:
        """One message, received at `t` (tlog or wall seconds); returns the frames it completes."""
        kind = msg.get_type()
        if kind == "BAD_DATA":
            return []
        self.messages += 1
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src[1] == CONTROLLER_COMPID:
            self._controller_message(kind, msg, t)
            return []
        if kind == "STATUSTEXT":
            self._statustext(msg, "vehicle" if src == self.vehicle else f"{src[0]}:{src[1]}")
            return []
        if src != self.vehicle:
            return []
        handler = getattr(self, "_on_" + kind, None)
        return handler(msg) or [] if handler is not None else []

    def _controller_message(self, kind: str, msg, t: float) -> None:
        if kind == "HEARTBEAT":
            engaged = msg.system_status == MAV_STATE_CRITICAL
            if engaged and not self.failsafe:
                self._reset_planner()  # the controller forgets after a failsafe
            self.failsafe = engaged
        elif kind == "NAMED_VALUE_FLOAT":
            self.telemetry[msg.name] = float(msg.value)
        elif kind == "NAMED_VALUE_INT" and msg.name == "NAV_STATE":
            self._nav_reported(int(msg.value))
        elif kind == "STATUSTEXT":
            self._statustext(msg, "controller")
        elif kind in ("MANUAL_CONTROL", "SET_POSITION_TARGET_LOCAL_NED"):
            self._commands.append(t)  # one per control tick

    def _nav_reported(self, value: int) -> None:
        """The stack's state from the controller: the behaviour shown from now on."""
        try:
            state = NavState(value).name
        except ValueError:  # a state this view does not know: shown as its number
            state = f"NAV_STATE {value}"
        if self.nav_state is None:
            self._reset_planner()  # the stack flies, not routing.py: the re-run's cells are taken back
            self._event("nav", "controller: flies the navigation stack (NAV_STATE reported)")
        self.nav_state = state

    def _statustext(self, msg, who: str) -> None:
        """A STATUSTEXT on the timeline; MAVLink 2 chunks of one long text (the same id,
        chunk_seq 1, 2, ...) are joined to the entry of its first chunk."""
        text, sid, seq = msg.text, getattr(msg, "id", 0), getattr(msg, "chunk_seq", 0)
        first = self._chunks.get((who, sid)) if sid else None
        if first is not None and seq > 0:
            first["text"] += text
            return
        upper = text.upper()
        kind = ("unreachable" if "UNREACHABLE" in upper else "failsafe" if "FAILSAFE" in upper
                else "nav" if text.startswith("nav ") else "statustext")  # "nav STATE: why": a stack transition
        self._event(kind, f"{who}: {text}")
        if sid:
            self._chunks[(who, sid)] = self.timeline[-1]

    def _on_HEARTBEAT(self, msg):
        armed = bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
        if msg.custom_mode != self.mode:
            self._event("mode", f"mode {_mode_name(msg.custom_mode)}")
            self.mode = msg.custom_mode
        if armed != self.armed:
            self._event("armed", "armed" if armed else "disarmed")
            if armed:
                self._reset_planner()  # the controller forgets when it arms
            self.armed = armed

    def _on_ATTITUDE(self, msg):
        self.att = (msg.time_boot_ms, msg.yaw, msg.yawspeed)

    def _on_LOCAL_POSITION_NED(self, msg):
        self.vt = msg.time_boot_ms / 1000.0
        self.pos = (msg.time_boot_ms, msg.x, msg.y, msg.vx, msg.vy)
        self._ins_sample()

    def _ins_sample(self) -> None:
        """One INS sample, made as the controller makes it (filter.ins_measurement)."""
        if self.att is None or self.pos is None:
            return
        z = ins_measurement(self.pos, self.att)
        if z is None or not all(math.isfinite(v) for v in z):
            return
        self.pose = z
        self.ins_t = self.pos[0] / 1000.0
        self.filter.update(self.ins_t, z)

    def _on_DISTANCE_SENSOR(self, msg):
        i = msg.id - self.sonar_id_base
        if 0 <= i < N_SONARS:
            no_echo = msg.current_distance >= msg.max_distance or msg.current_distance == 65535
            self.sonar[i] = (msg.max_distance if no_echo else msg.current_distance) / 100.0

    def _on_HOME_POSITION(self, msg):
        self.home = Home.from_message(msg) or self.home
        if self.home is not None and self.mission.needs_home:
            self.mission.localise(self.home)

    def _on_MISSION_COUNT(self, msg):
        self._item_count, self._items = msg.count, {}

    def _on_MISSION_ITEM_INT(self, msg):
        if self._item_count is None:
            return
        self._items[msg.seq] = msg
        if len(self._items) == self._item_count:
            from mapless.controller.mission_files import mission_from_items
            from mapless.errors import UserError

            try:
                m = mission_from_items([self._items[s] for s in sorted(self._items)], "vehicle")
            except UserError as exc:
                self._event("statustext", f"view: the vehicle's mission is not shown: {exc}")
                m = None
            self._item_count = None
            if m is not None and m.total:
                if m.needs_home and self.home is not None:
                    m.localise(self.home)
                self.mission = m
                self.vehicle_reached = set()
                self._reset_planner()
                self._event("mission", f"mission from the vehicle: {m.total} targets")

    def _on_MISSION_ITEM_REACHED(self, msg):
        index = self.mission.index_of(msg.seq)
        if index is not None:
            self.vehicle_reached.add(index)
            text = self.mission.mark_reached(index, by="vehicle")
            if text:
                self._event("reached", text)

    def _on_SYSTEM_TIME(self, msg):
        self.vt = msg.time_boot_ms / 1000.0
        if self._last_frame_vt is not None and self.vt - self._last_frame_vt < CONTROL_PERIOD_S - 1e-6:
            return None
        self._last_frame_vt = self.vt
        return [self._frame()]

    def finish(self) -> list[dict]:
        """At the end of a log: a last frame for the timeline entries after the last frame."""
        return [self._frame()] if self._events else []

    # -- one control period -------------------------------------------------------------------
    def _navigate(self) -> None:
        """The controller's tick, as far as the view can follow it: mission progress on the
        estimate, then the route planner with the estimate, the sonars and the target."""
        self._behaviour, self._subgoal = ("idle" if not self.armed else "holding"), None
        if not (self.armed and self.filter.initialised and not self.failsafe and self.mission.active):
            return
        est = self.filter.estimate(self.ins_t)
        for text in self.mission.step(est[0], est[1]):
            self._event("reached", text)
        target = self.mission.current()
        if target is None:
            return
        if self.nav_state is not None:
            self._behaviour = self.nav_state  # what the flown stack reported
            return
        p = self.planner
        goal, _ = p.look(self.sonar.copy(), est[0], est[1], est[2], target)
        self._behaviour = ("tracker" if p.tracking else "unstick" if p.unsticking else
                           "route" if p.using_route else "target")
        if p.using_route and (goal[0], goal[1]) != tuple(target):
            self._subgoal = [round(float(goal[0]), 2), round(float(goal[1]), 2)]

    def _grid_delta(self) -> dict:
        """The planner's occupied cells as changes since the last frame (flat indices i * n_cells + j);
        after a reset, once the new grid is placed, all of them with its origin and grid_reset."""
        p = self.planner
        hits = p.hits
        out = {}
        if self._grid_fresh and p.origin is not None:
            self._grid_fresh = False
            out["grid_reset"] = True
            out["grid_origin"] = [round(p.origin[0], 3), round(p.origin[1], 3)]
            out["grid_add"] = np.flatnonzero(hits).tolist()
            self._hits = hits.copy()
            return out
        changed = np.flatnonzero(hits != self._hits)
        if changed.size:
            now = hits.ravel()[changed]
            out["grid_add"] = changed[now].tolist()
            out["grid_del"] = changed[~now].tolist()
            self._hits = hits.copy()
        return out

    def _loop(self) -> dict:
        ts = list(self._commands)
        if len(ts) >= 3 and ts[-1] > ts[0]:
            dt = np.diff(ts)
            return {"loop_hz": round((len(ts) - 1) / (ts[-1] - ts[0]), 3),
                    "jitter_ms": round(float(np.max(np.abs(dt - CONTROL_PERIOD_S))) * 1e3, 2)}
        if "loop_hz" in self.telemetry:
            return {"loop_hz": round(self.telemetry["loop_hz"], 3), "jitter_ms": None}
        return {"loop_hz": None, "jitter_ms": None}

    def _frame(self) -> dict:
        self._navigate()
        frame = {"k": self.frames, "t": round(self.vt, 3)}
        self.frames += 1
        if self.pose is not None:
            n, e, psi, u, v, r = self.pose
            frame["pose"] = [round(n, 3), round(e, 3), round(psi, 4), round(u, 3), round(v, 3), round(r, 4)]
        frame["sonar"] = [round(float(s), 2) for s in self.sonar]
        m = self.mission
        frame["targets"] = [[round(n, 2), round(e, 2)] for n, e in m.targets]
        frame["radius"] = m.radius
        frame["reached"] = sorted(set(m.reached) | self.vehicle_reached)
        frame["current"] = m.index if m.active else None
        frame["mission_state"] = m.state
        frame["mode"] = _mode_name(self.mode) if self.mode is not None else None
        frame["armed"] = self.armed
        frame["failsafe"] = self.failsafe
        frame["behaviour"] = self._behaviour
        frame["subgoal"] = self._subgoal
        frame["nav_state"] = self.nav_state
        path = self.planner.route if self.planner.using_route and self.nav_state is None else None
        if path:
            o, c = self.planner.origin, self.cell_m
            frame["route"] = [[round(o[0] + (i + 0.5) * c, 1), round(o[1] + (j + 0.5) * c, 1)] for i, j in path]
        else:
            frame["route"] = None
        frame.update(self._grid_delta())
        frame["telemetry"] = dict(self.telemetry)
        frame.update(self._loop())
        frame["events"] = self._events
        self._events = []
        return frame
