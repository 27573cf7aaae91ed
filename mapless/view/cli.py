"""`mapless view`: watch a vehicle live, or replay a tlog, in the browser.

    mapless view --connect udpin:127.0.0.1:14550 [--scenario multi-target]   # live
    mapless view out/sitl/multi-target.tlog [--scenario multi-target]        # replay
    mapless view out/sitl/multi-target.tlog --export run.gif                 # GIF / MP4 / PNG strip

The page is at http://127.0.0.1:8765/ (--host, --port; --port 0 takes any free one). docs/view.md.
"""
from __future__ import annotations

import logging

from mapless.cli_types import int_in, positive_float
from mapless.errors import UserError
from mapless.signals import StopSignals

log = logging.getLogger("mapless.view")


def _scenario(arg):
    if arg is None:
        return None
    from mapless.plant.scenario import load_scenario

    return load_scenario(arg)


def _mission(scn):
    """The scenario's targets, as the controller would fly them from it (a stream's mission replaces them)."""
    from mapless.controller.mission import Mission
    from mapless.plant.scenario import scenario_fence

    if scn is None or not scn.target_points:
        return None
    return Mission(list(scn.target_points), scn.target_radius, source=scn.source, fence=scenario_fence(scn),
                   seqs=list(range(1, len(scn.target_points) + 1)))


def _view_log() -> None:
    """The view's lines on stderr as `view: ...`, whatever `mapless -v/-q` set for the rest."""
    if not log.handlers:
        handler = logging.StreamHandler()
        handler.setFormatter(logging.Formatter("view: %(message)s"))
        log.addHandler(handler)
        log.setLevel(logging.INFO)
        log.propagate = False


def run(args) -> int:
    _view_log()
    from mapless.view.scene import meta
    from mapless.view.server import FrameStore, ViewServer
    from mapless.view.state import ViewState

    if (args.tlog is None) == (args.connect is None):
        raise UserError("give a FILE.tlog to replay or --connect URL to watch live (one of them)")
    if args.export and args.tlog is None:
        raise UserError("--export: exports a replay; give a FILE.tlog")
    if args.export:
        from mapless.view.export import check_target

        check_target(args.export)
    scn = _scenario(args.scenario)
    store = FrameStore()
    if args.tlog is not None:
        from mapless.view.replay import replay_frames

        frames, stats = replay_frames(args.tlog, _mission(scn))
        if not frames:
            raise UserError(f"{args.tlog}: no vehicle frames (no SYSTEM_TIME from system 1 component 1) to replay")
        if args.export:
            from mapless.view.export import export

            out = export(frames, args.export, scn, every=args.every, fps=args.fps)
            log.info("wrote %s", out)
            return 0
        store.extend(frames)
        server = ViewServer(meta("replay", str(args.tlog), scn, ViewState(), {"replay": stats}), store,
                            args.host, args.port)
        source = None
    else:
        from mapless.view.source import LiveSource

        state = ViewState(_mission(scn))
        source = LiveSource(args.connect, lambda msg, t: store.extend(state.feed(msg, t)), args.wait)
        server = ViewServer(meta("live", args.connect, scn, state), store, args.host, args.port)
    with StopSignals():  # SIGTERM as Ctrl-C: the link and the port are closed on the way out
        try:
            server.start()
            log.info("open %s", server.url)
            if source is not None:
                source.start()
                log.info("listening on %s (read-only: nothing is sent)", args.connect)
                source.wait_first()
                log.info("receiving from %s", args.connect)
            server.wait()
        finally:
            if source is not None:
                source.close()
            server.close()
    return 0


def register(sub) -> None:
    p = sub.add_parser("view", help="watch a vehicle live (--connect URL) or replay a tlog in the browser")
    p.add_argument("tlog", nargs="?", metavar="FILE.tlog", help="replay this telemetry log")
    p.add_argument("--connect", metavar="URL", help="live, read-only: a pymavlink URL (udpin:127.0.0.1:14550 for "
                   "the controller's --gcs udpout:127.0.0.1:14550)")
    p.add_argument("--scenario", metavar="NAME|FILE", help="draw this scenario's map (open sea without it)")
    p.add_argument("--host", default="127.0.0.1", help="address to serve the page on (default 127.0.0.1)")
    p.add_argument("--port", type=int_in(0, 65535), default=8765, help="port (default 8765; 0: any free one)")
    p.add_argument("--wait", type=positive_float, default=30.0, metavar="S",
                   help="live: give up when no MAVLink data arrives within S seconds (default 30)")
    p.add_argument("--export", metavar="OUT", help="replay: write OUT.gif, OUT.mp4 (needs ffmpeg) or OUT.png "
                   "(a strip of snapshots) instead of serving")
    p.add_argument("--every", type=int_in(1), default=4, metavar="K", help="export: every K-th frame (default 4)")
    p.add_argument("--fps", type=positive_float, default=10.0, help="export: animation frames per second (default 10)")
    p.set_defaults(func=run)
