"""One control step of the energy-tank-based wrench/impedance controller:
spring (12)-(14) + damper (15) + gravity compensation = impedance law (16),
observer (24)-(25), PI wrench tracking (22), tank (34)-(37), eq. (27), then
allocation to the six rotors.  Pure math: arrays in, arrays out.

Frames: inertial NED, body FRD, twists (omega, v) and wrenches (tau, f) in
body coordinates unless said otherwise.  ``W_int`` is the wrench the UAV
applies *on* the environment (ERRATA).

Tank topologies (ERRATA, "Energy tank facts"):
- ``wrench-only`` (``params.paper_topology`` 0): only the wrench-tracking
  port (omega_1) goes through the tank; the observer is a signal filter
  outside it.  H_a = H_cl + E_t.
- ``paper`` (``params.paper_topology`` 1): as published, omega_1 and the
  observer port omega_2 both go through the tank.  H_a = H_cl + H_obs + E_t.

The records (measured state, reference, parameters, model, controller state,
outputs) are declared once in :mod:`offboard.control.records`.
"""
from __future__ import annotations

import math

import numpy as np

from .._jit import compiled, njit
from ..airframe import allocate_into, rotor_lag, thrust_to_command
from ..geometry import cholesky_solve, cross, mm, mtv, mv, quat_to_rot, se3_log, so3_exp
from . import records as rc
from .observer import momentum_drift, observer_energy, observer_port_input, observer_step
from .spring import spring_energy, spring_wrench
from .tank import tank_credit, tank_debit, tank_gate

#: bounds of a learnt rotor thrust scale (1 +- this) and of the identified
#: battery sag (a fraction of the thrust per second)
SCALE_MAX = 0.4
SAG_MAX_1_S = 0.01
IDJ_N = rc.IDJ_N


@njit
def _rtr(A, B):
    """A^T B for 3x3."""
    out = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            out[i, j] = A[0, i] * B[0, j] + A[1, i] * B[1, j] + A[2, i] * B[2, j]
    return out


def controller_reset(cs, params, rotors_spinning: bool) -> None:
    """Zero the controller state ``cs`` (a STATE record, every field, so a new
    field needs no code here) and start afresh."""
    for name in cs.dtype.names:
        cs[name] = 0.0
    cs["tank_J"] = params["E0_J"]
    cs["alpha"] = 1.0
    cs["contact"] = 1.0
    cs["rotors_idle"] = 0.0 if rotors_spinning else 1.0


@njit
def _to_body(R, r_tip, tau_e, f_e, out):
    """W^B = Ad_{H_B^E}^T W^E for E = B translated by r_tip (eq. 16)."""
    t = cross(r_tip, f_e)
    for i in range(3):
        out[i] = tau_e[i] + t[i]
        out[3 + i] = f_e[i]


@njit
def _put_wrench(rec, W):
    """A 6-vector wrench (tau, f) into a WRENCH record (torque, force)."""
    for i in range(3):
        rec.torque[i] = W[i]
        rec.force[i] = W[3 + i]


@njit
def _scale_id_accumulate(cs, M, W_hat, Wl, vb, a_z):
    """One free-flight sample of the thrust-scale identification.  What the
    estimate shows besides the learnt W_l is, with rotor j giving
    s_j (1 - rho t) x the thrust curve (t: time since start),
        y = M diag(lambda) e + rho t M lambda + c + (0, b * v),   e_j = 1 - s_j,
    c a constant model-error wrench (mass, CoM offset, steady wind), b the
    drag's change with the body velocity v.  Only the normal equations'
    sums are kept."""
    lam = cs.rotor_thrust
    t = cs.id_t
    y = np.empty(6)
    for i in range(6):
        y[i] = W_hat[i] - Wl[i]
    ml = mv(M, lam)
    mtml = np.empty(6)
    cs.id_n += 1.0
    mly = 0.0
    mm2 = 0.0
    for i in range(6):
        mly += ml[i] * y[i]
        mm2 += ml[i] * ml[i]
    for j in range(6):
        mty = 0.0
        acc = 0.0
        for i in range(6):
            mty += M[i, j] * y[i]
            acc += M[i, j] * ml[i]
        mtml[j] = acc
        cs.id_sl[j] += lam[j]
        cs.id_sy[j] += y[j]
        cs.id_sly[j] += lam[j] * mty
        cs.id_stml[j] += t * ml[j]
        cs.id_stlmml[j] += t * lam[j] * mtml[j]
        for k in range(6):
            cs.id_sll[j, k] += lam[j] * lam[k]
    cs.id_sttmm += t * t * mm2
    cs.id_stmly += t * mly
    # the common level from the yaw torques: a yaw of the tare manoeuvre
    # moves rotors 1/3/5 against 2/4/6 and the yaw residual is then
    # mean(e) x the rotors' yaw torque (every rotor's share has the same
    # sign: M[2, j] Minv[j, 2] = 1/6) -- seen through the observer's filter
    # (a = exp(-K_o Ts)), so the regressor is filtered alike.  A mass error
    # does not enter it (it scales the rotors' force only), which is what
    # the force data cannot tell apart (m a = s F).
    cs.id_yaw_x = a_z * cs.id_yaw_x + (1.0 - a_z) * ml[2]
    x = cs.id_yaw_x
    cs.id_yaw_n += 1.0
    cs.id_yaw_sx += x
    cs.id_yaw_sy += y[2]
    cs.id_yaw_sxx += x * x
    cs.id_yaw_sxy += x * y[2]
    cs.id_yaw_stxx += t * x * x
    # air drag changes with the vehicle's speed through the air (the climb,
    # the approach into a headwind): a term b_k v_k on each force component
    # keeps it out of the scales (not used afterwards: in contact v = 0 and
    # c holds the drag at rest)
    for k in range(3):
        cs.id_sv[k] += vb[k]
        cs.id_stmlv[k] += t * ml[3 + k] * vb[k]
        cs.id_svv[k] += vb[k] * vb[k]
        cs.id_svy[k] += vb[k] * y[3 + k]
        for j in range(6):
            cs.id_slv[j, k] += lam[j] * vb[k]


@njit
def _scale_id_store(cs, th, R, lim_t):
    """What an identification's solution th (c, e, rho, b, ...) leaves for
    the flight: rotor j's scale 1 - e_j (bounded), the sag rho, and the
    learnt model error W_l = -c (torque bounded, force to NED)."""
    for j in range(6):
        cs.id_scale0[j] = min(1.0 + SCALE_MAX, max(1.0 - SCALE_MAX, 1.0 - th[6 + j]))
    cs.id_sag_1_s = min(SAG_MAX_1_S, max(0.0, th[12]))
    fI = mv(R, th[3:6])
    for i in range(3):
        cs.learnt_torque_Nm[i] = min(lim_t, max(-lim_t, -th[i]))
        cs.learnt_force_N[i] = -fI[i]
    cs.id_done = 1.0


@njit
def _yaw_excited(cs, yaw_min):
    """Did the free phases turn the vehicle enough to read the common level
    from the yaw (RMS variation of the rotors' filtered yaw torque above
    yaw_min, N m)?  Without it the joint fit's common level would rest on
    its ridge alone, so the median prior stays."""
    ny = cs.id_yaw_n
    if ny <= 1.0:
        return False
    vxx = cs.id_yaw_sxx - cs.id_yaw_sx * cs.id_yaw_sx / ny
    return vxx > yaw_min * yaw_min * ny


@njit
def _scale_id_solve(cs, M, R, ridge, common_ridge, lim_t, sag, median_prior, drag, yaw_common, yaw_min):
    """Ridge least squares for (c, e, rho, b) over the free phases, then: rotor
    j's scale s_j (1 - rho t) from here on (the allocation then delivers the
    wrench it asked for) and W_l = -c (the rest of the model error).  The
    ridge (per sample, on e only) leaves e = 0 along directions the flight
    did not excite.  The common direction of e is (nearly) free in the fit
    (its ridge is ``common_ridge`` x the ridge): a mass error enters the
    rotors' force in free flight exactly like a common scale (m a = s F),
    its inertial share during the climb and approach included, so it is fit
    there and then handed to W_l by the median prior.  With the common
    direction ridged like the others, that share went into the pattern of
    rotors 2, 3, 5, 6 -- the ones the approach (and the push) load -- and a
    heavier vehicle overshot in contact.  rho (the battery sag) is told from
    a mass by its growth in time; with the common direction free it must be
    fit (unfit, its drift correlates with the approach's thrust pattern)."""
    n = cs.id_n
    N = 16
    A = np.zeros((N, N))
    b = np.empty(N)
    MtM = np.empty((6, 6))
    for i in range(6):
        for j in range(6):
            acc = 0.0
            for k in range(6):
                acc += M[k, i] * M[k, j]
            MtM[i, j] = acc
    for i in range(6):
        A[i, i] = n
        b[i] = cs.id_sy[i]
        b[6 + i] = cs.id_sly[i]
        A[i, 12] = cs.id_stml[i]
        A[12, i] = cs.id_stml[i]
        A[6 + i, 12] = cs.id_stlmml[i]
        A[12, 6 + i] = cs.id_stlmml[i]
        for j in range(6):
            A[i, 6 + j] = M[i, j] * cs.id_sl[j]
            A[6 + j, i] = A[i, 6 + j]
            A[6 + i, 6 + j] = MtM[i, j] * cs.id_sll[i, j]
        A[6 + i, 6 + i] += ridge * n
        for j in range(6):
            # the ridge along the common direction u = 1/sqrt(6) is ridge x
            # common_ridge: ridge (I - (1 - common_ridge) u u^T)
            A[6 + i, 6 + j] -= (1.0 - common_ridge) * ridge * n / 6.0
    A[12, 12] = cs.id_sttmm if sag else cs.id_sttmm + 1e12
    b[12] = cs.id_stmly
    for k in range(3):
        q = 13 + k
        A[3 + k, q] = cs.id_sv[k]
        A[q, 3 + k] = cs.id_sv[k]
        for j in range(6):
            A[6 + j, q] = M[3 + k, j] * cs.id_slv[j, k]
            A[q, 6 + j] = A[6 + j, q]
        A[12, q] = cs.id_stmlv[k]
        A[q, 12] = cs.id_stmlv[k]
        A[q, q] = cs.id_svv[k] + 1e-6 * n if drag else cs.id_svv[k] + 1e12
        b[q] = cs.id_svy[k]
    # A is symmetric positive definite (n I and the ridge) unless nothing was seen
    th = np.empty(N)
    if not cholesky_solve(A, b, th, 1e-12):
        # nothing to solve from: the scales stay on the thrust curve
        for m in range(6):
            cs.id_scale0[m] = 1.0
        cs.id_done = 1.0
        return
    # The common level: the scales' mean is a mass error to the data, so
    # the ridge kept it at zero; a prior places it instead -- most rotors
    # are as the thrust curve says, so the median rotor is set nominal (one
    # weak rotor then shows whole, not shared).  A common shift d of the
    # scales moves d x (M mean lambda) between the scales and W_l.
    # the common level read from the yaw torques, when the flight turned the
    # vehicle enough to read it
    eps = np.nan
    if yaw_common and _yaw_excited(cs, yaw_min):
        ny = cs.id_yaw_n
        vxx = cs.id_yaw_sxx - cs.id_yaw_sx * cs.id_yaw_sx / ny
        vxy = cs.id_yaw_sxy - cs.id_yaw_sx * cs.id_yaw_sy / ny
        # read at the excitation's time, when the battery had sagged by
        # rho t: the scales' error at t = 0 is that much less
        eps = vxy / vxx - th[12] * cs.id_yaw_stxx / cs.id_yaw_sxx
    cs.id_common_yaw = eps
    # the scales' common level d the data cannot give: read from the yaw
    # torques, or the median rotor put on its curve; moved into the constant
    d = np.nan
    if not np.isnan(eps):
        d = 0.0
        for j in range(6):
            d += th[6 + j] / 6.0
        d -= eps
    elif median_prior:
        es = np.sort(th[6:12].copy())
        d = 0.5 * (es[2] + es[3])
    if not np.isnan(d):
        for j in range(6):
            th[6 + j] = th[6 + j] - d
        for i in range(6):
            acc = 0.0
            for j in range(6):
                acc += M[i, j] * cs.id_sl[j] / n
            th[i] += d * acc
    _scale_id_store(cs, th, R, lim_t)


@njit
def _tilted(Rc, tilt):
    """The command rotation Rc tilted by (roll, pitch) ``tilt`` (rad) about its own axes."""
    tw = np.zeros(3)
    tw[0] = tilt[0]
    tw[1] = tilt[1]
    return mm(Rc, so3_exp(tw))


@njit
def _saturation_tilt(cs, sp, M_inv, r_tip, R, gB, dB, m, F, i, top, Ts):
    """Tilt the command frame (rate-limited, bounded) towards the attitude at
    which rotor i, the one that limits the tracking wrench, has room.  Its
    thrust's sensitivity to a tilt delta of the body in its own frame: the
    weight and the push turn in the body (w_B -> w_B + w_B x delta), so the
    wrench the rotors must give changes by (F r_tip x (dB x e_k),
    -m gB x e_k + F dB x e_k) per unit delta_k, mapped by M^-1."""
    g = np.zeros(2)
    for k in range(2):
        e = np.zeros(3)
        e[k] = 1.0
        df = cross(dB, e)
        dW = np.empty(6)
        dW[:3] = cross(r_tip, df * F)
        dG = cross(gB, e)
        for a in range(3):
            dW[3 + a] = -m * dG[a] + F * df[a]
        acc = 0.0
        for a in range(6):
            acc += M_inv[i, a] * dW[a]
        g[k] = acc
    ng = math.sqrt(g[0] * g[0] + g[1] * g[1])
    if ng < 1e-9:
        return
    sgn = -1.0 if top else 1.0          # a rotor at its floor wants more thrust, at its ceiling less
    step = sp.sat_tilt_rate_rad_s * Ts
    t0 = cs.sat_tilt[0] + sgn * step * g[0] / ng
    t1 = cs.sat_tilt[1] + sgn * step * g[1] / ng
    nt = math.sqrt(t0 * t0 + t1 * t1)
    if nt > sp.sat_tilt_max_rad:
        t0 *= sp.sat_tilt_max_rad / nt
        t1 *= sp.sat_tilt_max_rad / nt
    cs.sat_tilt[0] = t0
    cs.sat_tilt[1] = t1


@njit
def _scale_id_joint_accumulate(cs, M, W_hat, Wl, T, m, Ko, Ts):
    """One free-flight sample of the joint identification (the common level
    referenced to the inertia).  With the model's mass m, the true m' and
    the CoM at c from the geometric centre O, the estimate besides W_l is

        y_tau = M_tau diag(lambda) e + rho t (M lambda)_tau + c_tau - [F]x c_com
        y_f   = M_f diag(lambda) e + rho t (M lambda)_f + c_f + b * v
                + mu (M lambda)_f + m ([alpha]x + [omega]x^2) c_com

    (F = (M lambda)_f the rotors' force, alpha the body's angular
    acceleration over the period).  The free column mu takes what free
    flight cannot tell from a common scale in the force rows (m a = s F: a
    mass error), so the scales' common level is read from the torque rows
    alone, whose reference is the inertia (J alpha = s tau; the yaw of the
    tare manoeuvre); the CoM columns keep the yaw's sideways swing of the
    CoM (m alpha x c) and the lever of the rotors' force about O out of the
    scales.  Every column goes through the observer's own first-order
    filter (row i: a_i = exp(-K_o,i Ts)), as the estimate does."""
    w = T[:3]
    if cs.idj_w_ok < 0.5:
        return
    al = np.empty(3)
    wm = np.empty(3)
    for k in range(3):
        al[k] = (w[k] - cs.idj_w_prev[k]) / Ts
        wm[k] = 0.5 * (w[k] + cs.idj_w_prev[k])
    lam = cs.rotor_thrust
    ml = mv(M, lam)
    t = cs.id_t
    y = np.empty(6)
    for i in range(6):
        y[i] = W_hat[i] - Wl[i]
    # the raw regressor of this period, row by row
    phi = np.zeros((6, IDJ_N))
    for i in range(6):
        phi[i, i] = 1.0
        for j in range(6):
            phi[i, 6 + j] = M[i, j] * lam[j]
        phi[i, 12] = t * ml[i]
    F0, F1, F2 = ml[3], ml[4], ml[5]
    # torque rows: -[F]x c_com  (c x F: the rotors' force about the CoM, not O)
    phi[0, 18] = F2
    phi[0, 19] = -F1
    phi[1, 17] = -F2
    phi[1, 19] = F0
    phi[2, 17] = F1
    phi[2, 18] = -F0
    # force rows: drag, mass, m ([alpha]x + [omega]x^2) c_com
    ww = wm[0] * wm[0] + wm[1] * wm[1] + wm[2] * wm[2]
    for k in range(3):
        phi[3 + k, 13 + k] = T[3 + k]
        phi[3 + k, 16] = ml[3 + k]
        for q in range(3):
            # [omega]x^2 = omega omega^T - |omega|^2 I
            phi[3 + k, 17 + q] = m * (wm[k] * wm[q] - (ww if k == q else 0.0))
    phi[3, 18] += -m * al[2]
    phi[3, 19] += m * al[1]
    phi[4, 17] += m * al[2]
    phi[4, 19] += -m * al[0]
    phi[5, 17] += -m * al[1]
    phi[5, 18] += m * al[0]
    cs.idj_n += 1.0
    for i in range(6):
        a = math.exp(-Ko[i] * Ts)
        for c in range(IDJ_N):
            cs.idj_phi[i, c] = a * cs.idj_phi[i, c] + (1.0 - a) * phi[i, c]
    P = cs.idj_phi
    for c in range(IDJ_N):
        acc = 0.0
        for i in range(6):
            acc += P[i, c] * y[i]
        cs.idj_b[c] += acc
        for d in range(c, IDJ_N):
            acc = 0.0
            for i in range(6):
                acc += P[i, c] * P[i, d]
            cs.idj_A[c, d] += acc


@njit
def _scale_id_joint_solve(cs, M, R, ridge, common_ridge, lim_t, sag, drag):
    """Ridge least squares for the joint identification's 20 unknowns, then
    as _scale_id_solve: the scales (their common level now from the data,
    no prior), the sag, and W_l = -(the constant model error at the window's
    mean thrusts: c, the mass column's share mu (M mean lambda)_f -- the
    weight error -- and the CoM's lever of that force)."""
    n = cs.idj_n
    A = np.empty((IDJ_N, IDJ_N))
    b = cs.idj_b.copy()
    for c in range(IDJ_N):
        for d in range(c, IDJ_N):
            A[c, d] = cs.idj_A[c, d]
            A[d, c] = cs.idj_A[c, d]
    for i in range(6):
        A[6 + i, 6 + i] += ridge * n
        for j in range(6):
            A[6 + i, 6 + j] -= (1.0 - common_ridge) * ridge * n / 6.0
    A[12, 12] += 1e-9 * n if sag else 1e12
    for k in range(3):
        A[13 + k, 13 + k] += 1e-6 * n if drag else 1e12
        A[17 + k, 17 + k] += 1e-9 * n
    A[16, 16] += 1e-9 * n
    th = np.empty(IDJ_N)
    if n < 1.0 or not cholesky_solve(A, b, th, 1e-12):
        for j in range(6):
            cs.id_scale0[j] = 1.0
        cs.id_done = 1.0
        return
    mu = th[16]
    com = th[17:20]
    lbar = cs.id_sl / max(cs.id_n, 1.0)
    ml = mv(M, lbar)
    Fb = ml[3:6]
    # the constant part at the mean thrusts: + mu F (force) - [F]x c (torque)
    cx = Fb[1] * com[2] - Fb[2] * com[1]
    cy = Fb[2] * com[0] - Fb[0] * com[2]
    cz = Fb[0] * com[1] - Fb[1] * com[0]
    th[0] -= cx
    th[1] -= cy
    th[2] -= cz
    for k in range(3):
        th[3 + k] += mu * Fb[k]
    cs.idj_mass = mu
    for k in range(3):
        cs.idj_com_m[k] = com[k]
    cs.idj_used = 1.0
    _scale_id_store(cs, th, R, lim_t)


@njit
def _drift(cs, J, m, g, R, T):
    """P~T + W_g + the learnt model error: what drives the momentum besides
    the control wrench and the environment (eq. 23), body frame."""
    gB = mtv(R, np.array([0.0, 0.0, g]))
    d = momentum_drift(J, m, T)
    fl = mtv(R, cs.learnt_force_N)
    for i in range(3):
        d[i] += cs.learnt_torque_Nm[i]
        d[3 + i] += m * gB[i] + fl[i]
    return d


@njit
def _inv3(A):
    """Inverse of a 3x3 matrix (the inertia: symmetric positive definite)."""
    c = np.empty((3, 3))
    c[0, 0] = A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1]
    c[0, 1] = A[0, 2] * A[2, 1] - A[0, 1] * A[2, 2]
    c[0, 2] = A[0, 1] * A[1, 2] - A[0, 2] * A[1, 1]
    c[1, 0] = A[1, 2] * A[2, 0] - A[1, 0] * A[2, 2]
    c[1, 1] = A[0, 0] * A[2, 2] - A[0, 2] * A[2, 0]
    c[1, 2] = A[0, 2] * A[1, 0] - A[0, 0] * A[1, 2]
    c[2, 0] = A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0]
    c[2, 1] = A[0, 1] * A[2, 0] - A[0, 0] * A[2, 1]
    c[2, 2] = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    det = A[0, 0] * c[0, 0] + A[0, 1] * c[1, 0] + A[0, 2] * c[2, 0]
    for i in range(3):
        for j in range(3):
            c[i, j] /= det
    return c


@njit
def _predict(cs, model, sp, n_back, p, R, T):
    """Smith predictor: the state n_back periods old is carried to now (in
    place) through the rigid body (5) driven by what acted since -- the
    delivered control wrench of each of those periods (the ring), gravity,
    the momentum drift, the learnt model error and the observer's last
    external-wrench estimate -- semi-implicit Euler, one step per period."""
    J = model.J
    m = sp.mass_kg
    Ts = sp.Ts_s
    g = sp.gravity_m_s2
    H = rc.HISTORY
    k = int(cs.history_k)
    w = T[:3].copy()
    vb = T[3:].copy()
    Jw = mv(J, w)
    Ji = model.J_inv
    lt = cs.learnt_torque_Nm
    lf = cs.learnt_force_N
    ext = cs.ext_wrench_prev
    a = np.empty(6)
    for j in range(n_back):
        W = cs.wrench_history[(k - n_back + j) % H]
        # body-frame momentum rates: control + drift (J w x w, m v x w) + gravity + learnt + external
        a[0] = W[0] + (Jw[1] * w[2] - Jw[2] * w[1]) + lt[0] + ext[0]
        a[1] = W[1] + (Jw[2] * w[0] - Jw[0] * w[2]) + lt[1] + ext[1]
        a[2] = W[2] + (Jw[0] * w[1] - Jw[1] * w[0]) + lt[2] + ext[2]
        a[3] = W[3] + m * (vb[1] * w[2] - vb[2] * w[1]) + ext[3]
        a[4] = W[4] + m * (vb[2] * w[0] - vb[0] * w[2]) + ext[4]
        a[5] = W[5] + m * (vb[0] * w[1] - vb[1] * w[0]) + ext[5]
        for i in range(3):
            a[3 + i] += m * g * R[2, i] + R[0, i] * lf[0] + R[1, i] * lf[1] + R[2, i] * lf[2]
        for i in range(3):
            Jw[i] += Ts * a[i]
            vb[i] += Ts * a[3 + i] / m
        for i in range(3):
            w[i] = Ji[i, 0] * Jw[0] + Ji[i, 1] * Jw[1] + Ji[i, 2] * Jw[2]
        Rn = mm(R, so3_exp(w * Ts))
        for i in range(3):
            p[i] += Ts * (Rn[i, 0] * vb[0] + Rn[i, 1] * vb[1] + Rn[i, 2] * vb[2])
        # the body velocity is carried in the body: rotate it with the body
        R[:, :] = Rn
    T[:3] = w
    T[3:] = vb


@njit
def _booking_twist(cs, Ji, m, Ts, n_back, Po, dgo, fo, T, Tb):
    """The twist both ports -- the tank port and the damper -- are booked
    ahead on (``Tb``, filled): the law's
    predicted twist ``T``, corrected for the external wrench the prediction
    assumed.  The prediction drives the rigid body with the observer's last
    estimate (``cs.ext_wrench_prev``), which is the sample's external wrench
    filtered (time constant 1/K_o): it lags a force ramp and misses, for
    tens of ms, a wall that vanished or was struck.  For the booking the
    measured external wrench of the sample's own last period is used instead
    -- the observer's input before its filter, from the same signals
    (momentum change minus the modelled wrenches, eq. 23) -- carried over
    the ``n_back`` predicted periods as a constant momentum rate (first
    order in the difference).  The law itself keeps the filtered estimate
    (it needs no noisy input); the booking only moves the tank's debit
    earlier in time, so any estimate of the twist is inside the argument.
    ``Ji``: the inverse inertia."""
    h = n_back * Ts
    dW = np.empty(6)
    for i in range(6):
        f_mean = fo[i] + 0.5 * (cs.drift_prev[i] + dgo[i])
        dW[i] = (Po[i] - cs.momentum_prev[i]) / Ts - f_mean - cs.ext_wrench_prev[i]
    for i in range(3):
        Tb[i] = T[i] + h * (Ji[i, 0] * dW[0] + Ji[i, 1] * dW[1] + Ji[i, 2] * dW[2])
        Tb[3 + i] = T[3 + i] + h * dW[3 + i] / m


@njit
def controller_step(cs, meas, ref, sp, model, out):
    """Advance the controller by one period and fill ``out``.

    cs    : STATE record, updated in place
    meas  : MEASURED record (the fused state)
    ref   : REFERENCE record (the mission's)
    sp    : PARAMETERS record (scalars)
    model : MODEL record (inertia, stiffness, gains, allocation)
    out   : OUTPUTS record, overwritten
    """
    J = model.J
    r_tip = model.r_tip
    Kt = model.Kt
    Go = model.Go
    Kd = model.Kd
    Ko = model.Ko
    M = model.M
    M_inv = model.M_inv
    m = sp.mass_kg
    Ts = sp.Ts_s
    tank_on = sp.tank_on > 0.5
    paper = sp.paper_topology > 0.5
    E_min = sp.E_min_J
    E_max = sp.E_max_J

    p = meas.position.copy()
    R = quat_to_rot(meas.q)
    vel = meas.velocity
    omega = meas.angular_velocity
    lat = sp.state_latency_s
    n_want = min(int(lat / Ts + 0.5), rc.HISTORY - 1)
    n_back = min(n_want, int(cs.history_k))
    # (the model prediction acts in whole periods: an age under half a period,
    # e.g. the loopback's 0.1 ms, predicts nothing -- a lockstep flight over a
    # link stays the in-process flight bit for bit; until the ring holds the
    # periods since the sample, the first steps predict with the twist)
    if lat > 0.0 and (sp.predict_model < 0.5 or n_back < n_want):
        # the fused state is lat seconds old: predict it to now with the
        # measured twist (constant over lat), so that the delay does not eat
        # the attitude loop's phase margin
        for i in range(3):
            p[i] += vel[i] * lat
        R = mm(R, so3_exp(omega * lat))
    vb = mtv(R, vel)
    T = np.empty(6)
    T[:3] = omega
    T[3:] = vb
    # the observer runs on the sample's own timeline: the measured momentum
    # against the wrench delivered over the period that ended at the sample
    # (model prediction; with none, or a constant-twist one, it reads the
    # state the law uses, as before)
    aligned = lat > 0.0 and sp.predict_model > 0.5 and n_back > 0 and n_back == n_want
    Po = np.empty(6)
    Po[:3] = mv(J, T[:3])
    Po[3:] = m * T[3:]
    dgo = _drift(cs, J, m, sp.gravity_m_s2, R, T)
    pm = p.copy()
    Rm = R.copy()
    Tm = T.copy()
    if aligned:
        _predict(cs, model, sp, n_back, p, R, T)
    P = np.empty(6)
    P[:3] = mv(J, T[:3])
    P[3:] = m * T[3:]
    vb = T[3:].copy()
    gB = mtv(R, np.array([0.0, 0.0, sp.gravity_m_s2]))
    Wg = np.zeros(6)
    Wg[3:] = m * gB
    # the learnt model error, a wrench on the UAV the model lacks (body frame)
    Wl = np.empty(6)
    Wl[:3] = cs.learnt_torque_Nm
    Wl[3:] = mtv(R, cs.learnt_force_N)
    dg = _drift(cs, J, m, sp.gravity_m_s2, R, T)
    hk = int(cs.history_k)
    if aligned:
        ja = (hk - 1 - min(n_back, hk - 1)) % rc.HISTORY
        fo = cs.wrench_history[ja].copy()
    else:
        Po[:] = P
        dgo[:] = dg
        fo = cs.delivered_wrench.copy()

    E = cs.tank_J
    alpha = cs.alpha
    beta = 1.0
    D1 = 0.0
    D2 = 0.0
    E1 = 0.0
    E_ahead = 0.0
    E_kept = 0.0
    Tb = T.copy()          # the twist the ports are booked ahead on (== T unless aligned)
    E2 = 0.0
    P_hat = cs.p_hat.copy()

    if cs.started < 0.5:
        # First sample: no past period to book; the estimate starts at zero and
        # the rotor model starts at hover thrust, or at rest for a vehicle that
        # starts landed (its spin-up is then booked like any other lag).
        P_hat[:] = Po
        if cs.rotors_idle > 0.5:
            cs.rotor_thrust[:] = 0.0
        else:
            cs.rotor_thrust[:] = mv(M_inv, -Wg)
        cs.started = 1.0
    else:
        # -- book the period that just ended ------------------------------
        # Energy of the held wrenches over the period = wrench x displacement.
        # The damper's is booked with the pose difference: unbiased (its
        # wrench is -K_d T, so with twists the twist noise would be credited
        # as dissipation, a steady drift) and small (the damper wrench is
        # small whenever the vehicle is still).  The tank port's wrench is
        # large (10 N, or the whole weight while the rotors spin up), so a
        # pose error of millimetres would book tens of mJ per period: it is
        # booked with a complementary displacement -- the twist (trapezoid)
        # at high frequency, pulled towards the pose difference with time
        # constant booking_tc_s so the booking cannot drift either.
        # With a model prediction the booking runs on the sample's timeline
        # like the observer: the wrenches held over the period that ended at
        # the sample against the displacement measured over it (exact, L late).
        if aligned:
            Rp = cs.pose_meas_prev[3:12].copy().reshape(3, 3)
            dpose = se3_log(_rtr(Rp, Rm), mtv(Rp, pm - cs.pose_meas_prev[0:3]))
            w_dmp = cs.damper_history[ja].copy()
            w_port = cs.port_history[ja].copy()
            tw_prev = cs.twist_meas_prev.copy()
            tw_now = Tm
        else:
            Rp = cs.rotation_prev.copy()
            dpose = se3_log(_rtr(Rp, R), mtv(Rp, p - cs.position_prev))
            w_dmp = cs.damper_wrench.copy()
            w_port = cs.port_wrench.copy()
            tw_prev = cs.twist_prev.copy()
            tw_now = T
        kc = min(1.0, Ts / sp.booking_tc_s)
        for i in range(6):
            D1 -= w_dmp[i] * dpose[i]
            dtw = 0.5 * Ts * (tw_prev[i] + tw_now[i])
            r = cs.booking_drift[i] + dpose[i] - dtw
            corr = kc * r
            cs.booking_drift[i] = r - corr
            E1 += w_port[i] * (dtw + corr)
        if aligned:
            # Booked ahead: the exact booking above is L late, and over those
            # L the truth already holds what the ports did (an impact, a lost
            # contact: tens of mJ seen as generation).  So the period that
            # just ended is booked now on the predicted twist (corrected by
            # the sample's measured external wrench: _booking_twist), and that
            # estimate is replaced by the measured booking of the same period
            # when it arrives (an overpayment is kept, below): the total is
            # the exact one or more, and what lags is the prediction's
            # shortfall over L instead of the ports' whole work.
            ea = 0.0
            da = 0.0
            _booking_twist(cs, model.J_inv, m, Ts, n_back, Po, dgo, fo, T, Tb)
            for i in range(6):
                dtp = 0.5 * Ts * (cs.twist_book_prev[i] + Tb[i])
                ea += cs.port_wrench[i] * dtp
                da -= cs.damper_wrench[i] * dtp
            # What was booked ahead beyond the exact booking stays booked
            # (the tank keeps it: dissipated).  Handing it back would show,
            # over the interval from the early debit to the take-back, as
            # generation: a prediction that overshoots (an impact, a stiff
            # wall's bounce, a force ramp the L-old estimate lags) is paid
            # once, never refunded; one that falls short is paid in full
            # when the exact booking arrives.
            a_j = cs.booked_ahead[ja, 0]
            E_kept = max(a_j - E1, 0.0)
            E_ahead = ea - a_j
            E1 += E_ahead + E_kept
            D1 += da - cs.booked_ahead[ja, 1]
            jn = (hk - 1) % rc.HISTORY
            cs.booked_ahead[jn, 0] = ea
            cs.booked_ahead[jn, 1] = da
        else:
            cs.booked_ahead[(hk - 1) % rc.HISTORY, :] = 0.0
        # -- observer over the period (exact discrete filter) ---------------
        f_mean = fo + 0.5 * (cs.drift_prev + dgo)
        omega2 = observer_port_input(P_hat, cs.momentum_prev, Po, f_mean, Ko, Ts)
        P_free = observer_step(P_hat, np.zeros(6), Ko, Ts)
        P_full = observer_step(P_hat, omega2, Ko, Ts)
        H_free = observer_energy(P_free, Ko)
        D2 = observer_energy(P_hat, Ko) - H_free
        if tank_on:
            # energy a port hands back beyond E^+ is dissipated (beta = 0);
            # the tracking share of E1 was gated predictively, so only the
            # saturation/lag residual can reach past E^-: the tank never goes
            # below E^-, and what it could not pay is counted, not hidden
            E, unpaid = tank_debit(E, E1, E_min, E_max)
            cs.unbooked_J += unpaid
            E, beta = tank_credit(E, D1, sp.eta1, E_max)
            if E < E_min and D1 < 0.0:
                # the discrete damper itself injected energy (velocity
                # reversing within a period) at an empty tank: same rule
                floor = min(E - D1, E_min)
                cs.unbooked_J += floor - E
                E = floor
            if paper:
                E, b2 = tank_credit(E, D2, sp.eta2, E_max)
                beta = min(beta, b2)
                E2 = observer_energy(P_full, Ko) - H_free
                alpha = tank_gate(E, alpha, max(E2, 0.0) * sp.safety_factor, E_min, sp.E_hysteresis_J)
                if alpha > 0.5:
                    E = min(E - E2, E_max)
                    P_hat = P_full
                else:
                    E2 = 0.0
                    P_hat = P_free
            else:
                P_hat = P_full
        else:
            P_hat = P_full

    W_hat = np.empty(6)
    for i in range(6):
        W_hat[i] = Ko[i] * (P_hat[i] - Po[i])

    cs.id_t += Ts
    if cs.id_done > 0.5 and sp.scale_id_ridge_N2 > 0.0:
        # the identified scales, the battery sagging on since (the in-contact
        # learning below corrects what the sag model misses)
        kb = max(0.5, 1.0 - cs.id_sag_1_s * cs.id_t)
        for j in range(6):
            cs.thrust_scale_delta[j] = cs.id_scale0[j] * kb * (1.0 + cs.id_common) - 1.0

    # -- model-error learning (tool free) -------------------------------------
    # What the estimate shows in free flight is the model's error (mass,
    # CoM, rotor spread, battery, steady wind): learnt into the observer's
    # model and the compensation, frozen whenever the tool may touch.
    if sp.learn_tc_s > 0.0 and ref.tare > 0.5:
        rf = W_hat[3] * W_hat[3] + W_hat[4] * W_hat[4] + W_hat[5] * W_hat[5]
        if rf < sp.learn_max_N * sp.learn_max_N:
            kl = min(1.0, Ts / sp.learn_tc_s)
            cs.learnt_s += Ts
            fI = mv(R, W_hat[3:6])
            lim_t = sp.learn_max_Nm
            nf = 0.0
            for i in range(3):
                cs.learnt_torque_Nm[i] = min(lim_t, max(-lim_t, cs.learnt_torque_Nm[i] - kl * W_hat[i]))
                cs.learnt_force_N[i] -= kl * fI[i]
                nf += cs.learnt_force_N[i] ** 2
            nf = np.sqrt(nf)
            if nf > sp.learn_max_N:
                for i in range(3):
                    cs.learnt_force_N[i] *= sp.learn_max_N / nf
            if sp.scale_id_ridge_N2 > 0.0 and cs.id_done < 0.5 and cs.learnt_s >= 2.0 * sp.learn_tc_s:
                # (after W_l has settled: the lift-off, feet still loaded, is not a model error)
                _scale_id_accumulate(cs, M, W_hat, Wl, vb, np.exp(-Ko[2] * Ts))
                if sp.inertia_common > 0.5:
                    _scale_id_joint_accumulate(cs, M, W_hat, Wl, T, m, Ko, Ts)
    elif (sp.learn_tc_s > 0.0 and sp.scale_id_ridge_N2 > 0.0 and cs.id_done < 0.5 and ref.tare < 0.5
          and cs.id_n > 0.0 and cs.id_n * Ts >= 3.0 * sp.learn_tc_s):
        # the free phases are over: solve the rotors' scales once
        if sp.inertia_common > 0.5 and _yaw_excited(cs, sp.yaw_min_Nm):
            _scale_id_joint_solve(cs, M, R, sp.joint_ridge_N2, sp.scale_id_common_ridge, sp.learn_max_Nm,
                                  sp.sag_id > 0.5, sp.drag_id > 0.5)
        else:
            _scale_id_solve(cs, M, R, sp.scale_id_ridge_N2, sp.scale_id_common_ridge, sp.learn_max_Nm, sp.sag_id > 0.5,
                            sp.median_prior > 0.5, sp.drag_id > 0.5, sp.yaw_common > 0.5, sp.yaw_min_Nm)
    if sp.inertia_common > 0.5:
        # the joint identification's angular acceleration: the rate a period ago
        cs.idj_w_prev[:] = T[:3]
        cs.idj_w_ok = 1.0

    # -- command frame: a move is paid by the tank (or held) ----------------
    pE = p + mv(R, r_tip)
    h_ref = 0.0
    ref_held = 0.0
    RC_des = ref.command_rotation.copy()
    pC_des = ref.command_position
    if cs.sat_tilt[0] != 0.0 or cs.sat_tilt[1] != 0.0:
        # force before attitude: the tilt the saturated tracking asked for
        # (below), about C's own axes and origin (the tool tip: a point contact)
        RC_des = _tilted(RC_des, cs.sat_tilt)
    if cs.command_set < 0.5:
        cs.command_position[:] = pC_des
        cs.command_rotation[:, :] = RC_des
        cs.command_set = 1.0
    else:
        moved = False
        for i in range(3):
            if cs.command_position[i] != pC_des[i]:
                moved = True
        for i in range(3):
            for j in range(3):
                if cs.command_rotation[i, j] != RC_des[i, j]:
                    moved = True
        if moved:
            accept = True
            if tank_on and sp.reference_through_tank > 0.5:
                RCo = cs.command_rotation.copy()
                pCo = cs.command_position.copy()
                h_old = spring_energy(_rtr(RCo, R), mtv(RCo, pE - pCo), Kt, Go)
                h_new = spring_energy(_rtr(RC_des, R), mtv(RC_des, pE - pC_des), Kt, Go)
                h_ref = h_new - h_old
                if h_ref > 0.0 and E - h_ref < E_min + sp.E_hysteresis_J and \
                        (cs.sat_tilt[0] != cs.sat_tilt_accepted[0] or cs.sat_tilt[1] != cs.sat_tilt_accepted[1]):
                    # the tank cannot pay the tilt's change with the mission's
                    # move: keep the tilt it last paid for, so that the
                    # saturation tilt never holds the mission's own moves
                    cs.sat_tilt[0] = cs.sat_tilt_accepted[0]
                    cs.sat_tilt[1] = cs.sat_tilt_accepted[1]
                    RC_des = _tilted(ref.command_rotation, cs.sat_tilt)
                    h_new = spring_energy(_rtr(RC_des, R), mtv(RC_des, pE - pC_des), Kt, Go)
                    h_ref = h_new - h_old
                if h_ref > 0.0 and E - h_ref < E_min + sp.E_hysteresis_J:
                    accept = False
                    h_ref = 0.0
                    ref_held = 1.0
                else:
                    E = min(E - h_ref, E_max)
            if accept:
                cs.command_position[:] = pC_des
                cs.command_rotation[:, :] = RC_des
                cs.sat_tilt_accepted[0] = cs.sat_tilt[0]
                cs.sat_tilt_accepted[1] = cs.sat_tilt[1]
    RC = cs.command_rotation.copy()
    pC = cs.command_position.copy()

    # -- impedance law (16): gravity compensation + spring + damper ---------
    R_ec = _rtr(RC, R)
    xi = mtv(RC, pE - pC)
    W_spr_e = spring_wrench(R_ec, xi, Kt, Go)
    W_spr = np.empty(6)
    _to_body(R, r_tip, W_spr_e[:3], W_spr_e[3:], W_spr)
    W_dmp = np.empty(6)
    for i in range(6):
        W_dmp[i] = -Kd[i] * T[i]
    H_spr = spring_energy(R_ec, xi, Kt, Go)

    # -- PI wrench tracking (22) on the normal force, ERRATA sign -----------
    dB = mtv(R, ref.direction)
    # Tare (like a force sensor's): in free flight and at rest the estimate
    # should read zero; what it reads is a model error (mass, a tether, a
    # trim offset; Remark 2), learnt slowly as a body-frame force bias and
    # removed.  It is frozen while in contact.  Without it a 15 % mass error
    # reads ~1 N on a pitched vehicle: phantom contact in free air.
    # The mission says when the tool is surely free (a phase with tare = true:
    # the estimate alone cannot tell a 0.8 N preload from a 0.8 N bias).
    speed2 = vb[0] * vb[0] + vb[1] * vb[1] + vb[2] * vb[2]
    bias = cs.force_bias_N
    if ref.tare > 0.5 and speed2 < 0.01:
        kb = min(1.0, Ts / sp.tare_tc_s)
        for i in range(3):
            bias[i] += kb * (W_hat[3 + i] - bias[i])
    f_est = 0.0
    for i in range(3):
        f_est += dB[i] * (W_hat[3 + i] - bias[i])
    W_tr = np.zeros(6)
    integ = cs.integrator_N
    scale = 1.0
    track = ref.tracking > 0.5
    # Bumpless, slew-limited force command: it starts from the force the
    # estimate shows when tracking engages and moves towards the mission's
    # command at most force_slew_N_s (a 10 N step excites the vehicle-on-wall
    # resonance: 16 N peaks without it).
    if track:
        step = sp.force_slew_N_s * Ts
        f_cmd = cs.force_cmd_N + min(step, max(-step, ref.force_cmd_N - cs.force_cmd_N))
    else:
        f_cmd = f_est
    cs.force_cmd_N = f_cmd
    err = f_cmd - f_est
    # Contact supervisor: tracking pushes only against a contact that the
    # estimate shows (ERRATA: track what the contact can support).  When the
    # surface goes away the tracking wrench drops and the integrator resets,
    # and the impedance alone brings the tool back to C behind the surface;
    # contact counts as regained above twice the threshold (hysteresis).
    # Pushing into free air shows as speed along the pushing direction before
    # the estimate can tell: above push_speed_max_m_s the contact counts as
    # lost too.
    thr = sp.contact_min_N
    v_push = 0.0
    for i in range(3):
        v_push += dB[i] * vb[i]
    # A surface that vanishes shows first as the estimate collapsing (at
    # f / tau_o, ~300 N/s for 10 N) while the PI, chasing it, would push
    # harder: a drop faster than contact_drop_N_s counts as contact lost too.
    drop = (cs.force_est_prev_N - f_est) / Ts
    cs.force_est_prev_N = f_est
    if sp.contact_supervisor < 0.5:
        cs.contact = 1.0         # off: only the tank bounds what the port delivers
    elif cs.contact > 0.5:
        if f_est < thr or v_push > sp.push_speed_max_m_s or drop > sp.contact_drop_N_s:
            cs.contact = 0.0
    elif f_est > 2.0 * thr and v_push < 0.5 * sp.push_speed_max_m_s and drop <= 0.0:
        # regained: an estimate that holds or rises (after a bounce it
        # decays at the observer's rate for ~0.1 s: no contact there)
        cs.contact = 1.0
    if track and cs.contact < 0.5:
        track = False
        cs.force_cmd_N = f_est   # paused: re-engage bumpless from the estimate
    # -- rotor thrust scales in contact (battery sag, rotor spread) ------------
    # A point contact at the tool tip exerts no moment about the tip: the
    # three components of the estimate's moment about the tip are the model's
    # error even in contact.  The frozen free-flight learning leaves the change
    # since the tool touched: the battery sagging, and the rotor spread now
    # that pushing moved the thrusts away from hover -- seen on the large lever
    # of the weight about the tip.  Normalised gradient on the six rotor
    # scales (the moment is linear in them: A = d(moment)/d(scale)); only
    # after a free-flight learning (its reference) and with the rotors in range.
    if track and sp.scale_tc_s > 0.0 and cs.saturated_prev < 0.5 and cs.learnt_s >= 3.0 * sp.learn_tc_s:
        me = -(W_hat[:3] - cross(r_tip, W_hat[3:]))
        lam_d = cs.rotor_thrust
        A = np.empty((3, 6))
        nA = 0.0
        for j in range(6):
            col = M[:, j] * lam_d[j]
            mt = col[:3] - cross(r_tip, col[3:])
            for i in range(3):
                A[i, j] = mt[i]
                nA += mt[i] * mt[i]
        if nA > 1e-6 and cs.id_done > 0.5:
            # the rotors' scales were identified in free flight: what changes
            # in contact is the battery, common to all -- one factor, whose
            # column is the sum of the rotors'
            ks = min(1.0, Ts / sp.scale_tc_s)
            a0 = 0.0
            a1 = 0.0
            a2 = 0.0
            for j in range(6):
                a0 += A[0, j]
                a1 += A[1, j]
                a2 += A[2, j]
            na = a0 * a0 + a1 * a1 + a2 * a2
            # (not after the joint identification: the tip moment weighs the rotors
            # against the weight's lever, m g x r, so a common scale it corrects is a
            # mass error again -- the confusion the joint fit removed)
            if na > 1e-6 and sp.scale_common_gain > 0.0 and cs.idj_used < 0.5:
                g = (a0 * me[0] + a1 * me[1] + a2 * me[2]) / na
                cs.id_common = min(SCALE_MAX, max(-SCALE_MAX, cs.id_common + sp.scale_common_gain * ks * g * (1.0 + cs.id_common)))
        elif nA > 1e-6:
            ks = min(1.0, Ts / sp.scale_tc_s)
            for j in range(6):
                # step normalised per rotor: ||A||^2 / 6
                g = (A[0, j] * me[0] + A[1, j] * me[1] + A[2, j] * me[2]) / nA * 6.0
                sc1 = cs.thrust_scale_delta[j]
                cs.thrust_scale_delta[j] = min(SCALE_MAX, max(-SCALE_MAX, sc1 + ks * g * (1.0 + sc1)))
    if track:
        integ_c = integ + sp.ki_1_s * err * Ts
        lim = sp.integrator_max_N
        integ_c = min(lim, max(-lim, integ_c))
        F = sp.feedforward * f_cmd + sp.kp * err + integ_c
        F = min(sp.tracking_max_N, max(-sp.tracking_max_N, F))
        fB = F * dB
        _to_body(R, r_tip, np.zeros(3), fB, W_tr)
        if tank_on:
            # expected draw: the new tracking wrench over the next period, and
            # what the rotors still deliver of it while their thrust decays
            # (the lag tail, ~tau_m) if the port is cut afterwards
            pw = 0.0
            pw_port = 0.0
            for i in range(6):
                pw += W_tr[i] * T[i]
                pw_port += cs.port_wrench[i] * T[i]
            draw = max(pw, pw_port, 0.0) * (Ts + sp.motor_tau_s) * sp.safety_factor
            alpha = tank_gate(E, alpha, draw, E_min, sp.E_hysteresis_J)
        if alpha > 0.5 or not tank_on:
            # Saturation-aware tracking: scale the tracking wrench down to what
            # the rotors can add on top of the impedance law (allocation is
            # linear: lambda(s) = lambda_imp + s lambda_tr), and freeze the
            # integrator while scaled (anti-windup).  Otherwise a force the
            # rotors cannot deliver saturates them and the vehicle loses its
            # attitude against the wall.
            Wimp = W_spr + W_dmp - Wg - Wl
            l_imp = mv(M_inv, Wimp)
            l_tr = mv(M_inv, W_tr)
            lo = sp.rotor_min_N
            hi = sp.rotor_max_N * (1.0 - sp.rotor_headroom)
            scale = 1.0
            i_lim = -1
            for i in range(6):
                if l_tr[i] > 1e-12:
                    si = (hi - l_imp[i]) / l_tr[i]
                elif l_tr[i] < -1e-12:
                    si = (lo - l_imp[i]) / l_tr[i]
                else:
                    continue
                if si < scale:
                    scale = si
                    i_lim = i
            scale = max(0.0, scale)
            if i_lim >= 0 and sp.sat_tilt_max_rad > 0.0 and f_est > thr and \
                    (not tank_on or E > E_min + sp.sat_tilt_tank_share * (E_max - E_min)):
                # (only against a contact the estimate shows: pushing into
                # free air after a loss, supervisor off, is no reason to tilt;
                # and only from a tank with energy to spare: its moves are
                # paid by the tank, and the mission's own moves come first)
                _saturation_tilt(cs, sp, M_inv, r_tip, R, gB, dB, m, F, i_lim, l_tr[i_lim] > 0.0, Ts)
            if scale < 1.0:
                for i in range(6):
                    W_tr[i] *= scale
            else:
                integ = integ_c
        else:
            W_tr[:] = 0.0  # port cut: no wrench, integrator frozen
    else:
        integ = 0.0
    if (not track or f_est < thr) and (cs.sat_tilt[0] != 0.0 or cs.sat_tilt[1] != 0.0):
        # back to the commanded attitude, rate-limited (booked like the way
        # out): tracking over, or no contact shown
        n2 = math.sqrt(cs.sat_tilt[0] ** 2 + cs.sat_tilt[1] ** 2)
        k = max(0.0, n2 - sp.sat_tilt_rate_rad_s * Ts) / n2
        cs.sat_tilt[0] *= k
        cs.sat_tilt[1] *= k
    cs.integrator_N = integ
    cs.alpha = alpha if tank_on else 1.0

    # -- eq. (27) and allocation --------------------------------------------
    Wc = W_spr + W_dmp - Wg - Wl + W_tr
    lam = out.rotors.thrust_N
    tmin = 1.0
    for i in range(6):
        tmin = min(tmin, 1.0 + cs.thrust_scale_delta[i])
    mask = allocate_into(M, M_inv, model.alloc_w, sp.rotor_min_N, sp.rotor_max_N * tmin, Wc, lam)
    lam_c = np.empty(6)
    for i in range(6):
        lam_c[i] = lam[i] / (1.0 + cs.thrust_scale_delta[i])
    thrust_to_command(lam_c, sp.rotor_max_N, sp.thrust_curve_k, out.rotors.command)
    for i in range(6):
        out.rotors.thrust_scale[i] = 1.0 + cs.thrust_scale_delta[i]
    # the tip-moment learning needs the rotors inside their range (a
    # saturated allocation misses W_c, which the estimate would read as a scale)
    cs.saturated_prev = 1.0 if (mask != 0 or scale < 1.0) else 0.0

    # -- rotor lag model: mean delivered thrust over the coming period ------
    lam_del = cs.rotor_thrust
    c, k = rotor_lag(sp.motor_tau_s, Ts)
    lam_mean = np.empty(6)
    for i in range(6):
        lam_mean[i] = lam[i] + (lam_del[i] - lam[i]) * k
        lam_del[i] = lam[i] + (lam_del[i] - lam[i]) * c
    Wdel = mv(M, lam_mean)
    cs.delivered_wrench[:] = Wdel
    hk = int(cs.history_k)
    cs.wrench_history[hk % rc.HISTORY, :] = Wdel
    for i in range(6):
        cs.ext_wrench_prev[i] = -W_hat[i]         # the observer: P_hat' = f - W_hat
    # The tank books what the rotors give on the thrust curve for the
    # commands sent (lam / scale): a learnt scale that is wrong then costs
    # tank energy, never passivity (the rotors' own deviation from the curve
    # is theirs, outside the controller).  The observer uses the calibrated
    # Wdel, the best estimate of what the rotors really deliver.
    for i in range(6):
        lam_mean[i] = lam_mean[i] / (1.0 + cs.thrust_scale_delta[i])
    Wnom = mv(M, lam_mean)
    # What the tank port really exchanges over the coming period: everything
    # the rotors deliver beyond the passive impedance law -- the tracking
    # wrench, and also what saturation and rotor lag add or take away, so that
    # neither can inject energy behind the tank's back.
    for i in range(6):
        cs.port_wrench[i] = Wnom[i] - (W_spr[i] + W_dmp[i] - Wg[i])

    # -- remember what the next step books ----------------------------------
    cs.p_hat[:] = P_hat
    cs.momentum_prev[:] = Po
    cs.twist_prev[:] = T
    cs.twist_book_prev[:] = Tb
    cs.position_prev[:] = p
    cs.rotation_prev[:, :] = R
    cs.damper_wrench[:] = W_dmp
    cs.port_history[hk % rc.HISTORY, :] = cs.port_wrench
    cs.damper_history[hk % rc.HISTORY, :] = W_dmp
    cs.history_k = hk + 1.0
    cs.pose_meas_prev[0:3] = pm
    cs.pose_meas_prev[3:12] = Rm.reshape(9)
    cs.twist_meas_prev[:] = Tm
    cs.drift_prev[:] = dgo
    cs.tank_J = E

    kin = 0.5 * (T[0] * P[0] + T[1] * P[1] + T[2] * P[2] + T[3] * P[3] + T[4] * P[4] + T[5] * P[5])
    w = out.wrench
    _put_wrench(w.command, Wc)
    _put_wrench(w.spring, W_spr)
    _put_wrench(w.damper, W_dmp)
    _put_wrench(w.tracking, W_tr)
    w.force_error_N = err
    w.integrator_N = integ
    w.tracking_scale = scale
    w.force_command_N = f_cmd
    ob = out.observer
    _put_wrench(ob.wrench, W_hat)
    ob.force_normal_N = f_est
    ob.h_obs = observer_energy(P_hat, Ko)
    ob.d2_J = D2
    ob.port_energy_J = E2
    ob.contact = cs.contact
    tk = out.tank
    tk.energy_J = E
    tk.alpha = cs.alpha
    tk.beta = beta
    tk.d1_J = D1
    tk.port_energy_J = E1
    tk.ahead_J = E_ahead
    tk.kept_J = E_kept
    tk.reference_move_J = h_ref
    tk.reference_held = ref_held
    tk.h_cl_J = kin + H_spr
    tk.h_spr_J = H_spr
    tk.unbooked_J = cs.unbooked_J
    out.rotors.saturation = float(mask)


@njit
def controller_step_0d(cs, meas, ref, sp, model, out):
    """:func:`controller_step` on records held as 0-d arrays (Python's side)."""
    controller_step(cs[()], meas[()], ref[()], sp[()], model[()], out[()])


# ---------------------------------------------------------------------------
# Python facade: built once from the validated Config, then one cheap call
# per period.

class Controller:
    """The energy-tank-based wrench/impedance controller of the paper.

    ``step(meas, ref)`` takes a MEASURED record (the fused state) and a
    REFERENCE record and returns the OUTPUTS record (a view that the next call
    overwrites: copy what you keep).  ``state``, ``params``, ``model`` and
    ``out`` are the records it works on (:mod:`offboard.control.records`).
    """

    def __init__(self, cfg, rate_hz: float | None = None, rotors_spinning: bool = True):
        from ..airframe import Airframe
        from .spring import co_stiffness
        from ..config import as_matrix
        v, c, tr, tk = cfg.vehicle, cfg.controller, cfg.tracking, cfg.tank
        self.rate_hz = float(rate_hz or c.rate_hz)
        self.Ts = 1.0 / self.rate_hz
        self.airframe = a = Airframe.from_params(v.tilt_deg, v.arm_length_m, v.drag_ratio_m, v.spin,
                                                 v.rotor_max_thrust_N, v.thrust_curve_k,
                                                 c.allocation_weights, v.rotor_min_thrust_N)
        mo = self.model = rc.new(rc.MODEL)
        mo["J"] = np.diag(np.asarray(v.inertia_kg_m2, float))
        mo["J_inv"] = _inv3(mo["J"])
        mo["r_tip"] = np.asarray(v.tool_offset_m, float)
        mo["Kt"] = as_matrix(c.stiffness_translational_N_m)
        mo["Go"] = co_stiffness(as_matrix(c.stiffness_rotational_Nm_rad))
        mo["Kd"] = np.r_[c.damping_rotational_Nms_rad, c.damping_translational_Ns_m].astype(float)
        mo["Ko"] = np.asarray(c.observer_gain_1_s, float)
        mo["M"] = a.M
        mo["M_inv"] = a.M_inv
        mo["alloc_w"] = a.weights
        sp = self.params = rc.new(rc.PARAMETERS)
        sp["mass_kg"] = v.mass_kg
        sp["gravity_m_s2"] = v.gravity_m_s2
        sp["Ts_s"] = self.Ts
        sp["motor_tau_s"] = v.motor_time_constant_s
        sp["kp"] = tr.kp
        sp["ki_1_s"] = tr.ki_1_s
        sp["feedforward"] = 1.0 if tr.feedforward else 0.0
        sp["tracking_max_N"] = tr.max_force_N
        sp["integrator_max_N"] = tr.integrator_limit_N
        sp["tank_on"] = 1.0 if tk.enabled else 0.0
        sp["paper_topology"] = 1.0 if tk.topology == "paper" else 0.0
        sp["E_min_J"] = tk.min_J
        sp["E_max_J"] = tk.max_J
        sp["E_hysteresis_J"] = tk.hysteresis_J
        sp["eta1"] = tk.eta1
        sp["eta2"] = tk.eta2
        sp["safety_factor"] = tk.safety_factor
        sp["reference_through_tank"] = 1.0 if tk.reference_moves_through_tank else 0.0
        sp["rotor_min_N"] = v.rotor_min_thrust_N
        sp["rotor_max_N"] = v.rotor_max_thrust_N
        sp["thrust_curve_k"] = v.thrust_curve_k
        sp["E0_J"] = tk.initial_J
        sp["contact_min_N"] = tr.contact_threshold_N
        sp["rotor_headroom"] = tr.rotor_headroom
        sp["sat_tilt_max_rad"] = math.radians(tr.saturation_tilt_max_deg)
        sp["sat_tilt_rate_rad_s"] = math.radians(tr.saturation_tilt_rate_deg_s)
        sp["sat_tilt_tank_share"] = tr.saturation_tilt_min_tank_share
        sp["state_latency_s"] = c.state_latency_s
        sp["predict_model"] = 1.0 if c.latency_prediction == "model" else 0.0
        sp["force_slew_N_s"] = tr.force_slew_N_s
        sp["booking_tc_s"] = tk.booking_time_constant_s
        sp["tare_tc_s"] = tr.tare_time_constant_s
        sp["push_speed_max_m_s"] = tr.max_push_speed_m_s
        sp["contact_drop_N_s"] = tr.contact_drop_rate_N_s
        sp["contact_supervisor"] = 1.0 if tr.contact_supervisor else 0.0
        sp["learn_tc_s"] = c.model_learning_time_constant_s
        sp["learn_max_N"] = c.model_learning_max_force_N
        sp["learn_max_Nm"] = c.model_learning_max_torque_Nm
        sp["scale_tc_s"] = c.thrust_scale_time_constant_s
        sp["scale_id_ridge_N2"] = c.thrust_scale_identification_ridge_N2
        sp["scale_common_gain"] = c.thrust_scale_common_gain
        sp["sag_id"] = 1.0 if c.battery_sag_identification else 0.0
        sp["scale_id_common_ridge"] = c.thrust_scale_identification_common_ridge
        sp["median_prior"] = 1.0 if c.thrust_scale_median_prior else 0.0
        sp["drag_id"] = 1.0 if c.thrust_scale_identification_drag else 0.0
        sp["yaw_common"] = 1.0 if c.thrust_scale_common_from_yaw else 0.0
        sp["yaw_min_Nm"] = c.thrust_scale_yaw_excitation_min_Nm
        sp["inertia_common"] = 1.0 if c.thrust_scale_common_from_inertia else 0.0
        sp["joint_ridge_N2"] = c.thrust_scale_joint_ridge_N2
        self.state = rc.new(rc.STATE)
        self.out = rc.new(rc.OUTPUTS)
        self._step = None         # the step's machine code, looked up at the first step (_jit.compiled)
        self.tank_enabled = bool(tk.enabled)
        self.topology = tk.topology
        self.reset(rotors_spinning)

    def reset(self, rotors_spinning: bool = True) -> None:
        """Start afresh; ``rotors_spinning`` says whether the rotors hold the
        vehicle's weight at the first step (False for a vehicle on the ground)."""
        controller_reset(self.state, self.params, rotors_spinning)

    def step(self, meas, ref):
        """One period: ``meas`` a MEASURED record, ``ref`` a REFERENCE record
        (0-d arrays, :func:`records.new`)."""
        k = self._step
        if meas.dtype is not rc.MEASURED or ref.dtype is not rc.REFERENCE:
            k = controller_step_0d            # (numba's dispatch: it checks the records' types)
        elif k is None:
            k = self._step = compiled(controller_step_0d, self.state, meas, ref, self.params, self.model, self.out)
        k(self.state, meas, ref, self.params, self.model, self.out)
        return self.out

    @property
    def command_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """The command frame the controller accepted (position NED, R)."""
        s = self.state
        return s["command_position"].copy(), s["command_rotation"].copy()
