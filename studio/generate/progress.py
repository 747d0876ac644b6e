"""A progress line on stderr: done/total, failures, rate and ETA (no dependency).

On a terminal it redraws one line; otherwise (logs, CI) it prints a line at most every
``every_s`` seconds and at the end."""
from __future__ import annotations

import sys
import time


def _clock(seconds: float) -> str:
    s = int(round(max(seconds, 0.0)))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


class Progress:
    """``update(ok)`` after each sample; ``close()`` at the end."""

    def __init__(self, total: int, label: str = "generate", stream=None, enabled: bool = True, every_s: float = 10.0):
        self.total, self.label = total, label
        self.stream = stream or sys.stderr
        self.enabled = enabled and total > 0
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.every_s = every_s
        self.done = self.failed = 0
        self.t0 = time.perf_counter()
        self._last = -1e9

    @property
    def rate(self) -> float:
        """Samples (made or failed) per second since the start."""
        dt = time.perf_counter() - self.t0
        return self.done / dt if dt > 0 else 0.0

    def line(self) -> str:
        pct = 100.0 * self.done / self.total if self.total else 100.0
        width = 24
        fill = int(width * self.done / self.total) if self.total else width
        eta = (self.total - self.done) / self.rate if self.rate > 0 else float("nan")
        eta_s = _clock(eta) if eta == eta else "?"
        fail = f", {self.failed} failed" if self.failed else ""
        return (f"{self.label}: [{'#' * fill}{'.' * (width - fill)}] {self.done}/{self.total} ({pct:3.0f} %){fail} "
                f"| {self.rate:.2f} samples/s | ETA {eta_s}")

    def update(self, ok: bool) -> None:
        self.done += 1
        self.failed += 0 if ok else 1
        if not self.enabled:
            return
        now = time.perf_counter()
        if self.tty:
            self.stream.write("\r" + self.line())
            self.stream.flush()
        elif now - self._last >= self.every_s or self.done == self.total:
            self.stream.write(self.line() + "\n")
            self.stream.flush()
            self._last = now

    def close(self) -> None:
        if self.enabled and self.tty:
            self.stream.write("\n")
            self.stream.flush()
