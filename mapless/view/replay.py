"""A tlog replayed through the view's decoder (state.py): every frame of the run, made at once.

The navigation layer is deterministic (the filter, the mission and the route planner are pure
functions of the messages in order), so the frames are made here, ahead of time, as fast as the
decoder goes, and the page plays them with play, pause, seek and speed; the server only serves
them. `stats` says how fast that was: vehicle seconds replayed per wall second.
"""
from __future__ import annotations

import logging
import time

from mapless.controller.mission import Mission
from mapless.view.source import read_tlog
from mapless.view.state import ViewState

log = logging.getLogger(__name__)


def replay_frames(path, mission: Mission | None = None) -> tuple[list[dict], dict]:
    """(frames, stats) of a tlog; stats: messages, frames, vehicle_s, wall_s, realtime_factor."""
    t0 = time.perf_counter()
    messages = read_tlog(path)
    t_read = time.perf_counter() - t0
    state = ViewState(mission)
    frames = []
    for t, msg in messages:
        frames.extend(state.feed(msg, t))
    frames.extend(state.finish())
    wall = time.perf_counter() - t0
    vehicle_s = frames[-1]["t"] - frames[0]["t"] if len(frames) > 1 else 0.0
    stats = {"messages": len(messages), "frames": len(frames), "vehicle_s": round(vehicle_s, 3),
             "read_s": round(t_read, 3), "wall_s": round(wall, 3),
             "realtime_factor": round(vehicle_s / wall, 1) if wall > 0 else None}
    log.info("replay %s: %d messages, %d frames, %.1f s of vehicle time in %.2f s (%.0fx real time)",
             path, len(messages), len(frames), vehicle_s, wall, stats["realtime_factor"] or 0)
    return frames, stats
