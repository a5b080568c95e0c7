"""A one-line progress bar on stderr, only when stderr is a terminal."""

from __future__ import annotations

import sys
import time


class Progress:
    """``with Progress(total, "timing") as bar: ... bar.advance(note="hybrid T=2")``.

    Silent when ``enabled`` is false or stderr is not a terminal, so logs and
    tests get no carriage-return noise.
    """

    def __init__(self, total: int, label: str, enabled: bool = True, stream=None):
        self.stream = stream if stream is not None else sys.stderr
        self.total = max(1, int(total))
        self.label = label
        self.done = 0
        isatty = getattr(self.stream, "isatty", lambda: False)()
        self.enabled = bool(enabled and isatty)
        self.t0 = time.perf_counter()

    def __enter__(self) -> "Progress":
        self._draw("")
        return self

    def __exit__(self, *exc) -> None:
        if self.enabled:
            self._draw("done" if exc[0] is None else "stopped")
            self.stream.write("\n")
            self.stream.flush()

    def advance(self, k: int = 1, note: str = "") -> None:
        self.done = min(self.total, self.done + k)
        self._draw(note)

    def _draw(self, note: str) -> None:
        if not self.enabled:
            return
        width = 28
        frac = self.done / self.total
        fill = int(round(width * frac))
        elapsed = time.perf_counter() - self.t0
        eta = ""
        if 0 < self.done < self.total:
            eta = f" eta {elapsed / self.done * (self.total - self.done):.0f}s"
        line = (f"\r{self.label:<10} [{'#' * fill}{'.' * (width - fill)}] "
                f"{self.done}/{self.total} {elapsed:.0f}s{eta} {note}")
        self.stream.write(line[:110].ljust(110))
        self.stream.flush()
