"""A child process's output, read line by line in threads, and a way to wait for a line: how `lprf up`'s
callers (the demo, the soak, the tests) and the node tests follow what a process says."""

from __future__ import annotations

import queue
import re
import threading
import time
from collections.abc import Iterable

from lprf.errors import LprfError


class OutputLines:
    def __init__(self, *streams: Iterable[str]) -> None:
        self._lines = queue.Queue()
        self._open = len(streams)
        self.seen: list[str] = []
        for stream in streams:
            threading.Thread(target=self._read, args=(stream,), daemon=True).start()

    def _read(self, stream):
        for line in stream:
            self._lines.put(line.rstrip("\n"))
        self._lines.put(None)

    def expect(self, pattern: str, timeout: float = 60.0, seen_too: bool = False) -> re.Match:
        """The next line matching the regular expression `pattern` (`seen_too`: or one seen before, for lines
        of parallel events, which come in any order). LprfError, with the output so far, when none comes
        within `timeout` s or the process's output ends first."""
        if seen_too:
            for line in self.seen:
                if match := re.search(pattern, line):
                    return match
        deadline = time.monotonic() + timeout
        while True:
            try:
                line = self._lines.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                raise LprfError(
                    f"no line matching {pattern!r} within {timeout:g} s; the output so far:\n"
                    + "\n".join(self.seen[-30:])
                ) from None
            if line is None:
                self._open -= 1
                if self._open == 0:
                    raise LprfError(
                        f"the output ended before a line matching {pattern!r}:\n" + "\n".join(self.seen[-30:])
                    )
                continue
            self.seen.append(line)
            if match := re.search(pattern, line):
                return match
