"""A plant-server and a controller as two processes over UDP loopback, with a pymavlink ground
station on the controller's --gcs link (tests of GUIDED, AUTO and the pilot's override)."""
from __future__ import annotations

import json
import signal
import time
from pathlib import Path

from mapless.mavlink import link
from mapless.mavlink.link import LocalOrigin, mavlink
from mapless.mavlink.sitl import controller_command, plant_server_command, start_process, stop_process
from mapless.plant.scenario import load_scenario, open_water_toml

def open_water(tmp_path, points, name="open-water", max_steps_per_target=400):
    """The open-water scenario (plant/scenario.py) with the targets `points`, written to tmp_path."""
    p = tmp_path / f"{name}.toml"
    p.write_text(open_water_toml(name, points, description="test: open water",
                                 max_steps_per_target=max_steps_per_target))
    return load_scenario(p)


def geo(north, east):
    """Latitude/longitude of a local position, around the plant-server's default origin."""
    return LocalOrigin().to_global(north, east)


class Session:
    """Start with `with Session(...) as s:`; s.gcs is the ground station's connection."""

    def __init__(self, tmp_path, scenario, policy, controller_extra=(), server_extra=(), lockstep=True,
                 tlog=False):
        self.out = Path(tmp_path) / "run"
        self.out.mkdir(parents=True, exist_ok=True)
        port, gcs_port = link.free_udp_port(), link.free_udp_port()
        self.gcs = link.connect(f"udpin:127.0.0.1:{gcs_port}", 250, 190)
        self.tlog = str(self.out / "controller.tlog") if tlog else None
        self.ctrl = start_process(controller_command(f"udpin:127.0.0.1:{port}", policy, lockstep=lockstep,
                                                     json_out=str(self.out / "c.json"), tlog=self.tlog,
                                                     gcs=f"udpout:127.0.0.1:{gcs_port}", extra=list(controller_extra)),
                                  self.out / "controller.log")
        self.srv = start_process(plant_server_command(scenario, f"udpout:127.0.0.1:{port}", realtime=not lockstep,
                                                      result_json=str(self.out / "p.json"), extra=list(server_extra)),
                                 self.out / "plant.log")
        self.controller_ids = None
        self.texts: list[str] = []  # every STATUSTEXT seen on the ground station's link
        self.acks: list = []  # every COMMAND_ACK / MISSION_ACK seen
        self.last = {}  # the last message of each type
        self._chunks = {}  # STATUSTEXT id -> the text of its chunks so far

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- receiving --------------------------------------------------------------------------------
    def _take(self, m) -> None:
        kind = m.get_type()
        self.last[kind] = m
        if kind == "STATUSTEXT":
            if m.id:  # a long text in 50-character chunks (MAVLink 2): the text so far
                self._chunks[m.id] = self._chunks.get(m.id, "") + m.text
                self.texts.append(self._chunks[m.id])
            else:
                self.texts.append(m.text)
        elif kind in ("COMMAND_ACK", "MISSION_ACK"):
            self.acks.append(m)
        elif kind == "HEARTBEAT" and m.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER:
            self.controller_ids = (m.get_srcSystem(), m.get_srcComponent())

    def wait(self, pred, timeout: float, what: str = ""):
        """Read until pred(msg) holds for a message; returns it (None on timeout)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            m = self.gcs.recv_msg()
            if m is None:
                link.wait_readable([self.gcs], 0.05)
                continue
            if m.get_type() == "BAD_DATA":
                continue
            self._take(m)
            if pred(m):
                return m
        return None

    def wait_text(self, fragment: str, timeout: float = 60.0, since: int = 0) -> bool:
        """Whether a STATUSTEXT holding `fragment` came (after the first `since` texts)."""
        def seen(m=None):
            return any(fragment in t for t in self.texts[since:])

        return seen() or self.wait(lambda m: m.get_type() == "STATUSTEXT" and seen(), timeout) is not None

    def wait_ack(self, command: int, timeout: float = 10.0):
        return self.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command, timeout)

    def start(self, timeout: float = 60.0) -> None:
        """Until both heartbeats have come (the controller's and the vehicle's)."""
        self.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 and m.get_srcComponent() == 1,
                  timeout)
        if self.controller_ids is None:
            self.wait(lambda m: self.controller_ids is not None, timeout)
        assert self.controller_ids is not None, "no controller heartbeat on the ground station link"

    # -- sending ----------------------------------------------------------------------------------
    def command_long(self, command, params, target=None):
        ts, tc = target or self.controller_ids
        p = list(params) + [0.0] * (7 - len(params))
        self.gcs.mav.command_long_send(ts, tc, command, 0, *p)

    def command_int(self, command, frame, params, x, y, z=0.0, target=None):
        ts, tc = target or self.controller_ids
        p = list(params) + [0.0] * (4 - len(params))
        self.gcs.mav.command_int_send(ts, tc, frame, command, 0, 0, *p, x, y, z)

    def set_mode(self, name: str, target=(1, 1)):
        self.command_long(mavlink.MAV_CMD_DO_SET_MODE, (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                                        link.ARDUSUB_MODES[name]), target=target)

    # -- the end ----------------------------------------------------------------------------------
    def stop_controller(self, timeout: float = 30.0) -> dict:
        """SIGTERM to the controller (it stops cleanly: zero thrust, disarm, summary); its summary."""
        if self.ctrl.poll() is None:
            self.ctrl.send_signal(signal.SIGTERM)
        self.ctrl.wait(timeout)
        return self.controller_summary()

    def controller_summary(self) -> dict:
        return json.loads((self.out / "c.json").read_text())

    def plant_result(self, timeout: float = 30.0) -> dict:
        self.srv.wait(timeout)
        return json.loads((self.out / "p.json").read_text())

    def close(self) -> None:
        stop_process(self.ctrl)
        stop_process(self.srv)
        self.gcs.close()

    def logs(self) -> str:
        return "\n".join((self.out / n).read_text()[-3000:] for n in ("controller.log", "plant.log")
                         if (self.out / n).exists())
