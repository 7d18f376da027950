"""Loss of control, as the flight stack can see it from the fused state and
its own allocation (pure: no I/O).

A vehicle has lost control when, at any control period of the flight:

- its attitude leaves the envelope: the body's down axis more than
  ``safety.max_tilt_deg`` away from gravity (a flip shows here first);
- all six rotors sit at a thrust limit for longer than
  ``safety.max_all_saturated_s`` (nothing is left to hold the attitude);
- the state is not finite;
- its position leaves the scenario's box (every command position and the
  initial position) grown by ``safety.geofence_m``.

The app runs :meth:`LossOfControl.check` every period and hands the vehicle
to the autopilot's failsafe on the first hit; the harness runs the very same
kernel over a recorded flight (:meth:`LossOfControl.first`), and judges the
simulator's truth besides (ground impact, see ``sitl/verdict.py``).
"""
from __future__ import annotations

import math

import numpy as np

from ._jit import compiled, njit
from .control.records import F8, MEASURED

LOC_NONE, LOC_NONFINITE, LOC_TILT, LOC_SATURATED, LOC_GEOFENCE = 0, 1, 2, 3, 4
ALL_ROTORS = 0b111111

#: the detector's limits for one flight
LIMITS = np.dtype([
    ("cos_tilt_min", F8),         # 1, cos of the largest angle of the body down axis from gravity
    ("all_saturated_max_s", F8),  # s, longest time all six rotors may sit at a limit
    ("Ts_s", F8),                 # s, control period
    ("box_lo_m", F8, 3),          # m, NED, lower corner of the geofence box
    ("box_hi_m", F8, 3),          # m, NED, upper corner
], align=True)


@njit
def _finite(v) -> bool:
    for i in range(v.shape[0]):
        if not math.isfinite(v[i]):
            return False
    return True


@njit
def loss_of_control_step(x, sat_mask, lim, st):
    """One period: the LOC_* code of what is wrong (LOC_NONE if nothing).
    ``x`` a MEASURED record, ``lim`` a LIMITS record; ``st[0]`` carries the
    time all rotors have been saturated (s)."""
    if not (_finite(x.position) and _finite(x.q) and _finite(x.velocity) and _finite(x.angular_velocity)):
        return LOC_NONFINITE
    qw, qx, qy, qz = x.q[0], x.q[1], x.q[2], x.q[3]
    n2 = qw * qw + qx * qx + qy * qy + qz * qz
    # R[2, 2] of the body FRD -> NED rotation: cos of the down axis vs gravity
    cos_tilt = 1.0 - 2.0 * (qx * qx + qy * qy) / n2
    if cos_tilt < lim.cos_tilt_min:
        return LOC_TILT
    if (int(sat_mask) & ALL_ROTORS) == ALL_ROTORS:
        st[0] += lim.Ts_s
        if st[0] > lim.all_saturated_max_s:
            return LOC_SATURATED
    else:
        st[0] = 0.0
    for i in range(3):
        if x.position[i] < lim.box_lo_m[i] or x.position[i] > lim.box_hi_m[i]:
            return LOC_GEOFENCE
    return LOC_NONE


@njit
def _step_0d(x, sat_mask, lim, st):
    """:func:`loss_of_control_step` on records held as 0-d arrays."""
    return loss_of_control_step(x[()], sat_mask, lim[()], st)


@njit
def first_loss_of_control(xs, sats, lim, n):
    """Index and code of the first period of MEASURED rows 0..n-1 that lost
    control (-1, LOC_NONE if none); ``lim`` a LIMITS 0-d array."""
    st = np.zeros(1)
    lm = lim[()]
    for k in range(n):
        c = loss_of_control_step(xs[k], sats[k], lm, st)
        if c != LOC_NONE:
            return k, c
    return -1, LOC_NONE


class LossOfControl:
    """The detector for one flight (config ``safety`` + the scenario's box)."""

    def __init__(self, safety, scenario, Ts: float):
        self.cfg = safety
        pts = [np.asarray(p.command_position_m, float) for p in scenario.phases]
        pts.append(np.asarray(scenario.initial.position_m, float))
        pts = np.array(pts)
        lim = np.zeros((), LIMITS)
        lim["cos_tilt_min"] = math.cos(math.radians(safety.max_tilt_deg))
        lim["all_saturated_max_s"] = safety.max_all_saturated_s
        lim["Ts_s"] = Ts
        lim["box_lo_m"] = pts.min(axis=0) - safety.geofence_m
        lim["box_hi_m"] = pts.max(axis=0) + safety.geofence_m
        self.limits = lim
        self.Ts = Ts
        self._st = np.zeros(1)
        self._kernel = None       # the check's machine code, looked up at the first check (_jit.compiled)

    def warm(self, x) -> None:
        """Compile (or load) the kernel now, not in the first control period
        (``x``: a MEASURED record, 0-d)."""
        _step_0d(x.copy(), 0.0, self.limits, np.zeros(1))

    def reset(self) -> None:
        self._st[:] = 0.0

    def check(self, x, sat_mask: float) -> str:
        """'' while in control; else why not (one line).  ``x``: MEASURED record (0-d)."""
        k = self._kernel
        if x.dtype is not MEASURED:
            k = _step_0d                      # (numba's dispatch: it checks the record's type)
        elif k is None:
            k = self._kernel = compiled(_step_0d, x, 0.0, self.limits, self._st)
        c = k(x, float(sat_mask), self.limits, self._st)
        return "" if c == LOC_NONE else self.reason(c, x)

    def first(self, xs: np.ndarray, sats: np.ndarray) -> tuple[int, str]:
        """(period, reason) of the first loss of control in a recorded flight
        (``xs`` MEASURED rows), (-1, '') if none."""
        n = len(xs)
        if n == 0:
            return -1, ""
        k, c = first_loss_of_control(np.ascontiguousarray(xs, MEASURED), np.ascontiguousarray(sats, float),
                                     self.limits, n)
        return (-1, "") if c == LOC_NONE else (int(k), self.reason(c, xs[k]))

    def reason(self, code: int, x) -> str:
        s = self.cfg
        if code == LOC_NONFINITE:
            return "the fused state is not finite"
        if code == LOC_TILT:
            q = np.asarray(x["q"], float)
            c = 1.0 - 2.0 * (q[1] ** 2 + q[2] ** 2) / float(q @ q)
            tilt = math.degrees(math.acos(max(-1.0, min(1.0, c))))
            return f"attitude {tilt:.0f} deg from level, beyond the {s.max_tilt_deg:.0f} deg envelope"
        if code == LOC_SATURATED:
            return f"all six rotors at a thrust limit for more than {s.max_all_saturated_s:.2f} s"
        if code == LOC_GEOFENCE:
            p = x["position"]
            return (f"position ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) m NED more than {s.geofence_m:.1f} m "
                    "outside the scenario's box")
        return f"loss of control (code {code})"
