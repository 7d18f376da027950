"""How old the fused state is when it reaches the app, and how much that age
varies: the stack's latency envelope is checked against these figures (before
arming: refuse; in flight: hand over to the autopilot's failsafe).

Pure and transport-neutral: the links feed it, nothing here reads a clock.

- Every state: ``on_state(sample_us, rx_ns)``, its sample time (the
  autopilot's clock: PX4's ODOMETRY ``time_usec`` / VehicleOdometry
  ``timestamp_sample``) and when it reached this host (monotonic ns).
- MAVLink: ``on_timesync(req_ns, rep_ns, tc1_ns)`` for each TIMESYNC answer to
  our request (sent at ``req_ns``, answered by the autopilot with its clock
  ``tc1_ns``, back at ``rep_ns``).  The autopilot's clock when the answer
  reached us is ``tc1 + rtt/2``; we step back from there to the arrival of the
  latest state over the *local* interval between the two arrivals, which is
  short (one control period at most), so a lockstep autopilot -- whose clock
  stands still between steps and runs faster than the wall -- is measured as
  well as a real-time one.  age = tc1 + rtt/2 - (rep - rx_latest) - sample_latest.
- zenoh: ``on_age(age_us, sample_us)`` with PX4's own figure, VehicleOdometry
  ``timestamp - timestamp_sample`` (publication minus sample time; the
  transport after publication is not in it: on loopback ~0.1 ms).

Figures over the last ``window_s`` of the *autopilot's* clock (sample times:
a lockstep flight at 100x real time is judged over the same stretch of flight
as a real-time one): ``age_s`` (the median of
the samples: one scheduling hiccup is no latency) and ``jitter_s`` (half the
16-84 % spread of the samples, ~ one standard deviation, robust to one
outlier).  ``verdict(max_age_s, max_jitter_s)`` says why the state is outside
the envelope ('' inside, or too few samples to judge).
"""
from __future__ import annotations

import math
from collections import deque


class StateClock:
    def __init__(self, window_s: float = 0.5, min_samples: int = 5):
        self.min_samples = int(min_samples)
        self.window_us = int(window_s * 1e6)
        self._samples: deque = deque()      # (sample_us, age_s)
        self._last_sample_us = None
        self._last_rx_ns = None
        self.n_total = 0
        self.rejected = 0                    # answers that could not be related to a state
        self._fig = None                     # (age, jitter) of the current window, once computed

    # -- feeding -----------------------------------------------------------
    def on_state(self, sample_us: int, rx_ns: int) -> None:
        self._last_sample_us = int(sample_us)
        self._last_rx_ns = int(rx_ns)

    def on_timesync(self, req_ns: int, rep_ns: int, tc1_ns: int) -> float | None:
        """A TIMESYNC answer; the age sample it gives (s), or None."""
        rtt = rep_ns - req_ns
        if self._last_rx_ns is None or rtt < 0 or tc1_ns <= 0:
            self.rejected += 1
            return None
        since_state = rep_ns - self._last_rx_ns
        if since_state < 0:
            self.rejected += 1
            return None
        age_ns = tc1_ns + rtt // 2 - since_state - self._last_sample_us * 1000
        age = age_ns * 1e-9
        self._add(self._last_sample_us, age)
        return age

    def on_age(self, age_us: float, sample_us: int) -> None:
        """An age the autopilot states itself (publication minus sample time)."""
        self._add(int(sample_us), float(age_us) * 1e-6)

    def _add(self, sample_us: int, age_s: float) -> None:
        s = self._samples
        s.append((sample_us, age_s))
        self._fig = None
        self.n_total += 1
        cut = sample_us - self.window_us
        while s and s[0][0] < cut:
            s.popleft()

    # -- figures -------------------------------------------------------------
    @property
    def n(self) -> int:
        return len(self._samples)

    def _figures(self) -> tuple[float, float]:
        """(median age, half the 16-84 % spread), numpy's linear percentiles,
        computed once per new sample (the control step asks several times)."""
        if self._fig is None:
            a = sorted(x for _, x in self._samples)
            self._fig = (_pct(a, 50.0), 0.5 * (_pct(a, 84.0) - _pct(a, 16.0)) if len(a) >= 2 else float("nan"))
        return self._fig

    @property
    def age_s(self) -> float:
        return self._figures()[0]

    @property
    def jitter_s(self) -> float:
        return self._figures()[1]

    def verdict(self, max_age_s: float, max_jitter_s: float) -> str:
        """'' inside the envelope (or not enough samples yet); else one line."""
        if len(self._samples) < self.min_samples:
            return ""
        age, jit = self.age_s, self.jitter_s
        if age > max_age_s:
            return (f"fused state {age * 1e3:.1f} ms old (jitter {jit * 1e3:.1f} ms), beyond the stack's latency "
                    f"envelope of {max_age_s * 1e3:.1f} ms (link.max_state_latency_s)")
        if jit > max_jitter_s:
            return (f"fused state age jitter {jit * 1e3:.1f} ms (age {age * 1e3:.1f} ms), beyond the stack's "
                    f"envelope of {max_jitter_s * 1e3:.1f} ms (link.max_state_jitter_s)")
        return ""

    def describe(self) -> str:
        return f"state age {self.age_s * 1e3:.1f} ms, jitter {self.jitter_s * 1e3:.1f} ms ({self.n} samples)"


def _pct(a: list, q: float) -> float:
    """The q-th percentile of the sorted list ``a`` (numpy's default, linear)."""
    if not a:
        return float("nan")
    i = q / 100.0 * (len(a) - 1)
    lo = math.floor(i)
    hi = min(lo + 1, len(a) - 1)
    return a[lo] + (a[hi] - a[lo]) * (i - lo)
