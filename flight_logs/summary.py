"""The flight summary of SPEC.md, computed from a flight's time series.

Pure (numpy only): ``hexa sim`` computes it from the flight it just flew and
``hexa log report`` from the log, with this same function, so the two agree.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# rate of excess growth that counts as active generation, judged over
# ACTIVE_WINDOW_S so that the sample-to-sample jitter of a noisy fused state
# is not mistaken for generation (integration noise of a passive loop stays
# far below it)
ACTIVE_POWER_W = 1e-3
ACTIVE_WINDOW_S = 0.1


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
    sat: np.ndarray           # saturation bitmask


def _rms(x) -> float | None:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else None


def energy_excess(storage, env_energy) -> np.ndarray:
    """H_a(t) - H_a(0) - int_0^t P_env: <= 0 (up to integration error) means passive."""
    return (np.asarray(storage) - storage[0]) - (np.asarray(env_energy) - env_energy[0])


def active_generation(excess, dt: float) -> np.ndarray:
    """Per sample: is the energy excess rising (active generation)?  Judged
    over ACTIVE_WINDOW_S: the sample ends a window over which the excess grew
    faster than ACTIVE_POWER_W."""
    ex = np.asarray(excess, float)
    w = max(1, int(round(ACTIVE_WINDOW_S / dt))) if dt > 0 else 1
    out = np.zeros(ex.size, bool)
    if ex.size > w:
        out[w:] = (ex[w:] - ex[:-w]) > ACTIVE_POWER_W * w * dt
    return out


def summarize(s: Series, *, tank_enabled: bool, meta: dict) -> dict:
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
        phases.append(entry)
    ex = energy_excess(s.storage, s.env_energy)
    rising = active_generation(ex, dt)
    out = dict(meta)
    out["phases"] = phases
    out["passivity"] = {"max_energy_excess_J": float(np.max(ex)) if ex.size else 0.0,
                        "active_generation_s": float(np.count_nonzero(rising) * dt),
                        "final_energy_excess_J": float(ex[-1]) if ex.size else 0.0}
    tank = np.asarray(s.tank, float)
    out["tank"] = {"enabled": bool(tank_enabled),
                   "min_J": float(np.min(tank)), "max_J": float(np.max(tank)),
                   "final_J": float(tank[-1])}
    sat = np.asarray(s.sat)
    out["saturation"] = {"fraction_of_steps": float(np.count_nonzero(sat) / max(1, sat.size))}
    return out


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
        lines.append(f"{p['name']:<12}{p['t0']:>7.2f}{p['t1']:>7.2f}{num(p.get('force_cmd_mean_N'), '{:.2f}'):>9}"
                     f"{num(p.get('force_true_mean_N'), '{:.2f}'):>9}{num(p.get('force_rms_error_N')):>11}"
                     f"{num(p.get('estimate_rms_error_N')):>11}")
    pa, tk = summary["passivity"], summary["tank"]
    lines += ["",
              f"passivity  max energy excess {pa['max_energy_excess_J']:+.4f} J   active generation {pa['active_generation_s']:.2f} s"
              + ("   PASSIVE" if pa['max_energy_excess_J'] <= 1e-3 else "   ACTIVE"),
              f"tank       {'on' if tk['enabled'] else 'off'}   min {tk['min_J']:.2f} J   max {tk['max_J']:.2f} J   final {tk['final_J']:.2f} J",
              f"saturation {100 * summary['saturation']['fraction_of_steps']:.1f} % of steps"]
    if summary.get("log_path"):
        lines.append(f"log        {summary['log_path']}")
    return "\n".join(lines)
