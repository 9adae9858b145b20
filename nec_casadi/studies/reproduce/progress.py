"""A dependency-free progress bar on stderr.

On a terminal the bar is redrawn in place; otherwise (logs, CI) one line is
printed per tenth of the work, so logs stay short.

References: none (tooling).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from typing import TextIO


@dataclass
class Progress:
    """``Progress(total, label)``; call ``update(k)`` as k more items finish, then ``close()``."""

    total: int
    label: str = "trials"
    stream: TextIO | None = None
    enabled: bool = True
    width: int = 30
    done: int = 0
    _start: float = field(default_factory=time.perf_counter)
    _last_tenth: int = -1

    def __post_init__(self):
        if self.stream is None:
            self.stream = sys.stderr
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def _line(self) -> str:
        frac = self.done / self.total if self.total else 1.0
        fill = int(round(frac * self.width))
        el = time.perf_counter() - self._start
        eta = el / frac - el if frac > 0 else float("nan")
        bar = "#" * fill + "-" * (self.width - fill)
        return (f"{self.label} [{bar}] {self.done}/{self.total} {100 * frac:5.1f}% "
                f"{el:6.1f}s elapsed, {eta:6.1f}s left")

    def update(self, k: int = 1) -> None:
        self.done = min(self.total, self.done + k)
        if not self.enabled:
            return
        if self._tty:
            self.stream.write("\r" + self._line())
            self.stream.flush()
            return
        tenth = int(10 * self.done / self.total) if self.total else 10
        if tenth != self._last_tenth:
            self._last_tenth = tenth
            self.stream.write(self._line() + "\n")
            self.stream.flush()

    def close(self) -> None:
        if self.enabled and self._tty:
            self.stream.write("\r" + self._line() + "\n")
            self.stream.flush()

    @property
    def elapsed(self) -> float:
        return time.perf_counter() - self._start
