"""The view's HTTP server: the page, the map and the frames, and nothing that can move a vehicle.

Standard library only (http.server.ThreadingHTTPServer, one thread per client). GET is the only
method (anything else gets 501 from http.server); the routes are

    /             the page (static/index.html: plain JS on a canvas, no build step)
    /meta.json    what does not change: the scenario's map, the sonar geometry (controller/contract.py),
                  the planner's grid size, live or replay, the replay's own timing
    /frames.json  ?from=K: the frames from K on (a replay's whole run at once; the page plays it)
    /events       ?from=K: server-sent events, each a JSON array of the frames made since the
                  last (live: as they come, at the control rate)

It binds 127.0.0.1 by default; the link to the vehicle (source.py) is read-only, so a page or
anyone who reaches the port can watch and nothing more.
"""
from __future__ import annotations

import errno
import json
import logging
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import parse_qs, urlparse

from mapless.errors import UserError

log = logging.getLogger(__name__)

STATIC = Path(__file__).resolve().parent / "static"
KEEPALIVE_S = 10.0


class FrameStore:
    """The frames made so far, shared by the source's thread and the clients' threads."""

    def __init__(self):
        self.frames: list[dict] = []
        self._cond = threading.Condition()
        self.closed = False

    def extend(self, frames) -> None:
        if frames:
            with self._cond:
                self.frames.extend(frames)
                self._cond.notify_all()

    def since(self, k: int, wait_s: float = 0.0) -> list[dict]:
        with self._cond:
            if len(self.frames) <= k and wait_s > 0 and not self.closed:
                self._cond.wait(wait_s)
            return self.frames[k:]

    def close(self) -> None:
        with self._cond:
            self.closed = True
            self._cond.notify_all()


def _handler(meta: dict, store: FrameStore):
    page = (STATIC / "index.html").read_bytes()
    meta_json = json.dumps(meta).encode()

    class Handler(BaseHTTPRequestHandler):
        server_version = "mapless-view"
        protocol_version = "HTTP/1.1"

        def log_message(self, fmt, *args):  # http.server prints to stderr; ours goes to logging
            log.debug("%s %s", self.address_string(), fmt % args)

        def _send(self, body: bytes, ctype: str) -> None:
            self.send_response(HTTPStatus.OK)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            self.wfile.write(body)

        def do_GET(self):  # noqa: N802 - http.server's name
            url = urlparse(self.path)
            try:
                start = max(0, int(parse_qs(url.query).get("from", ["0"])[0]))
            except ValueError:
                self.send_error(HTTPStatus.BAD_REQUEST, "from: expected a frame number")
                return
            if url.path in ("/", "/index.html"):
                self._send(page, "text/html; charset=utf-8")
            elif url.path == "/meta.json":
                self._send(meta_json, "application/json")
            elif url.path == "/frames.json":
                self._send(json.dumps(store.since(start)).encode(), "application/json")
            elif url.path == "/events":
                self._events(start)
            else:
                self.send_error(HTTPStatus.NOT_FOUND)

        def _events(self, k: int) -> None:
            self.send_response(HTTPStatus.OK)
            self.send_header("Content-Type", "text/event-stream")
            self.send_header("Cache-Control", "no-store")
            self.send_header("Connection", "close")
            self.end_headers()
            self.close_connection = True
            try:
                while not store.closed:
                    new = store.since(k, KEEPALIVE_S)
                    if new:
                        k += len(new)
                        self.wfile.write(b"data: " + json.dumps(new).encode() + b"\n\n")
                    else:
                        self.wfile.write(b": keepalive\n\n")
                    self.wfile.flush()
            except (BrokenPipeError, ConnectionResetError):
                return  # the page went away

    return Handler


class ViewServer:
    def __init__(self, meta: dict, store: FrameStore, host: str = "127.0.0.1", port: int = 8765):
        try:
            self.httpd = ThreadingHTTPServer((host, port), _handler(meta, store))
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise UserError(f"--port {port}: {host}:{port} is already in use (pick another with --port, "
                                "or --port 0 for any free one)") from None
            raise UserError(f"--host {host} --port {port}: cannot listen there ({exc.strerror or exc})") from None
        self.httpd.daemon_threads = True
        self.store = store
        host, port = self.httpd.server_address[:2]
        self.url = f"http://{host}:{port}/"

    def start(self) -> None:
        """Serve from a thread (the page can be opened before the first message arrives)."""
        self.thread = threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.2},
                                       name="view-http", daemon=True)
        self.thread.start()

    def wait(self) -> None:
        """Until Ctrl-C / SIGTERM (mapless.signals raises it here)."""
        while self.thread.is_alive():
            self.thread.join(0.5)

    def close(self) -> None:
        self.store.close()
        if getattr(self, "thread", None) is not None:
            self.httpd.shutdown()
        self.httpd.server_close()
