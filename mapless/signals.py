"""Stop requests by signal: SIGTERM (what systemd, `kill` and Popen.terminate send) is handled as
SIGINT (Ctrl-C) is.

A long-running command wraps its work in `StopSignals`. The first SIGINT or SIGTERM becomes a
`Stopped` exception, a KeyboardInterrupt, so the code that already stops cleanly on Ctrl-C stops
the same way on SIGTERM. Where it is raised depends on `deferred`:

* deferred (the controller): the handler only records the request, and `check()` (which the
  controller's receive loop calls every few tens of milliseconds) raises it, so it never lands in
  the middle of a frame being parsed or written;
* at once (the `mapless sitl` / `mapless hil` supervisors, which only wait on their children).

Later signals during the clean-up are counted and ignored, so the clean-up runs to its end: zero
thrust, disarm, the summary, the children stopped. After it, `exit_by_signal` ends the process by
that same signal with its default action (the GNU C Library manual's advice for a handler that
cleans up, "Termination in Handler"). The parent then sees the process was stopped by the signal:
a shell reports 128 + n (143 for SIGTERM, 130 for SIGINT), Popen.returncode is -n, and systemd
counts a stop by SIGTERM or SIGINT as clean.
"""
from __future__ import annotations

import logging
import os
import signal
import sys
import threading

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Stopped(KeyboardInterrupt):
    """A stop requested by a signal; `signum` is which."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name


class StopSignals:
    """Context manager: SIGINT and SIGTERM become `Stopped` (see the module doc). Outside the
    main thread (a test running the controller in a thread) signals cannot be caught and
    nothing is installed."""

    def __init__(self, deferred: bool = False):
        self.deferred = deferred
        self.signum: int | None = None  # the first stop request
        self.raised = False
        self.ignored = 0
        self._previous = {}

    @property
    def name(self) -> str | None:
        return signal.Signals(self.signum).name if self.signum is not None else None

    def _handler(self, signum, frame):
        if self.signum is not None:
            self.ignored += 1
            return
        self.signum = signum
        if not self.deferred:
            self.raised = True
            raise Stopped(signum)

    def check(self) -> None:
        """Raise the recorded stop request, once."""
        if self.signum is not None and not self.raised:
            self.raised = True
            raise Stopped(self.signum)

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for s in STOP_SIGNALS:
                self._previous[s] = signal.signal(s, self._handler)
        return self

    def __exit__(self, *exc):
        for s, old in self._previous.items():
            signal.signal(s, old)
        self._previous = {}
        return False


def exit_by_signal(signum: int) -> None:
    """End this process by `signum` with the default action, after flushing what was written."""
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except Exception:  # noqa: BLE001 - a closed stream has nothing left to flush
            pass
    signal.signal(signum, signal.SIG_DFL)
    os.kill(os.getpid(), signum)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, [signum])
    raise SystemExit(128 + signum)  # not reached where the signal's default action ends the process
