"""What a sweep found: counts per group (a table) and verdicts over the swept
parameters (a PNG, matplotlib Agg)."""
from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from sitl.sweep.spec import PARAMS

VERDICT_COLOURS = {"ok": "#2ca02c", "active": "#d62728", "unstable": "#9467bd",
                   "tank out": "#ff7f0e", "error": "#000000"}


def verdict_label(v: dict) -> str:
    """One label per run, the worst first."""
    if "error" in v:
        return "error"
    if not v["stable"]:
        return "unstable"
    if not v["passive"]:
        return "active"
    if not v["tank_ok"]:
        return "tank out"
    return "ok"


def group_stats(res) -> dict:
    out = {}
    for g in res.spec.groups:
        vs = [v for c, v in zip(res.cases, res.verdicts) if c.group == g]
        good = [v for v in vs if "error" not in v]
        ex = [v["max_energy_excess_J"] for v in good]
        fe = [abs(v["final_force_error_N"]) for v in good if math.isfinite(v["final_force_error_N"])]
        out[g] = {
            "runs": len(vs),
            "ok": sum(v["ok"] for v in vs),
            "passive": sum(v["passive"] for v in vs),
            "passive_from_t0": sum(v.get("passive_from_t0", False) for v in vs),
            "contact_lost": sum(v.get("contact_lost", False) for v in vs),
            "contact_regained": sum(v.get("contact_regained", False) for v in vs),
            "stable": sum(v["stable"] for v in vs),
            "tank_ok": sum(v["tank_ok"] for v in vs),
            "errors": len(vs) - len(good),
            "max_energy_excess_J": max(ex) if ex else None,
            "max_generation_J": max((v["max_generation_J"] for v in good), default=None),
            "max_active_generation_s": max((v["active_generation_s"] for v in good), default=None),
            "median_abs_final_force_error_N": float(np.median(fe)) if fe else None,
            "p90_abs_final_force_error_N": float(np.percentile(fe, 90)) if fe else None,
        }
    return out


def format_table(res) -> str:
    st = group_stats(res)
    hdr = (f"{'group':<18}{'runs':>6}{'passive':>9}{'stable':>8}{'tank ok':>9}{'all ok':>8}"
           f"{'max gen J':>11}{'from t=0':>10}{'max excess J':>14}{'lost/regained':>15}{'|F err| med N':>15}{'p90 N':>8}")
    lines = [f"sweep {res.spec.name}: {len(res.cases)} runs ({res.spec.mode}, scenario {res.spec.scenario}) "
             f"in {res.wall_time_s:.1f} s on {res.engine} x{res.workers} "
             f"({len(res.cases) / max(res.wall_time_s, 1e-9):.1f} runs/s)",
             "passive: no generation above the fixed tolerance over any [t0, t1] (max gen J); "
             "'from t=0': the weaker SPEC excess from t = 0 within it too", "", hdr, "-" * len(hdr)]

    def num(v, fmt):
        return "-" if v is None else fmt.format(v)
    for g, s in st.items():
        tank = num(s["tank_ok"], "{:d}") if g != "no-tank" else "-"
        lines.append(f"{g:<18}{s['runs']:>6}{s['passive']:>9}{s['stable']:>8}{tank:>9}{s['ok']:>8}"
                     f"{num(s['max_generation_J'], '{:.3g}'):>11}{s['passive_from_t0']:>10}"
                     f"{num(s['max_energy_excess_J'], '{:+.3g}'):>14}"
                     f"{str(s['contact_lost']) + '/' + str(s['contact_regained']):>15}"
                     f"{num(s['median_abs_final_force_error_N'], '{:.3f}'):>15}"
                     f"{num(s['p90_abs_final_force_error_N'], '{:.2f}'):>8}")
    lines += tracking_lines(res)
    return "\n".join(lines)


def tracking_lines(res) -> list[str]:
    """With a tracking bound in the spec: how many runs meet it, the runs
    whose push is feasible by statics (true vehicle, rotor limits) apart from
    those no controller could fly at the commanded attitude."""
    bound = res.spec.max_tracking_rms_N
    if bound is None:
        return []
    out = [""]
    for g in res.spec.groups:
        vs = [v for c, v in zip(res.cases, res.verdicts) if c.group == g and "error" not in v]
        ok = [bool(v.get("tracks")) for v in vs]
        rms = [v["tracking_rms_error_N"] for v in vs if v.get("tracking_rms_error_N") is not None]
        fe = [v for v in vs if v.get("feasible")]
        inf = [v for v in vs if v.get("feasible") is False]
        med = f", median {np.median(rms):.3f} N, worst {max(rms):.3f} N" if rms else ""
        out.append(f"{g}: tracking RMS <= {bound:g} N: {sum(ok)}/{len(vs)}{med}")
        out.append(f"  feasible by statics: {sum(bool(v.get('tracks')) for v in fe)}/{len(fe)} <= {bound:g} N"
                   f"   infeasible (a rotor outside its limits at the commanded attitude and force): {len(inf)}"
                   f" ({sum(bool(v.get('tracks')) for v in inf)} of them <= {bound:g} N anyway)")
        uno = [v for v in vs if v.get("common_gain") and not v["common_gain"]["observable"]]
        if uno:
            out.append(f"  common thrust gain unobservable by free flight (mass and inertia both off the model): "
                       f"{len(uno)} ({sum(bool(v.get('tracks')) for v in uno)} of them <= {bound:g} N)")
    return out


def _axis_values(res, name):
    """Per case the value of a swept parameter (nominal where not applied)."""
    out = []
    for c in res.cases:
        v = c.values.get(name)
        if v is None and name in PARAMS:
            v = PARAMS[name].nominal
        out.append(v)
    return out


def plot_verdicts(res, path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    pairs = [p for p in res.spec.plot_pairs if any(q.name in p for q in res.spec.params)] or list(res.spec.plot_pairs)
    groups = list(res.spec.groups)
    fig, axes = plt.subplots(len(pairs), len(groups), figsize=(4.2 * len(groups), 3.6 * len(pairs)),
                             squeeze=False)
    labels = [verdict_label(v) for v in res.verdicts]
    for r, (xn, yn) in enumerate(pairs):
        xs, ys = _axis_values(res, xn), _axis_values(res, yn)
        for k, g in enumerate(groups):
            ax = axes[r][k]
            for lab, col in VERDICT_COLOURS.items():
                pts = [(x, y) for c, x, y, L in zip(res.cases, xs, ys, labels)
                       if c.group == g and L == lab and _num(x) and _num(y)]
                if pts:
                    a = np.asarray(pts, float)
                    ax.scatter(a[:, 0], a[:, 1], s=12, c=col, label=f"{lab} ({len(pts)})",
                               alpha=0.85, edgecolors="none")
            if "stiffness" in xn:
                ax.set_xscale("log")
            if "stiffness" in yn:
                ax.set_yscale("log")
            ax.set_xlabel(xn)
            ax.set_ylabel(yn)
            if r == 0:
                ax.set_title(g)
            ax.legend(fontsize=7, loc="best")
            ax.grid(alpha=0.3)
    fig.suptitle(f"sweep {res.spec.name}: verdict per run (scenario {res.spec.scenario})")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _num(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def write_json(res, path: str | Path, saved: dict | None = None) -> None:
    from sitl.sweep.report import group_stats
    from flight_logs.summary import NOISE_SIGMAS, PASSIVE_TOL_J
    from sitl.sweep.verdict import BOX_M, F_BOUND_N
    rows = res.rows()
    for r in rows:
        r["saved_as"] = str(saved[r["id"]]) if saved and r["id"] in saved else None
    doc = {"spec": dataclasses.asdict(res.spec), "engine": res.engine, "workers": res.workers,
           "wall_time_s": res.wall_time_s, "runs": len(rows),
           "thresholds": {"passive_abs_J": PASSIVE_TOL_J, "noise_sigmas": NOISE_SIGMAS, "box_m": BOX_M,
                          "force_bound_N": F_BOUND_N},
           "groups": group_stats(res), "cases": rows}
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(_plain(doc), indent=1, allow_nan=False) + "\n")


def _plain(o):
    """JSON-ready: numpy scalars to Python, tuples to lists, inf/nan to None
    (strict JSON has neither)."""
    if isinstance(o, dict):
        return {str(k): _plain(v) for k, v in o.items()}
    if isinstance(o, (list, tuple, set)):
        return [_plain(v) for v in o]
    if isinstance(o, np.generic):
        o = o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if o is None or isinstance(o, (bool, int, float, str)):
        return o
    return str(o)
