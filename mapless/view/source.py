"""Where the view's messages come from: a .tlog file, or a live MAVLink link opened read-only.

A tlog is what MAVProxy, QGroundControl and the controller write (mavlink.link.Tlog): records
of an 8-byte big-endian microsecond timestamp and one raw MAVLink 1 or 2 frame. read_tlog walks
the records by their frame lengths and decodes each with pymavlink, so a file that is not a tlog
is refused at its first bad record (not skipped over as garbage), and a run cut short (a last
record half written) is kept up to that record.

Live: open_live opens any pymavlink URL (mavutil) and makes the connection unable to write:
its write() and its MAVLink sender raise, so nothing is ever sent (no HEARTBEAT, no request,
no acknowledgement). A udpin listener only listens; a udpout or tcp target gets no datagram and
must stream to us of itself (a TCP server that sends to every client), or there is nothing to
show; LiveSource then says so after --wait seconds.
"""
from __future__ import annotations

import logging
import struct
import threading
import time
from pathlib import Path

from mapless.errors import UserError

log = logging.getLogger(__name__)

_V1, _V2 = 0xFE, 0xFD
_EARLIEST_US, _LATEST_US = 0, 4102444800 * 10**6  # a record's time: 1970 .. 2100 (lockstep logs start at 0 too)


def _frame_length(buf: bytes, at: int) -> int | None:
    """The length of the MAVLink frame starting at buf[at], from its header; None: no start marker."""
    if at + 2 > len(buf):
        return None
    magic, n = buf[at], buf[at + 1]
    if magic == _V1:
        return 6 + n + 2
    if magic == _V2:
        if at + 3 > len(buf):
            return None
        signed = buf[at + 2] & 0x01
        return 10 + n + 2 + (13 if signed else 0)
    return None


def read_tlog(path) -> list[tuple[float, object]]:
    """[(t, message)] of a tlog, t in seconds as recorded; UserError naming the file and the
    offset where it is not a tlog."""
    from mapless.mavlink.link import mavlink

    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise UserError(f"{p}: {exc.strerror or exc}") from None
    if not data:
        raise UserError(f"{p}: empty, not a telemetry log")
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = False
    out = []
    at = 0
    while at + 8 < len(data):
        (usec,) = struct.unpack_from(">Q", data, at)
        n = _frame_length(data, at + 8)
        if not (_EARLIEST_US <= usec <= _LATEST_US) or n is None:
            if not out:
                raise UserError(f"{p}: not a MAVLink telemetry log (.tlog): the first record has no MAVLink "
                                "frame after its 8-byte timestamp")
            raise UserError(f"{p}: byte {at}: not a tlog record (expected an 8-byte timestamp and a MAVLink frame); "
                            f"{len(out)} messages read before it")
        end = at + 8 + n
        if end > len(data):
            log.warning("%s: the last record is cut short (%d of %d bytes): ignored", p, len(data) - at - 8, n)
            break
        try:
            msg = mav.decode(bytearray(data[at + 8:end]))
        except mavlink.MAVError as exc:
            if not out:
                raise UserError(f"{p}: not a MAVLink telemetry log (.tlog): {exc}") from None
            log.warning("%s: byte %d: a frame that does not decode (%s): skipped", p, at, exc)
            msg = None
        if msg is not None:
            out.append((usec / 1e6, msg))
        at = end
    if not out:
        raise UserError(f"{p}: not a MAVLink telemetry log (.tlog): no complete record")
    return out


class _ReadOnly:
    """Stands in for what would send: the view never writes to the vehicle."""

    def __init__(self, url: str):
        self.url = url

    def __call__(self, *args, **kwargs):
        raise RuntimeError(f"mapless view is read-only: nothing is sent on {self.url}")


def open_live(url: str, sysid: int = 255, compid: int = 190):
    """A mavutil connection to `url` that cannot send (see the module doc)."""
    from mapless.mavlink.link import connect

    try:
        conn = connect(url, sysid, compid)
    except UserError as exc:
        raise UserError(f"--connect: {exc}") from None
    guard = _ReadOnly(url)
    conn.write = guard
    conn.mav.send = guard
    conn.mav.file = guard  # the sender's own write path
    return conn


class LiveSource:
    """A thread that reads the link and hands each message, with its wall time, to `on_message`."""

    def __init__(self, url: str, on_message, wait_s: float = 30.0):
        self.url = url
        self.on_message = on_message
        self.wait_s = wait_s
        self.conn = open_live(url)
        self.received = 0
        self._stop = threading.Event()
        self._first = threading.Event()
        self.thread = threading.Thread(target=self._run, name="view-live", daemon=True)

    def start(self) -> None:
        self.thread.start()

    def wait_first(self) -> None:
        """Block until the first message; UserError after wait_s seconds without one."""
        if not self._first.wait(self.wait_s):
            self.close()
            raise UserError(f"--connect {self.url}: no MAVLink data within {self.wait_s:g} s (the view only "
                            "listens: is the vehicle or the controller's --gcs sending to this address?)")

    def _run(self) -> None:
        from mapless.mavlink import link

        while not self._stop.is_set():
            link.wait_readable([self.conn], 0.2)
            try:
                msgs = link.recv_messages(self.conn)
            except (OSError, ValueError) as exc:
                if self._stop.is_set():
                    return
                log.warning("%s: %s", self.url, exc)
                time.sleep(0.2)
                continue
            now = time.time()
            for msg in msgs:
                if msg.get_type() == "BAD_DATA":
                    continue
                self.received += 1
                self._first.set()
                self.on_message(msg, now)

    def close(self) -> None:
        self._stop.set()
        if self.thread.is_alive():
            self.thread.join(timeout=1.0)
        try:
            self.conn.close()
        except Exception:  # noqa: BLE001 - closing a dead link
            pass
