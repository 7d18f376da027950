"""Tilted-hexarotor airframe: allocation matrix M (eq. 3), thrust curve and
box-constrained allocation (pure math, no I/O).

Frames: the paper builds M in a z-up body frame; this stack speaks PX4's FRD
body frame everywhere, so M is built as printed and rotated once by pi about
x (FLU -> FRD): thrust then points along -z_B, and the rotor numbering and
alpha_i = (-1)^(i+1) alpha* stay the paper's.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from ._jit import njit
from .geometry import cross, mm, mtv, mv, rot_x, rot_z, solve_spd

_FLU_TO_FRD = np.diag([1.0, -1.0, -1.0])


def allocation_matrix(tilt_rad: float, arm_m: float, drag_m: float, spin) -> np.ndarray:
    """M of eq. (3), FRD body frame: W_c = (tau, f) = M @ lambda (N, N m).
    A fresh array each call (the caller may write it); the arithmetic is done
    once per airframe (a sweep run asks for it four times)."""
    return _allocation_matrix(float(tilt_rad), float(arm_m), float(drag_m),
                              tuple(float(s) for s in np.asarray(spin, float).reshape(6))).copy()


@functools.lru_cache(maxsize=64)
def _allocation_matrix(tilt_rad: float, arm_m: float, drag_m: float, spin: tuple) -> np.ndarray:
    M = np.zeros((6, 6))
    for i in range(6):
        psi = i * math.pi / 3.0
        alpha = tilt_rad if i % 2 == 0 else -tilt_rad  # (-1)^(i+1) alpha*, i from 1
        u = rot_z(psi) @ rot_x(alpha) @ np.array([0.0, 0.0, 1.0])
        xi = rot_z(psi) @ np.array([arm_m, 0.0, 0.0])
        u, xi = _FLU_TO_FRD @ u, _FLU_TO_FRD @ xi
        M[:3, i] = cross(xi, u) + drag_m * spin[i] * u
        M[3:, i] = u
    return M


@dataclass(frozen=True)
class Airframe:
    """Everything the allocator needs, precomputed once from the config."""
    M: np.ndarray            # 6x6, FRD
    M_inv: np.ndarray        # 6x6
    lam_max: float           # N, per rotor
    lam_min: float           # N, per rotor (0: rotors do not reverse)
    curve_k: float           # thrust curve: lam/lam_max = (1-k) u + k u^2
    weights: np.ndarray      # 6, allocation priority (tau_x,y,z, f_x,y,z)

    @classmethod
    def from_params(cls, tilt_deg, arm_m, drag_m, spin, lam_max, curve_k, weights, lam_min=0.0):
        M = allocation_matrix(math.radians(tilt_deg), arm_m, drag_m, np.asarray(spin, float))
        return cls(M, np.linalg.inv(M), float(lam_max), float(lam_min), float(curve_k),
                   np.asarray(weights, float))

    def allocate(self, W):
        """Thrusts (N) realising W as well as the rotor limits allow, and the
        bitmask of rotors held at a limit (0 when M^-1 W was feasible)."""
        lam = np.empty(6)
        mask = allocate_into(self.M, self.M_inv, self.weights, self.lam_min, self.lam_max,
                             np.asarray(W, float), lam)
        return lam, mask


@njit
def rotor_lag(tau, h):
    """First-order rotor lag held over h: (decay, mean gain) such that, with
    command u held, lam_end = u + (lam - u) decay and the mean thrust over h
    is u + (lam - u) gain.  The plant's rotors and the controller's model of
    them use these very numbers."""
    if tau > 1e-9:
        c = math.exp(-h / tau)
        return c, tau / h * (1.0 - c)
    return 0.0, 0.0


@njit
def thrust_to_command(lam, lam_max, k, out):
    """Rotor thrust (N) -> normalised command in [0, 1] (inverse thrust curve)."""
    for i in range(lam.shape[0]):
        x = min(1.0, max(0.0, lam[i] / lam_max))
        if k < 1e-9:
            out[i] = x
        else:
            # k u^2 + (1-k) u - x = 0, positive root
            b = 1.0 - k
            out[i] = (-b + math.sqrt(b * b + 4.0 * k * x)) / (2.0 * k)


@njit
def command_to_thrust(cmd, lam_max, k, out):
    """Normalised command in [0, 1] -> rotor thrust (N); non-finite -> 0."""
    for i in range(cmd.shape[0]):
        u = cmd[i]
        if not math.isfinite(u):
            u = 0.0
        u = min(1.0, max(0.0, u))
        out[i] = lam_max * ((1.0 - k) * u + k * u * u)


@njit
def allocate_into(M, M_inv, weights, lam_min, lam_max, W, lam):
    """Box-constrained allocation.

    First the exact solution lambda = M^-1 W.  If it leaves [lam_min, lam_max],
    solve min || S (M lambda - W) ||^2 over the box with S = diag(weights)
    (stated priority: by default torques first, then the thrust-axis force,
    then lateral force) by a small active-set method (exact for 6 rotors in a
    handful of iterations).  Returns the bitmask of rotors held at a bound.
    """
    lam[:] = mv(M_inv, W)
    feasible = True
    for i in range(6):
        if lam[i] < lam_min - 1e-9 or lam[i] > lam_max + 1e-9:
            feasible = False
    if feasible:
        return 0
    A = np.empty((6, 6))
    b = np.empty(6)
    for r in range(6):
        for c in range(6):
            A[r, c] = weights[r] * M[r, c]
        b[r] = weights[r] * W[r]
    AtA = mm(A.T.copy(), A)
    Atb = mtv(A, b)
    # state: 0 free, -1 at lower, +1 at upper; start from the clamped exact solution
    state = np.zeros(6, dtype=np.int64)
    for i in range(6):
        if lam[i] <= lam_min:
            state[i] = -1
        elif lam[i] >= lam_max:
            state[i] = 1
    x = np.empty(6)
    for it in range(30):
        for i in range(6):
            x[i] = lam_min if state[i] < 0 else (lam_max if state[i] > 0 else 0.0)
        free = np.where(state == 0)[0]
        nf = free.shape[0]
        if nf > 0:
            # solve AtA[free, free] x_f = Atb[free] - AtA[free, fixed] x_fixed
            H = np.empty((nf, nf))
            g = np.empty(nf)
            for a in range(nf):
                ia = free[a]
                s = Atb[ia]
                for j in range(6):
                    if state[j] != 0:
                        s -= AtA[ia, j] * x[j]
                g[a] = s
                for c in range(nf):
                    H[a, c] = AtA[ia, free[c]]
            xf = solve_spd(H, g)
            # step from the previous feasible point towards xf, stop at the first bound
            worst = -1
            t_best = 1.0
            for a in range(nf):
                i = free[a]
                lo = lam_min
                hi = lam_max
                if xf[a] < lo - 1e-12:
                    t = (lam[i] - lo) / (lam[i] - xf[a]) if lam[i] - xf[a] > 1e-15 else 0.0
                    if t < t_best:
                        t_best = t
                        worst = a
                elif xf[a] > hi + 1e-12:
                    t = (hi - lam[i]) / (xf[a] - lam[i]) if xf[a] - lam[i] > 1e-15 else 0.0
                    if t < t_best:
                        t_best = t
                        worst = a
            for a in range(nf):
                i = free[a]
                cur = min(lam_max, max(lam_min, lam[i]))
                x[i] = cur + t_best * (xf[a] - cur)
            if worst >= 0:
                i = free[worst]
                state[i] = -1 if xf[worst] < lam_min else 1
                for j in range(6):
                    lam[j] = x[j]
                continue
        for j in range(6):
            lam[j] = x[j]
        # KKT: release a bound whose gradient points into the box
        grad = mv(AtA, lam) - Atb
        release = -1
        best = 1e-12
        for i in range(6):
            if state[i] < 0 and -grad[i] > best:
                best = -grad[i]
                release = i
            elif state[i] > 0 and grad[i] > best:
                best = grad[i]
                release = i
        if release < 0:
            break
        state[release] = 0
    mask = 0
    for i in range(6):
        lam[i] = min(lam_max, max(lam_min, lam[i]))
        if lam[i] <= lam_min + 1e-6 or lam[i] >= lam_max - 1e-6:
            mask |= 1 << i
    return mask
