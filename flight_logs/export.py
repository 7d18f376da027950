"""Export a ULog (ours or any PX4 log) to CSV: one file per topic instance,
as PX4's ``ulog2csv`` names them (``<stem>_<topic>_<multi_id>.csv``), plus
the logged messages, the parameters and, for our logs, the exact config
and scenario as TOML (re-fly with ``hexa sim --config ... --scenario ...``).
"""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from flight_logs.reader import joined_info, open_ulog

__all__ = ["export_csv"]


def _fmt(col: np.ndarray):
    if col.dtype == np.float64:
        return lambda v: repr(float(v))
    if col.dtype == np.float32:
        return lambda v: f"{v:.9g}"
    return lambda v: str(int(v))


def export_csv(path: str | Path, out_dir: str | Path) -> list[Path]:
    """Write the CSVs of the log ``path`` into ``out_dir``; returns the files."""
    u = open_ulog(path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stem = Path(path).stem
    written = []
    for d in u.data_list:
        names = [f.field_name for f in d.field_data if not f.field_name.startswith("_padding")]
        cols = [d.data[n] for n in names]
        fmts = [_fmt(c) for c in cols]
        p = out / f"{stem}_{d.name}_{d.multi_id}.csv"
        with p.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(names)
            for row in zip(*cols):
                w.writerow([f(v) for f, v in zip(fmts, row)])
        written.append(p)
    p = out / f"{stem}_messages.csv"
    with p.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["timestamp", "level", "message"])
        for m in u.logged_messages:
            w.writerow([m.timestamp, m.log_level_str(), m.message])
    written.append(p)
    p = out / f"{stem}_parameters.csv"
    with p.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["name", "value"])
        for k, v in sorted(u.initial_parameters.items()):
            w.writerow([k, v])
    written.append(p)
    for key, suffix in (("config_toml", "config.toml"), ("scenario_toml", "scenario.toml")):
        text = joined_info(u, key)
        if text:
            p = out / f"{stem}_{suffix}"
            p.write_text(text)
            written.append(p)
    return written
