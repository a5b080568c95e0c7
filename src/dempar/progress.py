"""The one progress meter of dempar's commands (``python -m dempar run``, the benchmarks)."""

from __future__ import annotations

import math
import sys
import time

#: width of the line redrawn in place on a terminal
WIDTH = 120


def hms(sec: float) -> str:
    """``sec`` as m:ss or h:mm:ss (``--:--`` when not finite)."""
    if not math.isfinite(sec):
        return "--:--"
    sec = int(round(sec))
    h, rem = divmod(sec, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"


class Progress:
    """A one-line meter on stderr: done/total, rate, ETA and a note.

    ``with Progress(total, "timing") as bar: ... bar.advance(note="hybrid T=2")``, or
    ``update(done)`` and ``close()``.  On a terminal the line is redrawn in place,
    at most every 0.5 s; elsewhere it is silent, so logs and tests get no
    carriage-return noise, unless ``log_every`` asks for a line every so many
    seconds.  ``tqdm=True`` uses tqdm's bar on a terminal when it is installed.  Nothing at all
    when ``enabled`` is false.  ``initial``: the count it starts from (a restarted
    run's step); ``unit`` names what is counted.
    """

    def __init__(self, total: int, label: str, enabled: bool = True, stream=None, *,
                 initial: int = 0, unit: str = "step", log_every: float | None = None,
                 tqdm: bool = False):
        self.stream = stream if stream is not None else sys.stderr
        self.total, self.label, self.unit = max(1, int(total)), label, unit
        self.done = self.start_done = initial
        self.t0 = self.last = time.perf_counter()
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.interval = 0.5 if self.tty else log_every
        self.enabled = bool(enabled) and self.interval is not None
        self.shown = False
        self.bar = None
        if self.enabled and tqdm and self.tty:
            try:
                from tqdm import tqdm as bar
            except ImportError:
                bar = None
            if bar is not None:
                self.bar = bar(total=total, initial=initial, unit=unit, desc=label,
                               dynamic_ncols=True, mininterval=0.5, file=self.stream, leave=False)

    def __enter__(self) -> "Progress":
        if self.enabled and self.bar is None:
            self._draw("")
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def advance(self, k: int = 1, note: str = "") -> None:
        """Count ``k`` more done (capped at the total)."""
        self.update(min(self.total, self.done + k), note)

    def update(self, done: int, note: str = "") -> None:
        """Set the count done; the line shows ``note`` after the ETA."""
        step = done - self.done
        self.done = done
        if not self.enabled:
            return
        if self.bar is not None:
            self.bar.update(step)
            if note:
                self.bar.set_postfix_str(note, refresh=False)
            return
        now = time.perf_counter()
        # the last count is always shown, once a line has been
        if now - self.last < self.interval and not (done >= self.total and self.shown):
            return
        self.last = now
        self._draw(note, now)

    def _draw(self, note: str, now: float | None = None) -> None:
        self.shown = True
        el = (time.perf_counter() if now is None else now) - self.t0
        rate = (self.done - self.start_done) / el if el > 0 else 0.0
        eta = (self.total - self.done) / rate if rate > 0 else float("nan")
        line = (f"{self.label} {100.0 * self.done / self.total:5.1f}% {self.done}/{self.total} "
                f"{self.unit}s  {rate:,.0f} {self.unit}s/s  ETA {hms(eta)}  {note}")
        if self.tty:
            self.stream.write("\r" + line[:WIDTH].ljust(WIDTH))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def close(self) -> None:
        """End the meter: tqdm's bar closed, a terminal's line cleared."""
        if self.bar is not None:
            self.bar.close()
        elif self.enabled and self.tty:
            self.stream.write("\r" + " " * WIDTH + "\r")
            self.stream.flush()
