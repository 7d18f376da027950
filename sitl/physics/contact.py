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

V_SLIP = 0.01  # m/s, friction regularisation (at least)


@njit
def contact_force(px, py, pz, vx, vy, vz, row, t, out, o, slip_gain):
    """Force (N, NED) of one plane (a W_* row) on a contact point at p moving
    at v: added to out[o:o+3]; returns the normal force f_n >= 0.

    Below the slip speed friction is viscous with coefficient mu f_n / v_slip;
    ``slip_gain`` = h (1/m + |r|^2/J_min) of the contact point widens v_slip so
    that this coefficient never makes the explicit integrator unstable
    (h c / m_eff <= 1): stiff regularised friction would otherwise chatter
    between sub-steps and create energy numerically."""
    if t < row[W_TON] or t >= row[W_TOFF]:
        return 0.0
    dt = t - row[W_TON]
    nx, ny, nz = row[W_N], row[W_N + 1], row[W_N + 2]
    wvx, wvy, wvz = row[W_V], row[W_V + 1], row[W_V + 2]
    d = (row[W_P] + wvx * dt - px) * nx + (row[W_P + 1] + wvy * dt - py) * ny + (row[W_P + 2] + wvz * dt - pz) * nz
    if d <= 0.0:
        return 0.0
    rvx, rvy, rvz = vx - wvx, vy - wvy, vz - wvz
    vn = rvx * nx + rvy * ny + rvz * nz
    fn = row[W_K] * d - row[W_C] * vn
    if fn <= 0.0:
        return 0.0
    fx, fy, fz = fn * nx, fn * ny, fn * nz
    mu = row[W_MU]
    if mu > 0.0:
        tx, ty, tz = rvx - vn * nx, rvy - vn * ny, rvz - vn * nz
        sl = math.sqrt(tx * tx + ty * ty + tz * tz)
        sc = mu * fn / max(sl, V_SLIP, mu * fn * slip_gain)
        fx -= sc * tx
        fy -= sc * ty
        fz -= sc * tz
    out[o] += fx
    out[o + 1] += fy
    out[o + 2] += fz
    return fn
