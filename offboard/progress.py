"""A status line for long flights, on the operator's terminal: flight time,
phase, force and tank, redrawn a few times a second on the wall clock.
Silent when stderr is not a terminal (scripts, CI, pipes) or with --quiet."""
from __future__ import annotations

import math
import sys
import time

from .control.controller import O_ET, O_FEST, R_FCMD, R_TRACK


class ProgressLine:
    """A sink (``on_row(rec, i)``, ``close()``) that draws one status line."""

    def __init__(self, sc, stream=None, period_s: float = 0.25):
        self.stream = stream or sys.stderr
        self.duration = sc.duration_s
        self.phases = [p.name for p in sc.phases]
        self.period_s = period_s
        self._next = 0.0
        self._drawn = False

    @classmethod
    def for_terminal(cls, sc, quiet: bool = False):
        """The line if stderr is a terminal and not quiet, else None."""
        try:
            tty = sys.stderr.isatty()
        except (AttributeError, ValueError):
            tty = False
        return None if quiet or not tty else cls(sc)

    def on_row(self, rec, i: int) -> None:
        now = time.monotonic()
        if now < self._next:
            return
        self._next = now + self.period_s
        t = float(rec.t[i])
        ph = int(rec.phase[i])
        name = self.phases[ph] if 0 <= ph < len(self.phases) else "exit"
        o, r = rec.out[i], rec.ref[i]
        f = f"force {o[O_FEST]:5.2f} N of {r[R_FCMD]:5.2f}" if r[R_TRACK] > 0.5 else "force  free"
        tank = f"tank {o[O_ET]:6.2f} J" if math.isfinite(o[O_ET]) else ""
        line = f"t {t:6.2f} / {self.duration:.0f} s  {name:<12} {f}  {tank}"
        self.stream.write("\r\033[K" + line)
        self.stream.flush()
        self._drawn = True

    def close(self, summary=None) -> None:
        if self._drawn:
            self.stream.write("\r\033[K")
            self.stream.flush()
