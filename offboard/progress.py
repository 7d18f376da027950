"""A status line for long flights, on the operator's terminal: flight time,
phase, force and tank, redrawn a few times a second on the wall clock.
Silent when stderr is not a terminal (scripts, CI, pipes) or with --quiet."""
from __future__ import annotations

import math
import sys
import time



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
        f_est, f_cmd, E = float(o["observer"]["force_normal_N"]), float(r["force_cmd_N"]), float(o["tank"]["energy_J"])
        f = f"force {f_est:5.2f} N of {f_cmd:5.2f}" if r["tracking"] > 0.5 else "force  free"
        tank = f"tank {E:6.2f} J" if math.isfinite(E) else ""
        line = f"t {t:6.2f} / {self.duration:.0f} s  {name:<12} {f}  {tank}"
        self.stream.write("\r\033[K" + line)
        self.stream.flush()
        self._drawn = True

    def close(self, summary=None) -> None:
        if self._drawn:
            self.stream.write("\r\033[K")
            self.stream.flush()
