"""The controller's data, named: one numpy structured dtype per record, as the
paper groups them -- measured state, reference, parameters (scalars and the
vehicle model), controller state, outputs.

numba compiles field access on these records at array speed
(``state.p_hat[i]``, ``out.tank.energy_J = E``), so the hot path keeps its
names.  The same declarations serve the in-process loop, the flight record
(one structured array per record), the flight log (its topics and fields are
derived from these names: :mod:`offboard.flightlog.topics`) and telemetry.
Adding a field here adds it to the log.

Frames: inertial NED, body FRD; twists ``(omega, v)`` and wrenches
``(tau, f)`` in body coordinates unless said otherwise; ``W_int`` is the
wrench the UAV applies *on* the environment (ERRATA).  Everything is float64
in memory; the dtype of a field may carry a hint for the log only
(``metadata={"log": ...}``, read by :mod:`flight_logs.layout`): logged as
double by default (the summary or a bit-exact replay needs it), as float
(PX4's habit) or as uint8 (flags and bitmasks).
"""
from __future__ import annotations

import functools

import numpy as np

#: a float64 logged as double (the default)
F8 = np.dtype("f8")
#: a float64 logged as float32: a figure, not an input of the summary or the replay
F4 = np.dtype("f8", metadata={"log": "float"})
#: a 0/1 flag or a small bitmask held as float64, logged as uint8
FLAG = np.dtype("f8", metadata={"log": "uint8_t"})

#: a wrench (tau, f) in the log's split: torque and force as two 3-vectors
WRENCH = np.dtype([
    ("torque", F4, 3),     # N m, body FRD
    ("force", F4, 3),      # N, body FRD
], align=True)

#: the same, logged as doubles (the summary's physical bound reads them: log = flight)
WRENCH8 = np.dtype([
    ("torque", F8, 3),     # N m, body FRD
    ("force", F8, 3),      # N, body FRD
], align=True)

#: What the controller reads each period: the fused state (ODOMETRY).
MEASURED = np.dtype([
    ("position", F8, 3),           # m, CoM, NED
    ("q", F8, 4),                  # 1, attitude quaternion w, x, y, z (body FRD -> NED), R = R_B^I of eq. (6)
    ("velocity", F8, 3),           # m/s, CoM, NED (v = R^T xi_dot, eq. 6, after rotation to FRD)
    ("angular_velocity", F8, 3),   # rad/s, body FRD (omega of the twist T, eq. 6)
], align=True)

#: What the mission asks of the controller each period.
REFERENCE = np.dtype([
    ("tracking", FLAG),                 # 1: wrench tracking (22) on
    ("tare", FLAG),                     # 1: the tool is surely free: learn the estimate's bias
    ("force_cmd_N", F8),                # N, commanded normal force on the environment (W_cmd of eq. 22)
    ("direction", F8, 3),               # 1, pushing direction into the surface, NED unit vector
    ("command_position", F8, 3),        # m, desired command frame C position, NED (H_C of eq. 12)
    ("command_rotation", F8, (3, 3)),   # 1, desired command frame C attitude R_C^I (logged row-major)
], align=True)

#: Scalar parameters, from the validated Config (offboard/config.py).
PARAMETERS = np.dtype([
    ("mass_kg", F8),                  # kg, model mass m (eq. 5)
    ("gravity_m_s2", F8),             # m/s^2, g along +z NED
    ("Ts_s", F8),                     # s, control period
    ("motor_tau_s", F8),              # s, rotor first-order lag time constant
    ("kp", F8),                       # 1, PI proportional gain (22)
    ("ki_1_s", F8),                   # 1/s, PI integral gain (22)
    ("feedforward", FLAG),            # 1: the command is fed forward inside the port
    ("tracking_max_N", F8),           # N, bound on the tracking force
    ("integrator_max_N", F8),         # N, bound on the PI integrator
    ("tank_on", FLAG),                # 1: energy tank (34)-(37) on
    ("paper_topology", FLAG),         # 1: observer port omega_2 through the tank too (paper), 0: wrench only
    ("E_min_J", F8),                  # J, tank lower bound E^- (36)
    ("E_max_J", F8),                  # J, tank upper bound E^+ (35)
    ("E_hysteresis_J", F8),           # J, hysteresis of the port gate alpha (36)
    ("eta1", F8),                     # 1, share of the damper dissipation D1 refilling the tank (34)
    ("eta2", F8),                     # 1, share of the observer dissipation D2 refilling the tank (34)
    ("safety_factor", F8),            # 1, margin on the predicted draw of the gate
    ("reference_through_tank", FLAG), # 1: a command-frame move is paid by the tank (or held)
    ("rotor_min_N", F8),              # N, rotor thrust lower limit
    ("rotor_max_N", F8),              # N, rotor thrust upper limit
    ("thrust_curve_k", F8),           # 1, thrust curve shape (airframe.thrust_to_command)
    ("E0_J", F8),                     # J, initial tank energy
    ("contact_min_N", F8),            # N, estimated normal force below which the contact counts as lost
    ("rotor_headroom", F8),           # 1, share of rotor thrust kept free of the tracking wrench
    ("state_latency_s", F8),          # s, age of the fused state, predicted away
    ("predict_model", FLAG),          # 1: predict with the delivered wrenches since the sample (0: constant twist)
    ("force_slew_N_s", F8),           # N/s, force command slew limit
    ("booking_tc_s", F8),             # s, time constant pulling the port's twist-based booking to the pose
    ("tare_tc_s", F8),                # s, time constant of the free-flight estimate tare
    ("push_speed_max_m_s", F8),       # m/s, speed along the pushing direction that means 'no contact'
    ("contact_drop_N_s", F8),         # N/s, estimate drop rate that means 'contact lost'
    ("contact_supervisor", FLAG),     # 1: the contact supervisor pauses tracking on contact loss (0: only the tank bounds the port)
    ("learn_tc_s", F8),               # s, time constant of the free-flight model-error learning (0: off)
    ("learn_max_N", F8),              # N, bound of the learnt force (a larger residual is a contact: paused)
    ("learn_max_Nm", F8),             # N m, bound of the learnt torque
    ("scale_id_ridge_N2", F8),        # N^2, ridge per sample of the free-flight thrust-scale identification (0: off)
    ("scale_common_gain", F8),        # 1, gain of the in-contact common-scale correction after the identification (0: off)
    ("median_prior", FLAG),           # 1: the identified scales' common level puts the median rotor on the thrust curve
    ("drag_id", FLAG),                # 1: the identification fits a drag term linear in the body velocity
    ("yaw_common", FLAG),             # 1: the scales' common level is read from the yaw torques of the tare manoeuvre when it turned the vehicle enough
    ("yaw_min_Nm", F8),               # N m, the least RMS variation of the rotors' yaw torque for that reading
    ("inertia_common", FLAG),         # 1: the joint identification (mass and CoM columns; the common level referenced to the inertia)
    ("joint_ridge_N2", F8),           # N^2, ridge per sample on the rotor scales of the joint identification
    ("sag_id", FLAG),                 # 1: the identification includes a battery sag linear in time
    ("scale_id_common_ridge", F8),    # 1, the identification's ridge on the scales' common direction / the ridge
    ("scale_tc_s", F8),               # s, time constant of the in-contact rotor thrust-scale learning (0: off)
], align=True)

#: The vehicle model and the matrix gains, fixed shapes.
MODEL = np.dtype([
    ("J", F8, (3, 3)),          # kg m^2, inertia about the CoM, body FRD (eq. 5)
    ("J_inv", F8, (3, 3)),      # its inverse (the latency prediction and its booking)
    ("r_tip", F8, 3),           # m, end-effector E from the CoM, body FRD
    ("Kt", F8, (3, 3)),         # N/m, translational stiffness K_t (12)
    ("Go", F8, (3, 3)),         # N m, rotational co-stiffness G_o = 1/2 tr(K_R) I - K_R (ERRATA 12/13)
    ("Kd", F8, 6),              # (N m s/rad | N s/m), damper gains, twist order (15)
    ("Ko", F8, 6),              # 1/s, observer gain K_o (24)
    ("M", F8, (6, 6)),          # allocation matrix, rotor thrusts N -> body wrench (3)
    ("M_inv", F8, (6, 6)),      # its inverse
    ("alloc_w", F8, 6),         # 1, allocation weights of the box-constrained allocation
], align=True)

#: Periods of delivered wrench the latency prediction can look back (its
#: ceiling: HISTORY - 1 periods of state age).
HISTORY = 32
#: unknowns of the joint free-flight identification (controller._scale_id_joint_*):
#: constant wrench 6, rotor scale errors 6, battery sag 1, linear drag 3, mass 1, CoM 3
IDJ_N = 20

#: What the controller carries from one period to the next.
STATE = np.dtype([
    ("p_hat", F8, 6),               # observer momentum estimate P_hat (24), body FRD
    ("integrator_N", F8),           # N, PI integrator output (22)
    ("tank_J", F8),                 # J, tank energy E_t (ERRATA: in E_t, never x_t)
    ("alpha", FLAG),                # 0/1, port gate alpha of eq. (36)
    ("started", FLAG),              # 0 until the first step
    ("position_prev", F8, 3),       # m, previous (predicted) position, NED
    ("rotation_prev", F8, (3, 3)),  # 1, previous attitude R
    ("momentum_prev", F8, 6),       # previous momentum P = I T (eq. 5)
    ("damper_wrench", F8, 6),       # damper wrench (15) held over the last period
    ("port_wrench", F8, 6),         # wrench through the tank port over the last period: delivered - nominal impedance
    ("rotor_thrust", F8, 6),        # N, modelled delivered rotor thrust (first-order lag)
    ("delivered_wrench", F8, 6),    # mean delivered control wrench M lambda over the last period
    ("drift_prev", F8, 6),          # previous P~T + W_g (eq. 23)
    ("command_position", F8, 3),    # m, accepted command frame C position, NED
    ("command_rotation", F8, (3, 3)),  # 1, accepted command frame C attitude
    ("command_set", FLAG),          # 1 once a command frame was accepted
    ("unbooked_J", F8),             # J, what the tank port drew that the tank could not pay (saturation/lag at E^-)
    ("contact", FLAG),              # 1 while the estimate shows contact (contact supervisor)
    ("force_cmd_N", F8),            # N, slew-limited force command in use
    ("rotors_idle", FLAG),          # 1: the rotors start at rest (landed), 0: at hover thrust
    ("twist_prev", F8, 6),          # previous body twist T = (omega, v)
    ("booking_drift", F8, 6),       # pose-minus-twist displacement not yet booked
    ("force_bias_N", F8, 3),        # N, tared estimate bias, body-frame force
    ("force_est_prev_N", F8),       # N, previous normal force estimate
    ("learnt_torque_Nm", F8, 3),    # N m, learnt model-error torque on the UAV, body FRD
    ("learnt_force_N", F8, 3),      # N, learnt model-error force on the UAV, NED
    ("learnt_s", F8),               # s of free-flight learning so far
    ("thrust_scale_delta", F8, 6),  # 1, learnt thrust scale of each rotor minus 1 (in contact)
    ("id_n", F8),                   # samples in the free-flight thrust-scale identification
    ("id_sl", F8, 6),               # N, their sum of modelled rotor thrusts lambda
    ("id_sll", F8, (6, 6)),         # N^2, sum of lambda lambda^T
    ("id_sy", F8, 6),               # sum of the residual wrench y (estimate without W_l)
    ("id_sly", F8, 6),              # sum of lambda * (M^T y)
    ("id_done", FLAG),              # 1 once the identification was solved (at the end of the free phases)
    ("id_t", F8),                   # s, time since the controller started (the battery's age in the sag model)
    ("id_stml", F8, 6),             # sum of t M lambda (the sag column)
    ("id_stlmml", F8, 6),           # sum of t lambda * (M^T M lambda)
    ("id_sttmm", F8),               # sum of t^2 |M lambda|^2
    ("id_stmly", F8),               # sum of t (M lambda) . y
    ("id_sv", F8, 3),               # m/s, sum of the body velocity (the drag's linear term, a nuisance parameter)
    ("id_slv", F8, (6, 3)),         # sum of lambda_j v_k
    ("id_stmlv", F8, 3),            # sum of t (M lambda)_f,k v_k
    ("id_svv", F8, 3),              # sum of v_k^2
    ("id_svy", F8, 3),              # sum of v_k y_f,k
    ("id_yaw_x", F8),               # N m, the rotors' yaw torque through the observer's own first-order filter (the common level's regressor)
    ("id_yaw_n", F8),               # samples of the yaw regression
    ("id_yaw_sx", F8),              # sum of that filtered yaw torque
    ("id_yaw_sy", F8),              # sum of the estimate's yaw torque residual y_tau,z
    ("id_yaw_sxx", F8),             # sum of x^2
    ("id_yaw_sxy", F8),             # sum of x y
    ("id_yaw_stxx", F8),            # s, sum of t x^2 (when the yaw excitation happened: the sag by then is not a scale error)
    ("id_common_yaw", F8),          # 1, the scales' mean error read from the yaw torques (NaN: not enough yaw excitation)
    ("idj_phi", F8, (6, IDJ_N)),    # the joint identification's regressor through the observer's first-order filter (row i: exp(-K_o,i Ts))
    ("idj_A", F8, (IDJ_N, IDJ_N)),  # its normal matrix, sum of phi^T phi
    ("idj_b", F8, IDJ_N),           # sum of phi^T y
    ("idj_n", F8),                  # its samples
    ("idj_w_prev", F8, 3),          # rad/s, the previous period's body rate (the angular acceleration over a period)
    ("idj_w_ok", FLAG),             # 1 once idj_w_prev holds a rate
    ("idj_mass", F8),               # 1, identified (m_true - m_model) / m_true (the force rows' common level: the mass error)
    ("idj_com_m", F8, 3),           # m, identified centre of mass relative to the geometric centre, FRD
    ("idj_used", FLAG),             # 1: the scales came from the joint identification (the flight yawed enough to read it)
    ("id_scale0", F8, 6),           # 1, identified thrust scale of each rotor at t = 0
    ("id_common", F8),              # 1, common thrust-scale correction learnt in contact (tip moment) after the identification
    ("id_sag_1_s", F8),             # 1/s, identified battery sag: every scale falls by this fraction per second
    ("saturated_prev", FLAG),       # 1: the last allocation saturated or the tracking wrench was scaled
    ("wrench_history", F8, (HISTORY, 6)),  # delivered control wrench of the last HISTORY periods (ring), body
    ("history_k", F8),              # periods pushed into the ring
    ("ext_wrench_prev", F8, 6),     # the observer's last estimate of the external wrench on the UAV, body
    ("port_history", F8, (HISTORY, 6)),    # port wrench of the last HISTORY periods (ring, same index)
    ("damper_history", F8, (HISTORY, 6)),  # damper wrench of the last HISTORY periods (ring, same index)
    ("pose_meas_prev", F8, 12),     # previous measured (unpredicted) position (3) and attitude (9, row-major)
    ("twist_meas_prev", F8, 6),     # previous measured body twist
    ("twist_book_prev", F8, 6),     # previous body twist the ports were booked ahead on (the law's, corrected by the measured external wrench)
    ("booked_ahead", F8, (HISTORY, 2)),    # J, port (E1) and damper (D1) energy of each period booked ahead on the prediction (ring)
], align=True)

#: What one step produces, grouped by concern (each group is one log topic).
OUTPUTS = np.dtype([
    ("wrench", [                         # the impedance law (16), tracking (22) and eq. (27)
        ("command", WRENCH8),            # commanded control wrench W_c (27)
        ("spring", WRENCH),              # spring wrench on the body, Ad^T W_spr^E (16)
        ("damper", WRENCH),              # damper wrench (15)
        ("tracking", WRENCH8),           # tracking wrench, after the tank gate (38)
        ("force_error_N", F4),           # N, f_cmd - f_est (22, ERRATA sign)
        ("integrator_N", F4),            # N, PI integrator output
        ("tracking_scale", F4),          # 1, share of the tracking wrench the rotors could take (1: all)
        ("force_command_N", F8),         # N, force command in use after the slew limit
    ]),
    ("observer", [                       # the momentum-based wrench observer (24)-(25)
        ("wrench", WRENCH),              # estimate W_int_hat = K_o (P_hat - P) on the environment (24, ERRATA)
        ("force_normal_N", F8),          # N, estimated normal force on the environment (tared)
        ("h_obs", F4),                   # H_obs (29) (not an energy in J: ERRATA)
        ("d2_J", F4),                    # observer dissipation D2 over the last period (34)
        ("port_energy_J", F4),           # what the observer port drew from the tank over the last period (E2)
        ("contact", FLAG),               # 1 while the contact supervisor sees contact (state.contact after this step)
    ]),
    ("tank", [                           # the energy tank (34)-(37) and the controller storage
        ("energy_J", F8),                # J, tank energy E_t
        ("alpha", FLAG),                 # alpha of eq. (36): 1 port open
        ("beta", FLAG),                  # beta of eq. (35): 1 tank accepts energy
        ("d1_J", F8),                    # J, damper dissipation D1 over the last period (34)
        ("port_energy_J", F8),           # J, what the tank port (tracking + saturation/lag residual) drew (E1)
        ("ahead_J", F8),                 # J, of E1: booked ahead on the booking twist minus the ahead value it replaces (the measured booking is the rest)
        ("kept_J", F8),                  # J, of E1: what an earlier period's ahead booking overpaid against its exact booking, kept (never refunded)
        ("reference_move_J", F4),        # J, energy paid for command-frame moves this step
        ("reference_held", FLAG),        # 1: the tank could not pay a command-frame move
        ("h_cl_J", F4),                  # J, H_cl (17) from the measured state
        ("h_spr_J", F4),                 # J, H_spr (12)
        ("unbooked_J", F8),              # J, cumulative port energy the tank could not pay (0 unless rotors saturate at E^-)
    ]),
    ("rotors", [                         # allocation and what is sent to the rotors
        ("thrust_N", F4, 6),             # N, allocated rotor thrusts lambda
        ("command", F8, 6),              # 1, normalised rotor commands in [0, 1] (SET_ACTUATOR_CONTROL_TARGET)
        ("saturation", FLAG),            # bitmask of rotors held at a thrust limit (bit i: rotor i+1)
        ("thrust_scale", F4, 6),         # 1, learnt thrust per command of each rotor relative to the thrust curve
    ]),
], align=True)


def new(dtype: np.dtype, n: int | None = None) -> np.ndarray:
    """``n`` zeroed records, or (``n`` None) one record as a 0-d structured
    array: what Python code holds and hands to the compiled kernels (numba
    types a 0-d array in a fraction of a microsecond, a numpy.void scalar in
    several; the kernels take the record with ``a[()]``).  ``a["q"]`` reads
    a field as an array view, ``a["q"] = ...`` writes it."""
    return np.zeros((), dtype) if n is None else np.zeros(n, dtype)


def assign(dst, src) -> None:
    """Copy record ``src`` into record ``dst`` (same dtype).  A 0-d record is
    copied as the one element of a 1-d view: numpy's ``dst[...] = src`` on a
    0-d structured array goes field by field (3-15 us, this is 0.3 us)."""
    if dst.ndim == 0:
        dst.reshape(1)[0] = src
    else:
        dst[...] = src


def wrench6(w) -> np.ndarray:
    """WRENCH record(s) -> (tau, f) 6-vector(s), the paper's order."""
    return np.concatenate((w["torque"], w["force"]), axis=-1)


@functools.lru_cache(maxsize=None)
def _flat_f8(dt: np.dtype) -> bool:
    """Is every byte of the dtype a float64 of a (nested) field: no padding,
    no other type?  Then its arrays can be read as one float64 vector."""
    def leaves(d):
        if d.names is None:
            n = int(np.prod(d.shape)) if d.shape else 1
            return n if d.base.kind == "f" and d.base.itemsize == 8 else -(1 << 30)
        return sum(leaves(d.fields[k][0]) for k in d.names)
    return dt.names is not None and 8 * leaves(dt) == dt.itemsize


def all_finite(a) -> bool:
    """Every float of a structured record or array (nested too) is finite."""
    names = a.dtype.names
    if names is None:
        return bool(np.all(np.isfinite(a)))
    if isinstance(a, np.ndarray) and a.flags.c_contiguous and _flat_f8(a.dtype):
        return bool(np.isfinite(a.reshape(-1).view(np.float64)).all())   # one pass over the bytes
    return all(all_finite(a[name]) for name in names)
