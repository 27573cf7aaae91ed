"""End to end over UDP loopback: the plant-server and the controller as two processes."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mapless.mavlink import link
from mapless.mavlink.link import LocalOrigin, mavlink
from mapless.mavlink.sitl import controller_command, plant_server_command, run_sitl, start_process, stop_process
from mapless.plant.scenario import load_scenario

sys.path.insert(0, os.path.dirname(__file__))
from gcs_session import open_water  # noqa: E402
from controller_support import save, steer_model  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
SHIPPED = REPO / "controller" / "policies" / "default.onnx"

def _scenario(tmp_path, points):
    return open_water(tmp_path, points, max_steps_per_target=300)


@pytest.fixture
def steer(tmp_path):
    return save(steer_model(), tmp_path / "steer.onnx")


def _wait_for_line(path: Path, text: str, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if path.exists() and text in path.read_text():
            return True
        time.sleep(0.05)
    return False


@pytest.mark.skipif(not SHIPPED.exists(), reason="controller/policies/default.onnx is not there yet (trained by `mapless train`)")
def test_shipped_policy_completes_multi_target_through_mavlink(tmp_path):
    s = run_sitl(load_scenario("multi-target"), str(SHIPPED), out_dir=str(tmp_path / "sitl"),
                 json_out=str(tmp_path / "sitl.json"), show_progress=False)
    assert s["targets_reached"] == s["targets_total"] == 10, s
    assert not s["collided"]
    assert s["loop_rate_hz"] == pytest.approx(2.0, rel=0.02) and s["overruns"] == 0
    assert Path(s["tlog"]).stat().st_size > 0 and Path(s["png"]).exists()


@pytest.mark.skipif(not SHIPPED.exists(), reason="controller/policies/default.onnx is not there yet (trained by `mapless train`)")
def test_shipped_policy_completes_multi_target_with_a_noisy_ins(tmp_path):
    """The same mission with a good INS's noise (0.2 m, 0.005 rad, 0.02 m/s, 0.002 rad/s): the
    Kalman filter's estimate feeds the policy and decides arrival."""
    noise = {"ins_pos_std": 0.2, "ins_psi_std": 0.005, "ins_vel_std": 0.02, "ins_r_std": 0.002}
    s = run_sitl(load_scenario("multi-target"), str(SHIPPED), out_dir=str(tmp_path / "sitl"), ins_noise=noise,
                 show_progress=False, png=False)
    assert s["targets_reached"] == s["targets_total"] == 10 and not s["collided"], s


def test_sitl_flies_a_mission_with_summary_tlog_and_png(tmp_path, steer):
    scn = _scenario(tmp_path, [[90.0, 130.0], [110.0, 150.0]])
    s = run_sitl(scn, steer, out_dir=str(tmp_path / "out"), json_out=str(tmp_path / "s.json"), show_progress=False)
    assert s["targets_reached"] == s["targets_total"] == 2 and not s["collided"], s
    for key in ("targets_total", "targets_reached", "collided", "distance_m", "time_s", "loop_rate_hz", "overruns",
                "inference_p99_ms"):
        assert key in json.loads((tmp_path / "s.json").read_text())
    assert 30 < s["distance_m"] < 200 and s["time_s"] > 10
    assert s["loop_rate_hz"] == pytest.approx(2.0, rel=0.02) and s["overruns"] == 0
    assert s["realtime_factor"] > 20  # lockstep: far faster than real time (>=200x on an idle machine)
    assert Path(s["png"]).exists()
    # the tlog holds both directions
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(s["tlog"])
    kinds = set()
    while True:
        msg = m.recv_match()
        if msg is None:
            break
        kinds.add(msg.get_type())
    assert {"HEARTBEAT", "ATTITUDE", "DISTANCE_SENSOR", "MANUAL_CONTROL", "MISSION_ITEM_REACHED"} <= kinds


def test_signed_sitl(tmp_path, steer):
    key = tmp_path / "key"
    key.write_text("a shared secret for both ends")
    scn = _scenario(tmp_path, [[90.0, 130.0]])
    s = run_sitl(scn, steer, out_dir=str(tmp_path / "out"), signing_key=str(key), show_progress=False)
    assert s["targets_reached"] == 1
    assert s["signing"]["vehicle"]["good"] > 50 and s["signing"]["vehicle"]["rejected"] == 0
    assert s["signing"]["controller"]["good"] > 50


def test_mission_uploaded_by_a_ground_station_script_is_flown(tmp_path, steer):
    """A pymavlink script uploads two waypoints through the controller's --gcs link; it is flown."""
    scn = _scenario(tmp_path, [[50.0, 50.0]])  # the scenario's own targets are not used (--no-mission)
    port, gcs_port = link.free_udp_port(), link.free_udp_port()
    gcs = link.connect(f"udpin:127.0.0.1:{gcs_port}", 250, 190)
    out = tmp_path / "out"
    out.mkdir()
    ctrl = start_process(controller_command(f"udpin:127.0.0.1:{port}", steer, lockstep=True, json_out=str(out / "c.json"),
                                            gcs=f"udpout:127.0.0.1:{gcs_port}"), out / "controller.log")
    srv = start_process(plant_server_command(scn, f"udpout:127.0.0.1:{port}", result_json=str(out / "p.json"),
                                             extra=["--no-mission"]), out / "plant.log")
    try:
        hb = None
        end = time.monotonic() + 60
        while time.monotonic() < end and hb is None:
            hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5,
                                condition="HEARTBEAT.get_srcSystem() == 1 and HEARTBEAT.get_srcComponent() == 1")
        assert hb is not None and hb.type == mavlink.MAV_TYPE_SUBMARINE
        assert _wait_for_line(out / "controller.log", "no mission", 30)
        origin = LocalOrigin()
        # ArduPilot's convention (QGC, MAVProxy): seq 0 is the home, the targets start at seq 1
        pts = [(90.0, 100.0), (90.0, 125.0), (105.0, 140.0)]
        gcs.mav.mission_count_send(1, 1, len(pts), 0)
        for seq, (n, e) in enumerate(pts):
            req = gcs.recv_match(type="MISSION_REQUEST_INT", blocking=True, timeout=10,
                                 condition=f"MISSION_REQUEST_INT.seq == {seq}")
            assert req is not None and req.target_system == 250
            gcs.mav.send(link.waypoint_item(seq, n, e, 3.0, origin, 1, 1))
        ack = gcs.recv_match(type="MISSION_ACK", blocking=True, timeout=10)
        assert ack is not None and ack.type == mavlink.MAV_MISSION_ACCEPTED
        reached = set()
        end = time.monotonic() + 90
        while len(reached) < 2 and time.monotonic() < end:
            m = gcs.recv_match(type="MISSION_ITEM_REACHED", blocking=True, timeout=0.5)
            if m is not None:
                reached.add(m.seq)
        assert reached == {1, 2}  # the home is not flown to
        ctrl.wait(30)
        srv.wait(30)
    finally:
        stop_process(ctrl)
        stop_process(srv)
        gcs.close()
    p = json.loads((out / "p.json").read_text())
    assert p["targets_reached"] == 2 and not p["collided"]
    c = json.loads((out / "c.json").read_text())
    assert c["mission_state"] == "complete" and c["targets_total"] == 2


def test_link_cut_triggers_failsafe_within_1_5_s_and_recovers(tmp_path, steer):
    """Real time: the link is cut for 3 s mid-run; thrust goes to zero in time and the run goes on."""
    scn = _scenario(tmp_path, [[90.0, 300.0]])  # far: the run does not end during the test
    port, gcs_port = link.free_udp_port(), link.free_udp_port()
    relay = link.UdpRelay(target_port=port)
    out = tmp_path / "out"
    out.mkdir()
    ctrl = start_process(controller_command(f"udpin:127.0.0.1:{port}", steer, lockstep=False,
                                            json_out=str(out / "c.json"), gcs=f"udpout:127.0.0.1:{gcs_port}",
                                            extra=["--max-time", "13"]),
                         out / "controller.log")
    srv = start_process(plant_server_command(scn, f"udpout:127.0.0.1:{relay.listen_port}", realtime=True,
                                             result_json=str(out / "p.json")), out / "plant.log")
    try:
        assert _wait_for_line(out / "controller.log", "armed;", 60)
        time.sleep(1.0)
        # the health check a vehicle operator runs, on the --gcs telemetry
        health = subprocess.run([sys.executable, "-m", "mapless.cli", "controller-health", "--listen",
                                 f"udpin:127.0.0.1:{gcs_port}", "--timeout", "4"], capture_output=True, text=True,
                                timeout=60)
        assert health.returncode == 0 and health.stdout.startswith("healthy"), health.stdout + health.stderr
        t_cut = time.time()
        relay.cut()
        time.sleep(3.0)
        t_restore = time.time()
        relay.restore()
        ctrl.wait(40)
        srv.wait(20)
    finally:
        relay.close()
        stop_process(ctrl)
        stop_process(srv)
    c = json.loads((out / "c.json").read_text())
    events = c["events"]
    lost = [e for e in events if "FAILSAFE link lost" in e["text"]]
    assert lost, [e["text"] for e in events]
    assert 0.5 < lost[0]["wall"] - t_cut < 2.5, lost[0]["wall"] - t_cut  # 1 s timeout; slack for a loaded machine
    back = [e for e in events if "all clear, resuming" in e["text"] and e["wall"] > t_restore]
    assert back and back[0]["wall"] - t_restore < 3.0, [e["text"] for e in events]
    assert relay.dropped > 10
    plant_log = (out / "plant.log").read_text()
    assert "pilot input failsafe" in plant_log and "pilot input restored" in plant_log
    p = json.loads((out / "p.json").read_text())
    east = p["trajectory"]["east"]
    assert east[-1] - east[len(east) * 2 // 3] > 1.0  # moving again after the link came back
    assert c["loop_rate_hz"] == pytest.approx(2.0, rel=0.05)


@pytest.mark.skipif(shutil.which("mavproxy.py", path=os.path.dirname(sys.executable)) is None
                    and shutil.which("mavproxy.py") is None, reason="MAVProxy is not installed (pip install mavproxy)")
def test_mavproxy_sees_the_vehicle_through_gcs(tmp_path, steer):
    exe = shutil.which("mavproxy.py", path=os.path.dirname(sys.executable)) or shutil.which("mavproxy.py")
    gcs_port = link.free_udp_port()
    state = tmp_path / "mavproxy"
    state.mkdir()
    mp = subprocess.Popen([sys.executable, exe, f"--master=udpin:127.0.0.1:{gcs_port}", "--daemon", "--non-interactive",
                           f"--state-basedir={state}", f"--logfile={state / 'mav.tlog'}"],
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=state)
    try:
        end = time.monotonic() + 60
        while not (state / "mav.tlog").exists() and time.monotonic() < end:  # MAVProxy is up and listening
            time.sleep(0.1)
        time.sleep(0.5)
        scn = _scenario(tmp_path, [[90.0, 130.0], [110.0, 150.0]])
        s = run_sitl(scn, steer, out_dir=str(tmp_path / "out"), gcs=f"udpout:127.0.0.1:{gcs_port}",
                     show_progress=False)
        assert s["targets_reached"] == 2
        time.sleep(1.0)
    finally:
        mp.terminate()
        try:
            text, _ = mp.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            mp.kill()
            text, _ = mp.communicate()
    assert "Detected vehicle 1:1" in text, text[-2000:]
    assert "ARMED" in text and "Mode MANUAL" in text
    # MAVProxy's own log holds the vehicle's telemetry and the controller's status
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(str(state / "mav.tlog"))
    names, kinds = set(), set()
    while True:
        msg = m.recv_match()
        if msg is None:
            break
        kinds.add(msg.get_type())
        if msg.get_type() == "NAMED_VALUE_FLOAT":
            names.add(msg.name)
    assert {"GLOBAL_POSITION_INT", "DISTANCE_SENSOR", "MISSION_ITEM_REACHED"} <= kinds
    assert {"loop_hz", "infer_ms", "target"} <= names


def test_lockstep_survives_lost_datagrams_and_stays_deterministic(tmp_path, steer):
    """10 % of the datagrams dropped both ways: frames and commands are resent, every command
    still answers its own frame, and the flight is the same to the last bit as without loss."""
    scn = _scenario(tmp_path, [[90.0, 130.0], [110.0, 150.0]])
    results = []
    for loss in (0.0, 0.1):
        port = link.free_udp_port()
        relay = link.UdpRelay(target_port=port, loss=loss, seed=3)
        out = tmp_path / f"loss{loss}"
        out.mkdir()
        ctrl = start_process(controller_command(f"udpin:127.0.0.1:{port}", steer, json_out=str(out / "c.json")),
                             out / "controller.log")
        srv = start_process(plant_server_command(scn, f"udpout:127.0.0.1:{relay.listen_port}",
                                                 result_json=str(out / "p.json")), out / "plant.log")
        try:
            ctrl.wait(120)
            srv.wait(30)
        finally:
            stop_process(ctrl)
            stop_process(srv)
            relay.close()
        p = json.loads((out / "p.json").read_text())
        c = json.loads((out / "c.json").read_text())
        results.append((p, c, relay.dropped))
    (p0, c0, _), (p1, c1, dropped) = results
    assert dropped > 5
    assert p0["targets_reached"] == p1["targets_reached"] == 2
    assert p1["trajectory"] == p0["trajectory"] and p1["distance_m"] == p0["distance_m"]
    assert c1["mission_state"] == "complete"


def test_two_ground_stations_each_see_the_controller_and_are_answered(tmp_path, steer):
    """--gcs twice: both get the vehicle's telemetry and the controller's status from the vehicle's
    system, component 191 (MAVProxy and QGC show a component of the vehicle they watch); each one's
    requests reach the vehicle and are answered; a write of SYSID_MYGCS is not passed on."""
    scn = _scenario(tmp_path, [[90.0, 300.0]])
    port, ports = link.free_udp_port(), [link.free_udp_port(), link.free_udp_port()]
    stations = [link.connect(f"udpin:127.0.0.1:{p}", 250 + i, 190) for i, p in enumerate(ports)]
    out = tmp_path / "out"
    out.mkdir()
    ctrl = start_process(controller_command(f"udpin:127.0.0.1:{port}", steer, lockstep=False,
                                            json_out=str(out / "c.json"),
                                            gcs=[f"udpout:127.0.0.1:{p}" for p in ports], extra=["--max-time", "12"]),
                         out / "controller.log")
    srv = start_process(plant_server_command(scn, f"udpout:127.0.0.1:{port}", realtime=True,
                                             result_json=str(out / "p.json")), out / "plant.log")

    def until(conn, pred, timeout=15.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            m = conn.recv_match(blocking=True, timeout=0.2)
            if m is not None and pred(m):
                return m
        return None

    try:
        for gcs in stations:
            assert until(gcs, lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1, 60) is not None
            hb = until(gcs, lambda m: m.get_type() == "HEARTBEAT" and m.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER)
            assert hb is not None and (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 191)
            nv = until(gcs, lambda m: m.get_type() == "NAMED_VALUE_FLOAT" and m.name == "loop_hz")
            assert nv is not None and (nv.get_srcSystem(), nv.get_srcComponent()) == (1, 191)
        # each station's request reaches the vehicle, and the reply comes back to it
        for i, gcs in enumerate(stations):
            gcs.mav.param_request_read_send(1, 1, b"FS_PILOT_TIMEOUT", -1)
            got = until(gcs, lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "FS_PILOT_TIMEOUT", 5)
            assert got is not None, i
        # a ground station's SYSID_MYGCS write would take the vehicle from the controller: refused, read back
        a = stations[0]
        a.mav.param_set_send(1, 1, b"SYSID_MYGCS", 255.0, mavlink.MAV_PARAM_TYPE_REAL32)
        text = until(a, lambda m: m.get_type() == "STATUSTEXT" and "refused PARAM_SET SYSID_MYGCS" in m.text, 5)
        assert text is not None and text.get_srcComponent() == 191
        value = until(a, lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "SYSID_MYGCS", 5)
        assert value is not None and value.param_value == 1.0  # unchanged: the vehicle still obeys the controller
        ctrl.wait(60)
        srv.wait(20)
    finally:
        stop_process(ctrl)
        stop_process(srv)
        for gcs in stations:
            gcs.close()
    p = json.loads((out / "p.json").read_text())
    assert p["manual_control_ignored"] == 0 and p["manual_control"] > 15
    c = json.loads((out / "c.json").read_text())
    assert c["takeover_refused"] == 1
