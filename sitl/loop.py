"""The in-process loop's hot path as one compiled kernel.

``fly_periods`` runs whole control periods -- fused state (sensor model),
the float32 round trip of ODOMETRY, the controller, the float32 rotor
commands and the thrust curve, the physics at >= 1 kHz, and the truth row --
without returning to Python, and writes every period into the flight
record's arrays.  ``run_inproc`` calls it chunk by chunk and hands the new
rows to its sinks in between, so logging and telemetry still see every row.
Each piece is the same compiled function the link path uses (the sensor
model, the ODOMETRY codec, the controller, the thrust curve, the physics, the
truth rows), so a lockstep flight over MAVLink is bit-identical.
"""
from __future__ import annotations

import numpy as np

from sitl.physics.sensors import sensor_sample
from sitl.physics.vehicle import Q_MASS, T_FN, T_PENV, X_EENV, X_LAM, X_P, X_R, X_V, X_W, kinetic_energy, plant_advance

from offboard._jit import njit
from offboard.airframe import command_to_thrust
from offboard.control.controller import O_CMD, O_ET, O_HOBS, S_PC, S_RC, controller_step
from offboard.control.spring import spring_energy
from offboard.geometry import mtv, mv, quat_to_rot, rot_to_quat
from offboard.mavlink.codec import decode_odometry, encode_odometry

# truth row layout (the controller never reads these)
TR_POS, TR_VEL, TR_QUAT, TR_W = 0, 3, 6, 10
TR_FN = 13          # wall normal force along the contact normal, N
TR_PENV = 14        # power the environment delivers, W
TR_EENV = 15        # its integral, J
TR_KE = 16          # true kinetic energy, J
TR_HSPR = 17        # spring energy at the true pose, J
TR_STORAGE = 18     # H_a for the topology in use, truth state, J
TR_LAM = 19         # 6 true rotor thrusts, N
TR_SIZE = 25


@njit
def plant_truth_into(ps, truth, mass, J, dm_g, z0, r):
    """The plant's half of a truth row."""
    R = ps[X_R:X_R + 9].copy().reshape(3, 3)
    r[TR_POS:TR_POS + 3] = ps[X_P:X_P + 3]
    r[TR_VEL:TR_VEL + 3] = ps[X_V:X_V + 3]
    r[TR_QUAT:TR_QUAT + 4] = rot_to_quat(R)
    r[TR_W:TR_W + 3] = ps[X_W:X_W + 3]
    r[TR_FN] = truth[T_FN]
    r[TR_PENV] = truth[T_PENV]
    # a model mass error leaves a residual (conservative) gravity field: it
    # belongs to the passive environment's port
    r[TR_EENV] = ps[X_EENV] + dm_g * (ps[X_P + 2] - z0)
    r[TR_KE] = kinetic_energy(ps, mass, J)
    r[TR_LAM:TR_LAM + 6] = ps[X_LAM:X_LAM + 6]


@njit
def controller_truth_into(r, cs, out, r_tip, Kt, Go, tank_on, paper):
    """The controller's half: spring energy at the TRUE pose w.r.t. the command
    frame the controller accepted, and H_a of eq. (39) for the topology in use
    (ERRATA: without tank H_cl + H_obs, as in Fig. 4a)."""
    R = quat_to_rot(r[TR_QUAT:TR_QUAT + 4])
    RC = cs[S_RC:S_RC + 9].copy().reshape(3, 3)
    pE = r[TR_POS:TR_POS + 3] + mv(R, r_tip)
    RtR = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            RtR[i, j] = RC[0, i] * R[0, j] + RC[1, i] * R[1, j] + RC[2, i] * R[2, j]
    h = spring_energy(RtR, mtv(RC, pE - cs[S_PC:S_PC + 3]), Kt, Go)
    r[TR_HSPR] = h
    st = r[TR_KE] + h
    if (not tank_on) or paper:
        st += out[O_HOBS]
    if tank_on:
        st += out[O_ET]
    r[TR_STORAGE] = st


@njit
def fly_periods(k0, k1, Ts, n_sub,
                cs, sp, J, r_tip, Kt, Go, Kd, Ko, M, M_inv, alloc_w, tank_on, paper,
                ss, ssp, noise,
                ps, q, Jp, Jp_inv, Mp, r_tip_p, feet, walls, ptruth, lam_max, curve_k, dm_g, z0,
                refs, rec_t, rec_x, rec_ref, rec_out, rec_truth):
    """Periods k0 .. k1-1 of the flight (refs[k] is period k's reference)."""
    x_meas = np.empty(13)
    fields = np.empty(13)
    x = np.empty(13)
    cmd = np.empty(6)
    lam = np.empty(6)
    for k in range(k0, k1):
        R = ps[X_R:X_R + 9].copy().reshape(3, 3)
        sensor_sample(ss, ssp, noise[k], ps[X_P:X_P + 3], ps[X_V:X_V + 3], R, ps[X_W:X_W + 3], x_meas)
        encode_odometry(x_meas, fields)      # what crosses MAVLink, both ways
        decode_odometry(fields, x)
        out = rec_out[k]
        controller_step(cs, x, refs[k], sp, J, r_tip, Kt, Go, Kd, Ko, M, M_inv, alloc_w, out)
        row = rec_truth[k]
        plant_truth_into(ps, ptruth, q[Q_MASS], Jp, dm_g, z0, row)
        controller_truth_into(row, cs, out, r_tip, Kt, Go, tank_on, paper)
        rec_t[k] = k * Ts
        rec_x[k] = x
        rec_ref[k] = refs[k]
        for i in range(6):
            cmd[i] = np.float64(np.float32(out[O_CMD + i]))
        command_to_thrust(cmd, lam_max, curve_k, lam)
        plant_advance(ps, lam, n_sub, Ts / n_sub, q, Jp, Jp_inv, Mp, r_tip_p, feet, walls, ptruth)
