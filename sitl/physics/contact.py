"""Contact models: compliant walls of any orientation and a ground plane.

A wall is a plane through ``point`` with unit ``normal`` pointing out of
the wall, towards free space.  Contact is unilateral (it pushes, never
pulls): ``f_n = max(0, k d + c d_dot)`` with penetration ``d`` of the
contact point behind the plane.  Friction is Coulomb, regularised below
``V_SLIP`` so that sticking is a stiff viscous law rather than a chatter.
Walls may move (receding wall) and exist only in a time window (contact
lost and regained).  All in the inertial NED frame.
"""
from __future__ import annotations

import math

import numpy as np

from offboard._jit import njit

# wall row layout
W_P = 0        # 3 point on the plane at t_on, m
W_N = 3        # 3 unit normal out of the wall
W_K = 6        # stiffness, N/m
W_C = 7        # damping, N s/m
W_MU = 8       # Coulomb friction coefficient
W_V = 9        # 3 wall velocity, m/s (moving / receding wall)
W_TON = 12     # wall exists from ...
W_TOFF = 13    # ... until (s)
W_SIZE = 14

V_SLIP = 0.01  # m/s, friction regularisation


@njit
def point_contact(p_c, v_c, n, p_plane, v_plane, k, c, mu, out_f):
    """Force (N, inertial) on a point at ``p_c`` moving at ``v_c`` against one
    plane; returns the normal force magnitude (>= 0)."""
    d = 0.0
    dd = 0.0
    for i in range(3):
        d += (p_plane[i] - p_c[i]) * n[i]
        dd += (v_plane[i] - v_c[i]) * n[i]
    out_f[:] = 0.0
    if d <= 0.0:
        return 0.0
    fn = k * d + c * dd
    if fn <= 0.0:
        return 0.0
    for i in range(3):
        out_f[i] = fn * n[i]
    if mu > 0.0:
        # tangential slip velocity
        vr = v_c - v_plane
        vn = vr[0] * n[0] + vr[1] * n[1] + vr[2] * n[2]
        vt = vr - vn * n
        s = math.sqrt(vt[0] ** 2 + vt[1] ** 2 + vt[2] ** 2)
        scale = mu * fn / max(s, V_SLIP)
        for i in range(3):
            out_f[i] -= scale * vt[i]
    return fn


@njit
def walls_force(t, p_c, v_c, walls, fn_out, f_out):
    """Sum of all walls' forces on a contact point; per-wall normal force in
    ``fn_out``."""
    f_out[:] = 0.0
    fw = np.empty(3)
    for w in range(walls.shape[0]):
        row = walls[w]
        if t < row[W_TON] or t >= row[W_TOFF]:
            fn_out[w] = 0.0
            continue
        dt = t - row[W_TON]
        pp = row[W_P:W_P + 3] + row[W_V:W_V + 3] * dt
        fn_out[w] = point_contact(p_c, v_c, row[W_N:W_N + 3], pp, row[W_V:W_V + 3],
                                  row[W_K], row[W_C], row[W_MU], fw)
        for i in range(3):
            f_out[i] += fw[i]
