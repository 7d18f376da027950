"""What happened in a logged flight, as text and as the paper's figures.

``report_text`` prints the same table as ``hexa sim`` (the summary is
recomputed from the log with the same ``summarize``) plus what the log
knows about itself; ``write_figures`` draws, with matplotlib's Agg backend:

* ``<stem>_force.png``  -- normal force: actual (sim truth), observer
  estimate, command, phases shaded (paper Figs. 3 and 5), and the errors;
* ``<stem>_energy.png`` -- storage H_a - H_a(0) against the energy the
  environment injected, and their difference with the regions where it
  rises (active generation) shaded (Fig. 4); simulation logs only;
* ``<stem>_tank.png``   -- tank energy E_t with E- and E+ (Fig. 6), the
  periods with the port cut (alpha = 0) shaded;
* ``<stem>_rotors.png`` -- allocated rotor thrusts against their limits,
  saturated periods shaded.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from flight_logs.reader import LoggedFlight

__all__ = ["report_text", "compare_summaries", "write_figures", "list_flights"]


# ---------------------------------------------------------------------------
# text

def compare_summaries(recomputed: dict, recorded: dict, rel: float = 1e-9) -> list[str]:
    """Where the summary recomputed from the log differs from the one the
    flight printed (wall-clock and path keys aside)."""
    skip = {"wall_time_s", "real_time_factor", "log_path", "keys_from_flight_summary"}
    out: list[str] = []

    def walk(a, b, path):
        if isinstance(a, dict) and isinstance(b, dict):
            for k in sorted(set(a) | set(b), key=str):
                if not path and k in skip:
                    continue
                walk(a.get(k), b.get(k), f"{path}.{k}" if path else str(k))
        elif isinstance(a, list) and isinstance(b, list):
            if len(a) != len(b):
                out.append(f"{path}: {len(a)} entries in the log, {len(b)} in the flight's summary")
            for i, (x, y) in enumerate(zip(a, b)):
                walk(x, y, f"{path}[{i}]")
        elif isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
            fa, fb = float(a), float(b)
            if not (fa == fb or (math.isnan(fa) and math.isnan(fb))
                    or abs(fa - fb) <= rel * max(abs(fa), abs(fb))):
                out.append(f"{path}: {fa!r} from the log, {fb!r} in the flight's summary")
        elif a != b:
            out.append(f"{path}: {a!r} from the log, {b!r} in the flight's summary")

    walk(recomputed, recorded, "")
    return out


def _table(summary: dict) -> str:
    from flight_logs.summary import format_table
    pa = summary["passivity"]
    if pa.get("max_generation_J") is not None:
        return format_table(summary)
    # a real flight: no environment truth, so no passivity figure
    lines = format_table(summary).splitlines()
    out = []
    for ln in lines:
        if ln.startswith("passivity"):
            out.append("passivity  n/a (needs the environment's power: simulation logs only)")
        elif not ln.startswith("           excess from t=0"):
            out.append(ln)
    return "\n".join(out)


def report_text(flight: LoggedFlight, summary: dict) -> str:
    info = flight.info
    lines = [f"flight     {info.get('start_time_utc', '?')}  {info.get('sys_name', '?')} "
             f"{info.get('sw_version', '')} ({str(info.get('ver_sw', ''))[:12]})  {info.get('ver_hw', '')}",
             f"scenario   {flight.scenario_name}: {flight.scenario.description}".rstrip(": "),
             f"tank       {'on, topology ' + flight.cfg.tank.topology if flight.cfg.tank.enabled else 'off'}"
             f"   E- {flight.cfg.tank.min_J:g} J   E+ {flight.cfg.tank.max_J:g} J"
             f"   E0 {flight.cfg.tank.initial_J:g} J",
             ""]
    lines.append(_table(summary))
    events = [m for m in flight.messages if not m[2].startswith("phase ")]
    if events:
        lines += ["", f"events     {len(events)}"]
        for t, level, text in events[:20]:
            lines.append(f"  {t:9.3f} s  {level:<8} {text}")
        if len(events) > 20:
            lines.append(f"  ... {len(events) - 20} more ('hexa log export' lists them all)")
    if flight.recorded_summary is not None:
        diffs = compare_summaries(summary, flight.recorded_summary)
        lines.append("")
        if diffs:
            lines.append(f"check      DIFFERS from the summary the flight printed ({len(diffs)}):")
            lines += [f"  {d}" for d in diffs[:10]]
        else:
            lines.append("check      recomputed from the log data: same figures as the flight's summary")
    return "\n".join(lines)


# ---------------------------------------------------------------------------
# figures

def _phase_spans(t, phase, dt):
    idx = np.flatnonzero(np.diff(phase)) + 1
    starts = np.r_[0, idx]
    ends = np.r_[idx, len(t)]
    for a, b in zip(starts, ends):
        yield float(t[a]), float(t[b] if b < len(t) else t[-1] + dt), int(phase[a])


def _shade_phases(ax, flight: LoggedFlight, label: bool):
    from matplotlib.transforms import blended_transform_factory
    rec = flight.record
    t, phase = rec.view("t"), rec.view("phase")
    dt = 1.0 / flight.rate_hz
    names = flight.phase_names + ["exit"]     # the loop's exit hold after the scenario
    tr = blended_transform_factory(ax.transData, ax.transAxes)
    for j, (t0, t1, k) in enumerate(_phase_spans(t, phase, dt)):
        ax.axvspan(t0, t1, color="0.90" if j % 2 else "0.96", zorder=0, lw=0)
        if label:
            name = names[k] if 0 <= k < len(names) else f"#{k}"
            ax.text(0.5 * (t0 + t1), 1.01, f"{k + 1}: {name}", transform=tr, ha="center",
                    va="bottom", fontsize=8, color="0.3")
    ax.set_xlim(float(t[0]), float(t[-1] + dt))


def _shade_mask(ax, t, mask, dt, color, label):
    """Shade the time intervals where ``mask`` is true (one legend entry)."""
    if not np.any(mask):
        return
    edges = np.diff(np.r_[0, mask.astype(np.int8), 0])
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    for j, (a, b) in enumerate(zip(starts, ends)):
        ax.axvspan(t[a], t[b - 1] + dt, color=color, alpha=0.35, lw=0, zorder=1,
                   label=label if j == 0 else None)


def _new(nrows, title, height=5.5):
    from matplotlib.figure import Figure   # no pyplot: Agg canvas, no GUI, thread-safe
    fig = Figure(figsize=(10, height), dpi=110, layout="constrained")
    axes = fig.subplots(nrows, 1, sharex=True, squeeze=False)[:, 0]
    fig.suptitle(title, fontsize=11)
    return fig, axes


def _force_figure(flight: LoggedFlight):
    from offboard.control.controller import O_FEST, R_FCMD, R_TRACK
    from sitl.world import TR_FN
    rec = flight.record
    t = rec.view("t")
    track = rec.view("ref")[:, R_TRACK] > 0.5
    f_cmd = np.where(track, rec.view("ref")[:, R_FCMD], np.nan)
    f_est = rec.view("out")[:, O_FEST]
    f_true = rec.view("truth")[:, TR_FN] if flight.sim_truth else None
    fig, (ax, ax2) = _new(2, f"Normal force on the surface - {flight.scenario_name}")
    for a in (ax, ax2):
        _shade_phases(a, flight, label=a is ax)
    if f_true is not None:
        ax.plot(t, f_true, color="k", lw=1.3, label="actual (sim truth)")
    ax.plot(t, f_est, color="tab:blue", lw=1.1, label="observer estimate")
    ax.plot(t, f_cmd, color="tab:red", lw=1.2, ls="--", label="command")
    ax.set_ylabel("force [N]")
    ax.legend(loc="lower right", fontsize=8, framealpha=0.9)
    ax.grid(alpha=0.3)
    if f_true is not None:
        ax2.plot(t, f_true - f_cmd, color="k", lw=1.0, label="actual - command (tracking error)")
        ax2.plot(t, f_est - f_true, color="tab:blue", lw=1.0, label="estimate - actual (observer error)")
    else:
        ax2.plot(t, f_est - f_cmd, color="tab:blue", lw=1.0, label="estimate - command")
    ax2.axhline(0, color="0.5", lw=0.8)
    ax2.set_ylabel("error [N]")
    ax2.set_xlabel("flight time [s]")
    ax2.legend(loc="lower right", fontsize=8, framealpha=0.9)
    ax2.grid(alpha=0.3)
    return fig


def _energy_figure(flight: LoggedFlight):
    from flight_logs.summary import active_generation, energy_excess, passivity_tolerance_J
    from sitl.world import TR_EENV, TR_STORAGE
    rec = flight.record
    t = rec.view("t")
    dt = 1.0 / flight.rate_hz
    storage, env = rec.view("truth")[:, TR_STORAGE], rec.view("truth")[:, TR_EENV]
    ex = energy_excess(storage, env)
    # the very mask the summary counts (generation above the verdict's tolerance)
    rising = active_generation(ex, passivity_tolerance_J(flight.cfg, flight.scenario))
    topo = flight.cfg.tank.topology if flight.cfg.tank.enabled else "no tank"
    fig, (ax, ax2) = _new(2, f"Energies (storage H_a of eq. 39, {topo}) - {flight.scenario_name}")
    for a in (ax, ax2):
        _shade_phases(a, flight, label=a is ax)
        _shade_mask(a, t, rising, dt, "tab:red", "active generation" if a is ax2 else None)
    ax.plot(t, storage - storage[0], color="tab:green", lw=1.3, label="H_a(t) - H_a(0)")
    ax.plot(t, env - env[0], color="tab:purple", lw=1.3, ls="--", label="energy injected by the environment")
    ax.set_ylabel("energy [J]")
    ax.legend(loc="best", fontsize=8, framealpha=0.9)
    ax.grid(alpha=0.3)
    ax2.plot(t, ex, color="k", lw=1.2, label="excess: H_a - H_a(0) - injected (<= 0: passive)")
    ax2.axhline(0, color="0.5", lw=0.8)
    ax2.set_ylabel("excess [J]")
    ax2.set_xlabel("flight time [s]")
    ax2.legend(loc="best", fontsize=8, framealpha=0.9)
    ax2.grid(alpha=0.3)
    return fig


def _tank_figure(flight: LoggedFlight):
    from offboard.control.controller import O_ALPHA, O_ET
    rec = flight.record
    t = rec.view("t")
    dt = 1.0 / flight.rate_hz
    tk = flight.cfg.tank
    E = rec.view("out")[:, O_ET]
    state = "" if tk.enabled else " (tank disabled)"
    fig, (ax,) = _new(1, f"Energy tank{state} - {flight.scenario_name}", height=4.2)
    _shade_phases(ax, flight, label=True)
    if tk.enabled:
        _shade_mask(ax, t, rec.view("out")[:, O_ALPHA] < 0.5, dt, "tab:red", "port cut (alpha = 0)")
    ax.plot(t, E, color="tab:blue", lw=1.4, label="E_t")
    ax.axhline(tk.min_J, color="tab:red", ls="--", lw=1.0, label=f"E- = {tk.min_J:g} J")
    ax.axhline(tk.max_J, color="tab:green", ls="--", lw=1.0, label=f"E+ = {tk.max_J:g} J")
    # zoom on E_t (its changes are the story, Fig. 6); a limit far off is noted, not drawn to scale
    lo, hi = float(np.nanmin(E)), float(np.nanmax(E))
    span = max(hi - lo, 2.0)
    y0, y1 = lo - 0.3 * span, hi + 0.3 * span
    if tk.min_J >= lo - 3 * span:
        y0 = min(y0, tk.min_J - 0.1 * span)
    if tk.max_J <= hi + 3 * span:
        y1 = max(y1, tk.max_J + 0.1 * span)
    ax.set_ylim(y0, y1)
    for v, where in ((tk.min_J, "below"), (tk.max_J, "above")):
        if not y0 <= v <= y1:
            for ln in ax.get_lines():
                if ln.get_label().endswith(f"{v:g} J"):
                    ln.set_label(f"{ln.get_label()} (off scale, {where})")
    ax.set_ylabel("tank energy [J]")
    ax.set_xlabel("flight time [s]")
    ax.legend(loc="best", fontsize=8, framealpha=0.9)
    ax.grid(alpha=0.3)
    return fig


def _rotors_figure(flight: LoggedFlight):
    from offboard.control.controller import O_LAM, O_SAT
    rec = flight.record
    t = rec.view("t")
    dt = 1.0 / flight.rate_hz
    v = flight.cfg.vehicle
    lam = rec.view("out")[:, O_LAM:O_LAM + 6]
    # the summary's saturation: the allocation saturated, or a rotor held at
    # a limit (the tracking limiter parks one at 0 N without the allocation
    # saturating)
    from flight_logs.summary import AT_BOUND_N
    sat = (rec.view("out")[:, O_SAT] != 0) | np.any((lam <= v.rotor_min_thrust_N + AT_BOUND_N)
                                                     | (lam >= v.rotor_max_thrust_N - AT_BOUND_N), axis=1)
    fig, (ax,) = _new(1, f"Rotor thrusts (allocated) - {flight.scenario_name}", height=4.6)
    _shade_phases(ax, flight, label=True)
    _shade_mask(ax, t, sat, dt, "tab:orange", "a rotor at a limit")
    for i in range(6):
        ax.plot(t, lam[:, i], lw=1.0, label=f"rotor {i + 1}")
    ax.axhline(v.rotor_max_thrust_N, color="k", ls="--", lw=1.0, label=f"limits {v.rotor_min_thrust_N:g} / {v.rotor_max_thrust_N:g} N")
    ax.axhline(v.rotor_min_thrust_N, color="k", ls="--", lw=1.0)
    ax.set_ylim(v.rotor_min_thrust_N - 0.05 * v.rotor_max_thrust_N, 1.22 * v.rotor_max_thrust_N)
    ax.set_ylabel("thrust [N]")
    ax.set_xlabel("flight time [s]")
    ax.legend(loc="upper right", fontsize=8, ncol=4, framealpha=0.9)
    ax.grid(alpha=0.3)
    return fig


def write_figures(flight: LoggedFlight, out_dir: str | Path) -> list[Path]:
    """Write the PNGs into ``out_dir`` (created); returns their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stem = Path(flight.path).stem
    makers = [("force", _force_figure), ("tank", _tank_figure), ("rotors", _rotors_figure)]
    if flight.sim_truth:
        makers.insert(1, ("energy", _energy_figure))
    paths = []
    for name, make in makers:
        fig = make(flight)
        p = out / f"{stem}_{name}.png"
        fig.savefig(p)
        paths.append(p)
    return paths


# ---------------------------------------------------------------------------
# list

def list_flights(directory: str | Path) -> list[dict]:
    """One entry per ``*.ulg`` in ``directory`` (sorted by name, i.e. start
    time): file, scenario, duration_s, result (passive/active/n/a), tank_min_J,
    closed; unreadable files have an ``error``."""
    from flight_logs.reader import LogError, read_flight, summary_from_log
    from flight_logs.summary import passive_label
    rows = []
    for p in sorted(Path(directory).glob("*.ulg")):
        row = {"file": p.name}
        try:
            f = read_flight(p)
            s = summary_from_log(f)
            label = passive_label(s["passivity"])
            row.update(scenario=f.scenario_name, duration_s=f.duration_s,
                       result="n/a" if label is None else label.lower(),
                       max_generation_J=s["passivity"]["max_generation_J"],
                       tank_min_J=s["tank"]["min_J"] if f.cfg.tank.enabled else None,
                       closed=f.closed, transport=f.info.get("transport"))
        except LogError as e:
            row["error"] = str(e).split(": ", 1)[-1]
        rows.append(row)
    return rows
