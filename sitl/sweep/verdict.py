"""The verdict of one sweep run, from the physics' truth (the TRUTH rows the
controller never reads) and the summary of SPEC.md.

Four questions, each with a stated bound:

passive
    ``passivity.max_generation_J <= passivity.tolerance_J`` of the summary
    (flight_logs/summary.py): the largest rise of the excess
    ``H_a(t) - H_a(0) - int P_env`` (truth) over *any* interval [t0, t1]
    (not only from t = 0, where what the approach dissipated, ~0.4 J on
    contact-10s, is a margin that hides later generation), against a fixed
    tolerance that never depends on the flight's output: 1 mJ with an exact
    state (the numerical floor is ~1e-6 J: float32 ODOMETRY, RK4 at 1 kHz),
    plus, with a noisy fused state, the booking-error bound of
    :func:`flight_logs.summary.passivity_tolerance_J` (5 sigma at each end
    of the interval of the tank's displacement error times the mission's
    largest force).  The excess from t = 0 is reported beside it
    (``max_energy_excess_J``, ``passive_from_t0``), not judged.

stable (bounded, not diverging)
    every truth sample finite; the CoM inside a box of +-BOX_M around the
    contact point and above GROUND_CLEARANCE_M; the body never upside down
    (its down axis keeps a positive component along gravity); the contact
    force below ``F_BOUND_N`` at all times and below ``F_SETTLED_N`` over
    the last SAT_WINDOW_S; rotor saturation not permanent
    (in the last SAT_WINDOW_S some period where the rotors delivered the
    commanded wrench W_c: :func:`allocation_deficit`); the vehicle not
    running away at the end (speed below V_FINAL_M_S over the last second).

tank within [E^-, E^+]
    with the tank on, the tank energy (outputs tank.energy_J) stays in [tank.min_J, tank.max_J] (to
    1e-9 J); without tank the question does not arise (True).

final contact force error
    mean of (true normal force - commanded) over the last FINAL_WINDOW_S,
    reported, not judged (an infeasible force command is an error by design).
"""
from __future__ import annotations

import math

import numpy as np

from flight_logs.summary import contact_events, energy_excess, max_generation

from offboard.airframe import allocation_matrix
from offboard.control.records import all_finite, wrench6
from sitl.inproc import SimResult
from sitl.sweep.statics import common_gain_reason, common_gain_statics, contact_statics, statics_reason

BOX_M = 2.0               # m, half-size of the box around the contact point
GROUND_CLEARANCE_M = 0.2  # m, CoM above the ground plane (feet are 0.12 m below it)
# Contact force bounds.  Settled: 6 rotors at 16 N push with at most 96 N
# quasi-statically, so more than F_SETTLED_N over the last SAT_WINDOW_S is a
# bouncing/hammering cycle, not a push.  Peak: a commanded approach (< 0.5 m/s)
# of the 1.6 kg vehicle on the stiffest wall (1e5 N/m) peaks at
# v sqrt(k m) < 200 N; above F_BOUND_N the loop has thrown the vehicle at it.
F_BOUND_N = 300.0         # N
F_SETTLED_N = 100.0       # N
SAT_WINDOW_S = 2.0        # s
DEFICIT_N = 0.5           # N, allocation force residual that counts as saturated (3 % of the weight)
DEFICIT_NM = 0.05         # N m, allocation torque residual that counts as saturated
V_FINAL_M_S = 1.0         # m/s
FINAL_WINDOW_S = 1.0      # s
TANK_EPS_J = 1e-9


def _quat_down_z(q: np.ndarray) -> np.ndarray:
    """R[2, 2] (body down axis . NED down) for quaternions (w, x, y, z)."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    n = w * w + x * x + y * y + z * z
    return 1.0 - 2.0 * (x * x + y * y) / n


def allocation_deficit(cfg, out: np.ndarray) -> np.ndarray:
    """Per period: did the rotors miss the commanded wrench W_c (a bound of
    the allocation was active and cost more than DEFICIT_NM torque or
    DEFICIT_N force)?  A rotor resting exactly at a bound while W_c is met
    is not a deficit."""
    v = cfg.vehicle
    M = allocation_matrix(math.radians(v.tilt_deg), v.arm_length_m, v.drag_ratio_m, np.asarray(v.spin, float))
    r = out["rotors"]["thrust_N"] @ M.T - wrench6(out["wrench"]["command"])
    return ((np.linalg.norm(r[:, :3], axis=1) > DEFICIT_NM) | (np.linalg.norm(r[:, 3:], axis=1) > DEFICIT_N)) \
        & (out["rotors"]["saturation"] != 0.0)


def judge(res: SimResult) -> dict:
    """Verdict and metrics of one run (plain floats/bools: JSON-ready)."""
    rec, cfg, sc = res.record, res.cfg, res.scenario
    t = rec.view("t")
    tr = rec.view("truth")
    out = rec.view("out")
    ref = rec.view("ref")
    Ts = float(t[1] - t[0]) if t.size > 1 else 1.0
    st, contact = tr["state"], tr["contact"]
    p0 = np.asarray(sc.walls[sc.contact_wall].point_m, float) if sc.walls else st["position"][0]

    finite = all_finite(tr)
    pos = st["position"]
    fn = np.nan_to_num(contact["normal_force_N"], nan=np.inf)
    box_dev = float(np.nanmax(np.abs(pos - p0))) if finite else math.inf
    # a scenario that starts on its feet is judged from the lift-off on
    air = np.flatnonzero(-pos[:, 2] >= GROUND_CLEARANCE_M) if finite and sc.initial.on_ground else np.array([0])
    min_clear = float(-np.nanmax(pos[air[0]:, 2])) if finite and air.size else -math.inf
    down = _quat_down_z(st["q"]) if finite else np.array([-1.0])
    f_peak = float(np.max(fn))
    f_late = float(np.max(fn[t >= t[-1] - SAT_WINDOW_S]))
    late = t >= t[-1] - SAT_WINDOW_S
    deficit = allocation_deficit(cfg, out)
    sat_late = float(np.mean(deficit[late]))
    fin = t >= t[-1] - FINAL_WINDOW_S
    speed = np.linalg.norm(st["velocity"][fin], axis=1)
    v_final = float(np.max(speed)) if finite else math.inf
    checks = {
        "finite": finite,
        "in_box": finite and box_dev <= BOX_M and min_clear >= GROUND_CLEARANCE_M,
        "upright": finite and bool(np.min(down) > 0.0),
        "force_bounded": f_peak <= F_BOUND_N and f_late <= F_SETTLED_N,
        "saturation_not_permanent": sat_late < 1.0,
        "not_running_away": v_final <= V_FINAL_M_S,
    }
    stable = all(checks.values())

    pa = res.summary["passivity"]
    throughput = float(np.sum(np.abs(contact["env_power_W"])) * Ts)
    tol = float(pa["tolerance_J"])
    excess = float(pa["max_energy_excess_J"])
    gen, g0, g1 = max_generation(energy_excess(tr["energy"]["storage_J"], contact["env_energy_J"]))
    passive = bool(np.isfinite(gen) and gen <= tol)
    made, lost, regained = contact_events(t, contact["normal_force_N"])

    E = out["tank"]["energy_J"]
    tank_on = bool(cfg.tank.enabled)
    if tank_on:
        tank_ok = bool(np.all(np.isfinite(E)) and E.min() >= cfg.tank.min_J - TANK_EPS_J
                       and E.max() <= cfg.tank.max_J + TANK_EPS_J)
    else:
        tank_ok = True

    # the worst tracking phase's RMS force error (the summary's, after each phase's first second)
    trk = [p["force_rms_error_N"] for p in res.summary["phases"]
           if p.get("force_rms_error_N") is not None]
    f_cmd = np.where(ref["tracking"] > 0.5, ref["force_cmd_N"], 0.0)
    err = contact["normal_force_N"][fin] - f_cmd[fin]
    statics = contact_statics(cfg, sc)
    return {
        "ok": bool(passive and stable and tank_ok),
        # the push physically possible at the commanded attitude (true vehicle, rotor limits)?
        "feasible": statics["feasible"],
        "statics": statics,
        # the rotors' common thrust gain: what free flight can and cannot tell of it
        "common_gain": common_gain_statics(cfg, sc),
        "passive": passive,
        "stable": stable,
        "tank_ok": tank_ok,
        "checks": checks,
        "passive_every_interval": passive,     # the verdict itself now (kept for readers of the old key)
        "passive_from_t0": bool(np.isfinite(excess) and excess <= tol),
        "contact_made": made,
        "contact_lost": lost,
        "contact_regained": regained,
        "max_energy_excess_J": excess,
        "max_generation_J": gen,
        "max_generation_t0_s": float(t[g0]),
        "max_generation_t1_s": float(t[g1]),
        "passive_tol_J": tol,
        "active_generation_s": float(pa["active_generation_s"]),
        "final_energy_excess_J": float(pa["final_energy_excess_J"]),
        "port_throughput_J": throughput,
        "tank_min_J": float(np.min(E)),
        "tank_max_J": float(np.max(E)),
        "tank_final_J": float(E[-1]),
        "final_force_error_N": float(np.mean(err)) if finite else math.nan,
        "final_force_rms_error_N": float(np.sqrt(np.mean(err * err))) if finite else math.nan,
        "tracking_rms_error_N": (max(float(x) for x in trk) if trk and finite else None),
        "final_force_cmd_N": float(np.mean(f_cmd[fin])),
        "peak_force_N": f_peak if math.isfinite(f_peak) else math.inf,
        "late_peak_force_N": f_late if math.isfinite(f_late) else math.inf,
        "max_box_deviation_m": box_dev,
        "min_down_axis": float(np.min(down)),
        "saturated_fraction": float(res.summary["saturation"]["fraction_of_steps"]),
        "saturated_fraction_late": sat_late,
        "final_speed_m_s": v_final,
    }


def failed_checks(v: dict) -> list[str]:
    """Short names of what failed, for tables and file headers."""
    out = []
    if not v["passive"]:
        out.append(f"active (generation {v['max_generation_J']:.3g} J over "
                   f"{v['max_generation_t0_s']:.2f}-{v['max_generation_t1_s']:.2f} s > {v['passive_tol_J']:.3g} J)")
    if not v["stable"]:
        out.append("unstable: " + ", ".join(k for k, ok in v["checks"].items() if not ok))
    if not v["tank_ok"]:
        out.append(f"tank left [E-, E+] (min {v['tank_min_J']:.3g} J, max {v['tank_max_J']:.3g} J)")
    if v.get("tracks") is False:
        rms = v.get("tracking_rms_error_N")
        out.append("tracking RMS error " + ("n/a" if rms is None else f"{rms:.3g} N") + " above the spec's bound")
        if v.get("statics"):
            out.append(statics_reason(v["statics"]))
        if v.get("common_gain"):
            out.append(common_gain_reason(v["common_gain"]))
    return out
