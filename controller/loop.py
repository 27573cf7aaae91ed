"""The fixed-rate loop: absolute deadlines on the monotonic clock, overruns, per-tick timing.

Tick k is due at t0 + k * period (never "now + period", so no drift accumulates). Between
deadlines the loop calls `pump(timeout)` (receive messages, check the link) with short
timeouts. A deadline that falls while the controller waits on the vehicle (a command's
acknowledgement, the mission download, the disarm) is a held tick: zero thrust on time
(Controller._hold_stream), recorded with held=True. A tick whose work ends after the next deadline is an overrun; the missed deadlines
are skipped, not run in a burst.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np


@dataclass
class TickRecord:
    k: int
    t: float  # controller clock at the tick (s): monotonic, or simulated in lockstep
    lateness_s: float  # woke this long after the deadline (jitter)
    sensor_age_s: float
    filter_s: float
    inference_s: float
    send_s: float
    work_s: float
    held: bool = False  # sent by _hold_stream during an exchange with the vehicle: zero thrust, no policy


@dataclass
class LoopStats:
    period: float
    records: list = field(default_factory=list)
    overruns: int = 0
    skipped: int = 0
    keep: int = 200_000

    def add(self, rec: TickRecord) -> None:
        if len(self.records) < self.keep:
            self.records.append(rec)

    def summary(self, elapsed: float | None = None) -> dict:
        recs = self.records
        n = len(recs)

        def pct(name, q, scale=1000.0):
            # held ticks count for the deadlines (lateness) only: they run no filter or policy
            vals = np.array([getattr(r, name) for r in recs if name == "lateness_s" or not r.held], dtype=float)
            if not np.any(np.isfinite(vals)):
                return None
            return float(np.nanpercentile(vals, q) * scale)  # a held tick has no sensor age

        if elapsed is None and n > 1:
            elapsed = recs[-1].t - recs[0].t + self.period
        rate = (n / elapsed) if elapsed and elapsed > 0 else None
        return {
            "ticks": n,
            "period_s": self.period,
            "loop_rate_hz": rate,
            "overruns": self.overruns,
            "skipped_deadlines": self.skipped,
            "held_ticks": sum(1 for r in recs if r.held),
            "jitter_p50_ms": pct("lateness_s", 50),
            "jitter_p99_ms": pct("lateness_s", 99),
            "jitter_max_ms": pct("lateness_s", 100),
            "sensor_age_p50_ms": pct("sensor_age_s", 50),
            "sensor_age_max_ms": pct("sensor_age_s", 100),
            "filter_p50_ms": pct("filter_s", 50),
            "inference_p50_ms": pct("inference_s", 50),
            "inference_p99_ms": pct("inference_s", 99),
            "send_p50_ms": pct("send_s", 50),
            "work_p50_ms": pct("work_s", 50),
            "work_p99_ms": pct("work_s", 99),
            "work_max_ms": pct("work_s", 100),
        }


class FixedRateLoop:
    """wait_next(pump) blocks until the next deadline; end_tick() accounts the work."""

    def __init__(self, rate_hz: float, clock=time.monotonic, pump_slice: float = 0.02):
        if not (rate_hz > 0 and math.isfinite(rate_hz)):
            raise ValueError(f"loop rate must be a positive number of Hz, got {rate_hz}")
        self.period = 1.0 / rate_hz
        self.clock = clock
        self.pump_slice = pump_slice
        self.t0 = None
        self.k = 0
        self.stats = LoopStats(self.period)

    def start(self, t0: float | None = None) -> None:
        self.t0 = self.clock() if t0 is None else t0
        self.k = 0

    def deadline(self, k: int | None = None) -> float:
        return self.t0 + (self.k if k is None else k) * self.period

    def wait_next(self, pump) -> tuple[int, float, float]:
        """Sleep (pumping) until tick k's deadline; returns (k, deadline, lateness)."""
        if self.t0 is None:
            self.start()
        due = self.deadline()
        while True:
            now = self.clock()
            if now >= due:
                break
            pump(min(due - now, self.pump_slice))
        now = self.clock()
        return self.k, due, now - due

    def end_tick(self) -> None:
        """After the tick's work: schedule the next deadline, skipping the ones already missed."""
        now = self.clock()
        nxt = self.k + 1
        if now > self.deadline(nxt):
            self.overruns_add()
            missed = int(math.floor((now - self.deadline(nxt)) / self.period)) + 1
            self.stats.skipped += missed
            nxt += missed
        self.k = nxt

    def overruns_add(self) -> None:
        self.stats.overruns += 1
