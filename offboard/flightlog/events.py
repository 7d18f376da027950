"""Events visible in the rows, derived in one place for every flight loop.

The recorder (:class:`offboard.flightlog.recorder.ULogSink`) runs an
:class:`EventDeriver` on each batch of rows, so the MAVLink app's flights and
the in-process flights (which have no app) log the same events from the same
rows.  Pure: rows in, ``(t_s, level, text)`` out; no I/O.

Events derived (levels are syslog's, as PX4 writes them in 'L' messages):

=====================================  ========  =====================================
event                                  level     from
=====================================  ========  =====================================
``phase <k> <name> at t=...``          INFO      ``phase`` column (incl. exit, landing, failsafe)
``contact lost`` / ``contact regained`` INFO     ``out.observer.contact`` (contact supervisor)
``tank gate closed`` / ``open``        WARNING / ``out.tank.alpha`` (eq. 36)
                                       INFO
``saturation start: rotor 2 at 0 N,    WARNING   ``out.rotors.saturation`` bitmask and
rotor 5 at 14 N (max)``                          ``out.rotors.thrust_N`` (which limit)
``saturation end after 0.42 s          INFO      after ``gap_periods`` unsaturated rows
(rotors 2,5)``
=====================================  ========  =====================================

Rows whose outputs are NaN (the vehicle landing under the autopilot, not
commanded) hold the last contact / gate / saturation state: no event.
"""
from __future__ import annotations

import math

import numpy as np

from .._jit import njit

__all__ = ["EventDeriver", "nan_record", "EXTRA_PHASES", "PHASE_EXIT", "PHASE_LANDING", "PHASE_FAILSAFE", "phase_names"]

#: phases a flight loop adds after the scenario's N phases, by offset from N:
#: the exit hold (commanded), then rows recorded while the autopilot lands
#: (AUTO_LAND accepted) or its failsafe is in charge (commands stopped), until disarm
EXTRA_PHASES = ("exit", "landing", "failsafe")
PHASE_EXIT, PHASE_LANDING, PHASE_FAILSAFE = 0, 1, 2


def phase_names(scenario_phase_names) -> list[str]:
    """The scenario's phase names followed by :data:`EXTRA_PHASES`."""
    return list(scenario_phase_names) + list(EXTRA_PHASES)


@njit
def _unchanged(phase, contact, alpha, sat, last_phase, last_contact, last_alpha) -> bool:
    """No phase change, no flag change, no saturation in the rows (NaN: changed)."""
    if last_contact != last_contact or last_alpha != last_alpha:
        return False
    c0, a0 = last_contact > 0.5, last_alpha > 0.5
    for j in range(phase.shape[0]):
        if phase[j] != last_phase or sat[j] != 0.0:
            return False
        c, a = contact[j], alpha[j]
        if c != c or a != a or (c > 0.5) != c0 or (a > 0.5) != a0:
            return False
    return True


def nan_record(dtype: np.dtype) -> np.ndarray:
    """A record of ``dtype`` (all float fields, nested too) filled with NaN:
    the outputs of a row that was not commanded."""
    a = np.zeros((), dtype)
    _fill_nan(a)
    return a


def _fill_nan(a) -> None:
    if a.dtype.names is None:
        a[...] = np.nan
        return
    for name in a.dtype.names:
        _fill_nan(a[name])


def _rotors(mask: int) -> str:
    return ",".join(str(i + 1) for i in range(6) if mask >> i & 1)


class EventDeriver:
    """Turns rows into events; keeps the last values across batches.

    ``names``: phase names by index (:func:`phase_names`); ``Ts``: control
    period (s); ``rotor_min_N`` / ``rotor_max_N``: the rotor thrust limits
    (which limit a saturated rotor is held at); ``gap_periods``: unsaturated
    rows that end a saturation episode (chatter within it is one episode)."""

    def __init__(self, names, Ts: float, rotor_min_N: float, rotor_max_N: float, gap_periods: int):
        self.names = list(names)
        self.Ts = float(Ts)
        self.rmin, self.rmax = float(rotor_min_N), float(rotor_max_N)
        self.gap = max(1, int(gap_periods))
        self.phase = -1
        self.contact = math.nan
        self.alpha = math.nan
        self.sat_t0 = None        # start of the open saturation episode (s)
        self.sat_union = 0        # rotors saturated in it
        self.sat_clear = 0        # unsaturated rows since its last saturated row
        self.sat_last_t = 0.0

    def warm(self, rec) -> None:
        """Compile the fast path now (on rows of ``rec``'s layout), not at the first batch:
        for a batch of one row and of several (a field of one row is contiguous,
        of several strided: two compiled versions)."""
        for n in (1, 2):
            out = rec.out[:n]
            _unchanged(rec.phase[:n], out["observer"]["contact"], out["tank"]["alpha"], out["rotors"]["saturation"],
                       0, 0.0, 0.0)

    def _name(self, k: int) -> str:
        return self.names[k] if 0 <= k < len(self.names) else f"#{k}"

    def rows(self, t, phase, contact, alpha, sat, thrust) -> list[tuple[float, str, str]]:
        """Events in rows ``t`` (s), ``phase`` (int), ``contact``/``alpha`` (flags),
        ``sat`` (bitmask as float), ``thrust`` (N, n x 6), in time order."""
        ev: list[tuple[float, str, str]] = []
        n = len(t)
        if n == 0:
            return ev
        # fast path: nothing changed in the batch (most batches; one compiled call)
        if self.sat_t0 is None and _unchanged(phase, contact, alpha, sat, self.phase, self.contact, self.alpha):
            return ev
        # phases
        prev = np.r_[self.phase, phase[:-1]]
        for j in np.flatnonzero(phase != prev):
            k = int(phase[j])
            ev.append((float(t[j]), "INFO", f"phase {k} {self._name(k)} at t={float(t[j]):.3f} s"))
        self.phase = int(phase[-1])
        # flags: NaN rows (not commanded) hold the last value
        for col, attr, on, off, lvl_on, lvl_off in (
                (contact, "contact", "contact regained", "contact lost", "INFO", "INFO"),
                (alpha, "alpha", "tank gate open: tracking port connected", "tank gate closed: tracking port cut",
                 "INFO", "WARNING")):
            last = getattr(self, attr)
            fin = np.isfinite(col)
            if not fin.any():
                continue
            v = (col[fin] > 0.5).astype(np.int8)
            tv = t[fin]
            first = v[0] if math.isnan(last) else int(last > 0.5)
            ch = np.flatnonzero(v != np.r_[first, v[:-1]])
            for j in ch:
                up = bool(v[j])
                ev.append((float(tv[j]), lvl_on if up else lvl_off,
                           f"{on if up else off} at t={float(tv[j]):.3f} s"))
            setattr(self, attr, float(v[-1]))
        # saturation episodes
        fin = np.isfinite(sat)
        m = np.where(fin, sat, 0.0).astype(np.int64)
        if self.sat_t0 is None and not m.any():
            return sorted(ev, key=lambda e: e[0])
        for j in range(n):
            if not fin[j]:
                continue
            mj = int(m[j])
            if mj:
                if self.sat_t0 is None:
                    self.sat_t0, self.sat_union = float(t[j]), 0
                    parts = []
                    for r in range(6):
                        if mj >> r & 1:
                            f = float(thrust[j, r])
                            at_min = abs(f - self.rmin) <= abs(f - self.rmax)
                            parts.append(f"rotor {r + 1} at {f:.3g} N ({'min' if at_min else 'max'})")
                    lvl = "ERROR" if mj == 0x3F else "WARNING"
                    ev.append((float(t[j]), lvl, f"saturation start at t={float(t[j]):.3f} s: " + ", ".join(parts)))
                self.sat_union |= mj
                self.sat_clear = 0
                self.sat_last_t = float(t[j])
            elif self.sat_t0 is not None:
                self.sat_clear += 1
                if self.sat_clear >= self.gap:
                    dur = self.sat_last_t - self.sat_t0 + self.Ts
                    ev.append((float(t[j]), "INFO", f"saturation end at t={float(t[j]):.3f} s after {dur:.3f} s "
                                                    f"(rotors {_rotors(self.sat_union)})"))
                    self.sat_t0 = None
        return sorted(ev, key=lambda e: e[0])

    def finish(self, t_end: float) -> list[tuple[float, str, str]]:
        """An episode still open at the end of the log."""
        if self.sat_t0 is None:
            return []
        dur = self.sat_last_t - self.sat_t0 + self.Ts
        self.sat_t0 = None
        return [(float(t_end), "WARNING", f"saturation still on at the end of the log after {dur:.3f} s "
                                          f"(rotors {_rotors(self.sat_union)})")]
