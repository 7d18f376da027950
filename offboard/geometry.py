"""SO(3)/SE(3) geometry (pure math, no I/O).

Conventions (ERRATA.md): twist ``T = (omega, v)`` angular first, wrench
``W = (tau, f)`` torque first.  ``Ad_H = [[R, 0], [xi~ R, R]]`` maps twist
coordinates, wrenches map with ``Ad_H^T``.  Quaternions are ``(w, x, y, z)``
Hamilton, the rotation body -> world (PX4's ``q`` in ODOMETRY/ATTITUDE).
"""
from __future__ import annotations

import math

import numpy as np

from ._jit import njit


@njit
def hat(w):
    """3-vector -> skew matrix (the paper's tilde map)."""
    m = np.zeros((3, 3))
    m[0, 1] = -w[2]
    m[0, 2] = w[1]
    m[1, 0] = w[2]
    m[1, 2] = -w[0]
    m[2, 0] = -w[1]
    m[2, 1] = w[0]
    return m


@njit
def vee(m):
    """Skew part of a 3x3 matrix -> 3-vector (inverse of hat on so(3))."""
    out = np.empty(3)
    out[0] = 0.5 * (m[2, 1] - m[1, 2])
    out[1] = 0.5 * (m[0, 2] - m[2, 0])
    out[2] = 0.5 * (m[1, 0] - m[0, 1])
    return out


@njit
def cross(a, b):
    out = np.empty(3)
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]
    return out


@njit
def dot(a, b):
    s = 0.0
    for i in range(a.shape[0]):
        s += a[i] * b[i]
    return s


@njit
def mm(A, B):
    """Small dense matrix product (no BLAS: cheaper for 3x3/6x6 in numba)."""
    n, k = A.shape
    m = B.shape[1]
    out = np.zeros((n, m))
    for i in range(n):
        for j in range(m):
            s = 0.0
            for l in range(k):
                s += A[i, l] * B[l, j]
            out[i, j] = s
    return out


@njit
def mv(A, x):
    """Small dense matrix-vector product."""
    n, k = A.shape
    out = np.zeros(n)
    for i in range(n):
        s = 0.0
        for l in range(k):
            s += A[i, l] * x[l]
        out[i] = s
    return out


@njit
def mtv(A, x):
    """A^T x for a small dense A."""
    n, k = A.shape
    out = np.zeros(k)
    for j in range(k):
        s = 0.0
        for i in range(n):
            s += A[i, j] * x[i]
        out[j] = s
    return out


@njit
def cholesky_solve(H, g, x, min_pivot):
    """x <- H^-1 g for a small symmetric positive definite H (Cholesky).
    Returns False, x untouched, when a pivot is <= ``min_pivot`` (H not
    positive definite enough to solve from); ``-inf`` never refuses."""
    n = H.shape[0]
    L = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1):
            s = H[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            if i == j:
                if s <= min_pivot:
                    return False
                L[i, i] = np.sqrt(max(s, 1e-300))
            else:
                L[i, j] = s / L[j, j]
    y = np.zeros(n)
    for i in range(n):
        s = g[i]
        for k in range(i):
            s -= L[i, k] * y[k]
        y[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = y[i]
        for k in range(i + 1, n):
            s -= L[k, i] * x[k]
        x[i] = s / L[i, i]
    return True


@njit
def solve_spd(H, g):
    """Solve H x = g for a small symmetric positive definite H (Cholesky)."""
    x = np.zeros(H.shape[0])
    cholesky_solve(H, g, x, -np.inf)
    return x


@njit
def rot_times_exp(R0, th, out):
    """out = R0 exp(th^) (Rodrigues), without allocating: the hot paths
    (physics stages, sensor attitude error) call it thousands of times a second."""
    a0, a1, a2 = th[0], th[1], th[2]
    t2 = a0 * a0 + a1 * a1 + a2 * a2
    tn = math.sqrt(t2)
    if tn < 1e-6:
        A = 1.0 - t2 / 6.0
        B = 0.5 - t2 / 24.0
    else:
        A = math.sin(tn) / tn
        B = (1.0 - math.cos(tn)) / t2
    e00 = 1.0 - B * (a1 * a1 + a2 * a2)
    e11 = 1.0 - B * (a0 * a0 + a2 * a2)
    e22 = 1.0 - B * (a0 * a0 + a1 * a1)
    e01 = -A * a2 + B * a0 * a1
    e10 = A * a2 + B * a0 * a1
    e02 = A * a1 + B * a0 * a2
    e20 = -A * a1 + B * a0 * a2
    e12 = -A * a0 + B * a1 * a2
    e21 = A * a0 + B * a1 * a2
    for i in range(3):
        r0, r1, r2 = R0[i, 0], R0[i, 1], R0[i, 2]
        out[i, 0] = r0 * e00 + r1 * e10 + r2 * e20
        out[i, 1] = r0 * e01 + r1 * e11 + r2 * e21
        out[i, 2] = r0 * e02 + r1 * e12 + r2 * e22


@njit
def so3_exp(w):
    """Rodrigues: rotation by angle |w| about w/|w|."""
    out = np.empty((3, 3))
    rot_times_exp(np.eye(3), w, out)
    return out


@njit
def so3_log(R):
    """Rotation matrix -> rotation vector (angle in [0, pi])."""
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    c = min(1.0, max(-1.0, c))
    th = math.acos(c)
    v = np.empty(3)
    v[0] = R[2, 1] - R[1, 2]
    v[1] = R[0, 2] - R[2, 0]
    v[2] = R[1, 0] - R[0, 1]
    if th < 1e-6:
        return 0.5 * (1.0 + th * th / 6.0) * v
    if math.pi - th < 1e-4:
        # Near pi the skew part vanishes: R ~ 2 n n^T - I, so the axis is the
        # dominant column of (R + I) / 2; the small skew part fixes its sign.
        k = 0
        for i in range(1, 3):
            if R[i, i] > R[k, k]:
                k = i
        n = np.empty(3)
        for i in range(3):
            n[i] = 0.5 * (R[i, k] + R[k, i]) + (1.0 if i == k else 0.0)
        n = n / math.sqrt(n[0] ** 2 + n[1] ** 2 + n[2] ** 2)
        if n[0] * v[0] + n[1] * v[1] + n[2] * v[2] < 0:
            n = -n
        return th * n
    return (0.5 * th / math.sin(th)) * v


@njit
def adjoint(R, p):
    """Ad_H for H = (R, p): maps twist coordinates (omega, v)."""
    A = np.zeros((6, 6))
    A[:3, :3] = R
    A[3:, 3:] = R
    A[3:, :3] = mm(hat(p), R)
    return A


@njit
def se3_exp(T):
    """Twist (omega, v) -> H = exp(T^) as (R, p)."""
    w = T[:3]
    v = T[3:]
    th2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    th = math.sqrt(th2)
    W = hat(w)
    if th < 1e-6:
        b = 0.5 - th2 / 24.0
        c = 1.0 / 6.0 - th2 / 120.0
    else:
        b = (1.0 - math.cos(th)) / th2
        c = (th - math.sin(th)) / (th2 * th)
    V = np.eye(3) + b * W + c * mm(W, W)
    return so3_exp(w), mv(V, v)


@njit
def se3_log(R, p):
    """H = (R, p) -> twist (omega, v) with exp(T^) = H."""
    w = so3_log(R)
    th2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    th = math.sqrt(th2)
    W = hat(w)
    if th < 1e-6:
        k = 1.0 / 12.0 + th2 / 720.0
    else:
        k = (1.0 - th * math.sin(th) / (2.0 * (1.0 - math.cos(th)))) / th2
    Vinv = np.eye(3) - 0.5 * W + k * mm(W, W)
    out = np.empty(6)
    out[:3] = w
    out[3:] = mv(Vinv, p)
    return out


@njit
def quat_to_rot(q):
    """(w, x, y, z) -> R (body -> world).  Non-unit input is normalised;
    a zero or non-finite quaternion gives the identity (callers that must
    reject such input check ``quat_is_valid`` first)."""
    n2 = q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]
    if not (n2 > 1e-12) or not math.isfinite(n2):
        return np.eye(3)
    s = 1.0 / math.sqrt(n2)
    w, x, y, z = q[0] * s, q[1] * s, q[2] * s, q[3] * s
    R = np.empty((3, 3))
    R[0, 0] = 1 - 2 * (y * y + z * z)
    R[0, 1] = 2 * (x * y - w * z)
    R[0, 2] = 2 * (x * z + w * y)
    R[1, 0] = 2 * (x * y + w * z)
    R[1, 1] = 1 - 2 * (x * x + z * z)
    R[1, 2] = 2 * (y * z - w * x)
    R[2, 0] = 2 * (x * z - w * y)
    R[2, 1] = 2 * (y * z + w * x)
    R[2, 2] = 1 - 2 * (x * x + y * y)
    return R


@njit
def rot_to_quat(R):
    """R -> unit (w, x, y, z) with w >= 0 (Shepperd's method, stable)."""
    q = np.empty(4)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q[0] = 0.25 * s
        q[1] = (R[2, 1] - R[1, 2]) / s
        q[2] = (R[0, 2] - R[2, 0]) / s
        q[3] = (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q[0] = (R[2, 1] - R[1, 2]) / s
        q[1] = 0.25 * s
        q[2] = (R[0, 1] + R[1, 0]) / s
        q[3] = (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q[0] = (R[0, 2] - R[2, 0]) / s
        q[1] = (R[0, 1] + R[1, 0]) / s
        q[2] = 0.25 * s
        q[3] = (R[1, 2] + R[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q[0] = (R[1, 0] - R[0, 1]) / s
        q[1] = (R[0, 2] + R[2, 0]) / s
        q[2] = (R[1, 2] + R[2, 1]) / s
        q[3] = 0.25 * s
    if q[0] < 0:
        q = -q
    return q / math.sqrt(q[0] ** 2 + q[1] ** 2 + q[2] ** 2 + q[3] ** 2)


def quat_is_valid(q, tol: float = 0.05) -> bool:
    """A quaternion a link may hand us: finite and of norm 1 within tol."""
    q = np.asarray(q, dtype=float)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        return False
    return abs(float(np.linalg.norm(q)) - 1.0) <= tol


@njit
def rot_x(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


@njit
def rot_y(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


@njit
def rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def euler_to_rot(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """PX4/aerospace ZYX Euler angles (rad) -> R body FRD -> world NED."""
    return rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)


def rot_to_euler(R) -> tuple[float, float, float]:
    pitch = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    return math.atan2(R[2, 1], R[2, 2]), pitch, math.atan2(R[1, 0], R[0, 0])
