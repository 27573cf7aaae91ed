"""The `mapless` command's log: what every area's modules write with ``logging``.

Records of the project's loggers (``mapless.*``) go out as their bare message, INFO and DEBUG
on standard output (what a command reports as it runs and when it ends, as before logging),
WARNING and above on standard error. The stream is looked up when a record is written, so a
test that swaps sys.stdout (pytest's capsys) sees the lines. The verbosity is the command
line's: ``-v`` shows DEBUG, ``-q`` hides INFO, ``-qq`` hides warnings too.
"""
from __future__ import annotations

import logging
import sys

ROOT = "mapless"


class _ConsoleHandler(logging.Handler):
    """A record's message on stdout (below WARNING) or stderr, flushed at once."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            stream = sys.stdout if record.levelno < logging.WARNING else sys.stderr
            stream.write(self.format(record) + "\n")
            stream.flush()
        except Exception:  # a closed pipe: logging's own report, never an exception in the caller
            self.handleError(record)


def level_for(verbosity: int) -> int:
    """The log level for -v (verbosity 1), none (0), -q (-1), -qq (-2 or less)."""
    if verbosity > 0:
        return logging.DEBUG
    return {0: logging.INFO, -1: logging.WARNING}.get(verbosity, logging.ERROR)


def configure(verbosity: int = 0) -> None:
    """Send the project's records to the console at the level of `verbosity` (once per process:
    a second call only changes the level)."""
    log = logging.getLogger(ROOT)
    log.setLevel(level_for(verbosity))
    if not any(isinstance(h, _ConsoleHandler) for h in log.handlers):
        handler = _ConsoleHandler()
        handler.setFormatter(logging.Formatter("%(message)s"))
        log.addHandler(handler)
