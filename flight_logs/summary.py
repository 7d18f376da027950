"""The flight summary of SPEC.md, computed from a flight's time series.

Pure (numpy only): ``hexa sim`` computes it from the flight it just flew and
``hexa log report`` from the log, with this same function, so the two agree.

Passivity verdict
-----------------
The excess ``e(t) = H_a(t) - H_a(0) - int_0^t P_env`` (storage of eq. 39 for
the topology in use, environment power from the plant's truth) must not
rise over *any* interval: the verdict is ``max_generation_J``, the largest
``e(t1) - e(t0)`` over ``t0 <= t1`` (one running-minimum pass), judged
against a fixed tolerance (:func:`passivity_tolerance_J`):

- exact fused state: ``PASSIVE_TOL_J`` = 1 mJ.  The floor it covers is
  numerical (float32 ODOMETRY, RK4 at 1 kHz): ~1e-6 J on a 30 s flight.
- noisy fused state: 1 mJ + ``NOISE_SIGMAS`` x 2 x F_ref x sigma_book.
  The tank books its port from the *measured* displacement, so E_t carries
  the booking's displacement error e(t) times the port wrench; that error
  is stationary (the booking is pulled to the fused pose, it cannot drift),
  so over an interval the storage can read up to F (e(t1) - e(t0)).
  sigma_book is the stationary std of e for the configured noise model
  (:func:`booking_error_std`, exact for the Gauss-Markov errors of
  ``sitl/physics/sensors.py``; translation and the tool lever times the
  attitude error, combined), F_ref the largest force the *mission* commands
  (an input, not the flight's output) plus ``NOISE_FLOOR_FORCE_N`` for the
  impedance law's own noise terms (damper, spring, gravity compensation:
  1.5 mJ measured on paper-sim without tracking, 30 s and 300 s alike), and
  5 sigma at each end of the interval.  paper-experiment: sigma_book =
  0.94 mm, F_ref = 9 N -> 86 mJ; measured 24 mJ (32 s) and 33 mJ (300 s).

``active_generation_s`` is consistent with it: the time during which the
excess stands more than the tolerance above its lowest earlier value (some
interval ending then generated more than the tolerance).  PASSIVE is
printed exactly when it is 0.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

PASSIVE_TOL_J = 1e-3          # J, exact fused state
NOISE_SIGMAS = 5.0            # at each end of an interval
NOISE_FLOOR_FORCE_N = 1.0     # N, the impedance law's own noise terms, as if through the port
AT_BOUND_N = 1e-6             # N, a rotor this close to its limit counts as saturated
# J: the physical bound's numerical tolerance.  The port energy from truth
# (true rotor thrusts with their exact lag mean, trapezoid of the true twist)
# and the tank's booking agree to <= 0.5 mJ over every built-in tank
# scenario at 100 and 250 Hz.
PHYSICAL_TOL_J = 2e-3


@dataclass
class Series:
    """Per control period, what the summary needs (SI units)."""
    t: np.ndarray             # s
    phase: np.ndarray         # int index into phase_names
    phase_names: list
    tracking: np.ndarray      # bool
    f_cmd: np.ndarray         # N, commanded normal force
    f_true: np.ndarray        # N, plant truth along the contact normal
    f_est: np.ndarray         # N, observer estimate along the contact normal
    storage: np.ndarray       # J, H_a of eq. (39) for the topology in use (truth state)
    env_energy: np.ndarray    # J, integral of P_env (truth)
    tank: np.ndarray          # J, E_t
    sat: np.ndarray           # saturation bitmask of the allocation
    alpha: np.ndarray | None = None      # tank gate alpha (0/1)
    tracking_on: np.ndarray | None = None  # bool: the tracking wrench was applied (after supervisor and gate)
    lam: np.ndarray | None = None        # N, (n, 6) allocated rotor thrusts
    lam_limits: tuple = (0.0, math.inf)  # N, rotor min / max thrust
    unbooked: np.ndarray | None = None   # J, cumulative port energy the tank could not pay
    port_work: np.ndarray | None = None  # J, cumulative energy the active ports delivered (truth twist)
    tank_budget: np.ndarray | None = None  # J, E_t(0) - E^- + credited so far (the bound on port_work)


def _rms(x) -> float | None:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else None


def energy_excess(storage, env_energy) -> np.ndarray:
    """H_a(t) - H_a(0) - int_0^t P_env: <= 0 (up to integration error) means passive."""
    return (np.asarray(storage) - storage[0]) - (np.asarray(env_energy) - env_energy[0])


def generation(excess) -> np.ndarray:
    """Per sample: the largest rise of the excess over an interval ending
    there, e(t) - min_{t0 <= t} e(t0) (>= 0; J)."""
    ex = np.asarray(excess, float)
    if ex.size == 0:
        return ex
    return ex - np.minimum.accumulate(ex)


def max_generation(excess) -> tuple[float, int, int]:
    """Largest rise of the excess over any interval [t0, t1] (J) and the
    sample indices (i0, i1): a passive loop generates no energy over *any*
    interval, not only from t = 0 (where what the approach dissipated is a
    margin that hides later generation).  inf for a non-finite series."""
    ex = np.asarray(excess, float)
    if ex.size == 0:
        return 0.0, 0, 0
    if not np.all(np.isfinite(ex)):
        return math.inf, 0, 0
    rise = generation(ex)
    i1 = int(np.argmax(rise))
    i0 = int(np.argmin(ex[:i1 + 1]))
    return float(rise[i1]), i0, i1


def active_generation(excess, tolerance_J: float = PASSIVE_TOL_J) -> np.ndarray:
    """Per sample: has some interval ending here generated more than the
    tolerance?  (The mask the summary counts and the energy figure shades:
    it is empty exactly when the flight is PASSIVE.)"""
    ex = np.asarray(excess, float)
    with np.errstate(invalid="ignore"):
        return ~(generation(ex) <= tolerance_J)


CONTACT_N = 0.2               # N, true normal force that counts as contact
CONTACT_GAP_S = 0.05          # s, contact counts as lost after this long without force


def contact_events(t, f_true) -> tuple[bool, bool, bool]:
    """From the plant's truth: was contact made (f > CONTACT_N), then lost
    (no force for CONTACT_GAP_S), then regained (f > CONTACT_N again)?"""
    t = np.asarray(t, float)
    on = np.nan_to_num(np.asarray(f_true, float)) > CONTACT_N
    if not np.any(on):
        return False, False, False
    first = int(np.argmax(on))
    free = np.nan_to_num(np.asarray(f_true, float)) <= 0.0
    dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    w = max(1, int(round(CONTACT_GAP_S / dt)))
    # a run of w free samples after the first contact
    run = np.convolve(free[first:].astype(int), np.ones(w, int), "valid") >= w
    if not np.any(run):
        return True, False, False
    lost_at = first + int(np.argmax(run)) + w
    return True, True, bool(np.any(on[lost_at:]))


def booking_error_std(pos_sigma: float, vel_sigma: float, corr_time_s: float, rate_hz: float,
                      booking_tc_s: float) -> float:
    """Stationary std (m, or rad) of the tank's booked displacement minus the
    true one, per axis, for Gauss-Markov pose and rate errors (std, common
    correlation time) sampled at ``rate_hz`` and the controller's booking
    (trapezoid of the rate, pulled to the pose difference with time
    constant ``booking_tc_s``).  The booked displacement telescopes to
    pose(t) - pose(0) - D(t), D the drift filter's state, so the error is
    e = n_p - D with D = (1 - kc) (D + dn_p - Ts (n_v + n_v') / 2): a linear
    system whose stationary covariance is computed exactly."""
    if pos_sigma == 0.0 and vel_sigma == 0.0:
        return 0.0
    Ts = 1.0 / rate_hz
    a = math.exp(-Ts / corr_time_s)
    b = math.sqrt(1.0 - a * a)
    kc = min(1.0, Ts / booking_tc_s)
    g = 1.0 - kc
    A = np.array([[a, 0.0, 0.0], [0.0, a, 0.0], [g * (a - 1.0), -g * 0.5 * Ts * (1.0 + a), g]])
    B = np.array([[1.0, 0.0], [0.0, 1.0], [g, -g * 0.5 * Ts]])
    Q = B @ np.diag([(b * pos_sigma) ** 2, (b * vel_sigma) ** 2]) @ B.T
    # discrete Lyapunov P = A P A^T + Q, by doubling (A is stable: a, g < 1)
    P, Ak = Q.copy(), A.copy()
    for _ in range(64):
        P = P + Ak @ P @ Ak.T
        Ak = Ak @ Ak
        if np.max(np.abs(Ak)) < 1e-16:
            break
    c = np.array([1.0, 0.0, -1.0])
    return float(math.sqrt(max(0.0, c @ P @ c)))


def noise_tolerance_J(force_ref_N: float, sigma_trans_m: float, sigma_rot_rad: float, lever_m: float) -> float:
    """What a noisy state may make the storage read as generation over any
    interval (J): NOISE_SIGMAS at each end of the interval of the booking
    error, for a port force ``force_ref_N`` at the tool (``lever_m`` from the
    CoM, so the torque's share reads the attitude error)."""
    s = math.hypot(sigma_trans_m, lever_m * sigma_rot_rad)
    return 2.0 * NOISE_SIGMAS * (force_ref_N + NOISE_FLOOR_FORCE_N) * s


def mission_force_ref_N(scenario) -> float:
    """Largest normal force the scenario's phases command (N): force_N plus
    the sinusoid's amplitude, or the largest step."""
    f = 0.0
    for ph in scenario.phases:
        if not ph.tracking:
            continue
        f = max(f, ph.force_N + ph.force_amp_N, *(s[1] for s in ph.force_steps_N)) if ph.force_steps_N \
            else max(f, ph.force_N + ph.force_amp_N)
    return float(f)


def passivity_tolerance_J(cfg, scenario) -> float:
    """The fixed tolerance of the passivity verdict for a config and scenario
    (never from the flight's output): PASSIVE_TOL_J with an exact state,
    plus :func:`noise_tolerance_J` with a noisy one."""
    sen = cfg.sensor
    if not sen.enabled:
        return PASSIVE_TOL_J
    rate = cfg.controller.rate_hz
    if sen.rate_hz > 0:
        rate = min(rate, sen.rate_hz)       # held estimates: the error moves at the stream rate
    tc = cfg.tank.booking_time_constant_s
    st = booking_error_std(sen.pos_noise_m, sen.vel_noise_m_s, sen.correlation_time_s, rate, tc)
    sr = booking_error_std(sen.att_noise_rad, sen.gyro_noise_rad_s, sen.correlation_time_s, rate, tc)
    lever = float(np.linalg.norm(np.asarray(cfg.vehicle.tool_offset_m, float)))
    return PASSIVE_TOL_J + noise_tolerance_J(mission_force_ref_N(scenario), st, sr, lever)


def _saturation(s: Series) -> dict:
    """Allocation saturation (bitmask) and rotors held at a limit by the
    tracking limiter (which scales the tracking wrench so that a rotor sits
    exactly at its bound without the allocation saturating)."""
    sat = np.asarray(s.sat) != 0
    n = max(1, sat.size)
    out = {"allocation_fraction": float(np.count_nonzero(sat) / n)}
    at = np.zeros(sat.size, bool)
    if s.lam is not None and len(s.lam):
        lam = np.asarray(s.lam, float)
        lo, hi = s.lam_limits
        low = lam <= lo + AT_BOUND_N
        at = np.any(low | (lam >= hi - AT_BOUND_N), axis=1)
        out["rotor_at_min_fraction"] = float(np.count_nonzero(np.any(low, axis=1)) / n)
        dt = float(np.median(np.diff(s.t))) if len(s.t) > 1 else 0.0
        out["rotor_at_min_s"] = [round(float(np.count_nonzero(low[:, i]) * dt), 6) for i in range(lam.shape[1])]
    out["fraction_of_steps"] = float(np.count_nonzero(sat | at) / n)
    return out


def _tank(s: Series, tank_enabled: bool, dt: float) -> dict:
    tank = np.asarray(s.tank, float)
    out = {"enabled": bool(tank_enabled), "min_J": float(np.min(tank)), "max_J": float(np.max(tank)),
           "final_J": float(tank[-1])}
    if s.alpha is not None and tank_enabled:
        cut = (np.asarray(s.alpha) < 0.5) & np.asarray(s.tracking, bool)
        out["tracking_cut_s"] = float(np.count_nonzero(cut) * dt)
        out["first_cut_t_s"] = float(s.t[np.argmax(cut)]) if np.any(cut) else None
        # the task needed more than its budget: the mission asked for tracking
        # the tank would not pay for, and it was still cut at the end
        out["budget_exhausted"] = bool(np.any(cut))
        out["cut_at_end"] = bool(cut[-1]) if cut.size else False
    if s.unbooked is not None and len(s.unbooked):
        out["unbooked_J"] = float(np.asarray(s.unbooked)[-1])
    return out


def _physical(s: Series) -> dict | None:
    """Energy the active ports delivered to the physical world (port wrench .
    TRUE twist, integrated) against the tank's budget."""
    if s.port_work is None or len(s.port_work) == 0:
        return None
    w = np.asarray(s.port_work, float)
    out = {"port_energy_J": float(w[-1]), "port_energy_max_J": float(np.max(w))}
    if s.tank_budget is not None:
        b = np.asarray(s.tank_budget, float)
        out["budget_J"] = float(b[-1])
        out["max_over_budget_J"] = float(np.max(w - b))
        out["tolerance_J"] = PHYSICAL_TOL_J
        out["within_budget"] = bool(out["max_over_budget_J"] <= PHYSICAL_TOL_J)
    return out


def summarize(s: Series, *, tank_enabled: bool, meta: dict, tolerance_J: float = PASSIVE_TOL_J) -> dict:
    t = np.asarray(s.t, float)
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    phases = []
    for i, name in enumerate(s.phase_names):
        sel = s.phase == i
        if not np.any(sel):
            continue
        t0, t1 = float(t[sel][0]), float(t[sel][-1] + dt)
        entry = {"name": name, "t0": round(t0, 9), "t1": round(t1, 9),
                 "tracking": bool(np.any(s.tracking[sel]))}
        late = sel & (t >= t0 + 1.0)
        if entry["tracking"] and np.any(late):
            entry["force_cmd_mean_N"] = float(np.mean(s.f_cmd[late]))
            entry["force_rms_error_N"] = _rms(s.f_true[late] - s.f_cmd[late])
            entry["estimate_rms_error_N"] = _rms(s.f_est[late] - s.f_true[late])
        else:
            entry["force_cmd_mean_N"] = float(np.mean(s.f_cmd[sel]))
            entry["force_rms_error_N"] = None
            entry["estimate_rms_error_N"] = _rms(s.f_est[late] - s.f_true[late]) if np.any(late) else None
        entry["force_true_mean_N"] = float(np.mean(s.f_true[sel]))
        if s.alpha is not None and tank_enabled and entry["tracking"]:
            entry["tracking_cut_s"] = float(np.count_nonzero((np.asarray(s.alpha)[sel] < 0.5)
                                                             & np.asarray(s.tracking)[sel]) * dt)
        phases.append(entry)
    ex = energy_excess(s.storage, s.env_energy)
    gen, i0, i1 = max_generation(ex)
    rising = active_generation(ex, tolerance_J)
    out = dict(meta)
    out["phases"] = phases
    out["passivity"] = {"max_generation_J": gen,
                        "max_generation_t0_s": float(t[i0]) if t.size else 0.0,
                        "max_generation_t1_s": float(t[i1]) if t.size else 0.0,
                        "tolerance_J": float(tolerance_J),
                        "passive": bool(gen <= tolerance_J),
                        "max_energy_excess_J": float(np.max(ex)) if ex.size else 0.0,
                        "active_generation_s": float(np.count_nonzero(rising) * dt),
                        "final_energy_excess_J": float(ex[-1]) if ex.size else 0.0}
    out["tank"] = _tank(s, tank_enabled, dt)
    phys = _physical(s)
    if phys is not None:
        out["physical"] = phys
    out["saturation"] = _saturation(s)
    return out


def passive_label(passivity: dict) -> str | None:
    """'PASSIVE' / 'ACTIVE' from a summary's passivity block (None: no truth)."""
    g, tol = passivity.get("max_generation_J"), passivity.get("tolerance_J")
    if g is None:
        return None
    return "PASSIVE" if g <= (PASSIVE_TOL_J if tol is None else tol) else "ACTIVE"


def format_table(summary: dict) -> str:
    """The human table that ``hexa sim`` and ``hexa log report`` print."""
    def num(v, fmt="{:.3f}"):
        return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else fmt.format(v)
    lines = [f"scenario {summary.get('scenario')}  transport {summary.get('transport')}  "
             f"lockstep {summary.get('lockstep')}  control {num(summary.get('control_rate_hz'), '{:.0f}')} Hz",
             f"sim {num(summary.get('sim_time_s'), '{:.2f}')} s in {num(summary.get('wall_time_s'), '{:.3f}')} s wall "
             f"({num(summary.get('real_time_factor'), '{:.1f}')}x real time)", ""]
    hdr = f"{'phase':<12}{'t0':>7}{'t1':>7}{'cmd N':>9}{'true N':>9}{'rms err N':>11}{'est err N':>11}"
    lines += [hdr, "-" * len(hdr)]
    for p in summary.get("phases", []):
        cut = f"   tank cut tracking {p['tracking_cut_s']:.2f} s" if p.get("tracking_cut_s") else ""
        lines.append(f"{p['name']:<12}{p['t0']:>7.2f}{p['t1']:>7.2f}{num(p.get('force_cmd_mean_N'), '{:.2f}'):>9}"
                     f"{num(p.get('force_true_mean_N'), '{:.2f}'):>9}{num(p.get('force_rms_error_N')):>11}"
                     f"{num(p.get('estimate_rms_error_N')):>11}{cut}")
    pa, tk = summary["passivity"], summary["tank"]
    lines += ["",
              f"passivity  max generation {num(pa.get('max_generation_J'), '{:+.4f}')} J over any interval"
              f" (worst {num(pa.get('max_generation_t0_s'), '{:.2f}')}-{num(pa.get('max_generation_t1_s'), '{:.2f}')} s,"
              f" tolerance {num(pa.get('tolerance_J'), '{:.4f}')} J)   {passive_label(pa)}",
              f"           excess from t=0 {num(pa.get('max_energy_excess_J'), '{:+.4f}')} J"
              f"   active generation {num(pa.get('active_generation_s'), '{:.2f}')} s (generation above tolerance)",
              f"tank       {'on' if tk['enabled'] else 'off'}   min {tk['min_J']:.2f} J   max {tk['max_J']:.2f} J   final {tk['final_J']:.2f} J"]
    if tk.get("budget_exhausted"):
        lines.append(f"           BUDGET SPENT: the tank cut tracking for {tk['tracking_cut_s']:.2f} s "
                     f"from t = {tk['first_cut_t_s']:.2f} s" + (" (still cut at the end)" if tk.get("cut_at_end") else ""))
    if tk.get("unbooked_J"):
        lines.append(f"           unbooked {tk['unbooked_J']:.4f} J (port energy the tank could not pay: saturation/lag at E-)")
    ph = summary.get("physical")
    if ph:
        line = f"physical   active ports delivered {ph['port_energy_J']:+.3f} J (true twist; peak {ph['port_energy_max_J']:+.3f} J)"
        lines.append(line)
        if "budget_J" in ph:
            lines.append(f"           budget E0 - E- + credited {ph['budget_J']:.3f} J{'' if tk['enabled'] else ' (had there been a tank)'}"
                         f"   worst over budget {ph['max_over_budget_J']:+.4f} J   "
                         + ("WITHIN BUDGET" if ph["within_budget"] else "OVER BUDGET"))
    sat = summary["saturation"]
    extra = f"   (a rotor at 0 N {100 * sat['rotor_at_min_fraction']:.1f} %)" if "rotor_at_min_fraction" in sat else ""
    lines.append(f"saturation {100 * sat['fraction_of_steps']:.1f} % of steps (allocation or a rotor at a limit){extra}")
    if summary.get("log_path"):
        lines.append(f"log        {summary['log_path']}")
    return "\n".join(lines)
