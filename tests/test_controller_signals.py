"""SIGTERM (what systemd sends on `systemctl stop`) stops the controller as SIGINT does: zero
thrust, disarm, the --json summary; then the process ends by the signal (controller/README.md,
section 2). The supervisors (`mapless sitl`, `mapless hil`) stop their children the same way."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mapless.mavlink import link
from mapless.mavlink.sitl import controller_command, plant_server_command, start_process, stop_process

sys.path.insert(0, os.path.dirname(__file__))
from controller_support import save, steer_model  # noqa: E402
from test_sitl import _scenario, _wait_for_line  # noqa: E402


def _tlog_messages(path):
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(str(path))
    out = []
    while True:
        msg = m.recv_match()
        if msg is None:
            return out
        out.append(msg)


def _children(pid: int) -> list[int]:
    try:
        return [int(x) for x in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return Path(f"/proc/{pid}").exists() and "zombie" not in Path(f"/proc/{pid}/status").read_text()


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_stop_signal_zeroes_thrust_disarms_and_writes_the_summary(tmp_path, signum):
    policy = save(steer_model(surge=0.7), tmp_path / "steer.onnx")  # full ahead: the zero is ours, not the policy's
    scn = _scenario(tmp_path, [[90.0, 300.0]])  # far: the mission is still on when the signal comes
    port = link.free_udp_port()
    out = tmp_path / "out"
    out.mkdir()
    ctrl = start_process(controller_command(f"udpin:127.0.0.1:{port}", policy, lockstep=False,
                                            tlog=str(out / "c.tlog"), json_out=str(out / "c.json")),
                         out / "controller.log")
    srv = start_process(plant_server_command(scn, f"udpout:127.0.0.1:{port}", realtime=True,
                                             result_json=str(out / "p.json")), out / "plant.log")
    try:
        assert _wait_for_line(out / "controller.log", "armed;", 60), (out / "controller.log").read_text()
        time.sleep(2.0)  # a few ticks with thrust
        t_signal = time.time()
        ctrl.send_signal(signum)
        ctrl.wait(20)
        srv.wait(20)  # --exit-on-disarm: the vehicle ends when the controller has disarmed it
    finally:
        stop_process(ctrl)
        stop_process(srv)
    log = (out / "controller.log").read_text()
    # the process ends by the signal after its clean-up: what systemd counts as a clean stop
    assert ctrl.returncode == -signum, (ctrl.returncode, log[-2000:])
    c = json.loads((out / "c.json").read_text())
    assert c["stopped_by"] == signal.Signals(signum).name and c["mission_state"] == "active"
    assert any(f"stopped by {signal.Signals(signum).name}" in e["text"] for e in c["events"])
    assert "disarmed" in log and "disarm not acknowledged" not in log
    # what went out after the signal: zero thrust, then the disarm command
    sent = [m for m in _tlog_messages(out / "c.tlog") if m.get_srcComponent() == 191 and m._timestamp >= t_signal - 0.05]
    manual = [m for m in sent if m.get_type() == "MANUAL_CONTROL"]
    disarm = [i for i, m in enumerate(sent) if m.get_type() == "COMMAND_LONG"
              and m.command == link.mavlink.MAV_CMD_COMPONENT_ARM_DISARM and m.param1 == 0]
    assert disarm, [m.get_type() for m in sent]
    zero = [i for i, m in enumerate(sent) if m.get_type() == "MANUAL_CONTROL" and (m.x, m.r) == (0, 0)]
    assert zero and zero[0] < disarm[0]
    assert all((m.x, m.r) == (0, 0) for m in manual[1:]), [(m.x, m.r) for m in manual]
    p = json.loads((out / "p.json").read_text())
    assert p["commands"][str(link.mavlink.MAV_CMD_COMPONENT_ARM_DISARM)] >= 2  # armed, then disarmed
    assert "DISARMED" in (out / "plant.log").read_text()


def _supervisor(args, out: Path):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-m", "mapless.cli", *args], stdout=open(out / "supervisor.log", "w"),
                            stderr=subprocess.STDOUT, env=env)


@pytest.mark.parametrize("command", ["sitl", "hil"])
def test_sigterm_to_the_supervisor_stops_its_children_cleanly(tmp_path, command):
    policy = save(steer_model(surge=0.7), tmp_path / "steer.onnx")
    scn = _scenario(tmp_path, [[90.0, 300.0]])
    out = tmp_path / "run"
    out.mkdir()
    if command == "sitl":
        args = ["sitl", "--scenario", str(scn.path), "--policy", policy, "--realtime", "--out", str(out),
                "--json", str(tmp_path / "run.json")]
    else:
        args = ["hil", "--scenario", str(scn.path), "--policy", policy, "--link", "udp", "--duration", "120",
                "--out", str(out), "--json", str(tmp_path / "run.json"), "--no-plot"]
    sup = _supervisor(args, tmp_path)
    try:
        assert _wait_for_line(out / "controller.log", "armed;", 60), (tmp_path / "supervisor.log").read_text()
        time.sleep(1.5)
        children = _children(sup.pid)
        assert len(children) == 2, children  # the controller and the plant-server
        sup.send_signal(signal.SIGTERM)
        sup.wait(40)
    finally:
        if sup.poll() is None:
            sup.kill()
            sup.wait()
    text = (tmp_path / "supervisor.log").read_text()
    assert sup.returncode == -signal.SIGTERM, text[-2000:]
    assert not [pid for pid in children if _alive(pid)]  # nothing left running
    c = json.loads((out / "controller.json").read_text())
    assert c["stopped_by"] == "SIGTERM"  # the controller got SIGTERM from its supervisor and disarmed
    assert "disarmed" in (out / "controller.log").read_text()
    s = json.loads((tmp_path / "run.json").read_text())
    assert s["stopped_by"] == "SIGTERM"
