"""Is a run's push physically possible?  The statics of the TRUE vehicle
(mass, CoM, rotor thrust factors, battery sag, steady wind: the scenario's
[plant]) holding the commanded attitude still against the wall with the
largest commanded normal force, with the actual rotor limits.

The allocation matrix is square, so the rotor thrusts that hold a given
attitude and push are unique, whatever the controller does: if one of them
lies outside [rotor_min, rotor_max x factor x sag], no controller can push
that force at that attitude.  Such a run is outside the envelope of the
operator's attitude, and a sweep reports it apart (``hexa sweep``'s
"feasible" line).  Not counted: wall friction (the controller does not
command it), gusts, accelerations.  Harness-side: it reads the plant's
truth, which the flight stack never sees.

Beside the commanded attitude, the smallest TILT of the body away from it
(roll/pitch in the body frame, the tool tip a frictionless point contact:
the wall's force stays along its normal, the weight along NED down) at
which the same push is feasible: how far the vehicle would have to give
attitude for the force (``tilt_deg``; 0 when feasible as commanded, None
when no tilt up to MAX_TILT_DEG is)."""
from __future__ import annotations

import math

import numpy as np

from offboard.airframe import allocation_matrix
from offboard.flight import true_vehicle
from offboard.geometry import euler_to_rot
from sitl.physics.vehicle import rotor_factors

#: N, slack on the rotor limits (a thrust this close to a limit counts as inside)
LIMIT_EPS_N = 1e-6
#: deg, the largest tilt from the commanded attitude the search looks at
MAX_TILT_DEG = 10.0
#: deg, grid step of the tilt search (then refined to a tenth of it around the best)
TILT_STEP_DEG = 0.25


def peak_force_N(ph) -> float:
    """The largest normal force a tracking phase commands (N)."""
    f = [float(ph.force_N) + abs(float(ph.force_amp_N))]
    f += [float(v) for _, v in (ph.force_steps_N or [])]
    return max(f)


def contact_statics(cfg, sc) -> dict:
    """For the scenario's tracking phases: the true rotor thrusts (N) that
    hold the commanded attitude still with the phase's peak force on the
    contact wall, and whether every one is within the true rotor's limits.
    ``feasible`` is None when nothing is tracked."""
    v = true_vehicle(cfg, sc)
    M = allocation_matrix(math.radians(v.tilt_deg), v.arm_length_m, v.drag_ratio_m, np.asarray(v.spin, float))
    k = rotor_factors(v)
    sag = max(0.0, 1.0 - v.battery_sag_per_min / 60.0 * float(sc.duration_s))   # the flight's weakest moment
    lam_hi = v.rotor_max_thrust_N * k * sag
    lam_lo = float(v.rotor_min_thrust_N)
    com = np.asarray(v.com_offset_m, float)
    r_tip = np.asarray(v.tool_offset_m, float)
    wind = np.asarray(v.wind_m_s, float)
    f_drag_ned = v.drag_coefficient_N_s2_m2 * np.linalg.norm(wind) * wind      # at rest in steady wind, at O
    worst = None
    for ph in sc.phases:
        if not ph.tracking:
            continue
        F = peak_force_N(ph)
        R = euler_to_rot(*np.radians(ph.command_rpy_deg))
        d = np.asarray(ph.direction, float)
        weight = v.mass_kg * v.gravity_m_s2
        lam = tilted_thrusts(M, R, weight, F, d, com, r_tip, f_drag_ned, 0.0, 0.0)[0]    # as commanded
        below = lam_lo - lam
        above = lam - lam_hi
        viol = np.maximum(below, above)
        j = int(np.argmax(viol))
        row = {"phase": ph.name, "force_N": F, "thrust_N": [float(x) for x in lam],
               "feasible": bool(np.all(viol <= LIMIT_EPS_N)), "worst_rotor": j + 1,
               "worst_thrust_N": float(lam[j]), "worst_limit_N": float(lam_lo if below[j] >= above[j] else lam_hi[j])}
        if row["feasible"]:
            row.update(tilt_deg=0.0, tilt_roll_pitch_deg=[0.0, 0.0], tilt_thrust_N=row["thrust_N"])
        else:
            row.update(smallest_feasible_tilt(M, R, weight, F, d, com, r_tip, f_drag_ned, lam_lo, lam_hi))
        if worst is None or (worst["feasible"] and not row["feasible"]) or \
                (worst["feasible"] == row["feasible"] and viol[j] > worst["_viol"]):
            worst = dict(row, _viol=float(viol[j]))
    if worst is None:
        return {"feasible": None}
    worst.pop("_viol")
    return worst


def tilted_thrusts(M, R, weight_N, F, d, com, r_tip, f_drag_ned, roll_deg, pitch_deg):
    """Rotor thrusts (N, one row per tilt) holding the body still at
    R rot_y(pitch) rot_x(roll) -- the commanded attitude R tilted in its own
    frame -- with F newtons along the wall normal d (NED) at the tool tip,
    the weight and the steady drag."""
    roll = np.radians(np.asarray(roll_deg, float).reshape(-1))
    pitch = np.radians(np.asarray(pitch_deg, float).reshape(-1))
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    n = roll.shape[0]
    T = np.zeros((n, 3, 3))                     # rot_y(pitch) @ rot_x(roll)
    T[:, 0, 0], T[:, 0, 1], T[:, 0, 2] = cp, sp * sr, sp * cr
    T[:, 1, 1], T[:, 1, 2] = cr, -sr
    T[:, 2, 0], T[:, 2, 1], T[:, 2, 2] = -sp, cp * sr, cp * cr
    Rt = np.einsum("ij,njk->nik", R, T)         # body -> NED, tilted
    to_body = lambda w: np.einsum("nji,j->ni", Rt, np.asarray(w, float))   # R^T w
    f_g = to_body([0.0, 0.0, weight_N])
    f_c = -F * to_body(np.asarray(d, float) / np.linalg.norm(d))
    f_d = to_body(f_drag_ned)
    tau = np.cross(com, f_g) + np.cross(r_tip, f_c)
    rhs = -np.concatenate([tau, f_g + f_c + f_d], axis=1)
    return np.linalg.solve(M, rhs.T).T


def _tilt_angle_deg(roll_deg, pitch_deg):
    """deg, the angle of the rotation rot_y(pitch) rot_x(roll)."""
    c = np.cos(np.radians(roll_deg)) * np.cos(np.radians(pitch_deg))
    return np.degrees(np.arccos(np.clip((c + np.cos(np.radians(roll_deg)) + np.cos(np.radians(pitch_deg)) - 1.0) / 2.0, -1.0, 1.0)))


def smallest_feasible_tilt(M, R, weight_N, F, d, com, r_tip, f_drag_ned, lam_lo, lam_hi) -> dict:
    """The smallest tilt (deg) from the commanded attitude at which the push
    is feasible, searched on a roll/pitch grid (TILT_STEP_DEG, up to
    MAX_TILT_DEG) and refined around the best point; None when none is."""
    def search(r0, p0, half, step):
        g = np.arange(-half, half + 0.5 * step, step)
        rr, pp = np.meshgrid(r0 + g, p0 + g, indexing="ij")
        rr, pp = rr.reshape(-1), pp.reshape(-1)
        lam = tilted_thrusts(M, R, weight_N, F, d, com, r_tip, f_drag_ned, rr, pp)
        ok = np.all((lam >= lam_lo - LIMIT_EPS_N) & (lam <= lam_hi + LIMIT_EPS_N), axis=1)
        ang = _tilt_angle_deg(rr, pp)
        ok &= ang <= MAX_TILT_DEG + 1e-9
        if not ok.any():
            return None
        k = int(np.argmin(np.where(ok, ang, np.inf)))
        return float(ang[k]), float(rr[k]), float(pp[k]), lam[k]
    best = search(0.0, 0.0, MAX_TILT_DEG, TILT_STEP_DEG)
    if best is None:
        return {"tilt_deg": None, "tilt_roll_pitch_deg": None, "tilt_thrust_N": None}
    fine = search(best[1], best[2], TILT_STEP_DEG, TILT_STEP_DEG / 10.0)
    if fine is not None and fine[0] < best[0]:
        best = fine
    return {"tilt_deg": best[0], "tilt_roll_pitch_deg": [best[1], best[2]],
            "tilt_thrust_N": [float(x) for x in best[3]]}


def statics_reason(st: dict) -> str:
    """One line: why a run is outside (or inside) the statics' envelope."""
    if st.get("feasible") is None:
        return "no tracking phase"
    at = f"holding the commanded attitude against the wall at {st['force_N']:.3g} N ({st['phase']})"
    if st["feasible"]:
        return f"feasible by statics: {at} every rotor within its limits (lowest margin rotor {st['worst_rotor']} at {st['worst_thrust_N']:.2f} N)"
    side = "at least" if st["worst_thrust_N"] < st["worst_limit_N"] else "at most"
    tilt = st.get("tilt_deg")
    if tilt is None:
        at_tilt = f"; no tilt up to {MAX_TILT_DEG:g} deg makes it feasible"
    else:
        r, p = st["tilt_roll_pitch_deg"]
        at_tilt = f"; feasible tilted {tilt:.2f} deg from it (roll {r:+.2f}, pitch {p:+.2f} deg)"
    return (f"infeasible by statics (true mass, CoM, rotor factors, sag, wind): {at} rotor {st['worst_rotor']} "
            f"would need {st['worst_thrust_N']:+.2f} N, it can give {side} {st['worst_limit_N']:.2f} N{at_tilt}")


#: relative difference below which a true quantity counts as the model's own
REFERENCE_EPS = 1e-9


def common_gain_statics(cfg, sc) -> dict:
    """What free flight can tell of the rotors' common thrust gain.  With
    only the fused pose and twist, a vehicle whose mass, inertia and rotor
    gains are all k x the model's flies every free manoeuvre exactly as the
    model does (m a = s F - m g, J alpha = s tau: every term scales by k), so
    free flight reads only gain/mass (translation) and gain/inertia
    (rotation, the yaw); the gain itself needs one of them known.  From the
    true vehicle against the controller's model: the rotors' common gain
    (their median over the thrust curve, at full battery), the mass and yaw
    inertia ratios, whether a reference is exact (``observable``), and the
    gain the identification in use leaves unread -- the median prior
    assumes the median rotor is on its curve; the inertia-referenced fit
    (``controller.thrust_scale_common_from_inertia``) reads gain x J_model /
    J_true -- with the push error it predicts at the peak force."""
    v = true_vehicle(cfg, sc)
    m = cfg.vehicle
    g = float(np.median(rotor_factors(v)))
    mr = float(v.mass_kg) / float(m.mass_kg)
    jr = float(v.inertia_kg_m2[2]) / float(m.inertia_kg_m2[2])
    by_inertia = bool(cfg.controller.thrust_scale_common_from_inertia)
    left = jr if by_inertia else g
    f = max((peak_force_N(ph) for ph in sc.phases if ph.tracking), default=0.0)
    return {"gain": g, "mass_ratio": mr, "inertia_ratio": jr,
            "observable": bool(abs(jr - 1.0) <= REFERENCE_EPS or abs(mr - 1.0) <= REFERENCE_EPS),
            "estimator": "inertia" if by_inertia else "median prior", "gain_left": left,
            "force_N": f, "push_error_N": (left - 1.0) * f}


def common_gain_reason(cg: dict) -> str:
    """One line: the common thrust gain a run's free flight leaves unread."""
    obs = ("observable against the inertia (the yaw; mass off by x{:.3f})".format(cg["mass_ratio"])
           if abs(cg["inertia_ratio"] - 1.0) <= REFERENCE_EPS else
           "observable against the mass" if cg["observable"] else
           "unobservable by free flight (mass x{:.3f} and inertia x{:.3f} both off the model: only gain/mass and "
           "gain/inertia show)".format(cg["mass_ratio"], cg["inertia_ratio"]))
    return (f"common thrust gain {cg['gain']:.3f} (median rotor over its curve), {obs}; the identification in use "
            f"({cg['estimator']}) leaves x{cg['gain_left']:.3f}: {cg['push_error_N']:+.2f} N at {cg['force_N']:.3g} N")
