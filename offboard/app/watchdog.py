"""The app's watchdog rules: when the state the controller would answer is no
longer fit to command the vehicle from.

Two views of the same question: the state *stream* (each new state's
``time_usec`` against the previous one: a gap, or the clock going backwards,
longer than ``max_gap_us``) and the *wall clock* (no new state for
``timeout_s``).  Either stops the commands for good -- nothing is ever
re-sent -- and leaves the autopilot's failsafe in charge.  A single
duplicated or late (reordered) state is only counted and dropped.
"""
from __future__ import annotations

from dataclasses import dataclass

# what check_state says of a new state
FRESH, DUPLICATE, LATE, STALE = "fresh", "duplicate", "late", "stale"


@dataclass
class StateWatchdog:
    max_gap_us: float      # longest accepted gap (or backwards jump) in the state clock, us
    timeout_s: float       # longest accepted wall time without a new state, s

    def check_state(self, tu: int, last_tu: int, commanding: bool, started: bool) -> tuple[str, str]:
        """(verdict, reason) for a state stamped ``tu`` after ``last_tu``;
        ``commanding``: rotor commands are streaming, ``started``: the flight's
        t = 0 has passed (a gap before it is the take-over, not a stall)."""
        if tu <= last_tu:
            if tu == last_tu:
                return DUPLICATE, ""
            if commanding and last_tu - tu > self.max_gap_us:
                return STALE, f"the state clock went backwards by {(last_tu - tu) / 1e3:.1f} ms"
            return LATE, ""
        if commanding and started and tu - last_tu > self.max_gap_us:
            return STALE, (f"state stale: a {(tu - last_tu) / 1e3:.1f} ms gap in the state stream "
                           f"(limit {self.max_gap_us / 1e3:.1f} ms)")
        return FRESH, ""

    def check_age(self, age_s: float) -> str:
        """A reason to trip when no new state came for ``age_s``; '' if fine."""
        if age_s > self.timeout_s:
            return f"state stale: no new state for {age_s * 1e3:.0f} ms (limit {self.timeout_s * 1e3:.0f} ms)"
        return ""
