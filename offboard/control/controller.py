"""One control step of the energy-tank-based wrench/impedance controller:
spring (12)-(14) + damper (15) + gravity compensation = impedance law (16),
observer (24)-(25), PI wrench tracking (22), tank (34)-(37), eq. (27), then
allocation to the six rotors.  Pure math: arrays in, arrays out.

Frames: inertial NED, body FRD, twists (omega, v) and wrenches (tau, f) in
body coordinates unless said otherwise.  ``W_int`` is the wrench the UAV
applies *on* the environment (ERRATA).

Tank topologies (ERRATA, "Energy tank facts"):
- ``TOPO_WRENCH_ONLY``: only the wrench-tracking port (omega_1) goes through
  the tank; the observer is a signal filter outside it.  H_a = H_cl + E_t.
- ``TOPO_PAPER``: as published, omega_1 and the observer port omega_2 both go
  through the tank.  H_a = H_cl + H_obs + E_t.
"""
from __future__ import annotations


import numpy as np

from .._jit import njit
from ..airframe import allocate_into, rotor_lag, thrust_to_command
from ..geometry import cross, mm, mtv, mv, quat_to_rot, se3_log, so3_exp
from .observer import momentum_drift, observer_energy, observer_port_input, observer_step
from .spring import spring_energy, spring_wrench
from .tank import tank_credit, tank_debit, tank_gate

TOPO_WRENCH_ONLY = 0
TOPO_PAPER = 1

# ---- controller state vector layout -------------------------------------
S_PHAT = 0        # 6  observer momentum estimate P_hat
S_INTEG = 6       # PI integrator output, N
S_ET = 7          # tank energy E_t, J
S_ALPHA = 8       # alpha of eq. (36), 0/1
S_STARTED = 9     # 0 until the first step
S_PPREV = 10      # 3  previous position (NED)
S_RPREV = 13      # 9  previous attitude (row-major)
S_MOMPREV = 22    # 6  previous momentum P
S_WDMP = 28       # 6  damper wrench held over the last period
S_WPORT = 34      # 6  wrench through the tank port over the last period: delivered - nominal impedance
S_LAMDEL = 40     # 6  modelled delivered rotor thrust (first-order lag)
S_WCMEAN = 46     # 6  mean delivered control wrench over the last period
S_DGPREV = 52     # 6  previous P~T + W_g
S_PC = 58         # 3  accepted command frame position (NED)
S_RC = 61         # 9  accepted command frame attitude
S_REFSET = 70     # 1 once a command frame was accepted
S_UNBOOKED = 71   # J the tank port drew that the tank could not pay (saturation/lag at E^-)
S_CONTACT = 72    # contact supervisor: 1 while the estimate shows contact
S_FCMD = 73       # slew-limited force command in use, N
S_ROTIDLE = 74    # 1: the rotors start at rest (landed), 0: at hover thrust
S_TPREV = 75      # 6  previous body twist (omega, v)
S_DRIFT = 81      # 6  pose-minus-twist displacement not yet booked
S_BIAS = 87       # 3  tared estimate bias, body-frame force, N
S_FESTPREV = 90   # previous normal force estimate, N
S_SIZE = 91

# ---- reference vector layout ----------------------------------------------
R_PC = 0          # 3  desired command frame position (NED), m
R_RC = 3          # 9  desired command frame attitude (row-major)
R_FCMD = 12       # commanded normal force on the environment, N
R_DIR = 13        # 3  pushing direction (into the surface), NED unit vector
R_TRACK = 16      # 1: wrench tracking on
R_TARE = 17       # 1: the tool is free: learn the estimate's bias (tare)
R_SIZE = 18

# ---- output vector layout -------------------------------------------------
O_WC = 0          # 6  commanded control wrench W_c (27)
O_WSPR = 6        # 6  spring wrench on the body, Ad^T W_spr^E (16)
O_WDMP = 12       # 6  damper wrench (15)
O_WTR = 18        # 6  tracking wrench, after the tank gate (38)
O_WHAT = 24       # 6  observer estimate W_int_hat (24, ERRATA sign)
O_LAM = 30        # 6  rotor thrusts, N
O_CMD = 36        # 6  normalised rotor commands
O_SAT = 42        # saturation bitmask (as float)
O_HCL = 43        # H_cl (17) from the measured state, J
O_HSPR = 44       # H_spr (12), J
O_HOBS = 45       # H_obs (29)
O_ET = 46         # tank energy, J
O_ALPHA = 47
O_BETA = 48
O_D1 = 49         # damper energy dissipated over the last period, J
O_D2 = 50         # observer energy dissipated over the last period
O_FEST = 51       # estimated normal force on the environment (tared), N
O_FERR = 52       # f_cmd - f_est, N
O_INTEG = 53      # PI integrator output, N
O_E1 = 54         # energy the tank port (tracking + saturation/lag residual) put in over the last period, J
O_E2 = 55         # energy the observer port put in over the last period
O_REFHELD = 56    # 1 when the tank could not pay a command-frame move
O_HREF = 57       # energy paid for command-frame moves this step, J
O_UNBOOKED = 58   # cumulative port energy the tank could not pay, J (0 unless rotors saturate at E^-)
O_TRSCALE = 59    # share of the tracking wrench the rotors could take (1: all)
O_FCMD = 60       # force command in use after the slew limit, N
O_SIZE = 61

# ---- parameter vector layout (scalars) ------------------------------------
P_MASS = 0
P_G = 1
P_TS = 2
P_TAU_M = 3
P_KP = 4
P_KI = 5
P_FF = 6
P_FTR_MAX = 7
P_INTEG_MAX = 8
P_TANK_ON = 9
P_TOPO = 10
P_EMIN = 11
P_EMAX = 12
P_EHYS = 13
P_ETA1 = 14
P_ETA2 = 15
P_SAFETY = 16
P_REF_TANK = 17
P_LAM_MIN = 18
P_LAM_MAX = 19
P_CURVE_K = 20
P_ET0 = 21
P_CONTACT_N = 22  # estimated normal force below which the contact counts as lost, N
P_HEADROOM = 23   # share of rotor thrust kept free of the tracking wrench
P_LATENCY = 24    # age of the fused state, predicted away, s
P_FSLEW = 25      # force command slew limit, N/s
P_BOOK_TC = 26    # time constant pulling the port's twist-based booking to the pose, s
P_TARE_TC = 27    # time constant of the free-flight estimate tare, s
P_PUSH_V = 28     # speed along the pushing direction that means 'no contact', m/s
P_DROP = 29       # estimate drop rate that means 'contact lost', N/s
P_SUPERVISOR = 30  # 1: contact supervisor on (tracking.contact_supervisor)
P_SIZE = 31


@njit
def _rtr(A, B):
    """A^T B for 3x3."""
    out = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            out[i, j] = A[0, i] * B[0, j] + A[1, i] * B[1, j] + A[2, i] * B[2, j]
    return out


@njit
def controller_reset(cs, sp, rotors_spinning):
    cs[:] = 0.0
    cs[S_ET] = sp[P_ET0]
    cs[S_ALPHA] = 1.0
    cs[S_CONTACT] = 1.0
    cs[S_ROTIDLE] = 0.0 if rotors_spinning else 1.0


@njit
def _to_body(R, r_tip, tau_e, f_e, out):
    """W^B = Ad_{H_B^E}^T W^E for E = B translated by r_tip (eq. 16)."""
    t = cross(r_tip, f_e)
    for i in range(3):
        out[i] = tau_e[i] + t[i]
        out[3 + i] = f_e[i]


@njit
def controller_step(cs, x, ref, sp, J, r_tip, Kt, Go, Kd, Ko, M, M_inv, alloc_w, out):
    """Advance the controller by one period and fill ``out``.

    x   : measured state, pos NED (m), quat (w,x,y,z body FRD -> NED),
          vel NED (m/s), omega FRD (rad/s)  -- 13 floats
    ref : reference vector (R_* layout)
    sp  : scalar parameters (P_* layout)
    """
    m = sp[P_MASS]
    Ts = sp[P_TS]
    tank_on = sp[P_TANK_ON] > 0.5
    paper = sp[P_TOPO] > 0.5
    E_min = sp[P_EMIN]
    E_max = sp[P_EMAX]

    p = x[0:3].copy()
    R = quat_to_rot(x[3:7])
    lat = sp[P_LATENCY]
    if lat > 0.0:
        # the fused state is lat seconds old: predict it to now with the
        # measured twist (constant over lat), so that the delay does not eat
        # the attitude loop's phase margin
        for i in range(3):
            p[i] += x[7 + i] * lat
        R = mm(R, so3_exp(x[10:13] * lat))
    vb = mtv(R, x[7:10])
    T = np.empty(6)
    T[:3] = x[10:13]
    T[3:] = vb
    P = np.empty(6)
    P[:3] = mv(J, T[:3])
    P[3:] = m * vb
    gB = mtv(R, np.array([0.0, 0.0, sp[P_G]]))
    Wg = np.zeros(6)
    Wg[3:] = m * gB
    dg = momentum_drift(J, m, T) + Wg

    E = cs[S_ET]
    alpha = cs[S_ALPHA]
    beta = 1.0
    D1 = 0.0
    D2 = 0.0
    E1 = 0.0
    E2 = 0.0
    P_hat = cs[S_PHAT:S_PHAT + 6].copy()

    if cs[S_STARTED] < 0.5:
        # First sample: no past period to book; the estimate starts at zero and
        # the rotor model starts at hover thrust, or at rest for a vehicle that
        # starts landed (its spin-up is then booked like any other lag).
        P_hat[:] = P
        if cs[S_ROTIDLE] > 0.5:
            cs[S_LAMDEL:S_LAMDEL + 6] = 0.0
        else:
            cs[S_LAMDEL:S_LAMDEL + 6] = mv(M_inv, -Wg)
        cs[S_STARTED] = 1.0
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
        # constant P_BOOK_TC so the booking cannot drift either.
        Rp = cs[S_RPREV:S_RPREV + 9].copy().reshape(3, 3)
        dpose = se3_log(_rtr(Rp, R), mtv(Rp, p - cs[S_PPREV:S_PPREV + 3]))
        kc = min(1.0, Ts / sp[P_BOOK_TC])
        for i in range(6):
            D1 -= cs[S_WDMP + i] * dpose[i]
            dtw = 0.5 * Ts * (cs[S_TPREV + i] + T[i])
            r = cs[S_DRIFT + i] + dpose[i] - dtw
            corr = kc * r
            cs[S_DRIFT + i] = r - corr
            E1 += cs[S_WPORT + i] * (dtw + corr)
        # -- observer over the period (exact discrete filter) ---------------
        f_mean = cs[S_WCMEAN:S_WCMEAN + 6] + 0.5 * (cs[S_DGPREV:S_DGPREV + 6] + dg)
        omega2 = observer_port_input(P_hat, cs[S_MOMPREV:S_MOMPREV + 6], P, f_mean, Ko, Ts)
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
            cs[S_UNBOOKED] += unpaid
            E, beta = tank_credit(E, D1, sp[P_ETA1], E_max)
            if E < E_min and D1 < 0.0:
                # the discrete damper itself injected energy (velocity
                # reversing within a period) at an empty tank: same rule
                floor = min(E - D1, E_min)
                cs[S_UNBOOKED] += floor - E
                E = floor
            if paper:
                E, b2 = tank_credit(E, D2, sp[P_ETA2], E_max)
                beta = min(beta, b2)
                E2 = observer_energy(P_full, Ko) - H_free
                alpha = tank_gate(E, alpha, max(E2, 0.0) * sp[P_SAFETY], E_min, sp[P_EHYS])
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
        W_hat[i] = Ko[i] * (P_hat[i] - P[i])

    # -- command frame: a move is paid by the tank (or held) ----------------
    pE = p + mv(R, r_tip)
    h_ref = 0.0
    ref_held = 0.0
    RC_des = ref[R_RC:R_RC + 9].copy().reshape(3, 3)
    pC_des = ref[R_PC:R_PC + 3]
    if cs[S_REFSET] < 0.5:
        cs[S_PC:S_PC + 3] = pC_des
        cs[S_RC:S_RC + 9] = ref[R_RC:R_RC + 9]
        cs[S_REFSET] = 1.0
    else:
        moved = False
        for i in range(3):
            if cs[S_PC + i] != pC_des[i]:
                moved = True
        for i in range(9):
            if cs[S_RC + i] != ref[R_RC + i]:
                moved = True
        if moved:
            accept = True
            if tank_on and sp[P_REF_TANK] > 0.5:
                RCo = cs[S_RC:S_RC + 9].copy().reshape(3, 3)
                pCo = cs[S_PC:S_PC + 3].copy()
                h_old = spring_energy(_rtr(RCo, R), mtv(RCo, pE - pCo), Kt, Go)
                h_new = spring_energy(_rtr(RC_des, R), mtv(RC_des, pE - pC_des), Kt, Go)
                h_ref = h_new - h_old
                if h_ref > 0.0 and E - h_ref < E_min + sp[P_EHYS]:
                    accept = False
                    h_ref = 0.0
                    ref_held = 1.0
                else:
                    E = min(E - h_ref, E_max)
            if accept:
                cs[S_PC:S_PC + 3] = pC_des
                cs[S_RC:S_RC + 9] = ref[R_RC:R_RC + 9]
    RC = cs[S_RC:S_RC + 9].copy().reshape(3, 3)
    pC = cs[S_PC:S_PC + 3].copy()

    # -- impedance law (16): gravity compensation + spring + damper ---------
    R_EC = _rtr(RC, R)
    xi = mtv(RC, pE - pC)
    W_spr_e = spring_wrench(R_EC, xi, Kt, Go)
    W_spr = np.empty(6)
    _to_body(R, r_tip, W_spr_e[:3], W_spr_e[3:], W_spr)
    W_dmp = np.empty(6)
    for i in range(6):
        W_dmp[i] = -Kd[i] * T[i]
    H_spr = spring_energy(R_EC, xi, Kt, Go)

    # -- PI wrench tracking (22) on the normal force, ERRATA sign -----------
    dB = mtv(R, ref[R_DIR:R_DIR + 3])
    # Tare (like a force sensor's): in free flight and at rest the estimate
    # should read zero; what it reads is a model error (mass, a tether, a
    # trim offset; Remark 2), learnt slowly as a body-frame force bias and
    # removed.  It is frozen while in contact.  Without it a 15 % mass error
    # reads ~1 N on a pitched vehicle: phantom contact in free air.
    # The mission says when the tool is surely free (a phase with tare = true:
    # the estimate alone cannot tell a 0.8 N preload from a 0.8 N bias).
    speed2 = vb[0] * vb[0] + vb[1] * vb[1] + vb[2] * vb[2]
    if ref[R_TARE] > 0.5 and speed2 < 0.01:
        kb = min(1.0, Ts / sp[P_TARE_TC])
        for i in range(3):
            cs[S_BIAS + i] += kb * (W_hat[3 + i] - cs[S_BIAS + i])
    f_est = 0.0
    for i in range(3):
        f_est += dB[i] * (W_hat[3 + i] - cs[S_BIAS + i])
    W_tr = np.zeros(6)
    integ = cs[S_INTEG]
    scale = 1.0
    track = ref[R_TRACK] > 0.5
    # Bumpless, slew-limited force command: it starts from the force the
    # estimate shows when tracking engages and moves towards the mission's
    # command at most P_FSLEW N/s (a 10 N step excites the vehicle-on-wall
    # resonance: 16 N peaks without it).
    if track:
        step = sp[P_FSLEW] * Ts
        f_cmd = cs[S_FCMD] + min(step, max(-step, ref[R_FCMD] - cs[S_FCMD]))
    else:
        f_cmd = f_est
    cs[S_FCMD] = f_cmd
    err = f_cmd - f_est
    # Contact supervisor: tracking pushes only against a contact that the
    # estimate shows (ERRATA: track what the contact can support).  When the
    # surface goes away the tracking wrench drops and the integrator resets,
    # and the impedance alone brings the tool back to C behind the surface;
    # contact counts as regained above twice the threshold (hysteresis).
    # Pushing into free air shows as speed along the pushing direction before
    # the estimate can tell: above P_PUSH_V the contact counts as lost too.
    thr = sp[P_CONTACT_N]
    v_push = 0.0
    for i in range(3):
        v_push += dB[i] * vb[i]
    # A surface that vanishes shows first as the estimate collapsing (at
    # f / tau_o, ~300 N/s for 10 N) while the PI, chasing it, would push
    # harder: a drop faster than P_DROP N/s counts as contact lost as well.
    drop = (cs[S_FESTPREV] - f_est) / Ts
    cs[S_FESTPREV] = f_est
    if sp[P_SUPERVISOR] < 0.5:
        cs[S_CONTACT] = 1.0      # off: only the tank bounds what the port delivers
    elif cs[S_CONTACT] > 0.5:
        if f_est < thr or v_push > sp[P_PUSH_V] or drop > sp[P_DROP]:
            cs[S_CONTACT] = 0.0
    elif f_est > 2.0 * thr and v_push < 0.5 * sp[P_PUSH_V] and drop <= 0.0:
        # regained: an estimate that holds or rises (after a bounce it
        # decays at the observer's rate for ~0.1 s: no contact there)
        cs[S_CONTACT] = 1.0
    if track and cs[S_CONTACT] < 0.5:
        track = False
        cs[S_FCMD] = f_est       # paused: re-engage bumpless from the estimate
    if track:
        integ_c = integ + sp[P_KI] * err * Ts
        lim = sp[P_INTEG_MAX]
        integ_c = min(lim, max(-lim, integ_c))
        F = sp[P_FF] * f_cmd + sp[P_KP] * err + integ_c
        F = min(sp[P_FTR_MAX], max(-sp[P_FTR_MAX], F))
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
                pw_port += cs[S_WPORT + i] * T[i]
            draw = max(pw, pw_port, 0.0) * (Ts + sp[P_TAU_M]) * sp[P_SAFETY]
            alpha = tank_gate(E, alpha, draw, E_min, sp[P_EHYS])
        if alpha > 0.5 or not tank_on:
            # Saturation-aware tracking: scale the tracking wrench down to what
            # the rotors can add on top of the impedance law (allocation is
            # linear: lambda(s) = lambda_imp + s lambda_tr), and freeze the
            # integrator while scaled (anti-windup).  Otherwise a force the
            # rotors cannot deliver saturates them and the vehicle loses its
            # attitude against the wall.
            Wimp = W_spr + W_dmp - Wg
            l_imp = mv(M_inv, Wimp)
            l_tr = mv(M_inv, W_tr)
            lo = sp[P_LAM_MIN]
            hi = sp[P_LAM_MAX] * (1.0 - sp[P_HEADROOM])
            scale = 1.0
            for i in range(6):
                if l_tr[i] > 1e-12:
                    scale = min(scale, (hi - l_imp[i]) / l_tr[i])
                elif l_tr[i] < -1e-12:
                    scale = min(scale, (lo - l_imp[i]) / l_tr[i])
            scale = max(0.0, scale)
            if scale < 1.0:
                for i in range(6):
                    W_tr[i] *= scale
            else:
                integ = integ_c
        else:
            W_tr[:] = 0.0  # port cut: no wrench, integrator frozen
    else:
        integ = 0.0
    cs[S_INTEG] = integ
    cs[S_ALPHA] = alpha if tank_on else 1.0

    # -- eq. (27) and allocation --------------------------------------------
    Wc = W_spr + W_dmp - Wg + W_tr
    lam = out[O_LAM:O_LAM + 6]
    mask = allocate_into(M, M_inv, alloc_w, sp[P_LAM_MIN], sp[P_LAM_MAX], Wc, lam)
    cmd = out[O_CMD:O_CMD + 6]
    thrust_to_command(lam, sp[P_LAM_MAX], sp[P_CURVE_K], cmd)

    # -- rotor lag model: mean delivered thrust over the coming period ------
    lam_del = cs[S_LAMDEL:S_LAMDEL + 6]
    c, k = rotor_lag(sp[P_TAU_M], Ts)
    lam_mean = np.empty(6)
    for i in range(6):
        lam_mean[i] = lam[i] + (lam_del[i] - lam[i]) * k
        lam_del[i] = lam[i] + (lam_del[i] - lam[i]) * c
    Wdel = mv(M, lam_mean)
    cs[S_WCMEAN:S_WCMEAN + 6] = Wdel
    # What the tank port really exchanges over the coming period: everything
    # the rotors deliver beyond the passive impedance law -- the tracking
    # wrench, and also what saturation and rotor lag add or take away, so that
    # neither can inject energy behind the tank's back.
    for i in range(6):
        cs[S_WPORT + i] = Wdel[i] - (W_spr[i] + W_dmp[i] - Wg[i])

    # -- remember what the next step books ----------------------------------
    cs[S_PHAT:S_PHAT + 6] = P_hat
    cs[S_MOMPREV:S_MOMPREV + 6] = P
    cs[S_TPREV:S_TPREV + 6] = T
    cs[S_PPREV:S_PPREV + 3] = p
    cs[S_RPREV:S_RPREV + 9] = R.reshape(9)
    cs[S_WDMP:S_WDMP + 6] = W_dmp
    cs[S_DGPREV:S_DGPREV + 6] = dg
    cs[S_ET] = E

    kin = 0.5 * (T[0] * P[0] + T[1] * P[1] + T[2] * P[2] + T[3] * P[3] + T[4] * P[4] + T[5] * P[5])
    out[O_WC:O_WC + 6] = Wc
    out[O_WSPR:O_WSPR + 6] = W_spr
    out[O_WDMP:O_WDMP + 6] = W_dmp
    out[O_WTR:O_WTR + 6] = W_tr
    out[O_WHAT:O_WHAT + 6] = W_hat
    out[O_SAT] = float(mask)
    out[O_HCL] = kin + H_spr
    out[O_HSPR] = H_spr
    out[O_HOBS] = observer_energy(P_hat, Ko)
    out[O_ET] = E
    out[O_ALPHA] = cs[S_ALPHA]
    out[O_BETA] = beta
    out[O_D1] = D1
    out[O_D2] = D2
    out[O_FEST] = f_est
    out[O_FERR] = err
    out[O_INTEG] = integ
    out[O_E1] = E1
    out[O_E2] = E2
    out[O_REFHELD] = ref_held
    out[O_HREF] = h_ref
    out[O_UNBOOKED] = cs[S_UNBOOKED]
    out[O_TRSCALE] = scale
    out[O_FCMD] = f_cmd


# ---------------------------------------------------------------------------
# Python facade: built once from the validated Config, then one cheap call
# per period.

class Controller:
    """The energy-tank-based wrench/impedance controller of the paper.

    ``step(x, ref)`` takes the 13-float measured state (pos NED m, quat
    w,x,y,z, vel NED m/s, omega FRD rad/s) and the R_* reference vector and
    returns the O_* output vector (a view that the next call overwrites:
    copy what you keep).
    """

    def __init__(self, cfg, rate_hz: float | None = None, rotors_spinning: bool = True):
        from ..airframe import Airframe
        from .spring import co_stiffness
        from ..config import as_matrix
        v, c, tr, tk = cfg.vehicle, cfg.controller, cfg.tracking, cfg.tank
        self.rate_hz = float(rate_hz or c.rate_hz)
        self.Ts = 1.0 / self.rate_hz
        self.airframe = Airframe.from_params(v.tilt_deg, v.arm_length_m, v.drag_ratio_m, v.spin,
                                             v.rotor_max_thrust_N, v.thrust_curve_k,
                                             c.allocation_weights, v.rotor_min_thrust_N)
        self.J = np.diag(np.asarray(v.inertia_kg_m2, float))
        self.r_tip = np.asarray(v.tool_offset_m, float)
        self.Kt = as_matrix(c.stiffness_translational_N_m)
        self.KR = as_matrix(c.stiffness_rotational_Nm_rad)
        self.Go = co_stiffness(self.KR)
        self.Kd = np.r_[c.damping_rotational_Nms_rad, c.damping_translational_Ns_m].astype(float)
        self.Ko = np.asarray(c.observer_gain_1_s, float)
        sp = np.zeros(P_SIZE)
        sp[P_MASS] = v.mass_kg
        sp[P_G] = v.gravity_m_s2
        sp[P_TS] = self.Ts
        sp[P_TAU_M] = v.motor_time_constant_s
        sp[P_KP] = tr.kp
        sp[P_KI] = tr.ki_1_s
        sp[P_FF] = 1.0 if tr.feedforward else 0.0
        sp[P_FTR_MAX] = tr.max_force_N
        sp[P_INTEG_MAX] = tr.integrator_limit_N
        sp[P_TANK_ON] = 1.0 if tk.enabled else 0.0
        sp[P_TOPO] = TOPO_PAPER if tk.topology == "paper" else TOPO_WRENCH_ONLY
        sp[P_EMIN] = tk.min_J
        sp[P_EMAX] = tk.max_J
        sp[P_EHYS] = tk.hysteresis_J
        sp[P_ETA1] = tk.eta1
        sp[P_ETA2] = tk.eta2
        sp[P_SAFETY] = tk.safety_factor
        sp[P_REF_TANK] = 1.0 if tk.reference_moves_through_tank else 0.0
        sp[P_LAM_MIN] = v.rotor_min_thrust_N
        sp[P_LAM_MAX] = v.rotor_max_thrust_N
        sp[P_CURVE_K] = v.thrust_curve_k
        sp[P_ET0] = tk.initial_J
        sp[P_CONTACT_N] = tr.contact_threshold_N
        sp[P_HEADROOM] = tr.rotor_headroom
        sp[P_LATENCY] = c.state_latency_s
        sp[P_FSLEW] = tr.force_slew_N_s
        sp[P_BOOK_TC] = tk.booking_time_constant_s
        sp[P_TARE_TC] = tr.tare_time_constant_s
        sp[P_PUSH_V] = tr.max_push_speed_m_s
        sp[P_DROP] = tr.contact_drop_rate_N_s
        sp[P_SUPERVISOR] = 1.0 if tr.contact_supervisor else 0.0
        self.sp = sp
        self.state = np.zeros(S_SIZE)
        self.out = np.zeros(O_SIZE)
        self.tank_enabled = bool(tk.enabled)
        self.topology = tk.topology
        self.reset(rotors_spinning)

    def reset(self, rotors_spinning: bool = True) -> None:
        """Start afresh; ``rotors_spinning`` says whether the rotors hold the
        vehicle's weight at the first step (False for a vehicle on the ground)."""
        controller_reset(self.state, self.sp, rotors_spinning)

    def step(self, x: np.ndarray, ref: np.ndarray) -> np.ndarray:
        a = self.airframe
        controller_step(self.state, x, ref, self.sp, self.J, self.r_tip, self.Kt, self.Go, self.Kd,
                        self.Ko, a.M, a.M_inv, a.weights, self.out)
        return self.out

    @property
    def command_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """The command frame the controller accepted (position NED, R)."""
        s = self.state
        return s[S_PC:S_PC + 3].copy(), s[S_RC:S_RC + 9].reshape(3, 3).copy()
