"""Energy tank, eqs. (34)-(37), implemented in E_t = x_t^2 / 2 (ERRATA: the
1/x_t factors cancel; never divide by x_t) and in discrete time.

The continuous proof does not survive sampling with a held command
(ERRATA), so every port is booked with the energy it really exchanged over
the last period (from the measured displacement), and the outgoing ports
are gated *predictively*: a port may only be opened when the tank can pay
what it is expected to draw over the next period, times a safety factor.
With alpha = 0 the wrench-tracking integrator freezes (anti-windup) and the
gate re-opens only once E_t has climbed E_hys above E^- (hysteresis).

Three laws, each a pure function of floats (tested against hand-computed
cases in ``tests/test_tank_laws.py``):

- :func:`tank_debit`  the update of eq. (34) for an active port: the energy
  the port exchanged over the period leaves the tank (or, handed back,
  enters it up to E^+); never below E^-: what it could not pay is counted.
- :func:`tank_credit` the eta/beta terms of eq. (34)-(35): a share eta of
  what a damper dissipated enters the tank, nothing above E^+.
- :func:`tank_gate`   alpha of eq. (36): predictive, with hysteresis.
"""
from __future__ import annotations

from .._jit import njit


@njit
def tank_debit(E, drawn, E_min, E_max):
    """Book ``drawn`` J (what an active port put into the physical world over
    the last period; negative: what it handed back) against the tank.

    Handed-back energy fills the tank up to E^+ and no further (beta = 0 for
    the rest: it stays in the world, i.e. is dissipated by the booking); a
    tank already above E^+ is not raised.  A draw never takes the tank below
    E^-: the gate opened the port only when the tank could pay, so what
    reaches past E^- is the rotors' saturation/lag residual, and it is
    returned as ``unpaid`` (J >= 0) so the caller can count it, never hide it.
    Returns (E_new, unpaid)."""
    E_new = min(E - drawn, max(E, E_max))
    if E_new < E_min and drawn > 0.0:
        floor = min(E, E_min)
        return floor, floor - E_new
    return E_new, 0.0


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
    energy the port is expected to draw over the next period (>= 0): an open
    port stays open while E - need >= E^-; a closed one re-opens only when
    E - need >= E^- + E_hys."""
    if alpha_prev > 0.5:
        return 1.0 if E - need >= E_min else 0.0
    return 1.0 if E - need >= E_min + E_hys else 0.0
