"""A seeded impairment layer between the vehicle (plant-server) and the controller.

Two transports, one model:

* UDP: `UdpImpairProxy`, a datagram proxy on loopback. The vehicle sends to the proxy's port
  (`udpout:127.0.0.1:PORT`), the proxy forwards to the controller (`udpin:127.0.0.1:PORT2`) and
  the controller's replies back to the vehicle. The unit is the datagram (pymavlink sends one
  message per datagram).
* Serial: `SerialImpairRelay`, two pseudo-terminal pairs (os.openpty). Each end opens its slave
  device path with a baud rate exactly as it would open a UART (`/dev/pts/7:57600`); the relay
  moves bytes between the two masters. Bytes are cut into MAVLink frames as they arrive (v1 and
  v2, signed or not; anything else is passed on as junk), so loss, delay and reordering act on
  whole messages, as on a radio link; corruption acts on bytes. The output is paced at the baud
  rate's byte time (10 bits per byte, 8N1: 57600 baud carries 5760 bytes/s), so a link that is
  too slow queues and then overflows its transmit buffer (those frames are dropped and counted),
  as a UART driver with a full buffer does.

The model of one direction (a `Channel`), applied to every unit in arrival order:

    outage?  -> dropped (outage)        everything in [start, start + duration)
    loss     -> dropped (loss)          probability per unit
    corrupt  -> one random bit flipped  probability per byte
    delay + uniform(0, jitter)          first in, first out (jitter never reorders by itself)
    reorder  -> the unit is held back and sent right after the next one (probability per unit)
    baud     -> transmit buffer (bounded) and the wire at the byte time

Every decision comes from one `random.Random` per direction seeded from `seed`, so the same
traffic meets the same impairments. Every action is counted (`Channel.counters`), and a tap sees
each unit with its arrival and delivery times on the monotonic clock (CLOCK_MONOTONIC is
system-wide on Linux, so these times compare with the two processes' own time.monotonic()).
"""
from __future__ import annotations

import errno
import os
import random
import select
import socket
import termios
import threading
import time
import tty
from collections import deque
from dataclasses import asdict, dataclass, field, fields, replace

from mapless.errors import UserError

MAGIC_V2 = 0xFD
MAGIC_V1 = 0xFE
BITS_PER_BYTE = 10  # 8N1: start bit, 8 data bits, stop bit
DIRECTIONS = ("down", "up")  # down: vehicle -> controller, up: controller -> vehicle


# -- the impairment description ---------------------------------------------------------------
@dataclass(frozen=True)
class Impairment:
    """What one direction of the link does to the traffic. Times in seconds."""

    loss: float = 0.0
    delay: float = 0.0
    jitter: float = 0.0
    reorder: float = 0.0
    corrupt: float = 0.0
    outage_start: float | None = None  # s after the relay started
    outage_duration: float = 0.0

    def active(self) -> bool:
        return bool(self.loss or self.delay or self.jitter or self.reorder or self.corrupt
                    or (self.outage_start is not None and self.outage_duration > 0))

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class LinkImpairment:
    """The impairments of both directions and the seed: what `--impair` describes."""

    down: Impairment = field(default_factory=Impairment)
    up: Impairment = field(default_factory=Impairment)
    seed: int = 0

    KEYS = ("loss", "delay", "jitter", "reorder", "corrupt", "outage", "seed")

    @classmethod
    def parse(cls, text: str | None, seed: int = 0) -> "LinkImpairment":
        """`loss=0.1,delay=0.05,jitter=0.02,reorder=0.01,corrupt=0.001,outage=20:2,seed=3`.

        A key applies to both directions; `down.KEY` (vehicle -> controller) or `up.KEY`
        (controller -> vehicle) to one. `outage=START:DURATION` cuts both ways for DURATION
        seconds, START seconds after the link came up. Probabilities are in [0, 1], times in
        seconds (an `ms` suffix is accepted: delay=50ms).
        """
        per = {"down": {}, "up": {}}
        if text:
            for part in [p.strip() for p in text.replace(";", ",").split(",") if p.strip()]:
                if "=" not in part:
                    raise UserError(f"--impair '{part}': expected KEY=VALUE (keys: {', '.join(cls.KEYS)})")
                key, value = (s.strip() for s in part.split("=", 1))
                dirs = DIRECTIONS
                if "." in key:
                    d, key = key.split(".", 1)
                    if d not in DIRECTIONS:
                        raise UserError(f"--impair '{part}': direction must be 'down' or 'up', not '{d}'")
                    dirs = (d,)
                if key == "seed":
                    try:
                        seed = int(value)
                    except ValueError:
                        raise UserError(f"--impair '{part}': seed must be an integer") from None
                    continue
                if key not in cls.KEYS:
                    raise UserError(f"--impair '{part}': unknown key '{key}' (keys: {', '.join(cls.KEYS)})")
                if key == "outage":
                    try:
                        start, dur = (_seconds(v) for v in value.split(":"))
                    except ValueError:
                        raise UserError(f"--impair '{part}': outage is START:DURATION in seconds (outage=20:2)") from None
                    if start < 0 or dur <= 0:
                        raise UserError(f"--impair '{part}': outage needs START >= 0 and DURATION > 0")
                    for d in dirs:
                        per[d].update(outage_start=start, outage_duration=dur)
                    continue
                try:
                    v = _seconds(value) if key in ("delay", "jitter") else float(value)
                except ValueError:
                    raise UserError(f"--impair '{part}': '{value}' is not a number") from None
                if key in ("loss", "reorder", "corrupt") and not 0.0 <= v <= 1.0:
                    raise UserError(f"--impair '{part}': {key} is a probability in [0, 1]")
                if key in ("delay", "jitter") and not 0.0 <= v <= 60.0:
                    raise UserError(f"--impair '{part}': {key} must be in [0, 60] s")
                for d in dirs:
                    per[d][key] = v
        return cls(down=Impairment(**per["down"]), up=Impairment(**per["up"]), seed=seed)

    def of(self, direction: str) -> Impairment:
        return self.down if direction == "down" else self.up

    def active(self) -> bool:
        return self.down.active() or self.up.active()

    def describe(self) -> str:
        if not self.active():
            return "none"
        parts = []
        for d in DIRECTIONS:
            imp = self.of(d)
            kv = [f"{f.name}={getattr(imp, f.name):g}" for f in fields(imp)
                  if f.name not in ("outage_start", "outage_duration") and getattr(imp, f.name)]
            if imp.outage_start is not None:
                kv.append(f"outage={imp.outage_start:g}:{imp.outage_duration:g}")
            if kv:
                parts.append(f"{d}: " + ",".join(kv))
        return "; ".join(parts) + f" (seed {self.seed})"

    def as_dict(self) -> dict:
        return {"down": self.down.as_dict(), "up": self.up.as_dict(), "seed": self.seed}


def _seconds(text: str) -> float:
    text = text.strip().lower()
    if text.endswith("ms"):
        return float(text[:-2]) / 1000.0
    if text.endswith("s"):
        return float(text[:-1])
    return float(text)


# -- framing a byte stream -----------------------------------------------------------------------
def frame_length(buf, i: int = 0) -> int | None:
    """Length of the MAVLink frame starting at buf[i] (0xFD or 0xFE), None if not known yet."""
    n = len(buf) - i
    if n < 1:
        return None
    if buf[i] == MAGIC_V2:
        if n < 3:
            return None
        return 12 + buf[i + 1] + (13 if buf[i + 2] & 0x01 else 0)
    if buf[i] == MAGIC_V1:
        if n < 2:
            return None
        return 8 + buf[i + 1]
    return 0


def msgid_of(frame) -> int | None:
    """Message id from a frame's header (v1 or v2), None for junk or a short frame."""
    if len(frame) >= 10 and frame[0] == MAGIC_V2:
        return frame[7] | (frame[8] << 8) | (frame[9] << 16)
    if len(frame) >= 6 and frame[0] == MAGIC_V1:
        return frame[5]
    return None


class Framer:
    """Cuts a byte stream into MAVLink frames and runs of junk (bytes before a start marker).

    A partial frame is held until the rest arrives, or given up as it is after `hold` seconds.
    """

    def __init__(self, hold: float = 0.05):
        self.buf = bytearray()
        self.since = None
        self.hold = hold

    def push(self, data: bytes, now: float) -> list[bytes]:
        if data:
            if not self.buf:
                self.since = now
            self.buf.extend(data)
        out = []
        buf = self.buf
        i = 0
        while i < len(buf):
            b = buf[i]
            if b != MAGIC_V2 and b != MAGIC_V1:
                j = i + 1
                while j < len(buf) and buf[j] != MAGIC_V2 and buf[j] != MAGIC_V1:
                    j += 1
                out.append(bytes(buf[i:j]))
                i = j
                continue
            n = frame_length(buf, i)
            if n is None or i + n > len(buf):
                if self.since is not None and now - self.since > self.hold:
                    out.append(bytes(buf[i:]))  # a torn frame: pass it on as it is
                    i = len(buf)
                break
            out.append(bytes(buf[i:i + n]))
            i += n
        del buf[:i]
        self.since = now if buf else None
        return out


# -- one direction -------------------------------------------------------------------------------
COUNTER_KEYS = ("frames_in", "bytes_in", "frames_out", "bytes_out", "dropped_loss", "dropped_outage",
                "dropped_overflow", "dropped_overrun", "corrupted_frames", "corrupted_bytes", "reordered",
                "delayed", "junk_units", "max_queue_bytes")


class Channel:
    """One direction of the link: impairments, FIFO release, then the wire at the baud rate."""

    def __init__(self, name: str, imp: Impairment, seed: int, baud: int | None = None, stream: bool = False,
                 tx_buffer: int = 4096, t0: float | None = None, tap=None, bits_per_byte: int = BITS_PER_BYTE):
        self.name = name
        self.imp = imp
        self.rng = random.Random(f"{seed}:{name}")
        self.baud = baud
        self.byte_time = bits_per_byte / baud if baud else 0.0
        self.framer = Framer() if stream else None
        self.tx_buffer = tx_buffer
        self.t0 = time.monotonic() if t0 is None else t0
        self.tap = tap
        self.counters = dict.fromkeys(COUNTER_KEYS, 0)
        self.delayq: deque = deque()  # [release_t, data, t_in, original]
        self.wire: deque = deque()  # [data, t_in, original, first_byte_t]; head is on the wire
        self.wire_bytes = 0  # bytes queued for the wire, not yet transmitted
        self.wire_end = 0.0  # when the line has sent everything queued
        self.head_sent = 0  # bytes of the wire's head unit already written
        self.last_release = 0.0
        self.held = None  # a unit held back for reordering: (data, t_in, original, held_at)
        self.chunk_s = 0.002
        self.cut = False  # cut() by hand (tests, demos), on top of the scheduled outage

    # input ------------------------------------------------------------------
    def feed(self, data: bytes, now: float) -> None:
        units = self.framer.push(data, now) if self.framer is not None else ([data] if data else [])
        for u in units:
            self._admit(u, now)

    def _outage(self, now: float) -> bool:
        if self.cut:
            return True
        s = self.imp.outage_start
        return s is not None and s <= now - self.t0 < s + self.imp.outage_duration

    def _admit(self, unit: bytes, now: float) -> None:
        c = self.counters
        c["frames_in"] += 1
        c["bytes_in"] += len(unit)
        if unit[0] != MAGIC_V2 and unit[0] != MAGIC_V1:
            c["junk_units"] += 1
        imp, rng = self.imp, self.rng
        if self._outage(now):
            c["dropped_outage"] += 1
            self._tap_drop(unit, now, "outage")
            return
        if imp.loss and rng.random() < imp.loss:
            c["dropped_loss"] += 1
            self._tap_drop(unit, now, "loss")
            return
        original = unit
        if imp.corrupt:
            data = None
            for i in range(len(unit)):
                if rng.random() < imp.corrupt:
                    if data is None:
                        data = bytearray(unit)
                    data[i] ^= 1 << rng.randrange(8)
                    c["corrupted_bytes"] += 1
            if data is not None:
                c["corrupted_frames"] += 1
                unit = bytes(data)
        delay = imp.delay + (rng.uniform(0.0, imp.jitter) if imp.jitter else 0.0)
        if delay > 0:
            c["delayed"] += 1
        release = max(now + delay, self.last_release)
        if imp.reorder and self.held is None and rng.random() < imp.reorder:
            self.held = (unit, now, original, now)
            return
        self.last_release = release
        self.delayq.append([release, unit, now, original])
        if self.held is not None:  # the held unit goes right after this one
            h_unit, h_in, h_orig, _ = self.held
            self.held = None
            self.counters["reordered"] += 1
            self.delayq.append([release, h_unit, h_in, h_orig])

    def _tap_drop(self, unit, now, why):
        if self.tap is not None:
            self.tap(self.name, unit, now, None, why)

    # output ------------------------------------------------------------------
    def next_event(self, now: float) -> float | None:
        """When poll() has something to do next (None: nothing pending)."""
        ts = []
        if self.held is not None:
            ts.append(self.held[3] + self._hold_limit())
        if self.delayq:
            ts.append(self.delayq[0][0])
        if self.wire:
            # the next chunk of the head unit is done (chunks of about `chunk_s`, so the relay
            # wakes every couple of milliseconds, not for every byte)
            unit, _, _, start = self.wire[0]
            k = min(len(unit), self.head_sent + max(1, int(self.chunk_s / self.byte_time)))
            ts.append(start + k * self.byte_time)
        if self.framer is not None and self.framer.buf:
            ts.append(self.framer.since + self.framer.hold)
        return min(ts) if ts else None

    def _hold_limit(self) -> float:
        return max(0.1, 2 * (self.imp.delay + self.imp.jitter))

    def poll(self, now: float, write) -> None:
        """Move due units to the wire and write what the wire has transmitted by `now`.

        write(bytes) -> number of bytes accepted (the receiving end's buffer may be full).
        """
        if self.framer is not None and self.framer.buf:
            for u in self.framer.push(b"", now):
                self._admit(u, now)
        if self.held is not None and now - self.held[3] >= self._hold_limit():
            unit, t_in, orig, _ = self.held  # no next unit came: send it anyway (not reordered)
            self.held = None
            self.last_release = max(self.last_release, now)
            self.delayq.append([self.last_release, unit, t_in, orig])
        while self.delayq and self.delayq[0][0] <= now:
            release, unit, t_in, orig = self.delayq.popleft()
            if not self.byte_time:
                self._write(unit, write)
                self._delivered(unit, t_in, orig, now)
                continue
            if self.wire_bytes + len(unit) > self.tx_buffer:
                self.counters["dropped_overflow"] += 1
                self._tap_drop(orig, now, "overflow")
                continue
            # on the wire back to back: it starts when it is due or when the line is free
            start = max(release, self.wire_end)
            self.wire_end = start + len(unit) * self.byte_time
            self.wire.append([unit, t_in, orig, start])
            self.wire_bytes += len(unit)
            if self.wire_bytes > self.counters["max_queue_bytes"]:
                self.counters["max_queue_bytes"] = self.wire_bytes
        # the serial wire: bytes complete one byte time apart
        while self.wire:
            unit, t_in, orig, start = self.wire[0]
            done = min(len(unit), int((now - start) / self.byte_time + 1e-9))
            if done > self.head_sent:
                self._write(unit[self.head_sent:done], write)
                self.wire_bytes -= done - self.head_sent
                self.head_sent = done
            if self.head_sent < len(unit):
                return
            self.wire.popleft()
            self.head_sent = 0
            self._delivered(unit, t_in, orig, now)

    def _delivered(self, unit, t_in, orig, now) -> None:
        self.counters["frames_out"] += 1
        self.counters["bytes_out"] += len(unit)
        if self.tap is not None:
            self.tap(self.name, orig, t_in, now, None)

    def _write(self, chunk: bytes, write) -> None:
        try:
            n = write(chunk)
        except OSError:
            n = 0
        if n is None:
            n = len(chunk)
        if n < len(chunk):
            self.counters["dropped_overrun"] += len(chunk) - n  # the receiver's buffer is full


# -- the two transports ------------------------------------------------------------------------------
class _Relay:
    """Runs the two channels in a daemon thread; subclasses provide the endpoints."""

    poll_slice = 0.002  # s, the longest sleep while bytes are on a paced wire

    def __init__(self, impairment: LinkImpairment | None = None, baud: int | None = None, stream: bool = False,
                 tap=None, tx_buffer: int = 4096):
        self.impairment = impairment or LinkImpairment()
        self.baud = baud
        self.t0 = time.monotonic()
        self.channels = {d: Channel(d, self.impairment.of(d), self.impairment.seed, baud=baud, stream=stream,
                                    tx_buffer=tx_buffer, t0=self.t0, tap=tap) for d in DIRECTIONS}
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.thread = None
        self.errors = 0
        self.last_error = None

    def start(self):
        self.t0 = time.monotonic()
        for ch in self.channels.values():
            ch.t0 = self.t0
        self.thread = threading.Thread(target=self._run, name=type(self).__name__, daemon=True)
        self.thread.start()
        return self

    def cut(self) -> None:
        for ch in self.channels.values():
            ch.cut = True

    def restore(self) -> None:
        for ch in self.channels.values():
            ch.cut = False

    def counters(self) -> dict:
        with self._lock:
            return {d: dict(ch.counters) for d, ch in self.channels.items()}

    def _inputs(self):  # [(fileobj or fd, direction)]
        raise NotImplementedError

    def _read(self, src):  # -> bytes or None
        raise NotImplementedError

    def _writer(self, direction):
        raise NotImplementedError

    def _run(self):
        inputs = self._inputs()
        srcs = [s for s, _ in inputs]
        dir_of = {id(s): d for s, d in inputs}
        while not self._stop.is_set():
            now = time.monotonic()
            wake = [ch.next_event(now) for ch in self.channels.values()]
            wake = [w for w in wake if w is not None]
            timeout = 0.1 if not wake else min(0.1, max(0.0, min(wake) - now))
            try:
                ready, _, _ = select.select(srcs, [], [], timeout)
            except (OSError, ValueError):
                if self._stop.is_set():
                    return
                self.errors += 1
                time.sleep(0.01)
                continue
            now = time.monotonic()
            try:
                with self._lock:
                    for s in ready:
                        data = self._read(s)
                        if data:
                            self.channels[dir_of[id(s)]].feed(data, now)
                    for d, ch in self.channels.items():
                        ch.poll(now, self._writer(d))
            except Exception as exc:  # noqa: BLE001 - the link must outlive a bad tap or a failed write
                self.errors += 1
                self.last_error = repr(exc)
                time.sleep(0.001)

    def close(self):
        self._stop.set()
        if self.thread is not None:
            self.thread.join(timeout=2.0)

    def __enter__(self):
        return self.start() if self.thread is None else self

    def __exit__(self, *exc):
        self.close()


class UdpImpairProxy(_Relay):
    """The vehicle sends to `listen_port`; datagrams go on to `target_port` (the controller),
    replies come back to whoever last sent on the listening side. Loopback only.

        proxy = UdpImpairProxy(target_port=14561, impairment=LinkImpairment.parse("loss=0.1")).start()
        vehicle: --connect udpout:127.0.0.1:{proxy.listen_port}
        controller: --connect udpin:127.0.0.1:14561
    """

    def __init__(self, target_port: int, listen_port: int = 0, host: str = "127.0.0.1", **kw):
        super().__init__(stream=False, **kw)
        self.host = host
        self.target = (host, target_port)
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the vehicle's side
        self.front.bind((host, listen_port))
        self.listen_port = self.front.getsockname()[1]
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the controller's side
        self.back.bind((host, 0))
        self.peer = None

    def _inputs(self):
        return [(self.front, "down"), (self.back, "up")]

    def _read(self, s):
        try:
            data, addr = s.recvfrom(65535)
        except OSError:
            return None
        if s is self.front:
            self.peer = addr
        return data

    def _writer(self, direction):
        if direction == "down":
            return lambda b: self.back.sendto(b, self.target)
        return lambda b: self.front.sendto(b, self.peer) if self.peer is not None else 0

    def close(self):
        super().close()
        self.front.close()
        self.back.close()


class PtyEnd:
    """One pseudo-terminal pair: the client opens `path` (the slave) as a serial port; the relay
    reads and writes the master. The relay keeps its own slave descriptor open (raw mode) so the
    master never sees a hang-up while the client opens, closes or reopens the port."""

    def __init__(self):
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self.slave)

    def baud(self) -> int | None:
        """The rate the client set on the port (termios), in baud."""
        try:
            speed = termios.tcgetattr(self.slave)[5]
        except termios.error:
            return None
        return _SPEED_BAUD.get(speed)

    def write(self, data: bytes) -> int:
        try:
            return os.write(self.master, data)
        except BlockingIOError:
            return 0
        except OSError as exc:
            if exc.errno in (errno.EIO, errno.EAGAIN):
                return 0
            raise

    def read(self) -> bytes | None:
        try:
            return os.read(self.master, 65536)
        except (BlockingIOError, InterruptedError):
            return None
        except OSError as exc:
            if exc.errno == errno.EIO:
                return None
            raise

    def close(self):
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass


_SPEED_BAUD = {getattr(termios, f"B{b}"): b for b in (1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200, 230400,
                                                        460800, 500000, 576000, 921600, 1000000, 1500000, 2000000)
               if hasattr(termios, f"B{b}")}


class SerialImpairRelay(_Relay):
    """Two pty pairs and a paced byte relay between them.

        relay = SerialImpairRelay(baud=57600, impairment=...).start()
        vehicle: --connect {relay.vehicle_path}:57600
        controller: --connect {relay.controller_path}:57600

    `baud` sets the byte timing of both directions. The rates the ends set on their ports are
    read back (`port_bauds()`); a mismatch is reported, as it would be garbage on a real UART.
    """

    def __init__(self, baud: int = 57600, **kw):
        if not baud or baud <= 0:
            raise UserError(f"--baud {baud}: must be a positive number of baud")
        super().__init__(baud=baud, stream=True, **kw)
        self.vehicle = PtyEnd()
        self.controller = PtyEnd()
        self.vehicle_path = self.vehicle.path
        self.controller_path = self.controller.path

    def _inputs(self):
        return [(self.vehicle.master, "down"), (self.controller.master, "up")]

    def _read(self, fd):
        return (self.vehicle if fd == self.vehicle.master else self.controller).read()

    def _writer(self, direction):
        return self.controller.write if direction == "down" else self.vehicle.write

    def port_bauds(self) -> dict:
        return {"vehicle": self.vehicle.baud(), "controller": self.controller.baud()}

    def close(self):
        super().close()
        self.vehicle.close()
        self.controller.close()


def throughput_bytes_per_s(baud: int, bits_per_byte: int = BITS_PER_BYTE) -> float:
    return baud / bits_per_byte


__all__ = ["Impairment", "LinkImpairment", "Channel", "Framer", "UdpImpairProxy", "SerialImpairRelay", "PtyEnd",
           "frame_length", "msgid_of", "throughput_bytes_per_s", "replace"]
