"""mapless view: the tlog source, the decoding into frames (with the navigation re-run), the
read-only link, the server, the export, the bad-input lines, and a real browser on a SITL run."""
from __future__ import annotations

import json
import math
import os
import select
import shutil
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from mapless.cli import main
from mapless.controller.contract import SONAR_BEARING_DEG, SONAR_CONE_DEG, SONAR_RANGE_M
from mapless.controller.mission import Mission
from mapless.errors import UserError
from mapless.mavlink.link import Tlog, free_udp_port, mavlink
from mapless.view.replay import replay_frames
from mapless.view.server import FrameStore, ViewServer
from mapless.view.source import LiveSource, read_tlog
from mapless.view.state import ViewState

REPO = Path(__file__).resolve().parent.parent
SHIPPED = REPO / "controller" / "policies" / "default.onnx"
WALL_NORTH = 30.0  # a wall across the way north, from east -50 to 50
TARGET = (60.0, 0.0)


def _wall_range(north: float, bearing_deg: float) -> float:
    """The range a sonar at `north`, heading north, reads off the wall: the nearest point in its cone."""
    off = max(0.0, abs(bearing_deg) - SONAR_CONE_DEG / 2)
    r = (WALL_NORTH - north) / math.cos(math.radians(off)) if off < 90 else math.inf
    return r if r < SONAR_RANGE_M else SONAR_RANGE_M


def _telemetry(n_frames: int = 24, failsafe_at: int | None = None, mission: bool = False):
    """(t, msgbuf) of a vehicle flying north at 1 m/s towards the wall, with its controller's
    messages: what the plant-server and the controller put in a tlog, frame by frame. `mission`:
    the controller's download of a one-target mission (LOCAL_NED) first."""
    veh = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    ctl = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    out = []
    t0 = 1.7e9
    if mission:
        out.append((t0, veh.mission_count_encode(1, 191, 2, 0).pack(veh)))
        for seq, (n, e) in enumerate(((0.0, 0.0), TARGET)):
            item = veh.mission_item_int_encode(1, 191, seq, mavlink.MAV_FRAME_LOCAL_NED, 16, 0, 1, 0, 3.0, 0, 0,
                                               int(n * 1e4), int(e * 1e4), 0.0, 0)
            out.append((t0, item.pack(veh)))
    for k in range(n_frames):
        ms = 500 * k
        t = t0 + ms / 1000.0
        north = 4.0 + 0.5 * k
        msgs = []
        if k % 2 == 0:
            msgs.append((veh, veh.heartbeat_encode(mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                   mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 19, mavlink.MAV_STATE_ACTIVE)))
            state = mavlink.MAV_STATE_CRITICAL if failsafe_at is not None and k >= failsafe_at else mavlink.MAV_STATE_ACTIVE
            msgs.append((ctl, ctl.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                                   state)))
        msgs.append((veh, veh.attitude_encode(ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)))
        msgs.append((veh, veh.local_position_ned_encode(ms, north, 0.0, 0.0, 1.0, 0.0, 0.0)))
        for i, b in enumerate(SONAR_BEARING_DEG):
            r = _wall_range(north, b)
            cur = 2000 if r >= SONAR_RANGE_M else int(round(r * 100))
            msgs.append((veh, veh.distance_sensor_encode(ms, 10, 2000, cur, 1, i + 1, 0, 0)))
        msgs.append((veh, veh.system_time_encode(int(t * 1e6), ms)))
        out += [(t, m.pack(mav)) for mav, m in msgs]
        # the controller's command, 10 ms late on odd ticks
        cmd = ctl.manual_control_encode(1, 500, 0, 500, 0, 0)
        out.append((t + 0.002 + (0.010 if k % 2 else 0.0), cmd.pack(ctl)))
        if k == 3:  # a long STATUSTEXT in two MAVLink 2 chunks (id 7)
            for seq, part in enumerate(("route: no progress in 10 s, the tracker flies over", " there")):
                out.append((t, ctl.statustext_encode(mavlink.MAV_SEVERITY_INFO, part.encode(), 7, seq).pack(ctl)))
        if failsafe_at is not None and k == failsafe_at:
            text = b"FAILSAFE link lost (vehicle silent 1.0 s)"
            out.append((t, ctl.statustext_encode(mavlink.MAV_SEVERITY_CRITICAL, text, 0, 0).pack(ctl)))
    return out


def _write_tlog(path: Path, records) -> Path:
    tlog = Tlog(path)
    for t, buf in records:
        tlog.write(buf, t)
    tlog.close()
    return path


def _mission():
    return Mission([TARGET], 3.0, source="test")


# -- the tlog source ---------------------------------------------------------------------------------
def test_read_tlog_decodes_every_record_with_its_time(tmp_path):
    records = _telemetry(6)
    msgs = read_tlog(_write_tlog(tmp_path / "run.tlog", records))
    assert len(msgs) == len(records)
    assert [round(t, 3) for t, _ in msgs] == [round(t, 3) for t, _ in records]  # Tlog rounds to 4 us
    assert msgs[2][1].get_type() == "ATTITUDE" and msgs[3][1].x == pytest.approx(4.0)


def test_read_tlog_keeps_a_run_cut_short(tmp_path):
    p = _write_tlog(tmp_path / "run.tlog", _telemetry(4))
    data = p.read_bytes()
    p.write_bytes(data[:-5])  # the last record half written
    assert len(read_tlog(p)) == len(_telemetry(4)) - 1


@pytest.mark.parametrize("content, words", [
    (b"", "empty"),
    (b"format = 1\nname = 'not a log'\n" * 20, "not a MAVLink telemetry log"),
    (os.urandom(4000), "not a MAVLink telemetry log"),
])
def test_not_a_tlog_is_refused_in_one_line(tmp_path, capsys, content, words):
    p = tmp_path / "bad.tlog"
    p.write_bytes(content)
    assert main(["view", str(p)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(p) in err and words in err, err


def test_garbage_after_good_records_names_the_offset(tmp_path):
    p = _write_tlog(tmp_path / "run.tlog", _telemetry(2))
    good = p.stat().st_size
    p.write_bytes(p.read_bytes() + b"\x00" * 8 + b"garbage!" * 4)
    with pytest.raises(UserError, match=f"byte {good}: not a tlog record"):
        read_tlog(p)


# -- decoding and the navigation re-run ----------------------------------------------------------------
def test_frames_carry_pose_sonar_mode_loop_and_timeline(tmp_path):
    frames, stats = replay_frames(_write_tlog(tmp_path / "run.tlog", _telemetry(24)), _mission())
    assert stats["frames"] == len(frames) == 24 and stats["vehicle_s"] == pytest.approx(11.5)
    f = frames[10]
    assert f["pose"][:3] == pytest.approx([9.0, 0.0, 0.0]) and f["t"] == pytest.approx(5.0)
    assert f["sonar"] == pytest.approx([_wall_range(9.0, b) for b in SONAR_BEARING_DEG], abs=0.01)
    assert f["mode"] == "MANUAL" and f["armed"] and not f["failsafe"]
    assert f["loop_hz"] == pytest.approx(2.0, rel=0.02) and f["jitter_ms"] == pytest.approx(10.0, abs=0.5)
    kinds = [(e["kind"], e["text"]) for fr in frames for e in fr["events"]]
    assert ("mode", "mode MANUAL") in kinds and ("armed", "armed") in kinds
    # the two chunks are one entry
    assert ("statustext", "controller: route: no progress in 10 s, the tracker flies over there") in kinds


def test_the_grid_holds_the_wall_and_the_route_leads_round_it(tmp_path):
    frames, _ = replay_frames(_write_tlog(tmp_path / "run.tlog", _telemetry(24)), _mission())
    origin, cells = None, set()
    for f in frames:
        origin = f.get("grid_origin", origin)
        cells |= set(f.get("grid_add", ()))
        cells -= set(f.get("grid_del", ()))
    state = ViewState()
    assert origin is not None and len(cells) >= 5
    norths = [origin[0] + (c // state.n_cells + 0.5) * state.cell_m for c in cells]
    assert min(norths) > WALL_NORTH - 2 * state.cell_m and max(norths) < WALL_NORTH + 2 * state.cell_m
    # once the wall blocks the straight line to the target, the planner flies a route to a subgoal
    routed = [f for f in frames if f["behaviour"] in ("route", "tracker")]
    assert routed, [f["behaviour"] for f in frames]
    last = routed[-1]
    assert last["route"] and last["subgoal"] is not None
    assert last["route"][-1] == pytest.approx(list(TARGET), abs=state.cell_m)  # the route ends at the target
    assert frames[0]["behaviour"] == "target" and frames[0]["current"] == 0 and frames[0]["reached"] == []


def test_a_mission_in_the_stream_gives_the_targets(tmp_path):
    frames, _ = replay_frames(_write_tlog(tmp_path / "run.tlog", _telemetry(24, mission=True)))
    assert frames[0]["targets"] == [list(TARGET)] and frames[0]["radius"] == 3.0
    assert any(e["kind"] == "mission" for e in frames[0]["events"])
    assert any(f["behaviour"] == "route" for f in frames)


def test_a_failsafe_is_on_the_timeline_and_resets_the_memory(tmp_path):
    frames, _ = replay_frames(_write_tlog(tmp_path / "run.tlog", _telemetry(24, failsafe_at=20)), _mission())
    assert any(e["kind"] == "failsafe" for f in frames for e in f["events"])
    after = frames[20]
    assert after["failsafe"] and after["behaviour"] == "holding"
    assert after.get("grid_del"), "the planner's memory is dropped as the controller drops it"
    assert not frames[19]["failsafe"]


# -- live: read-only ---------------------------------------------------------------------------------
def test_live_udpin_shows_the_vehicle_and_never_sends_a_datagram():
    port = free_udp_port()
    state = ViewState(_mission())
    store = FrameStore()
    source = LiveSource(f"udpin:127.0.0.1:{port}", lambda m, t: store.extend(state.feed(m, t)), wait_s=5.0)
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 0))
    try:
        source.start()
        for _, buf in _telemetry(10):
            vehicle.sendto(buf, ("127.0.0.1", port))
            time.sleep(0.001)
        source.wait_first()
        end = time.monotonic() + 5.0
        while len(store.frames) < 10 and time.monotonic() < end:
            time.sleep(0.02)
        assert len(store.frames) == 10 and store.frames[-1]["pose"][0] == pytest.approx(8.5)
        # the vehicle's socket hears nothing back: no heartbeat, no request, ever
        ready, _, _ = select.select([vehicle], [], [], 1.5)
        assert not ready, vehicle.recv(2048)
        with pytest.raises(RuntimeError, match="read-only"):
            source.conn.mav.heartbeat_send(6, 8, 0, 0, 0)
    finally:
        source.close()
        vehicle.close()


def test_udpout_target_that_sends_nothing_is_an_error_and_gets_no_datagram(capsys):
    target = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    target.bind(("127.0.0.1", 0))
    try:
        url = f"udpout:127.0.0.1:{target.getsockname()[1]}"
        assert main(["view", "--connect", url, "--wait", "1", "--port", "0"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert err[-1].startswith("mapless view: error: --connect") and "no MAVLink data within 1 s" in err[-1]
        ready, _, _ = select.select([target], [], [], 0.2)
        assert not ready, "the view sent a datagram"
    finally:
        target.close()


def test_malformed_url_is_refused(capsys):
    assert main(["view", "--connect", "udpin:localhost", "--port", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert "udpin:localhost" in err and "KIND:HOST:PORT" in err


def test_a_tcp_vehicle_that_refuses_is_one_line_and_nothing_on_stdout():
    """pymavlink printed '[Errno 111] Connection refused sleeping' for each of its retries."""
    closed = socket.socket()
    closed.bind(("127.0.0.1", 0))
    port = closed.getsockname()[1]
    closed.close()  # nothing listens there now
    r = subprocess.run([sys.executable, "-m", "mapless.cli", "view", "--connect", f"tcp:127.0.0.1:{port}", "--port", "0"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and r.stdout == "", r.stdout
    assert r.stderr.strip().splitlines() == [
        f"mapless view: error: --connect: connection 'tcp:127.0.0.1:{port}': [Errno 111] Connection refused"]


def test_a_taken_port_is_refused(tmp_path, capsys):
    tlog = _write_tlog(tmp_path / "run.tlog", _telemetry(4))
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen()
    try:
        port = busy.getsockname()[1]
        assert main(["view", str(tlog), "--port", str(port)]) == 2
        err = capsys.readouterr().err.strip().splitlines()[-1]
        assert f"--port {port}" in err and "already in use" in err
    finally:
        busy.close()


# -- the server ----------------------------------------------------------------------------------
def test_server_serves_get_only_and_streams_frames():
    store = FrameStore()
    store.extend([{"k": 0}, {"k": 1}])
    server = ViewServer({"kind": "live"}, store, "127.0.0.1", 0)
    server.start()
    try:
        assert b"viewState" in urllib.request.urlopen(server.url, timeout=5).read()
        assert json.loads(urllib.request.urlopen(server.url + "meta.json", timeout=5).read()) == {"kind": "live"}
        assert json.loads(urllib.request.urlopen(server.url + "frames.json?from=1", timeout=5).read()) == [{"k": 1}]
        for method in ("POST", "PUT", "DELETE"):
            with pytest.raises(urllib.error.HTTPError) as exc:
                urllib.request.urlopen(urllib.request.Request(server.url + "events", data=b"{}", method=method), timeout=5)
            assert exc.value.code == 501
        events = urllib.request.urlopen(server.url + "events", timeout=5)
        assert json.loads(events.readline().decode().removeprefix("data: ")) == [{"k": 0}, {"k": 1}]
        threading.Timer(0.2, store.extend, ([{"k": 2}],)).start()
        events.readline()
        assert json.loads(events.readline().decode().removeprefix("data: ")) == [{"k": 2}]
        events.close()
    finally:
        server.close()


# -- export ----------------------------------------------------------------------------------------
def test_export_gif_and_png_strip(tmp_path):
    from PIL import Image

    tlog = _write_tlog(tmp_path / "run.tlog", _telemetry(12))
    assert main(["view", str(tlog), "--export", str(tmp_path / "run.gif"), "--every", "2"]) == 0
    with Image.open(tmp_path / "run.gif") as im:
        assert im.n_frames == 7  # frames 0, 2, ..., 10 and the last
    assert main(["view", str(tlog), "--export", str(tmp_path / "run.png")]) == 0
    with Image.open(tmp_path / "run.png") as im:
        assert im.width > 1000
    assert main(["view", str(tlog), "--export", str(tmp_path / "run.avi")]) == 2


# -- a real browser on a SITL run --------------------------------------------------------------------
def _browser():
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.options import Options
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        pytest.skip("selenium is not installed (pip install -e .[dev])")
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    driver = shutil.which("chromedriver")
    if not (chromium and driver):
        pytest.skip("headless Chromium is not installed (apt-get install chromium chromium-driver)")
    opts = Options()
    opts.binary_location = chromium
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--window-size=1400,820"):
        opts.add_argument(a)
    return webdriver.Chrome(service=Service(driver), options=opts)


@pytest.mark.skipif(not SHIPPED.exists(), reason="controller/policies/default.onnx is not there yet")
def test_browser_follows_a_sitl_run_live(tmp_path):
    """The page during a real-time (2 Hz) `mapless sitl --gcs udpout:...`: the marker moves, the cones change,
    the grid appears. Real time, not lockstep: a lockstep run is over in about a second, before a loaded
    machine's browser has drawn much of it, and live is what this test is about.
    MAPLESS_VIEW_SCREENSHOT=docs/img/view.png keeps the last screenshot there (the README's)."""
    from mapless.mavlink.sitl import run_sitl
    from mapless.plant.scenario import load_scenario

    browser = _browser()
    port = free_udp_port()
    view = subprocess.Popen([sys.executable, "-m", "mapless.cli", "view", "--connect", f"udpin:127.0.0.1:{port}",
                             "--scenario", "multi-target", "--port", "0", "--wait", "60"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        url = None
        for line in view.stdout:
            if "open http" in line:
                url = line.split("open ", 1)[1].strip()
                break
        assert url, "the view did not start"
        browser.get(url)
        result = {}
        sitl = threading.Thread(target=lambda: result.update(run_sitl(
            load_scenario("multi-target"), str(SHIPPED), realtime=True, gcs=f"udpout:127.0.0.1:{port}",
            out_dir=str(tmp_path / "sitl"), show_progress=False, controller_extra=["--max-time", "15"])), daemon=True)
        sitl.start()
        samples = []
        end = time.monotonic() + 240
        while (sitl.is_alive() or len(samples) < 5) and time.monotonic() < end:
            s = browser.execute_script("return {v: viewState.vehicle, sonar: viewState.sonar, grid: viewState.gridCells,"
                                       " n: viewState.frames.length, err: viewState.error}")
            samples.append(s)
            time.sleep(0.1)
        sitl.join(5)
        time.sleep(1.0)
        final = browser.execute_script("return {v: viewState.vehicle, grid: viewState.gridCells, n: viewState.frames.length,"
                                       " attr: document.getElementById('map').dataset.gridCells}")
        shot = tmp_path / "view.png"
        browser.save_screenshot(str(shot))
        if os.environ.get("MAPLESS_VIEW_SCREENSHOT"):
            shutil.copy(shot, os.environ["MAPLESS_VIEW_SCREENSHOT"])
    finally:
        browser.quit()
        view.terminate()
        view.wait(10)
    assert result.get("tlog"), result
    assert all(s["err"] is None for s in samples)
    seen = [s for s in samples if s["v"]]
    positions = {(round(s["v"]["north"], 1), round(s["v"]["east"], 1)) for s in seen}
    assert len(positions) >= 3, positions  # the marker moved while the run went on
    spread = max(math.dist(a, b) for a in positions for b in positions)
    assert spread > 10.0, positions
    assert len({tuple(s["sonar"]) for s in seen}) >= 2  # the cones changed
    assert final["grid"] > 0 and int(final["attr"]) == final["grid"]  # the grid layer is there
    assert final["n"] >= 0.8 * 2 * min(15.0, result["time_s"] or 0)  # it kept up: a frame per 0.5 s of the run


def test_browser_replay_plays_pauses_and_seeks(tmp_path):
    tlog = _write_tlog(tmp_path / "run.tlog", _telemetry(24, mission=True))
    browser = _browser()
    view = subprocess.Popen([sys.executable, "-m", "mapless.cli", "view", str(tlog), "--port", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        url = next(line.split("open ", 1)[1].strip() for line in view.stdout if "open http" in line)
        browser.get(url)
        state = "return {ready: viewState.ready, idx: viewState.idx, playing: viewState.playing, grid: viewState.gridCells}"
        end = time.monotonic() + 30
        while not browser.execute_script(state)["ready"] and time.monotonic() < end:
            time.sleep(0.1)
        browser.execute_script("viewState.speed = 50")  # 11.5 s of the run in about a quarter of a second
        end = time.monotonic() + 30
        while browser.execute_script(state)["playing"] and time.monotonic() < end:
            time.sleep(0.1)
        s = browser.execute_script(state)
        assert s["idx"] == 23 and s["grid"] > 0  # played to the end, the wall in the grid
        seek = browser.find_element("id", "seek")
        browser.execute_script("arguments[0].value = 5; arguments[0].dispatchEvent(new Event('input'))", seek)
        time.sleep(0.3)
        s = browser.execute_script(state)
        assert s["idx"] == 5 and not s["playing"] and s["grid"] == 0  # seeking back takes the grid back too
        time.sleep(0.5)
        assert browser.execute_script(state)["idx"] == 5  # paused: it stays
    finally:
        browser.quit()
        view.terminate()
        view.wait(10)
