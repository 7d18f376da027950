"""What happened in a logged flight, as text and as the paper's figures.

``report_text`` prints the same table as ``hexa sim`` (the summary is
recomputed from the log with the same ``summarize``) plus what the log
knows about itself; ``write_figures`` hands the flight's records, by name,
to the generic figures of :mod:`flight_logs.report`; ``list_flights`` is
``hexa log list``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from flight_logs.report import FigureData, compare_summaries
from flight_logs.report import write_figures as _write_figures

from .events import phase_names
from .reader import LoggedFlight

__all__ = ["report_text", "write_figures", "figure_data", "list_flights"]


def _table(summary: dict) -> str:
    from flight_logs.summary import format_table
    pa = summary["passivity"]
    if pa.get("max_generation_J") is not None:
        return format_table(summary)
    # a real flight: no environment truth, so no passivity figure
    out = []
    for ln in format_table(summary).splitlines():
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
    lk = flight.link
    if lk and len(lk.get("t_s", ())) and "received" in lk:
        def last(k, fmt="{:.0f}"):
            v = lk.get(k)
            return fmt.format(v[-1]) if v is not None and len(v) else "-"
        lines += ["", f"link       {last('received')} states received, {last('lost')} lost, {last('late')} too late, "
                  f"{last('bad_crc')} bad CRC, {last('bad_signature')} bad signature, {last('bad_packets')} bad in all; "
                  f"state age at command {last('state_age_ms', '{:.1f}')} ms (max {last('max_state_age_ms', '{:.1f}')} ms)"]
    events = flight.messages
    if events:
        lines += ["", f"events     {len(events)}"]
        for t, level, text in events[:60]:
            lines.append(f"  {t:9.3f} s  {level:<8} {text}")
        if len(events) > 60:
            lines.append(f"  ... {len(events) - 60} more ('hexa log export' lists them all)")
    if flight.recorded_summary is not None:
        diffs = compare_summaries(summary, flight.recorded_summary)
        lines.append("")
        if diffs:
            lines.append(f"check      DIFFERS from the summary the flight printed ({len(diffs)}):")
            lines += [f"  {d}" for d in diffs[:10]]
        else:
            lines.append("check      recomputed from the log data: same figures as the flight's summary")
    return "\n".join(lines)


def figure_data(flight: LoggedFlight) -> FigureData:
    """The figures' arrays from a logged flight's records (truth by name)."""
    rec = flight.record
    ref, out = rec.view("ref"), rec.view("out")
    track = ref["tracking"] > 0.5
    from flight_logs.summary import AT_BOUND_N, passivity_tolerance_J
    tk, v = flight.cfg.tank, flight.cfg.vehicle
    lam = out["rotors"]["thrust_N"]
    # the summary's saturation: the allocation saturated, or a rotor held at
    # a limit (the tracking limiter parks one at 0 N without the allocation saturating)
    saturated = (out["rotors"]["saturation"] != 0) | np.any((lam <= v.rotor_min_thrust_N + AT_BOUND_N)
                                                           | (lam >= v.rotor_max_thrust_N - AT_BOUND_N), axis=1)
    d = FigureData(title=flight.scenario_name, rate_hz=flight.rate_hz, t=rec.view("t"), phase=rec.view("phase"),
                   phase_names=phase_names(flight.phase_names),    # + the loop's exit hold, landing, failsafe
                   f_cmd=np.where(track, ref["force_cmd_N"], np.nan), f_est=out["observer"]["force_normal_N"],
                   tank=out["tank"]["energy_J"], port_open=out["tank"]["alpha"] > 0.5, tank_enabled=tk.enabled,
                   tank_min_J=tk.min_J, tank_max_J=tk.max_J, thrust=out["rotors"]["thrust_N"],
                   saturated=saturated, rotor_min_N=v.rotor_min_thrust_N,
                   rotor_max_N=v.rotor_max_thrust_N, storage_label=tk.topology if tk.enabled else "no tank",
                   passive_tol_J=passivity_tolerance_J(flight.cfg, flight.scenario))
    if flight.sim_truth and rec.truth is not None:
        tr = rec.view("truth")
        d.f_true = tr["contact"]["normal_force_N"]
        d.storage, d.env_energy = tr["energy"]["storage_J"], tr["contact"]["env_energy_J"]
    return d


def write_figures(flight: LoggedFlight, out_dir: str | Path) -> list[Path]:
    """Write the flight's PNGs into ``out_dir`` (created); returns their paths."""
    return _write_figures(figure_data(flight), out_dir, Path(flight.path).stem)


# ---------------------------------------------------------------------------
# list

def list_flights(directory: str | Path) -> list[dict]:
    """One entry per ``*.ulg`` in ``directory`` (sorted by name, i.e. start
    time): file, scenario, duration_s, verdict and verdict_reason (the
    flight's own, from the summary in the log; "no summary" for a log that
    was not closed), result (passive/active/n/a: the tank's figure; "-"
    unless the flight completed), tank_min_J, closed; unreadable files have an
    ``error``; max_generation_J."""
    from flight_logs.summary import passive_label

    from .reader import LogError, read_flight, summary_from_log
    rows = []
    for p in sorted(Path(directory).glob("*.ulg")):
        row = {"file": p.name}
        try:
            f = read_flight(p)
            s = summary_from_log(f)
            label = passive_label(s["passivity"])
            rs = f.recorded_summary
            if rs is None:
                verdict, why = "no summary", "the flight did not close its log (killed?)"
            else:
                verdict, why = rs.get("verdict") or "unknown", rs.get("verdict_reason") or ""
            row.update(scenario=f.scenario_name, duration_s=f.duration_s, verdict=verdict, verdict_reason=why,
                       result=("-" if verdict != "completed" else "n/a" if label is None else label.lower()),
                       max_generation_J=s["passivity"]["max_generation_J"],
                       tank_min_J=s["tank"]["min_J"] if f.cfg.tank.enabled else None,
                       closed=f.closed, transport=f.info.get("transport"))
        except LogError as e:
            row["error"] = str(e).split(": ", 1)[-1]
        rows.append(row)
    return rows
