"""The service's log lines: rate-limited repeats, condition changes, and journald priorities."""

from __future__ import annotations

import collections
import logging
import math
import os
import sys

from pacnav_onboard.service.clock import Clock


class RateLimitedLog:
    """At most one line per key per interval; the next line says how many were suppressed."""

    def __init__(self, logger: logging.Logger, clock: Clock, interval_s: float) -> None:
        self.logger, self.clock, self.interval_s = logger, clock, interval_s
        self._last: dict[str, float] = {}
        self._suppressed: collections.Counter[str] = collections.Counter()

    def __call__(self, level: int, key: str, message: str) -> None:
        now = self.clock.now()
        if now - self._last.get(key, -math.inf) < self.interval_s:
            self._suppressed[key] += 1
            return
        self._last[key] = now
        suppressed = self._suppressed.pop(key, 0)
        self.logger.log(level, message + (f" ({suppressed} similar suppressed)" if suppressed else ""))


class ChangeLog:
    """Logs a changing condition (e.g. the failsafe reason) at most once per interval, and always prints
    the latest value within one interval, so the last line in the journal tells the truth."""

    def __init__(self, logger: logging.Logger, clock: Clock, interval_s: float, describe) -> None:
        self.logger, self.clock, self.interval_s, self.describe = logger, clock, interval_s, describe
        self._value = None
        self._changes = 0
        self._last = -math.inf

    def update(self, value) -> None:
        """Call every tick with the current value."""
        if value != self._value:
            self._value, self._changes = value, self._changes + 1
        now = self.clock.now()
        if self._changes and now - self._last >= self.interval_s:
            level, message = self.describe(value)
            skipped = self._changes - 1
            self.logger.log(level, message + (f" ({skipped} changes in between not logged)" if skipped else ""))
            self._changes, self._last = 0, now


class JournalFormatter(logging.Formatter):
    """Plain lines; under journald (JOURNAL_STREAM set) prefixed with the syslog priority, '<4>', which
    journald turns into the entry's priority. journald adds the timestamp, so none is printed."""

    PRIORITY = {logging.DEBUG: 7, logging.INFO: 6, logging.WARNING: 4, logging.ERROR: 3, logging.CRITICAL: 2}

    def __init__(self, journal: bool) -> None:
        super().__init__("%(name)s: %(message)s" if journal else "%(asctime)s %(levelname)s %(name)s: %(message)s")
        self.journal = journal

    def format(self, record: logging.LogRecord) -> str:
        line = super().format(record)
        return f"<{self.PRIORITY.get(record.levelno, 6)}>{line}" if self.journal else line


def configure_logging(level: int = logging.INFO) -> None:
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(JournalFormatter(journal="JOURNAL_STREAM" in os.environ))
    logging.basicConfig(level=level, handlers=[handler], force=True)
