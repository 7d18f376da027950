"""The simulated hexarotor: rigid body on SE(3) (eqs. 4-5) with rotors and
contacts, integrated with a 4th-order Runge-Kutta-Munthe-Kaas scheme (the
attitude stays on SO(3) to machine precision; energy and angular momentum of
a torque-free body are conserved to ~1e-12 per step).

State layout ``ps`` (inertial NED, body FRD):
  p (3), v (3, NED), R (9, body->NED, row-major), omega (3, FRD),
  lam (6, rotor thrusts N), E_env (J, energy the environment delivered),
  t (s), E_fault (J, the part of E_env that the rotor faults delivered).

``p``, ``v`` are those of the geometric centre O: the origin of the body
frame, of the rotor geometry (allocation matrix M) and of the tracked frame
(what a motion-capture rig and the EKF report).  The true centre of mass may
sit at ``c`` (Q_COM, FRD) from O; the body is integrated about O exactly
(Newton for the CoM, Euler about the CoM, no small-offset approximation):

  omega_dot = J_c^-1 (tau_O - c x F - omega x J_c omega)
  a_O       = F/m - omega_dot x c - omega x (omega x c)     (body frame)

with F, tau_O the force of the rotors, contacts and drag and its torque
about O (gravity acts at the CoM and is added to a_O in NED) and J_c the
inertia about the CoM.

The faults of a real airframe that the controller's model lacks: CoM
offset, per-rotor thrust factors (spread, one weak rotor), battery sag
(thrust per command decaying over the flight), a rotor time constant that
differs from the model's, steady wind and gusts acting through a quadratic
drag law on the body.
"""
from __future__ import annotations

import math

import numpy as np

from offboard._jit import njit
from offboard.airframe import command_to_thrust, rotor_lag
from offboard.geometry import mv, rot_times_exp
from .contact import W_SIZE, contact_force

X_P = 0
X_V = 3
X_R = 6
X_W = 15
X_LAM = 18
X_EENV = 24
X_T = 25
X_EFAULT = 26   # J, work of the rotor faults (thrust beyond/below what the thrust curve gives), part of E_env
X_SIZE = 27

# plant parameter vector: scalars, then the faults of a real airframe
Q_MASS = 0
Q_G = 1
Q_TAU = 2
Q_LAM_MAX = 3
Q_GK = 4      # ground stiffness per foot
Q_GC = 5      # ground damping per foot
Q_GMU = 6     # ground friction
Q_JMIN_INV = 7  # 1 / smallest principal inertia (friction regularisation)
Q_COM = 8     # 3 centre of mass relative to the geometric centre O, FRD, m
Q_KROT = 11   # 6 thrust per command of each rotor relative to the thrust curve (spread, weak rotor)
Q_SAG = 17    # battery sag: thrust per command falls by this fraction per second (linear, >= 0)
Q_WIND = 18   # 3 steady wind, NED, m/s
Q_CD = 21     # drag coefficient c of f = c |u - v| (u - v), N s^2/m^2
Q_GUST_ON = 22  # 1: gusts on
Q_GUST = 23   # gust table: 3 axes x N_GUST components x (amplitude m/s, angular frequency rad/s, phase rad)
N_GUST = 4
GUST_PERIOD_RATIOS = (1.0, 1.9, 3.7, 7.3)   # incommensurate: the sum never repeats within a flight
Q_COM_ON = Q_GUST + 3 * N_GUST * 3   # 1: a CoM offset (else the plain equations, faster)
Q_ROT_FAULT = Q_COM_ON + 1           # 1: some rotor factor != 1 or a battery sag (fault work booked)
Q_SIZE = Q_ROT_FAULT + 1

# truth outputs (the controller never reads these)
T_FTIP = 0    # 3 contact force on the tool tip, NED, N (from walls)
T_WTOOL = 3   # 6 contact wrench on the body at CoM, FRD (tau, f)  (= -W_int)
T_FN = 9      # total wall normal force, N (>= 0)
T_PENV = 10   # power the environment delivers to the vehicle, W
T_FGND = 11   # total ground normal force, N
T_FAIR = 12   # 3 air drag force on the body, NED, N (wind, gusts, and the vehicle's own motion)
T_KROT = 15   # 6 thrust factor of each rotor now (spread x weak rotor x battery sag)
T_PFAULT = 21  # power of the rotor faults, W (included in T_PENV)
T_SIZE = 22


# Scratch layout for one derivative evaluation (no allocation in the loop:
# this runs 4x per physics step, thousands of times per simulated second)
D_A = 0       # 3 linear acceleration, NED
D_WD = 3      # 3 angular acceleration, FRD
D_PENV = 6    # environment power, W
D_PFAULT = 7  # of which the rotor faults', W
D_SIZE = 8


@njit
def _deriv(t, p, v, R, w, Wr, q, J, J_inv, r_tip, feet, walls, ground, d, truth, write_truth, h, fsum):
    """Accelerations and environment power for one state (writes d).
    Wr: the rotor wrench about O (6), then the rotor faults' share of it (6);
    fsum: scratch (3) for one point's contact force (allocated by the caller:
    this runs 17 times a control period)."""
    m = q[Q_MASS]
    fbx, fby, fbz = Wr[3], Wr[4], Wr[5]
    tx_, ty_, tz_ = Wr[0], Wr[1], Wr[2]
    wx, wy, wz = w[0], w[1], w[2]
    penv = 0.0
    # contact points: the tool tip against the walls, then the feet on the ground
    n_pts = 1 + feet.shape[0]
    fn_tot = 0.0
    fg_tot = 0.0
    for k in range(n_pts):
        if k == 0:
            rx, ry, rz = r_tip[0], r_tip[1], r_tip[2]
        else:
            rx, ry, rz = feet[k - 1, 0], feet[k - 1, 1], feet[k - 1, 2]
        px = p[0] + R[0, 0] * rx + R[0, 1] * ry + R[0, 2] * rz
        py = p[1] + R[1, 0] * rx + R[1, 1] * ry + R[1, 2] * rz
        pz = p[2] + R[2, 0] * rx + R[2, 1] * ry + R[2, 2] * rz
        if k > 0 and pz < 0.0:
            continue  # foot above the ground
        # body-frame velocity of the point: w x r, then to NED
        cx, cy, cz = wy * rz - wz * ry, wz * rx - wx * rz, wx * ry - wy * rx
        vx = v[0] + R[0, 0] * cx + R[0, 1] * cy + R[0, 2] * cz
        vy = v[1] + R[1, 0] * cx + R[1, 1] * cy + R[1, 2] * cz
        vz = v[2] + R[2, 0] * cx + R[2, 1] * cy + R[2, 2] * cz
        fsum[0] = 0.0
        fsum[1] = 0.0
        fsum[2] = 0.0
        slip_gain = h * (1.0 / m + (rx * rx + ry * ry + rz * rz) * q[Q_JMIN_INV])
        if k == 0:
            for wi in range(walls.shape[0]):
                fn_tot += contact_force(px, py, pz, vx, vy, vz, walls[wi], t, fsum, 0, slip_gain)
            if write_truth:
                truth[0] = fsum[0]
                truth[1] = fsum[1]
                truth[2] = fsum[2]
        else:
            fg_tot += contact_force(px, py, pz, vx, vy, vz, ground, t, fsum, 0, slip_gain)
        if fsum[0] == 0.0 and fsum[1] == 0.0 and fsum[2] == 0.0:
            continue
        penv += fsum[0] * vx + fsum[1] * vy + fsum[2] * vz
        # to body frame, add force and torque r x f
        bx = R[0, 0] * fsum[0] + R[1, 0] * fsum[1] + R[2, 0] * fsum[2]
        by = R[0, 1] * fsum[0] + R[1, 1] * fsum[1] + R[2, 1] * fsum[2]
        bz = R[0, 2] * fsum[0] + R[1, 2] * fsum[1] + R[2, 2] * fsum[2]
        fbx += bx
        fby += by
        fbz += bz
        tx_ += ry * bz - rz * by
        ty_ += rz * bx - rx * bz
        tz_ += rx * by - ry * bx
        if k == 0 and write_truth:
            truth[3] = ry * bz - rz * by
            truth[4] = rz * bx - rx * bz
            truth[5] = rx * by - ry * bx
            truth[6] = bx
            truth[7] = by
            truth[8] = bz
    # air drag on the body (at O): f = c |u - v| (u - v), u = wind + gust
    cd = q[Q_CD]
    fax = 0.0
    fay = 0.0
    faz = 0.0
    if cd > 0.0:
        ux, uy, uz = q[Q_WIND], q[Q_WIND + 1], q[Q_WIND + 2]
        if q[Q_GUST_ON] > 0.5:
            ux += _gust(q, 0, t)
            uy += _gust(q, 1, t)
            uz += _gust(q, 2, t)
        rx_, ry_, rz_ = ux - v[0], uy - v[1], uz - v[2]
        sc = cd * math.sqrt(rx_ * rx_ + ry_ * ry_ + rz_ * rz_)
        fax, fay, faz = sc * rx_, sc * ry_, sc * rz_
        penv += fax * v[0] + fay * v[1] + faz * v[2]
        fbx += R[0, 0] * fax + R[1, 0] * fay + R[2, 0] * faz
        fby += R[0, 1] * fax + R[1, 1] * fay + R[2, 1] * faz
        fbz += R[0, 2] * fax + R[1, 2] * fay + R[2, 2] * faz
    # CoM offset c: Euler about the CoM, Newton for the CoM, written for O
    cx_, cy_, cz_ = q[Q_COM], q[Q_COM + 1], q[Q_COM + 2]
    g = q[Q_G]
    if q[Q_COM_ON] > 0.5:
        # torque about the CoM of every force but gravity (which acts at the
        # CoM): tau_c = tau_O - c x F
        tx_ -= cy_ * fbz - cz_ * fby
        ty_ -= cz_ * fbx - cx_ * fbz
        tz_ -= cx_ * fby - cy_ * fbx
    jx = J[0, 0] * wx + J[0, 1] * wy + J[0, 2] * wz
    jy = J[1, 0] * wx + J[1, 1] * wy + J[1, 2] * wz
    jz = J[2, 0] * wx + J[2, 1] * wy + J[2, 2] * wz
    ex = tx_ - (wy * jz - wz * jy)
    ey = ty_ - (wz * jx - wx * jz)
    ez = tz_ - (wx * jy - wy * jx)
    ax = J_inv[0, 0] * ex + J_inv[0, 1] * ey + J_inv[0, 2] * ez
    ay = J_inv[1, 0] * ex + J_inv[1, 1] * ey + J_inv[1, 2] * ez
    az = J_inv[2, 0] * ex + J_inv[2, 1] * ey + J_inv[2, 2] * ez
    d[3] = ax
    d[4] = ay
    d[5] = az
    bx_ = fbx / m
    by_ = fby / m
    bz_ = fbz / m
    if q[Q_COM_ON] > 0.5:
        # acceleration of O without gravity, body frame: F/m - wd x c - w x (w x c)
        wcx, wcy, wcz = wy * cz_ - wz * cy_, wz * cx_ - wx * cz_, wx * cy_ - wy * cx_
        bx_ -= (ay * cz_ - az * cy_) + (wy * wcz - wz * wcy)
        by_ -= (az * cx_ - ax * cz_) + (wz * wcx - wx * wcz)
        bz_ -= (ax * cy_ - ay * cx_) + (wx * wcy - wy * wcx)
        # the gravity torque of the CoM offset about O is a conservative field
        # the controller's model (CoM at O) does not contain: booked with the
        # environment, like a mass error (power = omega . (c x m g R^T e3))
        penv += m * g * (wx * (cy_ * R[2, 2] - cz_ * R[2, 1]) + wy * (cz_ * R[2, 0] - cx_ * R[2, 2])
                         + wz * (cx_ * R[2, 1] - cy_ * R[2, 0]))
    d[0] = R[0, 0] * bx_ + R[0, 1] * by_ + R[0, 2] * bz_
    d[1] = R[1, 0] * bx_ + R[1, 1] * by_ + R[1, 2] * bz_
    d[2] = R[2, 0] * bx_ + R[2, 1] * by_ + R[2, 2] * bz_ + g
    pf = 0.0
    if q[Q_ROT_FAULT] > 0.5:
        # the rotor faults' work: what the rotors deliver beyond (or short of)
        # the thrust curve is outside the controller's model, booked with the
        # environment like a mass error (the controller can only learn it)
        vbx = R[0, 0] * v[0] + R[1, 0] * v[1] + R[2, 0] * v[2]
        vby = R[0, 1] * v[0] + R[1, 1] * v[1] + R[2, 1] * v[2]
        vbz = R[0, 2] * v[0] + R[1, 2] * v[1] + R[2, 2] * v[2]
        pf = Wr[6] * wx + Wr[7] * wy + Wr[8] * wz + Wr[9] * vbx + Wr[10] * vby + Wr[11] * vbz
        penv += pf
    d[6] = penv
    d[7] = pf
    if write_truth:
        if fn_tot == 0.0:
            for i in range(9):
                truth[i] = 0.0
        truth[9] = fn_tot
        truth[10] = penv
        truth[11] = fg_tot
        truth[T_FAIR] = fax
        truth[T_FAIR + 1] = fay
        truth[T_FAIR + 2] = faz
        truth[T_PFAULT] = pf


@njit
def _gust(q, a, t):
    """Gust velocity along NED axis a at time t, m/s: a fixed sum of sines."""
    s = 0.0
    for j in range(N_GUST):
        o = Q_GUST + 3 * (N_GUST * a + j)
        s += q[o] * math.sin(q[o + 1] * t + q[o + 2])
    return s


@njit
def _rotor_wrench(M, lam, dlam, Wr, faults):
    """Wr[0:6] = M lam, Wr[6:12] = M dlam (0 without rotor faults)."""
    for r in range(6):
        s = 0.0
        sf = 0.0
        for j in range(6):
            s += M[r, j] * lam[j]
            if faults:
                sf += M[r, j] * dlam[j]
        Wr[r] = s
        Wr[6 + r] = sf


@njit
def _dexpinv_into(th, w, out):
    """theta_dot for R = R0 exp(theta^) with body rate w: dexp^-1_{-theta}(w),
    truncated at the order RKMK4 needs."""
    c0 = th[1] * w[2] - th[2] * w[1]
    c1 = th[2] * w[0] - th[0] * w[2]
    c2 = th[0] * w[1] - th[1] * w[0]
    out[0] = w[0] + 0.5 * c0 + (th[1] * c2 - th[2] * c1) / 12.0
    out[1] = w[1] + 0.5 * c1 + (th[2] * c0 - th[0] * c2) / 12.0
    out[2] = w[2] + 0.5 * c2 + (th[0] * c1 - th[1] * c0) / 12.0


@njit
def plant_advance(ps, lam_cmd, n, h, q, J, J_inv, M, r_tip, feet, walls, truth):
    """n physics steps of h with the same held rotor command (one control
    period under zero-order hold), RKMK4 on (p, v, theta, omega, E_env)."""
    lmax = q[Q_LAM_MAX]
    lc = np.empty(6)
    for i in range(6):
        lc[i] = min(lmax, max(0.0, lam_cmd[i]))
    c, kk = rotor_lag(q[Q_TAU], h)
    ground = np.zeros(W_SIZE)
    ground[5] = -1.0          # normal up (NED -z); plane through the origin
    ground[6] = q[Q_GK]
    ground[7] = q[Q_GC]
    ground[8] = q[Q_GMU]
    ground[13] = 1e300
    R0 = np.empty((3, 3))
    Rs = np.empty((3, 3))
    Wr = np.empty(12)         # rotor wrench, then the faults' share of it
    lam_avg = np.empty(6)
    dlam = np.empty(6)
    ps_ = np.empty((4, 3))    # stage positions
    vs = np.empty((4, 3))
    ths = np.empty((4, 3))
    ws = np.empty((4, 3))
    dd = np.empty((4, D_SIZE))
    thd = np.empty((4, 3))
    th = np.empty(3)
    fsum = np.empty(3)
    for _ in range(n):
        t = ps[X_T]
        # the thrust a command gives: this rotor's factor, times the battery
        # (sag is linear in flight time, held over one physics step)
        kb = max(0.0, 1.0 - q[Q_SAG] * t)
        for i in range(6):
            lam = ps[X_LAM + i]
            kf = q[Q_KROT + i] * kb
            tgt = lc[i] * kf
            lam_avg[i] = tgt + (lam - tgt) * kk      # exact mean of the lag over h
            ps[X_LAM + i] = tgt + (lam - tgt) * c
            # the faults' share: thrust minus what the thrust curve would give
            dlam[i] = lam_avg[i] - lam_avg[i] / max(kf, 0.05)
        _rotor_wrench(M, lam_avg, dlam, Wr, q[Q_ROT_FAULT] > 0.5)
        for i in range(3):
            for j in range(3):
                R0[i, j] = ps[X_R + 3 * i + j]
            ps_[0, i] = ps[X_P + i]
            vs[0, i] = ps[X_V + i]
            ths[0, i] = 0.0
            ws[0, i] = ps[X_W + i]
        for st in range(4):
            if st == 0:
                Rs[:, :] = R0
                ts = t
            else:
                f = 0.5 * h if st < 3 else h
                for i in range(3):
                    ps_[st, i] = ps_[0, i] + f * vs[st - 1, i]
                    vs[st, i] = vs[0, i] + f * dd[st - 1, D_A + i]
                    ths[st, i] = f * thd[st - 1, i]
                    ws[st, i] = ws[0, i] + f * dd[st - 1, D_WD + i]
                rot_times_exp(R0, ths[st], Rs)
                ts = t + f
            _deriv(ts, ps_[st], vs[st], Rs, ws[st], Wr, q, J, J_inv, r_tip, feet, walls, ground,
                   dd[st], truth, st == 0, h, fsum)
            _dexpinv_into(ths[st], ws[st], thd[st])
        s6 = h / 6.0
        for i in range(3):
            ps[X_P + i] += s6 * (vs[0, i] + 2.0 * vs[1, i] + 2.0 * vs[2, i] + vs[3, i])
            ps[X_V + i] += s6 * (dd[0, D_A + i] + 2.0 * dd[1, D_A + i] + 2.0 * dd[2, D_A + i] + dd[3, D_A + i])
            th[i] = s6 * (thd[0, i] + 2.0 * thd[1, i] + 2.0 * thd[2, i] + thd[3, i])
            ps[X_W + i] += s6 * (dd[0, D_WD + i] + 2.0 * dd[1, D_WD + i] + 2.0 * dd[2, D_WD + i] + dd[3, D_WD + i])
        rot_times_exp(R0, th, Rs)
        for i in range(3):
            for j in range(3):
                ps[X_R + 3 * i + j] = Rs[i, j]
        ps[X_EENV] += s6 * (dd[0, D_PENV] + 2.0 * dd[1, D_PENV] + 2.0 * dd[2, D_PENV] + dd[3, D_PENV])
        ps[X_EFAULT] += s6 * (dd[0, D_PFAULT] + 2.0 * dd[1, D_PFAULT] + 2.0 * dd[2, D_PFAULT] + dd[3, D_PFAULT])
        ps[X_T] = t + h
    # truth at the end of the period (what a sample at the next tick sees)
    kb = max(0.0, 1.0 - q[Q_SAG] * ps[X_T])
    for i in range(6):
        truth[T_KROT + i] = q[Q_KROT + i] * kb
    for i in range(3):
        for j in range(3):
            Rs[i, j] = ps[X_R + 3 * i + j]
    lam_now = ps[X_LAM:X_LAM + 6].copy()
    for i in range(6):
        dlam[i] = lam_now[i] - lam_now[i] / max(q[Q_KROT + i] * kb, 0.05)
    _rotor_wrench(M, lam_now, dlam, Wr, q[Q_ROT_FAULT] > 0.5)
    _deriv(ps[X_T], ps[X_P:X_P + 3], ps[X_V:X_V + 3], Rs, ps[X_W:X_W + 3], Wr, q, J, J_inv,
           r_tip, feet, walls, ground, dd[0], truth, True, h, fsum)


@njit
def kinetic_energy(ps, q, J):
    """True kinetic energy, J: 1/2 m |v_CoM|^2 + 1/2 w . J_c w, with
    v_CoM = v_O + R (w x c)."""
    v = ps[X_V:X_V + 3]
    w = ps[X_W:X_W + 3]
    m = q[Q_MASS]
    cx, cy, cz = q[Q_COM], q[Q_COM + 1], q[Q_COM + 2]
    bx, by, bz = w[1] * cz - w[2] * cy, w[2] * cx - w[0] * cz, w[0] * cy - w[1] * cx
    vc0 = v[0] + ps[X_R + 0] * bx + ps[X_R + 1] * by + ps[X_R + 2] * bz
    vc1 = v[1] + ps[X_R + 3] * bx + ps[X_R + 4] * by + ps[X_R + 5] * bz
    vc2 = v[2] + ps[X_R + 6] * bx + ps[X_R + 7] * by + ps[X_R + 8] * bz
    Jw = mv(J, w)
    return 0.5 * m * (vc0 ** 2 + vc1 ** 2 + vc2 ** 2) + 0.5 * (w[0] * Jw[0] + w[1] * Jw[1] + w[2] * Jw[2])


def gust_table(std_m_s: float, period_s: float, seed: int) -> np.ndarray:
    """(3 axes x N_GUST) x (amplitude, angular frequency, phase) of the gust
    sum of sines: periods period / GUST_PERIOD_RATIOS, amplitudes falling as
    frequency^(-5/6) (a Kolmogorov-like spectrum), seeded phases, scaled so
    that each axis has standard deviation ``std_m_s``."""
    rng = np.random.default_rng([int(seed), 13])
    om = 2.0 * math.pi * np.asarray(GUST_PERIOD_RATIOS) / period_s
    amp = np.asarray(GUST_PERIOD_RATIOS) ** (-5.0 / 6.0)
    amp *= std_m_s / math.sqrt(0.5 * float(np.sum(amp ** 2)))
    tab = np.empty((3, N_GUST, 3))
    for a in range(3):
        tab[a, :, 0] = amp
        tab[a, :, 1] = om
        tab[a, :, 2] = rng.uniform(0.0, 2.0 * math.pi, N_GUST)
    return tab.reshape(-1)


# ---------------------------------------------------------------------------
# Python facade used by the plant runner, the autopilot and the tests

def rotor_factors(vehicle) -> np.ndarray:
    """Each true rotor's thrust relative to the thrust curve at full battery
    (a PlantConfig: the spread times the weak rotor's factor)."""
    k = np.asarray(vehicle.rotor_thrust_factors, float).copy()
    if vehicle.weak_rotor:
        k[vehicle.weak_rotor - 1] *= vehicle.weak_rotor_factor
    return k


FEET_FRD = np.array([[0.15, 0.15, 0.12], [0.15, -0.15, 0.12], [-0.15, 0.15, 0.12], [-0.15, -0.15, 0.12]])


class Plant:
    """The simulated vehicle.  Built from the *true* vehicle parameters
    (which a sweep may make differ from the controller's model): a
    ``PlantConfig`` with its faults, or a plain ``VehicleConfig`` (no faults)."""

    def __init__(self, vehicle, sim, walls: np.ndarray, feet: np.ndarray | None = None):
        from offboard.airframe import allocation_matrix
        from offboard.config import PlantConfig, build, to_dict
        if not isinstance(vehicle, PlantConfig):
            vehicle = build(PlantConfig, to_dict(vehicle))
        self.vehicle = vehicle
        self.mass = float(vehicle.mass_kg)
        self.J = np.diag(np.asarray(vehicle.inertia_kg_m2, float))
        self.J_inv = np.linalg.inv(self.J)
        self.M = allocation_matrix(math.radians(vehicle.tilt_deg), vehicle.arm_length_m,
                                   vehicle.drag_ratio_m, np.asarray(vehicle.spin, float))
        self.r_tip = np.asarray(vehicle.tool_offset_m, float)
        self.feet = FEET_FRD.copy() if feet is None else np.asarray(feet, float)
        self.walls = np.asarray(walls, float).reshape(-1, 14) if len(walls) else np.zeros((0, 14))
        self.q = np.zeros(Q_SIZE)
        self.q[Q_MASS] = self.mass
        self.q[Q_G] = vehicle.gravity_m_s2
        self.q[Q_TAU] = vehicle.motor_time_constant_s
        self.q[Q_LAM_MAX] = vehicle.rotor_max_thrust_N
        self.q[Q_GK] = sim.ground_stiffness_N_m
        self.q[Q_GC] = sim.ground_damping_Ns_m
        self.q[Q_GMU] = sim.ground_friction
        self.q[Q_JMIN_INV] = 1.0 / float(np.min(np.linalg.eigvalsh(self.J)))
        self.q[Q_COM:Q_COM + 3] = vehicle.com_offset_m
        k = rotor_factors(vehicle)
        self.q[Q_KROT:Q_KROT + 6] = k
        self.q[Q_SAG] = vehicle.battery_sag_per_min / 60.0
        self.q[Q_COM_ON] = 1.0 if any(vehicle.com_offset_m) else 0.0
        self.q[Q_ROT_FAULT] = 1.0 if (np.any(k != 1.0) or vehicle.battery_sag_per_min > 0) else 0.0
        self.q[Q_WIND:Q_WIND + 3] = vehicle.wind_m_s
        self.q[Q_CD] = vehicle.drag_coefficient_N_s2_m2
        if vehicle.gust_std_m_s > 0.0:
            self.q[Q_GUST_ON] = 1.0
            self.q[Q_GUST:Q_COM_ON] = gust_table(vehicle.gust_std_m_s, vehicle.gust_period_s, vehicle.gust_seed)
        self.h = 1.0 / float(sim.physics_rate_hz)
        self.curve_k = float(vehicle.thrust_curve_k)
        self.ps = np.zeros(X_SIZE)
        self.truth = np.zeros(T_SIZE)
        self.reset(np.zeros(3), np.eye(3))

    def hover_wrench(self, R=None) -> np.ndarray:
        """The rotor wrench about O (tau, f; FRD) that holds the true vehicle
        still at attitude R (default: its current one), in still air."""
        R = self.R if R is None else np.asarray(R, float)
        f = -self.mass * self.q[Q_G] * R[2, :]          # -m g R^T e3
        c = self.q[Q_COM:Q_COM + 3]
        return np.r_[np.cross(c, f), f]                   # zero torque about the CoM

    def thrust_factors(self, t: float | None = None) -> np.ndarray:
        """Thrust per command of each rotor relative to the thrust curve, now."""
        t = self.t if t is None else t
        return self.q[Q_KROT:Q_KROT + 6] * max(0.0, 1.0 - self.q[Q_SAG] * t)

    def hover_thrust(self) -> np.ndarray:
        """Rotor thrust COMMANDS (N, on the thrust curve) that hold the vehicle
        still at its current attitude: the faults included."""
        return np.linalg.solve(self.M, self.hover_wrench()) / self.thrust_factors()

    def reset(self, pos, R, vel=None, omega=None, rotors_spinning: bool = True) -> None:
        self.ps[:] = 0.0
        self.ps[X_P:X_P + 3] = pos
        self.ps[X_V:X_V + 3] = 0.0 if vel is None else vel
        self.ps[X_R:X_R + 9] = np.asarray(R, float).reshape(9)
        self.ps[X_W:X_W + 3] = 0.0 if omega is None else omega
        self.ps[X_LAM:X_LAM + 6] = np.linalg.solve(self.M, self.hover_wrench()) if rotors_spinning else 0.0
        self.truth[:] = 0.0

    def advance(self, lam_cmd: np.ndarray, dt: float) -> None:
        """Hold rotor thrust commands (N) for dt (rounded to physics steps)."""
        n = max(1, int(round(dt / self.h)))
        plant_advance(self.ps, np.asarray(lam_cmd, float), n, dt / n, self.q, self.J, self.J_inv,
                      self.M, self.r_tip, self.feet, self.walls, self.truth)

    def thrust_from_commands(self, cmd) -> np.ndarray:
        out = np.empty(6)
        command_to_thrust(np.asarray(cmd, float), self.q[Q_LAM_MAX], self.curve_k, out)
        return out

    # -- views -----------------------------------------------------------
    @property
    def t(self) -> float:
        return float(self.ps[X_T])

    @property
    def pos(self) -> np.ndarray:
        return self.ps[X_P:X_P + 3]

    @property
    def vel(self) -> np.ndarray:
        return self.ps[X_V:X_V + 3]

    @property
    def R(self) -> np.ndarray:
        return self.ps[X_R:X_R + 9].reshape(3, 3)

    @property
    def omega(self) -> np.ndarray:
        return self.ps[X_W:X_W + 3]

    @property
    def rotor_thrust(self) -> np.ndarray:
        return self.ps[X_LAM:X_LAM + 6]

    @property
    def env_energy(self) -> float:
        return float(self.ps[X_EENV])

    @property
    def fault_energy(self) -> float:
        """Work of the rotor faults so far (J, included in env_energy)."""
        return float(self.ps[X_EFAULT])

    def kinetic_energy(self) -> float:
        return float(kinetic_energy(self.ps, self.q, self.J))

    @property
    def on_ground(self) -> bool:
        return bool(self.truth[T_FGND] > 0.05 * self.mass * self.q[Q_G])
