"""The simulated hexarotor: rigid body on SE(3) (eqs. 4-5) with rotors and
contacts, integrated with a 4th-order Runge-Kutta-Munthe-Kaas scheme (the
attitude stays on SO(3) to machine precision; energy and angular momentum of
a torque-free body are conserved to ~1e-12 per step).

State layout ``ps`` (inertial NED, body FRD):
  p (3), v (3, NED), R (9, body->NED, row-major), omega (3, FRD),
  lam (6, rotor thrusts N), E_env (J, energy the environment delivered),
  t (s).
"""
from __future__ import annotations

import math

import numpy as np

from offboard._jit import njit
from offboard.geometry import cross, hat, mm, mv, mtv, so3_exp
from .contact import walls_force, point_contact

X_P = 0
X_V = 3
X_R = 6
X_W = 15
X_LAM = 18
X_EENV = 24
X_T = 25
X_SIZE = 26

# scalar plant parameters
Q_MASS = 0
Q_G = 1
Q_TAU = 2
Q_LAM_MAX = 3
Q_GK = 4      # ground stiffness per foot
Q_GC = 5      # ground damping per foot
Q_GMU = 6     # ground friction
Q_SIZE = 7

# truth outputs (the controller never reads these)
T_FTIP = 0    # 3 contact force on the tool tip, NED, N (from walls)
T_WTOOL = 3   # 6 contact wrench on the body at CoM, FRD (tau, f)  (= -W_int)
T_FN = 9      # total wall normal force, N (>= 0)
T_PENV = 10   # power the environment delivers to the vehicle, W
T_FGND = 11   # total ground normal force, N
T_SIZE = 12


@njit
def _dexpinv(th, w):
    """theta_dot for R = R0 exp(theta^) with body rate w: dexp^-1_{-theta}(w),
    truncated at the order RKMK4 needs."""
    c1 = cross(th, w)
    return w + 0.5 * c1 + (1.0 / 12.0) * cross(th, c1)


@njit
def _deriv(t, p, v, R, w, lam_avg, q, J, J_inv, M, r_tip, feet, walls, fn_w, truth, write_truth):
    """Time derivatives (p_dot, v_dot, omega_dot) and environment power."""
    m = q[Q_MASS]
    Wr = mv(M, lam_avg)                  # rotor wrench, FRD (tau, f)
    f_body = Wr[3:].copy()
    tau = Wr[:3].copy()
    # tool contact with the walls
    wB = w
    r_in = mv(R, r_tip)
    p_tip = p + r_in
    v_tip = v + mv(R, cross(wB, r_tip))
    f_tip = np.empty(3)
    walls_force(t, p_tip, v_tip, walls, fn_w, f_tip)
    f_tip_b = mtv(R, f_tip)
    f_body += f_tip_b
    tau += cross(r_tip, f_tip_b)
    P_env = f_tip[0] * v_tip[0] + f_tip[1] * v_tip[1] + f_tip[2] * v_tip[2]
    # ground plane z = 0 (NED: the ground pushes along -z)
    n_g = np.array([0.0, 0.0, -1.0])
    z0 = np.zeros(3)
    f_g = np.empty(3)
    fg_tot = 0.0
    for i in range(feet.shape[0]):
        rf = mv(R, feet[i])
        pf = p + rf
        if pf[2] < 0.0:
            continue
        vf = v + mv(R, cross(wB, feet[i]))
        fg_tot += point_contact(pf, vf, n_g, z0, z0, q[Q_GK], q[Q_GC], q[Q_GMU], f_g)
        fgb = mtv(R, f_g)
        f_body += fgb
        tau += cross(feet[i], fgb)
        P_env += f_g[0] * vf[0] + f_g[1] * vf[1] + f_g[2] * vf[2]
    a = mv(R, f_body) / m
    a[2] += q[Q_G]
    Jw = mv(J, wB)
    wd = mv(J_inv, tau - cross(wB, Jw))
    if write_truth:
        truth[0:3] = f_tip
        truth[3:6] = cross(r_tip, f_tip_b)
        truth[6:9] = f_tip_b
        s = 0.0
        for k in range(fn_w.shape[0]):
            s += fn_w[k]
        truth[9] = s
        truth[10] = P_env
        truth[11] = fg_tot
    return a, wd, P_env


@njit
def plant_step(ps, lam_cmd, h, q, J, J_inv, M, r_tip, feet, walls, truth):
    """Advance the plant by h seconds with rotor commands lam_cmd (N) held."""
    t = ps[X_T]
    p = ps[X_P:X_P + 3].copy()
    v = ps[X_V:X_V + 3].copy()
    R0 = ps[X_R:X_R + 9].copy().reshape(3, 3)
    w = ps[X_W:X_W + 3].copy()
    lam = ps[X_LAM:X_LAM + 6].copy()
    lmax = q[Q_LAM_MAX]
    lc = np.empty(6)
    for i in range(6):
        lc[i] = min(lmax, max(0.0, lam_cmd[i]))
    # exact first-order lag; the step uses the period's mean thrust
    tau = q[Q_TAU]
    lam_avg = np.empty(6)
    if tau > 1e-9:
        c = math.exp(-h / tau)
        k = tau / h * (1.0 - c)
        for i in range(6):
            lam_avg[i] = lc[i] + (lam[i] - lc[i]) * k
            lam[i] = lc[i] + (lam[i] - lc[i]) * c
    else:
        lam_avg[:] = lc
        lam[:] = lc
    fn_w = np.zeros(walls.shape[0])
    th0 = np.zeros(3)
    # RKMK4 stages on (p, v, theta, omega, E_env)
    a1, wd1, e1 = _deriv(t, p, v, R0, w, lam_avg, q, J, J_inv, M, r_tip, feet, walls, fn_w, truth, True)
    th_d1 = _dexpinv(th0, w)
    p2 = p + 0.5 * h * v
    v2 = v + 0.5 * h * a1
    th2 = 0.5 * h * th_d1
    w2 = w + 0.5 * h * wd1
    R2 = mm(R0, so3_exp(th2))
    a2, wd2, e2 = _deriv(t + 0.5 * h, p2, v2, R2, w2, lam_avg, q, J, J_inv, M, r_tip, feet, walls, fn_w, truth, False)
    th_d2 = _dexpinv(th2, w2)
    p3 = p + 0.5 * h * v2
    v3 = v + 0.5 * h * a2
    th3 = 0.5 * h * th_d2
    w3 = w + 0.5 * h * wd2
    R3 = mm(R0, so3_exp(th3))
    a3, wd3, e3 = _deriv(t + 0.5 * h, p3, v3, R3, w3, lam_avg, q, J, J_inv, M, r_tip, feet, walls, fn_w, truth, False)
    th_d3 = _dexpinv(th3, w3)
    p4 = p + h * v3
    v4 = v + h * a3
    th4 = h * th_d3
    w4 = w + h * wd3
    R4 = mm(R0, so3_exp(th4))
    a4, wd4, e4 = _deriv(t + h, p4, v4, R4, w4, lam_avg, q, J, J_inv, M, r_tip, feet, walls, fn_w, truth, False)
    th_d4 = _dexpinv(th4, w4)
    s6 = h / 6.0
    p_n = p + s6 * (v + 2.0 * v2 + 2.0 * v3 + v4)
    v_n = v + s6 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
    th_n = s6 * (th_d1 + 2.0 * th_d2 + 2.0 * th_d3 + th_d4)
    w_n = w + s6 * (wd1 + 2.0 * wd2 + 2.0 * wd3 + wd4)
    R_n = mm(R0, so3_exp(th_n))
    ps[X_P:X_P + 3] = p_n
    ps[X_V:X_V + 3] = v_n
    ps[X_R:X_R + 9] = R_n.reshape(9)
    ps[X_W:X_W + 3] = w_n
    ps[X_LAM:X_LAM + 6] = lam
    ps[X_EENV] += s6 * (e1 + 2.0 * e2 + 2.0 * e3 + e4)
    ps[X_T] = t + h


@njit
def plant_advance(ps, lam_cmd, n, h, q, J, J_inv, M, r_tip, feet, walls, truth):
    """n physics steps of h with the same held rotor command (one control
    period under zero-order hold)."""
    for _ in range(n):
        plant_step(ps, lam_cmd, h, q, J, J_inv, M, r_tip, feet, walls, truth)
    # truth at the end of the period (what a sample at the next tick sees)
    fn_w = np.zeros(walls.shape[0])
    R = ps[X_R:X_R + 9].copy().reshape(3, 3)
    lam = ps[X_LAM:X_LAM + 6].copy()
    _deriv(ps[X_T], ps[X_P:X_P + 3].copy(), ps[X_V:X_V + 3].copy(), R, ps[X_W:X_W + 3].copy(),
           lam, q, J, J_inv, M, r_tip, feet, walls, fn_w, truth, True)


@njit
def kinetic_energy(ps, m, J):
    v = ps[X_V:X_V + 3]
    w = ps[X_W:X_W + 3]
    Jw = mv(J, w)
    return 0.5 * m * (v[0] ** 2 + v[1] ** 2 + v[2] ** 2) + 0.5 * (w[0] * Jw[0] + w[1] * Jw[1] + w[2] * Jw[2])


# ---------------------------------------------------------------------------
# Python facade used by the plant runner, the autopilot and the tests

FEET_FRD = np.array([[0.15, 0.15, 0.12], [0.15, -0.15, 0.12], [-0.15, 0.15, 0.12], [-0.15, -0.15, 0.12]])


class Plant:
    """The simulated vehicle.  Built from the *true* vehicle parameters
    (which a sweep may make differ from the controller's model)."""

    def __init__(self, vehicle, sim, walls: np.ndarray, feet: np.ndarray | None = None):
        from offboard.airframe import allocation_matrix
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
        self.h = 1.0 / float(sim.physics_rate_hz)
        self.curve_k = float(vehicle.thrust_curve_k)
        self.ps = np.zeros(X_SIZE)
        self.truth = np.zeros(T_SIZE)
        self.reset(np.zeros(3), np.eye(3))

    def hover_thrust(self) -> np.ndarray:
        W = np.zeros(6)
        W[5] = -self.mass * self.q[Q_G]
        return np.linalg.solve(self.M, W)

    def reset(self, pos, R, vel=None, omega=None, rotors_spinning: bool = True) -> None:
        self.ps[:] = 0.0
        self.ps[X_P:X_P + 3] = pos
        self.ps[X_V:X_V + 3] = 0.0 if vel is None else vel
        self.ps[X_R:X_R + 9] = np.asarray(R, float).reshape(9)
        self.ps[X_W:X_W + 3] = 0.0 if omega is None else omega
        self.ps[X_LAM:X_LAM + 6] = self.hover_thrust() if rotors_spinning else 0.0
        self.truth[:] = 0.0

    def advance(self, lam_cmd: np.ndarray, dt: float) -> None:
        """Hold rotor thrust commands (N) for dt (rounded to physics steps)."""
        n = max(1, int(round(dt / self.h)))
        plant_advance(self.ps, np.asarray(lam_cmd, float), n, dt / n, self.q, self.J, self.J_inv,
                      self.M, self.r_tip, self.feet, self.walls, self.truth)

    def thrust_from_commands(self, cmd) -> np.ndarray:
        from offboard.airframe import command_to_thrust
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

    def kinetic_energy(self) -> float:
        return float(kinetic_energy(self.ps, self.mass, self.J))

    @property
    def on_ground(self) -> bool:
        return bool(self.truth[T_FGND] > 0.05 * self.mass * self.q[Q_G])
