"""Momentum-based interaction wrench observer, eqs. (23)-(26), sign per ERRATA:
``W_int_hat = K_o (P_hat - P)`` converges to the wrench the UAV applies on the
environment (the environment pushes the UAV with -W_int, eq. 5).

Discrete time: over one control period the observer state obeys
``dP_hat/dt = -K_o P_hat + omega_2`` (eq. 38); with omega_2 held the exact
solution is ``P_hat+ = a P_hat + (1 - a) K_o^-1 omega_2``, ``a = exp(-K_o Ts)``,
so the estimate is a first-order filter with *exactly* the time constant
1/K_o at any rate.  The un-gated omega_2 (eq. 30) is chosen so that the
estimate is the exact discrete filter of the interaction wrench implied by
the measured momentum increment (no half-sample bias from holding P).
"""
from __future__ import annotations

import math

import numpy as np

from .._jit import njit
from ..geometry import cross


@njit
def momentum_drift(J, m, T):
    """P~ T of eq. (5)/(23): (J w x w, m v x w), body frame (N m, N)."""
    w = T[:3]
    v = T[3:]
    Jw = np.empty(3)
    for i in range(3):
        Jw[i] = J[i, 0] * w[0] + J[i, 1] * w[1] + J[i, 2] * w[2]
    out = np.empty(6)
    out[:3] = cross(Jw, w)
    out[3:] = m * cross(v, w)
    return out


@njit
def observer_port_input(P_hat, P_prev, P_now, f_mean, Ko, Ts):
    """omega_2 (held over the last period) that makes P_hat the exact discrete
    filter: W_hat+ = a W_hat + (1 - a)(f_mean - dP/Ts), with f_mean the
    period's mean of P~T + W_g + W_c (eq. 23)."""
    out = np.empty(6)
    for i in range(6):
        a = math.exp(-Ko[i] * Ts)
        w_hat = Ko[i] * (P_hat[i] - P_prev[i])
        w_new = a * w_hat + (1.0 - a) * (f_mean[i] - (P_now[i] - P_prev[i]) / Ts)
        p_hat_new = P_now[i] + w_new / Ko[i]
        out[i] = Ko[i] * (p_hat_new - a * P_hat[i]) / (1.0 - a)
    return out


@njit
def observer_step(P_hat, omega2, Ko, Ts):
    """Exact solution of dP_hat/dt = -K_o P_hat + omega_2 over Ts (eq. 38)."""
    out = np.empty(6)
    for i in range(6):
        a = math.exp(-Ko[i] * Ts)
        out[i] = a * P_hat[i] + (1.0 - a) * omega2[i] / Ko[i]
    return out


@njit
def observer_energy(P_hat, Ko):
    """H_obs = 1/2 P_hat^T K_o P_hat, eq. (29) (not an energy in J: ERRATA)."""
    e = 0.0
    for i in range(6):
        e += 0.5 * Ko[i] * P_hat[i] * P_hat[i]
    return e
