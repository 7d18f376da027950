"""Spatial spring between the end-effector frame E and the command frame C,
eqs. (12)-(14) in the closed forms of ERRATA.md.

``(R, xi) = H_E^C`` is the pose of E seen from C.  The wrench is the one the
spring applies to E, in E coordinates, torque first.
"""
from __future__ import annotations

import numpy as np

from .._jit import njit
from ..geometry import cross, dot, mm, mtv, mv, vee


def co_stiffness(K: np.ndarray) -> np.ndarray:
    """G = 1/2 tr(K) I - K (ERRATA, eq. 12/13); inverse K = tr(G) I - G."""
    K = np.asarray(K, dtype=float)
    return 0.5 * np.trace(K) * np.eye(3) - K


@njit
def spring_energy(R, xi, Kt, Go):
    """H_spr of eq. (12), J."""
    q = mtv(R, xi)
    e = 0.25 * dot(xi, mv(Kt, xi)) + 0.25 * dot(q, mv(Kt, q))
    GR = mm(Go, R)
    tr = GR[0, 0] + GR[1, 1] + GR[2, 2] - (Go[0, 0] + Go[1, 1] + Go[2, 2])
    return e - tr


@njit
def spring_wrench(R, xi, Kt, Go):
    """W_spr^E = (tau, f) of eq. (13), closed form (ERRATA):
    f = -1/2 (R^T K_t xi + K_t q), tau = 1/2 q x (K_t q) - vee(G_o R - R^T G_o)."""
    q = mtv(R, xi)
    Ktq = mv(Kt, q)
    f = -0.5 * (mtv(R, mv(Kt, xi)) + Ktq)
    GR = mm(Go, R)
    # G symmetric: G R - R^T G = GR - (GR)^T, whose vee is twice vee(GR)
    tau = 0.5 * cross(q, Ktq) - 2.0 * vee(GR)
    W = np.empty(6)
    W[:3] = tau
    W[3:] = f
    return W
