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
from sitl.physics.vehicle import T_FN, T_PENV, X_EENV, X_LAM, X_P, X_R, X_V, X_W, kinetic_energy, plant_advance

from offboard._jit import njit
from offboard.airframe import command_to_thrust
from offboard.control.controller import controller_step
from offboard.control.records import F4, F8
from offboard.control.spring import spring_energy
from offboard.geometry import mtv, mv, quat_to_rot, rot_to_quat
from offboard.mavlink.codec import decode_odometry, encode_odometry

#: The harness's truth row, recorded beside the controller's view each period
#: (the controller never reads it; the flight stack never imports it).  Each
#: group is one ``sim_truth_<group>`` log topic.
TRUTH = np.dtype([
    ("state", [                        # the plant's true state
        # F8: the summary's physical port energy integrates them (log = flight)
        ("position", F8, 3),           # m, CoM, NED
        ("q", F8, 4),                  # 1, attitude w, x, y, z (body FRD -> NED)
        ("velocity", F8, 3),           # m/s, CoM, NED
        ("angular_velocity", F8, 3),   # rad/s, body FRD
    ]),
    ("contact", [                      # contact and the environment's port
        ("normal_force_N", F8),        # N, wall normal force along the contact normal
        ("env_power_W", F8),           # W, power the environment delivers to the vehicle (P_env)
        ("env_energy_J", F8),          # J, its integral (energy injected by the environment)
    ]),
    ("energy", [                       # energies from the true state
        ("kinetic_J", F4),             # J, true kinetic energy
        ("spring_J", F4),              # J, spring energy (12) at the true pose
        ("storage_J", F8),             # J, H_a of eq. (39) for the topology in use
    ]),
    ("rotors", [
        ("thrust_N", F8, 6),           # N, true rotor thrusts (after the motor lag; F8: the physical bound)
    ]),
], align=True)   # all float64: same layout, but numba then knows the rows are aligned


@njit
def plant_truth_into(ps, truth, q, J, dm_g, z0, r):
    """The plant's half of a truth row ``r`` (a TRUTH record; q: the plant's parameters)."""
    R = ps[X_R:X_R + 9].copy().reshape(3, 3)
    st = r.state
    st.position[:] = ps[X_P:X_P + 3]
    st.velocity[:] = ps[X_V:X_V + 3]
    st.q[:] = rot_to_quat(R)
    st.angular_velocity[:] = ps[X_W:X_W + 3]
    r.contact.normal_force_N = truth[T_FN]
    r.contact.env_power_W = truth[T_PENV]
    # a model mass error leaves a residual (conservative) gravity field: it
    # belongs to the passive environment's port
    r.contact.env_energy_J = ps[X_EENV] + dm_g * (ps[X_P + 2] - z0)
    r.energy.kinetic_J = kinetic_energy(ps, q, J)
    r.rotors.thrust_N[:] = ps[X_LAM:X_LAM + 6]


@njit
def controller_truth_into(r, cs, out, model, tank_on, paper):
    """The controller's half: spring energy at the TRUE pose w.r.t. the command
    frame the controller accepted (``cs``, a STATE record), and H_a of eq. (39)
    for the topology in use (ERRATA: without tank H_cl + H_obs, as in Fig. 4a)."""
    R = quat_to_rot(r.state.q)
    RC = cs.command_rotation.copy()
    pE = r.state.position + mv(R, model.r_tip)
    RtR = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            RtR[i, j] = RC[0, i] * R[0, j] + RC[1, i] * R[1, j] + RC[2, i] * R[2, j]
    h = spring_energy(RtR, mtv(RC, pE - cs.command_position), model.Kt, model.Go)
    r.energy.spring_J = h
    st = r.energy.kinetic_J + h
    if (not tank_on) or paper:
        st += out.observer.h_obs
    if tank_on:
        st += out.tank.energy_J
    r.energy.storage_J = st


@njit
def plant_truth_0d(ps, truth, q, J, dm_g, z0, r):
    """:func:`plant_truth_into` into a record held as a 0-d array."""
    plant_truth_into(ps, truth, q, J, dm_g, z0, r[()])


@njit
def controller_truth_0d(r, cs, out, model, tank_on, paper):
    """:func:`controller_truth_into` on records held as 0-d arrays."""
    controller_truth_into(r[()], cs[()], out[()], model[()], tank_on, paper)


@njit
def fly_periods(k0, k1, Ts, n_sub,
                state, params, model_0d, tank_on, paper,
                ss, ssp, noise,
                ps, q, Jp, Jp_inv, Mp, r_tip_p, feet, walls, ptruth, lam_max, curve_k, dm_g, z0,
                rec_t, rec_meas, rec_ref, rec_out, rec_truth):
    """Periods k0 .. k1-1 of the flight; ``rec_ref[k]`` holds period k's
    reference already, the other rows are filled here.  The controller's
    records come as 0-d arrays (Python's side)."""
    cs = state[()]
    sp = params[()]
    model = model_0d[()]
    x_meas = np.empty(13)
    fields = np.empty(13)
    cmd = np.empty(6)
    lam = np.empty(6)
    for k in range(k0, k1):
        R = ps[X_R:X_R + 9].copy().reshape(3, 3)
        sensor_sample(ss, ssp, noise[k], ps[X_P:X_P + 3], ps[X_V:X_V + 3], R, ps[X_W:X_W + 3], x_meas)
        encode_odometry(x_meas, fields)      # what crosses MAVLink, both ways
        meas = rec_meas[k]
        decode_odometry(fields, meas)
        out = rec_out[k]
        controller_step(cs, meas, rec_ref[k], sp, model, out)
        row = rec_truth[k]
        plant_truth_into(ps, ptruth, q, Jp, dm_g, z0, row)
        controller_truth_into(row, cs, out, model, tank_on, paper)
        rec_t[k] = k * Ts
        command = out.rotors.command
        for i in range(6):
            cmd[i] = np.float64(np.float32(command[i]))
        command_to_thrust(cmd, lam_max, curve_k, lam)
        plant_advance(ps, lam, n_sub, Ts / n_sub, q, Jp, Jp_inv, Mp, r_tip_p, feet, walls, ptruth)
