"""A small progress bar on stderr (silent when ``enabled`` is false)."""

from __future__ import annotations

import sys
import time


class Progress:
    """``with Progress(total, "grid") as p: ... p.update()``; draws at most 10 times a second."""

    def __init__(self, total: int, label: str = "", enabled: bool = True, width: int = 30):
        self.total = max(int(total), 1)
        self.label = label
        self.enabled = enabled
        self.width = width
        self.done = 0
        self._t0 = time.monotonic()
        self._last = 0.0

    def update(self, n: int = 1) -> None:
        self.done = min(self.done + n, self.total)
        now = time.monotonic()
        if self.enabled and (now - self._last > 0.1 or self.done == self.total):
            self._last = now
            self._draw(now)

    def _draw(self, now: float) -> None:
        frac = self.done / self.total
        bar = "#" * int(frac * self.width)
        el = now - self._t0
        eta = el / frac - el if frac > 0 else 0.0
        sys.stderr.write(f"\r{self.label} [{bar:<{self.width}}] {self.done}/{self.total} "
                         f"{el:5.1f}s eta {eta:5.1f}s")
        sys.stderr.flush()

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc: object) -> None:
        if self.enabled:
            self._draw(time.monotonic())
            sys.stderr.write("\n")
            sys.stderr.flush()
