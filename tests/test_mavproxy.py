"""MAVProxy, the ground station most ArduSub users script, connected to the controller's --gcs
output: it shows the controller's STATUSTEXT (issue 24, defect 7: as system 255, the ground
stations' own id, the controller was hidden; as component 191 of the vehicle's system it is shown).

MAVProxy 1.8 follows one (system, component) once it has seen the autopilot's HEARTBEAT, unless
it is given the system to watch (`--target-system 1`): then it prints the STATUSTEXT of every
component of that system, the controller's too (controller/README.md, section 7)."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import threading
import time

import pytest

from mapless.mavlink import link
from mapless.mavlink.link import mavlink
from mapless.mavlink.sitl import run_sitl

sys.path.insert(0, os.path.dirname(__file__))
from controller_support import save, steer_model  # noqa: E402
from test_sitl import _scenario  # noqa: E402

MAVPROXY = shutil.which("mavproxy.py", path=os.path.dirname(sys.executable)) or shutil.which("mavproxy.py")
pytestmark = pytest.mark.skipif(MAVPROXY is None, reason="MAVProxy is not installed (the dev extra has it)")


class MavProxy:
    """MAVProxy listening on UDP `port` as a user starts it, watching system 1 (`--target-system 1`,
    which shows every component's STATUSTEXT): headless (`--daemon`), or `interactive`, typed at
    through its stdin. Its console is read line by line into `lines`."""

    def __init__(self, tmp_path, port: int, interactive: bool = False):
        self.state = tmp_path / "mavproxy"
        self.state.mkdir()
        args = [sys.executable, MAVPROXY, f"--master=udpin:127.0.0.1:{port}", "--target-system=1",
                f"--state-basedir={self.state}", f"--logfile={self.state / 'mav.tlog'}"]
        if not interactive:
            args += ["--daemon", "--non-interactive"]
        self.proc = subprocess.Popen(args, stdin=subprocess.PIPE if interactive else subprocess.DEVNULL,
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=self.state,
                                     bufsize=1)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=lambda: self.lines.extend(iter(self.proc.stdout.readline, "")),
                                        daemon=True)
        self._reader.start()
        end = time.monotonic() + 60
        while not (self.state / "mav.tlog").exists() and time.monotonic() < end:  # up and listening
            time.sleep(0.1)
        time.sleep(0.5)

    @property
    def text(self) -> str:
        return "".join(self.lines)

    def said(self, text: str, timeout: float = 60.0, since: int = 0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if any(text in ln for ln in self.lines[since:]):
                return True
            time.sleep(0.05)
        return False

    def type_in(self, command: str) -> None:
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def stop(self) -> str:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._reader.join(10)
        return self.text

    def records(self, kind: str) -> list:
        """The messages of type `kind` in MAVProxy's telemetry log."""
        from pymavlink import mavutil

        log = mavutil.mavlink_connection(str(self.state / "mav.tlog"))
        out = []
        while (msg := log.recv_match(type=kind)) is not None:
            out.append(msg)
        return out


@pytest.fixture
def mavproxy(tmp_path):
    """Start MAVProxy on a port (`mavproxy(port, interactive=False)`); stopped after the test."""
    started = []

    def start(port: int, interactive: bool = False) -> MavProxy:
        started.append(MavProxy(tmp_path, port, interactive))
        return started[-1]

    yield start
    for mp in started:
        mp.stop()


def test_mavproxy_shows_the_controllers_statustext(tmp_path, mavproxy):
    steer = save(steer_model(), tmp_path / "steer.onnx")
    port = link.free_udp_port()
    mp = mavproxy(port)
    scn = _scenario(tmp_path, [[90.0, 130.0], [110.0, 150.0]])
    s = run_sitl(scn, steer, out_dir=str(tmp_path / "out"), gcs=f"udpout:127.0.0.1:{port}", show_progress=False,
                 png=False)
    assert s["targets_reached"] == 2
    time.sleep(1.0)
    text = mp.stop()
    assert "Detected vehicle 1:1" in text, text[-2000:]
    # the controller's own STATUSTEXTs (component 191 of the vehicle's system), printed by MAVProxy
    for said in ("armed; flying 2 targets", "target 1/2 reached", "mission complete: 2/2 targets"):
        assert said in text, (said, text[-3000:])
    # and its NAMED_VALUE_FLOATs are in MAVProxy's log, from 1:191
    assert (1, 191) in {(m.get_srcSystem(), m.get_srcComponent()) for m in mp.records("NAMED_VALUE_FLOAT")}


def test_mavproxy_hides_a_controller_at_the_ground_stations_id(tmp_path, mavproxy):
    """The same run with the old ids (--sysid 255, the vehicle's SYSID_MYGCS 255): MAVProxy records the
    controller's STATUSTEXT but does not show it: what the issue reported."""
    steer = save(steer_model(), tmp_path / "steer.onnx")
    port = link.free_udp_port()
    mp = mavproxy(port)
    scn = _scenario(tmp_path, [[90.0, 130.0]])
    s = run_sitl(scn, steer, out_dir=str(tmp_path / "out"), gcs=f"udpout:127.0.0.1:{port}", show_progress=False,
                 png=False, controller_extra=["--sysid", "255"], server_extra=["--gcs-sysid", "255"])
    assert s["targets_reached"] == 1
    time.sleep(1.0)
    text = mp.stop()
    assert "AP: reached waypoint 1/1" in text  # the vehicle's own are shown
    assert "armed; flying" not in text and "mission complete" not in text


@pytest.mark.slow
def test_mavproxy_guided_arm_wpl_upload_and_auto(tmp_path, mavproxy):
    """MAVProxy on the controller's --gcs link, typed at as a user would (its stdin): `mode GUIDED`
    (the controller holds), `arm throttle`, `wp load` of a QGC WPL 110 file (uploaded to the
    vehicle, downloaded by the controller), `mode AUTO`: the controller flies it in GUIDED, and
    MAVProxy's console shows the controller's STATUSTEXT."""
    import json

    from mapless.mavlink.sitl import controller_command, plant_server_command, start_process, stop_process

    from gcs_session import geo, open_water

    steer = save(steer_model(), tmp_path / "steer.onnx")
    out = tmp_path / "run"
    out.mkdir()
    pts = [(90.0, 100.0), (95.0, 125.0), (105.0, 140.0)]  # seq 0: home
    wpl = out / "m.waypoints"
    wpl.write_text("QGC WPL 110\n" + "".join(
        f"{i}\t{int(i == 0)}\t{0 if i == 0 else 3}\t16\t0\t0\t0\t0\t{lat:.8f}\t{lon:.8f}\t{0 if i == 0 else -2}\t1\n"
        for i, (lat, lon) in enumerate(geo(n, e) for n, e in pts)))
    port, gcs_port = link.free_udp_port(), link.free_udp_port()
    mp = mavproxy(gcs_port, interactive=True)
    scn = open_water(tmp_path, [[90.0, 300.0]])
    ctrl = srv = None
    try:
        assert mp.said("Waiting for heartbeat", 60), mp.text
        ctrl = start_process(controller_command(f"udpin:127.0.0.1:{port}", steer, json_out=str(out / "c.json"),
                                                gcs=f"udpout:127.0.0.1:{gcs_port}",
                                                extra=["--command", "guided", "--start", "command"]),
                             out / "controller.log")
        srv = start_process(plant_server_command(scn, f"udpout:127.0.0.1:{port}", result_json=str(out / "p.json"),
                                                 extra=["--no-mission"]), out / "plant.log")
        assert mp.said("Detected vehicle 1:1", 60) and mp.said("Mode MANUAL", 30), mp.text
        mark = len(mp.lines)
        mp.type_in("mode GUIDED")
        assert mp.said("Got COMMAND_ACK: DO_SET_MODE: ACCEPTED", 20, mark), mp.text
        assert mp.said("GUIDED: holding for a target", 20, mark), mp.text  # the controller's, shown
        mp.type_in("arm throttle")
        assert mp.said("ARMED", 20, mark), mp.text
        mp.type_in(f"wp load {wpl}")
        assert mp.said("Sent all 3 waypoints", 20, mark) and mp.said("mission received: 2 waypoints", 20, mark)
        assert _wait_file_text(out / "controller.log", "AUTO or MISSION_START flies it", 30)
        mp.type_in("mode AUTO")
        assert mp.said("Mode GUIDED", 30, mark), mp.text  # the controller drives the vehicle in GUIDED
        assert mp.said("AUTO: flying the mission", 30, mark), mp.text
        assert mp.said("reached waypoint 2/2", 90, mark), mp.text
        ctrl.wait(60)
        srv.wait(30)
    finally:
        for proc in (ctrl, srv):
            if proc is not None:
                stop_process(proc)
        mp.stop()
    c = json.loads((out / "c.json").read_text())
    p = json.loads((out / "p.json").read_text())
    assert c["mission_state"] == "complete" and c["command"] == "guided" and c["ground_station"]["requests"]["auto"] == 1
    assert p["targets_reached"] == 2 and not p["collided"]
    # what MAVProxy showed came from the controller (system 1, component 191), as its log says
    texts = [m.text for m in mp.records("STATUSTEXT") if m.get_srcComponent() == mavlink.MAV_COMP_ID_ONBOARD_COMPUTER]
    assert any("GUIDED: holding for a target" in t for t in texts), texts
    assert any("AUTO: flying the mission" in t for t in texts), texts


def _wait_file_text(path, text, timeout):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if path.exists() and text in path.read_text():
            return True
        time.sleep(0.1)
    return False
