"""A serial link (URL DEVICE:BAUD): the plant-server and the controller over a pair of
pseudo-terminals joined by a byte pump, as over a companion computer's UART."""
from __future__ import annotations

import json
import os
import select
import sys
import threading
import tty

import pytest

from mapless.mavlink.sitl import controller_command, plant_server_command, start_process, stop_process
from mapless.plant.scenario import load_scenario, open_water_toml

sys.path.insert(0, os.path.dirname(__file__))
from controller_support import save, steer_model  # noqa: E402

pytestmark = pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs pseudo-terminals")


class PtyCable:
    """Two pseudo-terminals; what is written to one slave comes out of the other."""

    def __init__(self):
        self.a_master, a_slave = os.openpty()
        self.b_master, b_slave = os.openpty()
        for fd in (a_slave, b_slave):
            tty.setraw(fd)
        self.a_name, self.b_name = os.ttyname(a_slave), os.ttyname(b_slave)
        self._slaves = (a_slave, b_slave)  # kept open so the pty stays up between the processes' opens
        self.stop = threading.Event()
        self.bytes = 0
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        peer = {self.a_master: self.b_master, self.b_master: self.a_master}
        while not self.stop.is_set():
            r, _, _ = select.select(list(peer), [], [], 0.1)
            for fd in r:
                try:
                    data = os.read(fd, 65536)
                    os.write(peer[fd], data)
                    self.bytes += len(data)
                except OSError:
                    pass

    def close(self):
        self.stop.set()
        self.thread.join(timeout=2)
        for fd in (self.a_master, self.b_master, *self._slaves):
            try:
                os.close(fd)
            except OSError:
                pass


def test_sitl_over_a_serial_link(tmp_path):
    scn_file = tmp_path / "open.toml"
    scn_file.write_text(open_water_toml("open-serial", [[90.0, 125.0]], description="test",
                                        max_steps_per_target=200))
    scn = load_scenario(scn_file)
    policy = save(steer_model(), tmp_path / "steer.onnx")
    cable = PtyCable()
    out = tmp_path / "out"
    out.mkdir()
    ctrl = start_process(controller_command(f"{cable.a_name}:921600", policy, lockstep=True,
                                            json_out=str(out / "c.json")), out / "controller.log")
    srv = start_process(plant_server_command(scn, f"{cable.b_name}:921600", result_json=str(out / "p.json")),
                        out / "plant.log")
    try:
        ctrl.wait(120)
        srv.wait(30)
    finally:
        stop_process(ctrl)
        stop_process(srv)
        cable.close()
    c = json.loads((out / "c.json").read_text())
    p = json.loads((out / "p.json").read_text())
    assert p["targets_reached"] == 1 and c["mission_state"] == "complete", (out / "controller.log").read_text()[-1500:]
    assert cable.bytes > 10000
