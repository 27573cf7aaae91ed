"""The controller's failsafes against a scripted vehicle (pymavlink, in this process):
NaN and out-of-range INS values and stale INS data zero the thrust, say so, and recover."""
from __future__ import annotations

import json
import os
import sys
import threading
import time

import pytest

from mapless.controller.runtime import Controller, ControllerConfig
from mapless.mavlink import link
from mapless.mavlink.link import mavlink

sys.path.insert(0, os.path.dirname(__file__))
from controller_support import save, steer_model  # noqa: E402


class ScriptedVehicle:
    """Answers commands like ArduSub, streams INS and sonars at 10 Hz; `phase` spoils the data."""

    def __init__(self, port):
        self.conn = link.connect(f"udpout:127.0.0.1:{port}", 1, 1)
        self.armed = False
        self.phase = "ok"
        self.manual = []  # (wall time, phase, x, r)
        self.texts = []
        self.t0 = time.monotonic()
        self.stop = threading.Event()

    def run(self):
        k = 0
        while not self.stop.is_set():
            k += 1
            ms = int((time.monotonic() - self.t0) * 1000)
            if k % 10 == 1:
                base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
                self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, base, 19, 4)
            if self.phase != "no_ins":
                yaw = float("nan") if self.phase == "nan" else 1.5
                vx = 0.0 if self.phase != "fast" else 50.0
                self.conn.mav.attitude_send(ms, 0, 0, yaw, 0, 0, 0.0)
                self.conn.mav.local_position_ned_send(ms, 90.0, 100.0, 2.0, vx, 1.0, 0.0)
            for i in range(1, 11):
                self.conn.mav.distance_sensor_send(ms, 10, 2000, 1500, 1, i, 100, 255, 0.3, 0.3, [1, 0, 0, 0], 0)
            for m in link.recv_messages(self.conn):
                self.handle(m)
            time.sleep(0.1)

    def handle(self, m):
        kind = m.get_type()
        if kind == "COMMAND_LONG":
            if m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                self.armed = m.param1 > 0.5
            self.conn.mav.command_ack_send(m.command, mavlink.MAV_RESULT_ACCEPTED, 0, 0, m.get_srcSystem(),
                                           m.get_srcComponent())
        elif kind == "MANUAL_CONTROL":
            self.manual.append((time.monotonic(), self.phase, m.x, m.r))
        elif kind == "STATUSTEXT":
            self.texts.append(m.text)


def test_nan_out_of_range_and_stale_data_zero_the_thrust_and_recover(tmp_path):
    policy = save(steer_model(surge=0.7), tmp_path / "steer.onnx")
    mission = tmp_path / "m.json"
    mission.write_text(json.dumps({"targets": [[90.0, 300.0]]}))
    port = link.free_udp_port()
    cfg = ControllerConfig(connect=f"udpin:127.0.0.1:{port}", policy=policy, mission=str(mission), rate=4.0,
                           max_time=11.0, quiet=True, request_streams=False, json_out=str(tmp_path / "c.json"))
    ctrl = Controller(cfg)
    vehicle = ScriptedVehicle(port)
    vt = threading.Thread(target=vehicle.run, daemon=True)
    vt.start()
    result = {}
    ct = threading.Thread(target=lambda: result.update(ctrl.run()), daemon=True)
    ct.start()
    try:
        end = time.monotonic() + 20
        while not vehicle.armed and time.monotonic() < end:
            time.sleep(0.05)
        assert vehicle.armed
        schedule = [("ok", 1.5), ("nan", 1.0), ("ok", 1.5), ("fast", 1.0), ("ok", 1.5), ("no_ins", 2.5), ("ok", 2.0)]
        marks = []
        for phase, dur in schedule:
            vehicle.phase = phase
            marks.append((phase, time.monotonic(), time.monotonic() + dur))
            time.sleep(dur)
        ct.join(timeout=20)
    finally:
        vehicle.stop.set()
        vt.join(timeout=5)
    assert not ct.is_alive()
    texts = [e["text"] for e in result["events"]]
    assert any("FAILSAFE INS heading, u, v not finite" in t for t in texts), texts
    assert any("FAILSAFE INS v = -49.8 outside [-5.0, 5.0]" in t for t in texts), texts  # 50 m/s north, heading east
    assert any("FAILSAFE INS data 1." in t and "s old" in t for t in texts), texts
    assert sum("all clear, resuming" in t for t in texts) >= 3
    assert any("FAILSAFE" in t for t in vehicle.texts)  # said to the vehicle too (STATUSTEXT)

    def commands(phase, after):
        return [(x, r) for (t, p, x, r) in vehicle.manual if p == phase and t > after]

    for phase, t_start, t_end in marks:
        if phase == "nan" or phase == "fast":
            got = commands(phase, t_start + 0.35)  # from the first tick that saw the sample
            assert got and all(c == (0, 0) for c in got), (phase, got)
        if phase == "no_ins":
            got = [c for (t, p, *c) in vehicle.manual if p == phase and t > t_start + 1.5 + 0.3]
            assert got and all(tuple(c) == (0, 0) for c in got), got
    last_ok = marks[-1]
    flying = [c for (t, p, *c) in vehicle.manual if p == "ok" and t > last_ok[1] + 0.5]
    assert sum(c[0] == 700 for c in flying) >= 3  # thrust back after recovery (then zero at the stop)
    assert result["loop_rate_hz"] == pytest.approx(4.0, rel=0.1)


def test_recurrent_state_resets_at_mission_start_and_after_a_failsafe(tmp_path):
    from controller_support import recurrent_model

    policy = save(recurrent_model(), tmp_path / "rnn.onnx")  # surge = 0.1 x ticks since the last reset
    mission = tmp_path / "m.json"
    mission.write_text(json.dumps({"targets": [[90.0, 300.0]]}))
    port = link.free_udp_port()
    cfg = ControllerConfig(connect=f"udpin:127.0.0.1:{port}", policy=policy, mission=str(mission), rate=4.0,
                           max_time=5.0, quiet=True, request_streams=False)
    ctrl = Controller(cfg)
    vehicle = ScriptedVehicle(port)
    vt = threading.Thread(target=vehicle.run, daemon=True)
    vt.start()
    ct = threading.Thread(target=ctrl.run, daemon=True)
    ct.start()
    try:
        end = time.monotonic() + 20
        while not vehicle.armed and time.monotonic() < end:
            time.sleep(0.05)
        time.sleep(1.6)
        vehicle.phase = "nan"
        time.sleep(1.0)
        vehicle.phase = "ok"
        ct.join(timeout=20)
    finally:
        vehicle.stop.set()
        vt.join(timeout=5)
    xs = [x for (_, _, x, _) in vehicle.manual]
    first = xs[:3]
    assert first == [0, 100, 200], xs  # from zero at mission start
    # after the failsafe: zeros while it lasts, then counting from zero again
    i = max(k for k, x in enumerate(xs) if k > 3 and x == 0 and k + 1 < len(xs) and xs[k + 1] == 100)
    assert xs[i:i + 3] == [0, 100, 200] and xs[i - 1] == 0, xs
    j = i - 1
    while xs[j] == 0:
        j -= 1
    assert i - j >= 3  # zeros during the failsafe, then 0 (the first tick after it, from a zero state), 100, ...
    assert max(xs[:i]) >= 400  # it had counted up before the failsafe


class SlowVehicle(ScriptedVehicle):
    """Lets the controller's first mission download time out (it retries once its loop runs),
    and goes silent at the disarm without acknowledging it (as a vehicle that exits, or whose
    COMMAND_ACK is lost, does): the two exchanges that used to leave control slots empty."""

    def __init__(self, port):
        super().__init__(port)
        self.lists = 0
        self.gone = False

    def run(self):
        while not self.stop.is_set():
            super_run_once(self)
            time.sleep(0.1)

    def handle(self, m):
        kind = m.get_type()
        if kind == "MISSION_REQUEST_LIST":
            self.lists += 1
            if self.lists > 3:  # the first download (three tries) gets nothing
                self.conn.mav.mission_count_send(m.get_srcSystem(), m.get_srcComponent(), 2, 0)
        elif kind == "MISSION_REQUEST_INT":
            self.conn.mav.send(link.waypoint_item(m.seq, 90.0, 100.0 + 200.0 * m.seq, 3.0, link.LocalOrigin(),
                                                  m.get_srcSystem(), m.get_srcComponent(), global_frame=False))
        elif kind == "COMMAND_LONG" and m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM and m.param1 < 0.5:
            if not self.gone:
                self.gone, self.gone_at = True, time.monotonic()
        else:
            super().handle(m)


def super_run_once(v):
    """One 10 Hz step of ScriptedVehicle.run: telemetry out, messages in."""
    ms = int((time.monotonic() - v.t0) * 1000)
    v.k = getattr(v, "k", 0) + 1
    if v.gone:  # silent, still listening
        for m in link.recv_messages(v.conn):
            v.handle(m)
        return
    if v.k % 10 == 1:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if v.armed else 0)
        v.conn.mav.heartbeat_send(mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, base, 19, 4)
    v.conn.mav.attitude_send(ms, 0, 0, 1.5, 0, 0, 0.0)
    v.conn.mav.local_position_ned_send(ms, 90.0, 100.0, 2.0, 0.0, 1.0, 0.0)
    for i in range(1, 11):
        v.conn.mav.distance_sensor_send(ms, 10, 2000, 1500, 1, i, 100, 255, 0.3, 0.3, [1, 0, 0, 0], 0)
    for m in link.recv_messages(v.conn):
        v.handle(m)


def test_no_control_slot_goes_empty_while_the_controller_waits_on_the_vehicle(tmp_path):
    """Issue 24, defect 8: a mission download retried after the loop started, and a disarm that is
    never acknowledged, each held up the MANUAL_CONTROL stream (12 and 1 empty slots on the wire).
    The deadlines that fall in such a wait now get zero thrust on time (held ticks)."""
    policy = save(steer_model(surge=0.7), tmp_path / "steer.onnx")
    port = link.free_udp_port()
    cfg = ControllerConfig(connect=f"udpin:127.0.0.1:{port}", policy=policy, rate=2.0, max_time=3.0, quiet=True,
                           request_streams=False, json_out=str(tmp_path / "c.json"), route=False)
    ctrl = Controller(cfg)
    vehicle = SlowVehicle(port)
    vt = threading.Thread(target=vehicle.run, daemon=True)
    vt.start()
    result = {}
    ct = threading.Thread(target=lambda: result.update(ctrl.run()), daemon=True)
    ct.start()
    ct.join(timeout=60)
    vehicle.stop.set()
    vt.join(timeout=5)
    assert not ct.is_alive()
    assert vehicle.lists > 3 and vehicle.gone  # the download was retried, the disarm went unanswered
    texts = [e["text"] for e in result["events"]]
    assert "disarm not acknowledged" in texts, texts
    times = [t for (t, _, _, _) in vehicle.manual]
    gaps = [b - a for a, b in zip(times, times[1:])]
    # received in 0.1 s polls: a slot kept shows as a gap of 0.4 to 0.6 s; an empty one as 1 s or more
    assert len(times) >= 8 and max(gaps) < 0.8, [round(g, 2) for g in gaps]
    assert result["held_ticks"] >= 3, result["held_ticks"]  # the download's retry and the disarm's wait
    held = [x for (t, _, x, _) in vehicle.manual if t > vehicle.gone_at]
    assert len(held) >= 2 and all(x == 0 for x in held)  # zero thrust on time while waiting for the disarm


# -- the vehicle ignores the controller (issue 24, defect 5): a real plant-server ------------------------
def _fly_with_impaired_link(tmp_path, impair: str, max_time: float, extra=(), during=None):
    """Plant-server (real time) and controller as processes, the impairment layer between them, a
    ground station on --gcs; `during(gcs, wall_of)` runs once the controller has armed."""
    from mapless.hil.impair import LinkImpairment, UdpImpairProxy
    from mapless.mavlink.sitl import controller_command, plant_server_command, start_process, stop_process
    from test_sitl import _scenario, _wait_for_line

    policy = save(steer_model(surge=0.7), tmp_path / "steer.onnx")
    scn = _scenario(tmp_path, [[90.0, 300.0]])
    port, gcs_port = link.free_udp_port(), link.free_udp_port()
    relay = UdpImpairProxy(target_port=port, impairment=LinkImpairment.parse(impair, seed=1)).start()
    wall_of = time.time() - time.monotonic()  # monotonic (the relay's clock) -> wall (the events' clock)
    gcs = link.connect(f"udpin:127.0.0.1:{gcs_port}", 250, 190)
    out = tmp_path / "out"
    out.mkdir()
    ctrl = start_process(controller_command(f"udpin:127.0.0.1:{port}", policy, lockstep=False,
                                            json_out=str(out / "c.json"), gcs=f"udpout:127.0.0.1:{gcs_port}",
                                            extra=["--max-time", str(max_time), *extra]), out / "controller.log")
    srv = start_process(plant_server_command(scn, f"udpout:127.0.0.1:{relay.listen_port}", realtime=True,
                                             result_json=str(out / "p.json")), out / "plant.log")
    try:
        assert _wait_for_line(out / "controller.log", "armed;", 30), (out / "controller.log").read_text()
        if during is not None:
            during(gcs, relay, wall_of)
        ctrl.wait(60)
        srv.wait(20)
    finally:
        stop_process(ctrl)
        stop_process(srv)
        relay.close()
        gcs.close()
    return json.loads((out / "c.json").read_text()), (out / "plant.log").read_text(), relay, wall_of


def _engaged(c, word):
    return [e for e in c["events"] if e["text"].startswith("FAILSAFE") and word in e["text"]]


def test_an_uplink_only_outage_is_seen_as_the_vehicle_in_failsafe_within_1_5_s(tmp_path):
    """The controller still hears the vehicle, so its link failsafe never fires; the vehicle, without
    MANUAL_CONTROL for its FS_PILOT_TIMEOUT (1.5 s), says so, and the controller reports it."""
    start, length = 9.0, 3.0

    def during(gcs, relay, wall_of):
        assert time.monotonic() < relay.t0 + start, "armed too late for the outage"

    # flying time counts from the arm, which may come well before `start` on a fast machine: fly
    # until the outage, the vehicle's restore and its report are all past, whenever the arm came
    c, plant_log, relay, wall_of = _fly_with_impaired_link(tmp_path, f"up.outage={start}:{length}",
                                                           start + length + 4.0, during=during)
    assert "pilot input failsafe" in plant_log and "pilot input restored" in plant_log
    assert relay.counters()["up"]["dropped_outage"] >= 4 and relay.counters()["down"]["dropped_outage"] == 0
    vehicle_fs_wall = relay.t0 + start + 1.5 + wall_of  # the vehicle's pilot-input failsafe
    seen = _engaged(c, "vehicle in failsafe")
    assert seen, [e["text"] for e in c["events"]]
    assert -0.3 < seen[0]["wall"] - vehicle_fs_wall < 1.5, seen[0]["wall"] - vehicle_fs_wall
    assert not _engaged(c, "link lost")  # the telemetry kept coming: not a link failsafe
    assert any(e["text"] == "failsafe cleared: vehicle ok" and e["wall"] > vehicle_fs_wall for e in c["events"])
    assert any(h["kind"] == "engaged" and "vehicle in failsafe" in h["text"] for h in c["failsafe_history"])


def test_a_forwarded_sysid_mygcs_write_is_seen_within_1_5_s(tmp_path):
    """With --gcs-takeover-params a ground station's SYSID_MYGCS = 255 reaches the vehicle, which then
    ignores the controller: the controller says so at once (the vehicle's PARAM_VALUE), before the
    vehicle's own pilot-input failsafe."""
    wrote = {}

    def during(gcs, relay, wall_of):
        assert gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=5) is not None  # udpin: learn the peer
        time.sleep(0.5)
        wrote["wall"] = time.time()
        gcs.mav.param_set_send(1, 1, b"SYSID_MYGCS", 255.0, mavlink.MAV_PARAM_TYPE_REAL32)

    c, plant_log, _, _ = _fly_with_impaired_link(tmp_path, "loss=0.05", 6.0, extra=["--gcs-takeover-params"],
                                                 during=during)
    seen = _engaged(c, "takes MANUAL_CONTROL only from system 255")
    assert seen, [e["text"] for e in c["events"]]
    assert 0.0 < seen[0]["wall"] - wrote["wall"] < 1.5, seen[0]["wall"] - wrote["wall"]
    assert "pilot input failsafe" in plant_log  # and the vehicle did ignore it
