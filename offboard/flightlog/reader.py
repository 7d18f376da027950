"""Read a flight log back: the ULog's topics (by name, :mod:`flight_logs.reader`)
-> the FlightRecord the flight had (the records' fields, by the same derived
layout the recorder wrote, :mod:`offboard.flightlog.topics`), plus its config,
scenario and metadata, so that the very same ``summarize`` (and a replay of
the controller) can run on it.  The truth rows get a dtype made from the
log's ``sim_truth_*`` topics: the flight stack reads the harness's truth by
name and never imports its declaration.

A log cut by a crash reads up to the cut, with a warning; every problem a
user can cause (missing file, not a ULog, not one of ours) is a
:class:`LogError` with a one-line message.
"""
from __future__ import annotations

import copy
import json
import math
import os
import tomllib
from dataclasses import dataclass, field

import numpy as np

from flight_logs.layout import dtype_from_topics
from flight_logs.reader import LogError, joined_info, open_ulog, topic_arrays, topic_fields

from . import topics as layout

__all__ = ["LogError", "LoggedFlight", "read_flight", "summary_from_log"]


@dataclass
class LoggedFlight:
    path: str
    record: object                  # offboard.flight.FlightRecord
    cfg: object                     # offboard.config.Config (effective, exact)
    scenario: object                # offboard.mission.Scenario (effective)
    info: dict
    params: dict
    rate_hz: float
    sim_truth: bool
    closed: bool                    # False: the flight was cut (crash, kill, power loss)
    messages: list = field(default_factory=list)   # (t_s, level, text)
    link: dict = field(default_factory=dict)       # link_stats field -> array (+ "t_s")
    warnings: list = field(default_factory=list)
    recorded_summary: dict | None = None           # what the flight printed, if closed cleanly
    ulog: object = None

    @property
    def n(self) -> int:
        return self.record.n

    @property
    def phase_names(self) -> list[str]:
        return [p.name for p in self.scenario.phases]

    @property
    def duration_s(self) -> float:
        return self.n / self.rate_hz

    @property
    def scenario_name(self) -> str:
        return str(self.info.get("scenario", self.scenario.name))


def _joined(ulog, key: str) -> str | None:
    chunks = ulog.msg_info_multiple_dict.get(key)
    return "".join(chunks[-1]) if chunks else None


def read_flight(path: str | os.PathLike) -> LoggedFlight:
    """The flight in ``path`` (a ``hexa`` ULog).  Raises LogError."""
    from ..config import ConfigError, config_from_dict
    from ..flight import FlightRecord
    from ..mission import _build_scenario

    p = os.fspath(path)
    u = open_ulog(p)
    info = dict(u.msg_info_dict)
    if "hexa_log_format" not in info:
        raise LogError(f"{p}: a ULog file, but not a hexa flight log (no 'hexa_log_format' info); "
                       "'hexa log export' still converts it")
    if int(info["hexa_log_format"]) > layout.FORMAT_VERSION:
        raise LogError(f"{p}: log format {info['hexa_log_format']} is newer than this reader "
                       f"({layout.FORMAT_VERSION}); update hexa")
    try:
        cfg = config_from_dict(tomllib.loads(joined_info(u, "config_toml") or ""))
        sc = _build_scenario(tomllib.loads(joined_info(u, "scenario_toml") or ""))
    except (tomllib.TOMLDecodeError, ConfigError) as e:
        raise LogError(f"{p}: the config/scenario stored in the log is unusable ({e})") from None
    rate = float(info.get("control_rate_hz", cfg.controller.rate_hz))
    truth = bool(info.get("sim_truth", 0))
    closed = bool(info.get("log_closed", 0))
    warnings: list[str] = []

    data = topic_arrays(u)
    if "state" not in data:
        raise LogError(f"{p}: no control period in the log " + (
            "(the flight ended before its first one)" if closed else
            "(the flight was cut before its first record reached the disk)"))
    truth_dtype = dtype_from_topics(topic_fields(u), prefix=layout.TRUTH_PREFIX) if truth else None
    specs = list(layout.row_topics(truth_dtype))
    missing = [s.name for s in specs if s.name not in data]
    if missing:
        warnings.append(f"topic(s) {', '.join(missing)} missing (older log format or damaged); "
                        "their columns read as NaN")
    specs = [s for s in specs if s.name in data]
    lengths = {s.name: len(data[s.name]["timestamp"]) for s in specs}
    n = min(lengths.values())
    if max(lengths.values()) != n:
        warnings.append("the last control period is incomplete (file cut mid-record); it is ignored")
    ts = data["state"]["timestamp"][:n]
    for s in specs:
        if not np.array_equal(data[s.name]["timestamp"][:n], ts):
            warnings.append(f"topic {s.name} is out of step with 'state'; the log is damaged")

    rec = FlightRecord(truth_dtype, capacity=max(n, 1))
    for name in ("meas", "ref", "out"):
        getattr(rec, name)[...] = np.nan
    absent = []
    for s in specs:
        d = data[s.name]
        for f in s.fields:
            if f.name not in d:
                absent.append(f"{s.name}.{f.name}")
                continue
            f.put(getattr(rec, f.src), d[f.name][:n], n)
    if absent:
        warnings.append(f"{len(absent)} field(s) missing, read as NaN: {', '.join(absent[:5])}")
    rec.n = n

    if not closed:
        warnings.append(f"the log was not closed: the flight was cut (crash, kill, power loss) "
                        f"after t = {rec.t[n - 1]:.3f} s; reading up to there")
    if u.file_corruption:
        warnings.append("pyulog found damaged data (skipped)")
    if u.dropouts:
        total = sum(d.duration for d in u.dropouts)
        warnings.append(f"{len(u.dropouts)} dropout(s), {total} ms in total: the writer could not keep up")
    if n > 1:
        gaps = np.count_nonzero(np.diff(rec.t[:n]) > 1.5 / rate)
        if gaps:
            warnings.append(f"{gaps} gap(s) in the control-rate data")

    messages = [(m.timestamp / 1e6, m.log_level_str(), m.message) for m in u.logged_messages]
    link = {}
    if layout.LINK_TOPIC.name in data:
        d = data[layout.LINK_TOPIC.name]
        link = {"t_s": d["timestamp"] / 1e6, **{k: d[k] for k in layout.LINK_FIELDS if k in d}}
    recorded = None
    text = joined_info(u, "summary_json")
    if text:
        try:
            recorded = json.loads(text)
        except ValueError:
            warnings.append("the summary recorded at the end of the flight is unreadable")
    return LoggedFlight(path=p, record=rec, cfg=cfg, scenario=sc, info=info,
                        params=dict(u.initial_parameters), rate_hz=rate, sim_truth=truth,
                        closed=closed, messages=messages, link=link, warnings=warnings,
                        recorded_summary=recorded, ulog=u)


def summary_from_log(flight: LoggedFlight) -> dict:
    """The summary of SPEC.md recomputed from the log, with the same code as
    ``hexa sim`` (:func:`flight_logs.summary.summarize`).  Without simulation
    truth (a real flight) the passivity figures are None: they need the
    power the environment delivered."""
    from ..flight import summary_of
    from .events import PHASE_LANDING

    cfg, info = flight.cfg, flight.info
    Ts = 1.0 / flight.rate_hz
    # the scenario's periods; what a flight loop adds after them (the MAVLink
    # app's exit hold) is not the scenario's, as in the flight's own summary
    n = min(int(round(flight.scenario.duration_s / Ts)), flight.n)
    # nor are the rows recorded after the commands stopped (landing, failsafe)
    after = np.flatnonzero(flight.record.phase[:n] >= len(flight.phase_names) + PHASE_LANDING)
    if after.size:
        n = int(after[0])
    wall = info.get("wall_time_s", info.get("recorder_wall_time_s"))
    meta = {"scenario": flight.scenario_name, "transport": info.get("transport"),
            "lockstep": bool(info.get("lockstep", 0)), "sim_time_s": n * Ts,
            "wall_time_s": wall, "real_time_factor": n * Ts / wall if wall else None,
            "control_rate_hz": flight.rate_hz, "tank_topology": cfg.tank.topology}
    first = copy.copy(flight.record)     # same arrays, first n rows
    first.n = n
    with np.errstate(invalid="ignore"):
        s = summary_of(first, cfg, flight.scenario, meta)
    if not flight.sim_truth:
        s["passivity"] = {k: None for k in s["passivity"]}
        s.pop("physical", None)
        for ph in s["phases"]:
            for k in ("force_rms_error_N", "estimate_rms_error_N", "force_true_mean_N"):
                v = ph.get(k)
                if v is None or (isinstance(v, float) and not math.isfinite(v)):
                    ph[k] = None
    # what the flight knew and the log cannot recompute (more meta from the app)
    copied = [k for k in (flight.recorded_summary or {}) if k not in s and k != "log_path"]
    for k in copied:
        s[k] = flight.recorded_summary[k]
    if copied:
        s["keys_from_flight_summary"] = copied
    s["log_path"] = flight.path
    return s
