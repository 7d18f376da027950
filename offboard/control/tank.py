"""Energy tank, eqs. (34)-(37), implemented in E_t = x_t^2 / 2 (ERRATA: the
1/x_t factors cancel; never divide by x_t) and in discrete time.

The continuous proof does not survive sampling with a held command
(ERRATA), so every port is booked with the energy it really exchanged over
the last period (from the measured displacement), and the outgoing ports
are gated *predictively*: a port may only be opened when the tank can pay
what it is expected to draw over the next period, times a safety factor.
With alpha = 0 the wrench-tracking integrator freezes (anti-windup) and the
gate re-opens only once E_t has climbed E_hys above E^- (hysteresis).
"""
from __future__ import annotations

from .._jit import njit


@njit
def tank_credit(E, dissipated, eta, E_max):
    """Route eta of the energy a damper dissipated into the tank (beta of
    eq. 35: nothing above E^+; what does not fit stays dissipated).  Energy a
    damper *injected* (negative dissipation, velocity reversing within a
    period) is charged in full.  Returns (E_new, beta)."""
    if dissipated <= 0.0:
        return E + dissipated, 1.0
    inflow = eta * dissipated
    if E + inflow <= E_max:
        return E + inflow, 1.0
    return max(E, E_max), 0.0


@njit
def tank_gate(E, alpha_prev, need, E_min, E_hys):
    """alpha of eq. (36), predictive and with hysteresis.  ``need`` (J) is the
    energy the port is expected to draw over the next period (>= 0)."""
    if alpha_prev > 0.5:
        return 1.0 if E - need >= E_min else 0.0
    return 1.0 if E - need >= E_min + E_hys else 0.0
