"""What happened in a flight, as the paper's figures and as a check of its
summary -- generic: plain arrays in (:class:`FigureData`), PNGs out.

``write_figures`` draws, with matplotlib's Agg backend:

* ``<stem>_force.png``  -- normal force: actual (sim truth), observer
  estimate, command, phases shaded (paper Figs. 3 and 5), and the errors;
* ``<stem>_energy.png`` -- storage H_a - H_a(0) against the energy the
  environment injected, and their difference with the regions where it
  rises (active generation) shaded (Fig. 4); simulation logs only;
* ``<stem>_tank.png``   -- tank energy E_t with E- and E+ (Fig. 6), the
  periods with the port cut (alpha = 0) shaded;
* ``<stem>_rotors.png`` -- allocated rotor thrusts against their limits,
  saturated periods shaded.

``compare_summaries`` says where a summary recomputed from a log differs
from the one the flight printed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["FigureData", "compare_summaries", "write_figures"]


@dataclass
class FigureData:
    """Per control period (SI units), what the figures draw."""
    title: str                 # the flight's name (scenario)
    rate_hz: float             # control rate
    t: np.ndarray              # s, flight time
    phase: np.ndarray          # phase index
    phase_names: list          # names of the phase indices (the loop's exit hold last)
    f_cmd: np.ndarray          # N, commanded normal force (NaN while not tracking)
    f_est: np.ndarray          # N, observer estimate
    tank: np.ndarray           # J, tank energy E_t
    port_open: np.ndarray      # bool, tank port open (alpha = 1)
    tank_enabled: bool
    tank_min_J: float          # E-
    tank_max_J: float          # E+
    thrust: np.ndarray         # N, (n, rotors) allocated thrusts
    saturated: np.ndarray      # bool, a rotor at a limit
    rotor_min_N: float
    rotor_max_N: float
    storage_label: str = ""    # what H_a is (topology)
    f_true: np.ndarray | None = None       # N, true normal force (simulation only)
    storage: np.ndarray | None = None      # J, H_a (simulation only)
    env_energy: np.ndarray | None = None   # J, energy injected by the environment (simulation only)
    passive_tol_J: float = 1e-3            # J, the passivity verdict's tolerance (generation above it is shaded)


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


# ---------------------------------------------------------------------------
# figures

def _phase_spans(t, phase, dt):
    idx = np.flatnonzero(np.diff(phase)) + 1
    starts = np.r_[0, idx]
    ends = np.r_[idx, len(t)]
    for a, b in zip(starts, ends):
        yield float(t[a]), float(t[b] if b < len(t) else t[-1] + dt), int(phase[a])


def _shade_phases(ax, d: FigureData, label: bool):
    from matplotlib.transforms import blended_transform_factory
    t, phase = d.t, d.phase
    dt = 1.0 / d.rate_hz
    names = d.phase_names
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


def _force_figure(d: FigureData):
    t, f_cmd, f_est, f_true = d.t, d.f_cmd, d.f_est, d.f_true
    fig, (ax, ax2) = _new(2, f"Normal force on the surface - {d.title}")
    for a in (ax, ax2):
        _shade_phases(a, d, label=a is ax)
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


def _energy_figure(d: FigureData):
    from flight_logs.summary import active_generation, energy_excess
    t = d.t
    dt = 1.0 / d.rate_hz
    storage, env = d.storage, d.env_energy
    ex = energy_excess(storage, env)
    rising = active_generation(ex, d.passive_tol_J)     # the very mask the summary counts
    fig, (ax, ax2) = _new(2, f"Energies (storage H_a of eq. 39, {d.storage_label}) - {d.title}")
    for a in (ax, ax2):
        _shade_phases(a, d, label=a is ax)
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


def _tank_figure(d: FigureData):
    t = d.t
    dt = 1.0 / d.rate_hz
    E = d.tank
    state = "" if d.tank_enabled else " (tank disabled)"
    fig, (ax,) = _new(1, f"Energy tank{state} - {d.title}", height=4.2)
    _shade_phases(ax, d, label=True)
    if d.tank_enabled:
        _shade_mask(ax, t, ~np.asarray(d.port_open, bool), dt, "tab:red", "port cut (alpha = 0)")
    ax.plot(t, E, color="tab:blue", lw=1.4, label="E_t")
    ax.axhline(d.tank_min_J, color="tab:red", ls="--", lw=1.0, label=f"E- = {d.tank_min_J:g} J")
    ax.axhline(d.tank_max_J, color="tab:green", ls="--", lw=1.0, label=f"E+ = {d.tank_max_J:g} J")
    # zoom on E_t (its changes are the story, Fig. 6); a limit far off is noted, not drawn to scale
    lo, hi = float(np.nanmin(E)), float(np.nanmax(E))
    span = max(hi - lo, 2.0)
    y0, y1 = lo - 0.3 * span, hi + 0.3 * span
    if d.tank_min_J >= lo - 3 * span:
        y0 = min(y0, d.tank_min_J - 0.1 * span)
    if d.tank_max_J <= hi + 3 * span:
        y1 = max(y1, d.tank_max_J + 0.1 * span)
    ax.set_ylim(y0, y1)
    for v, where in ((d.tank_min_J, "below"), (d.tank_max_J, "above")):
        if not y0 <= v <= y1:
            for ln in ax.get_lines():
                if ln.get_label().endswith(f"{v:g} J"):
                    ln.set_label(f"{ln.get_label()} (off scale, {where})")
    ax.set_ylabel("tank energy [J]")
    ax.set_xlabel("flight time [s]")
    ax.legend(loc="best", fontsize=8, framealpha=0.9)
    ax.grid(alpha=0.3)
    return fig


def _rotors_figure(d: FigureData):
    t = d.t
    dt = 1.0 / d.rate_hz
    lam = d.thrust
    sat = np.asarray(d.saturated, bool)
    lo, hi = d.rotor_min_N, d.rotor_max_N
    fig, (ax,) = _new(1, f"Rotor thrusts (allocated) - {d.title}", height=4.6)
    _shade_phases(ax, d, label=True)
    _shade_mask(ax, t, sat, dt, "tab:orange", "a rotor at a limit")
    for i in range(lam.shape[1]):
        ax.plot(t, lam[:, i], lw=1.0, label=f"rotor {i + 1}")
    ax.axhline(hi, color="k", ls="--", lw=1.0, label=f"limits {lo:g} / {hi:g} N")
    ax.axhline(lo, color="k", ls="--", lw=1.0)
    ax.set_ylim(lo - 0.05 * hi, 1.22 * hi)
    ax.set_ylabel("thrust [N]")
    ax.set_xlabel("flight time [s]")
    ax.legend(loc="upper right", fontsize=8, ncol=4, framealpha=0.9)
    ax.grid(alpha=0.3)
    return fig


def write_figures(d: FigureData, out_dir: str | Path, stem: str) -> list[Path]:
    """Write the PNGs ``<stem>_<figure>.png`` into ``out_dir`` (created);
    returns their paths.  The energy figure needs the storage and the
    environment's energy (simulation truth)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    makers = [("force", _force_figure), ("tank", _tank_figure), ("rotors", _rotors_figure)]
    if d.storage is not None and d.env_energy is not None:
        makers.insert(1, ("energy", _energy_figure))
    paths = []
    for name, make in makers:
        fig = make(d)
        p = out / f"{stem}_{name}.png"
        fig.savefig(p)
        paths.append(p)
    return paths
