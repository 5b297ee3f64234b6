"""How a driver logs a device that is gone: the loss once, then a reminder every so often with the time since,
and the return once. A reconnect loop retries several times a second; logging each try floods the log."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

REMINDER_S = 30.0  # a reminder of a lasting loss at most this often


class OutageLog:
    """Logs a device's faults to `logger` (an rclpy logger or anything with error() and info()): the first
    fault of an outage at once, later ones (the retries' errors) only as a reminder every `reminder_s`, with
    the time since the loss; `cleared` logs the device's return and ends the outage."""

    def __init__(self, logger: Any, reminder_s: float = REMINDER_S, clock: Callable[[], float] = time.monotonic):
        self.logger, self.reminder_s, self.clock = logger, reminder_s, clock
        self.since: float | None = None
        self._reminded = 0.0
        self._lock = threading.Lock()  # a driver's poll thread and its callbacks report alike

    @property
    def active(self) -> bool:
        return self.since is not None

    def fault(self, text: str) -> None:
        with self._lock:
            now = self.clock()
            if self.since is None:
                self.since = self._reminded = now
                self.logger.error(text)
            elif now - self._reminded >= self.reminder_s:
                self._reminded = now
                self.logger.error(f"{text} (still, {now - self.since:.0f} s since the loss)")

    def cleared(self, text: str) -> None:
        """The device is back: logs `text` with how long it was gone, when it was."""
        with self._lock:
            if self.since is not None:
                self.logger.info(f"{text} after {self.clock() - self.since:.1f} s")
                self.since = None
