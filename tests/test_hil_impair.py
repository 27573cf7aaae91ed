"""The impairment layer: the model on a simulated clock (exact), then the two real transports."""
import os
import socket
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")

from mapless.errors import UserError  # noqa: E402
from mapless.hil.impair import (Channel, Framer, Impairment, LinkImpairment, SerialImpairRelay,  # noqa: E402
                                UdpImpairProxy, frame_length, msgid_of)


def _frames(n, start=0):
    from pymavlink.dialects.v20 import ardupilotmega as m

    mav = m.MAVLink(None, 1, 1)
    return [m.MAVLink_distance_sensor_message(i, 10, 2000, 100 + i % 1000, 0, 1 + i % 10, 100, 255, 0.3, 0.3,
                                              [1, 0, 0, 0], 0).pack(mav) for i in range(start, start + n)]


class Sink:
    def __init__(self):
        self.data = bytearray()
        self.writes = []

    def __call__(self, b):
        self.data.extend(b)
        self.writes.append(bytes(b))
        return len(b)


def run_channel(ch, frames, t_step=0.01, t_end=None):
    """Feed one frame every t_step (simulated), poll every ms; returns the sink."""
    sink = Sink()
    t = 0.0
    i = 0
    t_end = t_end if t_end is not None else len(frames) * t_step + 5.0
    while t < t_end:
        if i < len(frames) and t >= i * t_step:
            ch.feed(frames[i], t)
            i += 1
        ch.poll(t, sink)
        t = round(t + 0.001, 6)
    return sink


# -- parsing -----------------------------------------------------------------------------
def test_parse_impairment():
    imp = LinkImpairment.parse("loss=0.1,delay=50ms,jitter=0.02,reorder=0.01,corrupt=0.001,outage=20:2,seed=7")
    assert imp.seed == 7
    for d in (imp.down, imp.up):
        assert d.loss == 0.1 and d.delay == pytest.approx(0.05) and d.jitter == 0.02
        assert d.reorder == 0.01 and d.corrupt == 0.001 and d.outage_start == 20 and d.outage_duration == 2
    one = LinkImpairment.parse("down.loss=0.5")
    assert one.down.loss == 0.5 and one.up.loss == 0.0
    assert not LinkImpairment.parse("").active() and LinkImpairment.parse(None).describe() == "none"
    assert "loss=0.1" in imp.describe()


@pytest.mark.parametrize("bad", ["loss", "loss=2", "speed=3", "delay=x", "outage=3", "outage=-1:2", "side.loss=0.1",
                                 "seed=x"])
def test_parse_refuses(bad):
    with pytest.raises(UserError):
        LinkImpairment.parse(bad)


# -- framing -------------------------------------------------------------------------------
def test_framer_cuts_frames_and_junk():
    frames = _frames(5)
    stream = b"\x00\x01junk" + b"".join(frames)
    f = Framer()
    out = []
    for k in range(0, len(stream), 7):  # arrives in pieces
        out += f.push(stream[k:k + 7], 0.0)
    assert out[0] == b"\x00\x01junk"
    assert out[1:] == frames
    assert all(frame_length(x) == len(x) for x in frames)
    assert msgid_of(frames[0]) == 132
    # a torn frame is given up after the hold time
    f = Framer(hold=0.05)
    assert f.push(frames[0][:10], 0.0) == []
    assert f.push(b"", 0.1) == [frames[0][:10]]


# -- the model, on a simulated clock ----------------------------------------------------------------
def test_clean_channel_passes_everything_in_order():
    frames = _frames(50)
    ch = Channel("down", Impairment(), seed=0)
    sink = run_channel(ch, frames)
    assert bytes(sink.data) == b"".join(frames)
    c = ch.counters
    assert c["frames_in"] == c["frames_out"] == 50 and c["bytes_in"] == c["bytes_out"]


def test_loss_is_seeded_and_counted():
    frames = _frames(2000)

    def once(seed):
        taps = []
        ch = Channel("down", Impairment(loss=0.1), seed=seed, tap=lambda *a: taps.append(a))
        sink = run_channel(ch, frames, t_step=0.001)
        return ch.counters, sink, taps

    c1, s1, taps = once(3)
    c2, s2, _ = once(3)
    c3, _, _ = once(4)
    assert c1 == c2 and bytes(s1.data) == bytes(s2.data)
    assert c1["dropped_loss"] != c3["dropped_loss"] or bytes(s1.data) != b""
    assert 140 <= c1["dropped_loss"] <= 260  # 10 % of 2000, binomial sd 13
    assert c1["frames_out"] + c1["dropped_loss"] == 2000
    assert sum(1 for t in taps if t[4] == "loss") == c1["dropped_loss"]
    assert len(s1.writes) == c1["frames_out"]


def test_delay_and_jitter_keep_fifo():
    frames = _frames(200)
    times = {}
    ch = Channel("down", Impairment(delay=0.05, jitter=0.03), seed=1,
                 tap=lambda d, u, tin, tout, why: times.setdefault(u, (tin, tout)))
    sink = run_channel(ch, frames, t_step=0.005)
    assert bytes(sink.data) == b"".join(frames)  # jitter never reorders
    lat = [tout - tin for tin, tout in times.values()]
    assert min(lat) >= 0.05 - 1e-9 and max(lat) <= 0.05 + 0.03 + 0.006
    assert ch.counters["delayed"] == 200


def test_reorder_swaps_neighbours():
    frames = _frames(1000)
    ch = Channel("down", Impairment(reorder=0.05), seed=2)
    sink = run_channel(ch, frames, t_step=0.002)
    assert sorted(sink.writes) == sorted(frames)
    out_order = [frames.index(w) for w in sink.writes]
    swaps = sum(1 for a, b in zip(out_order, out_order[1:]) if b < a)
    assert ch.counters["reordered"] == swaps
    assert 20 <= swaps <= 90


def test_corruption_flips_counted_bytes():
    frames = _frames(500)
    ch = Channel("down", Impairment(corrupt=0.01), seed=5)
    sink = run_channel(ch, frames, t_step=0.002)
    sent = b"".join(frames)
    assert len(sink.data) == len(sent)
    diff = sum(1 for a, b in zip(sent, sink.data) if a != b)
    assert diff == ch.counters["corrupted_bytes"]
    assert 0.005 * len(sent) < diff < 0.02 * len(sent)
    assert ch.counters["corrupted_frames"] == sum(1 for a, b in zip(frames, sink.writes) if a != b)


def test_outage_drops_both_ways_for_its_duration():
    frames = _frames(100)
    imp = Impairment(outage_start=0.2, outage_duration=0.3)
    ch = Channel("down", imp, seed=0, t0=0.0)
    run_channel(ch, frames, t_step=0.01)  # frames at 0.00 .. 0.99 s
    assert ch.counters["dropped_outage"] == 30


def test_baud_paces_bytes():
    frames = _frames(100)
    total = sum(len(f) for f in frames)
    arrivals = []

    class TimedSink(Sink):
        def __call__(self, b):
            arrivals.append((t_now[0], len(b)))
            return super().__call__(b)

    ch = Channel("down", Impairment(), seed=0, baud=57600, stream=True, tx_buffer=1 << 20)
    sink = TimedSink()
    t_now = [0.0]
    ch.feed(b"".join(frames), 0.0)  # everything at once
    t = 0.0
    while len(sink.data) < total and t < 10:
        t_now[0] = t
        ch.poll(t, sink)
        t = round(t + 0.001, 6)
    duration = arrivals[-1][0]
    assert duration == pytest.approx(total / 5760.0, abs=0.003)  # 10 bits a byte at 57600 baud
    assert bytes(sink.data) == b"".join(frames)
    # never faster than the line: bytes delivered by time t <= 5760 t + one byte
    got = 0
    for t, n in arrivals:
        got += n
        assert got <= 5760.0 * t + 1.0001


def test_tx_buffer_overflow_drops_whole_frames():
    frames = _frames(400)  # ~15 kB offered in 0.4 s to a 5.7 kB/s line with a 4 kB buffer
    ch = Channel("down", Impairment(), seed=0, baud=57600, stream=True, tx_buffer=4096)
    sink = run_channel(ch, frames, t_step=0.001, t_end=6.0)
    c = ch.counters
    assert c["dropped_overflow"] > 0
    assert c["frames_out"] + c["dropped_overflow"] == 400
    assert c["max_queue_bytes"] <= 4096
    assert len(sink.data) == c["bytes_out"]


# -- the real transports ---------------------------------------------------------------------------
def _read_all(port, n, timeout=5.0):
    got = b""
    t0 = time.monotonic()
    while len(got) < n and time.monotonic() - t0 < timeout:
        got += port.read(4096)
        time.sleep(0.001)
    return got, time.monotonic() - t0


def test_serial_relay_over_pty_at_57600():
    import serial

    frames = _frames(60)
    data = b"".join(frames)
    with SerialImpairRelay(baud=57600) as relay:
        a = serial.Serial(relay.vehicle_path, 57600, timeout=0)
        b = serial.Serial(relay.controller_path, 57600, timeout=0)
        try:
            assert relay.port_bauds() == {"vehicle": 57600, "controller": 57600}
            t0 = time.monotonic()
            a.write(data)
            got, _ = _read_all(b, len(data))
            took = time.monotonic() - t0
            assert got == data
            expected = len(data) / 5760.0
            assert expected * 0.95 <= took <= expected + 1.0  # never faster than the line
            b.write(frames[0])  # and the other way
            back, _ = _read_all(a, len(frames[0]))
            assert back == frames[0]
            c = relay.counters()
            assert c["down"]["frames_out"] == 60 and c["up"]["frames_out"] == 1
        finally:
            a.close()
            b.close()


def test_udp_proxy_forwards_both_ways_with_loss():
    ctrl = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ctrl.bind(("127.0.0.1", 0))
    ctrl.settimeout(2.0)
    veh = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    veh.bind(("127.0.0.1", 0))
    veh.settimeout(2.0)
    frames = _frames(300)
    imp = LinkImpairment.parse("down.loss=0.2,seed=1")
    with UdpImpairProxy(target_port=ctrl.getsockname()[1], impairment=imp) as proxy:
        for f in frames:
            veh.sendto(f, ("127.0.0.1", proxy.listen_port))
            time.sleep(0.0005)
        got = []
        ctrl.settimeout(0.5)
        try:
            while True:
                d, addr = ctrl.recvfrom(65535)
                got.append(d)
        except socket.timeout:
            pass
        c = proxy.counters()["down"]
        assert len(got) == c["frames_out"] == 300 - c["dropped_loss"]
        assert 30 <= c["dropped_loss"] <= 90
        assert got == [f for f in frames if f in set(got)]  # in order
        ctrl.sendto(b"reply", addr)  # the controller answers whoever sent
        assert veh.recvfrom(100)[0] == b"reply"
        proxy.cut()
        veh.sendto(frames[0], ("127.0.0.1", proxy.listen_port))
        with pytest.raises(socket.timeout):
            ctrl.settimeout(0.3)
            ctrl.recvfrom(100)
        assert proxy.counters()["down"]["dropped_outage"] == 1
    ctrl.close()
    veh.close()
