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

from ._jit import njit

LOC_NONE, LOC_NONFINITE, LOC_TILT, LOC_SATURATED, LOC_GEOFENCE = 0, 1, 2, 3, 4
ALL_ROTORS = 0b111111

# limits vector
_L_COS_TILT, _L_SAT_S, _L_TS, _L_LO, _L_HI, _L_SIZE = 0, 1, 2, 3, 6, 9


@njit
def loss_of_control_step(x, sat_mask, limits, st):
    """One period: the LOC_* code of what is wrong (LOC_NONE if nothing).
    ``x`` pos NED, quat w,x,y,z, vel NED, omega FRD; ``st[0]`` carries the
    time all rotors have been saturated (s)."""
    for i in range(13):
        if not math.isfinite(x[i]):
            return LOC_NONFINITE
    qw, qx, qy, qz = x[3], x[4], x[5], x[6]
    n2 = qw * qw + qx * qx + qy * qy + qz * qz
    # R[2, 2] of the body FRD -> NED rotation: cos of the down axis vs gravity
    cos_tilt = 1.0 - 2.0 * (qx * qx + qy * qy) / n2
    if cos_tilt < limits[_L_COS_TILT]:
        return LOC_TILT
    if (int(sat_mask) & ALL_ROTORS) == ALL_ROTORS:
        st[0] += limits[_L_TS]
        if st[0] > limits[_L_SAT_S]:
            return LOC_SATURATED
    else:
        st[0] = 0.0
    for i in range(3):
        if x[i] < limits[_L_LO + i] or x[i] > limits[_L_HI + i]:
            return LOC_GEOFENCE
    return LOC_NONE


@njit
def first_loss_of_control(xs, sats, limits, n):
    """Index and code of the first period of rows 0..n-1 that lost control
    (-1, LOC_NONE if none)."""
    st = np.zeros(1)
    for k in range(n):
        c = loss_of_control_step(xs[k], sats[k], limits, st)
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
        lim = np.zeros(_L_SIZE)
        lim[_L_COS_TILT] = math.cos(math.radians(safety.max_tilt_deg))
        lim[_L_SAT_S] = safety.max_all_saturated_s
        lim[_L_TS] = Ts
        lim[_L_LO:_L_LO + 3] = pts.min(axis=0) - safety.geofence_m
        lim[_L_HI:_L_HI + 3] = pts.max(axis=0) + safety.geofence_m
        self.limits = lim
        self.Ts = Ts
        self._st = np.zeros(1)

    def warm(self, x: np.ndarray) -> None:
        """Compile (or load) the kernel now, not in the first control period."""
        loss_of_control_step(np.asarray(x, float).copy(), 0.0, self.limits, np.zeros(1))

    def reset(self) -> None:
        self._st[:] = 0.0

    def check(self, x: np.ndarray, sat_mask: float) -> str:
        """'' while in control; else why not (one line)."""
        c = loss_of_control_step(x, sat_mask, self.limits, self._st)
        return "" if c == LOC_NONE else self.reason(c, x)

    def first(self, xs: np.ndarray, sats: np.ndarray) -> tuple[int, str]:
        """(period, reason) of the first loss of control in a recorded flight,
        (-1, '') if none."""
        n = len(xs)
        if n == 0:
            return -1, ""
        k, c = first_loss_of_control(np.ascontiguousarray(xs, float), np.ascontiguousarray(sats, float),
                                     self.limits, n)
        return (-1, "") if c == LOC_NONE else (int(k), self.reason(c, xs[k]))

    def reason(self, code: int, x: np.ndarray) -> str:
        s = self.cfg
        if code == LOC_NONFINITE:
            return "the fused state is not finite"
        if code == LOC_TILT:
            q = np.asarray(x[3:7], float)
            c = 1.0 - 2.0 * (q[1] ** 2 + q[2] ** 2) / float(q @ q)
            tilt = math.degrees(math.acos(max(-1.0, min(1.0, c))))
            return f"attitude {tilt:.0f} deg from level, beyond the {s.max_tilt_deg:.0f} deg envelope"
        if code == LOC_SATURATED:
            return f"all six rotors at a thrust limit for more than {s.max_all_saturated_s:.2f} s"
        if code == LOC_GEOFENCE:
            return (f"position ({x[0]:.2f}, {x[1]:.2f}, {x[2]:.2f}) m NED more than {s.geofence_m:.1f} m "
                    "outside the scenario's box")
        return f"loss of control (code {code})"
