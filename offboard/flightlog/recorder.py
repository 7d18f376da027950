"""The flight recorder: a FlightRecord sink that streams a ULog file.

``ULogSink.on_row(rec, i)`` is called by the flight loop once per control
period (``run_inproc(..., sinks=[sink])`` or the MAVLink app).  It costs
~0.1 µs: rows stay in the FlightRecord, and every ``batch_s`` (default
0.1 s) the pending rows are packed -- every topic of every row, in one
compiled call (:mod:`flight_logs.packer`) -- into one buffer that the ULog
writer's thread writes (:mod:`flight_logs.ulog`).  A crash loses at most
``batch_s + flush_interval_s`` of flight (0.35 s by default).

What a log holds (see :mod:`offboard.flightlog.topics`: derived from the records):

* data, at control rate: ``state``, ``reference``, ``controller_wrench``,
  ``observer``, ``energy_tank``, ``rotors``; in simulation also the plant's
  truth ``sim_truth_state|contact|energy|rotors``; ``link_stats`` at the
  batch rate; the PX4-standard topics ``vehicle_attitude``,
  ``vehicle_local_position``, ``vehicle_odometry``, ``actuator_motors``,
  ``vehicle_status``, ``vehicle_land_detected`` with PX4's fields (from its
  .msg files) at ``log.px4_topics_hz`` (50 Hz; packed every 0.5 s), see
  :mod:`offboard.flightlog.px4_topics`;
* events, as ULog logged messages ('L', syslog levels as PX4 writes them:
  pyulog's ``logged_messages``, Flight Review's log table): derived from the
  rows by :mod:`offboard.flightlog.events` (phase changes incl. exit /
  landing / failsafe, contact lost / regained, tank gate open / closed,
  saturation episodes with the rotors and the limit each is held at), and
  every event the flight loop hands to ``on_event(t, level, text)`` (the
  app: autopilot mode, armed / disarmed, landed / in the air, watchdog and
  LOST CONTROL trips, operator abort, refusals, errors, AUTO_LAND) or
  ``sink.log(...)``;
* rows until disarm: after the app stops commanding (AUTO_LAND accepted, or
  a failsafe trip) it keeps recording the state and truth with the outputs
  NaN (not commanded) and phase ``landing`` / ``failsafe``; summaries and
  replay use the scenario's commanded rows only;
* parameters: the whole effective Config, flattened (``tank.min_J``; lists
  as ``key_0, key_1...``; bools as int; strings as info);
* info: ``sys_name``, ``ver_sw`` (git commit), ``ver_sw_release``,
  ``ver_hw`` (SITL / PX4 offboard), ``time_ref_utc`` (PX4's meaning: local
  offset from UTC in s; we log 0 and the absolute start in
  ``start_time_utc``), ``scenario``, ``transport``, ``lockstep``,
  ``sim_truth``, ``control_rate_hz``, ``phase_names``; the exact config and
  scenario as TOML (``config_toml``, ``scenario_toml``, info-multiple) so a
  log can be re-flown and replayed bit for bit; at close ``rows``,
  ``end_time_s``, ``recorder_wall_time_s``, ``log_closed`` and, if given,
  the printed summary (``summary_json``) and its ``wall_time_s``.

Timestamps are flight time in µs.  I/O trouble (unwritable dir, full disk)
gives one warning and the flight goes on; nothing here raises into the loop.
"""
from __future__ import annotations

import json
import logging
import math
import os
import re
import time
from dataclasses import asdict, is_dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from flight_logs import toml_text
from flight_logs.packer import RowPacker
from flight_logs.tlog import TLogWriter
from flight_logs.ulog import ULogWriter, _info_payload, _msg

from . import topics as layout
from .events import EXTRA_PHASES, EventDeriver, phase_names
from .px4_topics import Px4Topics

__all__ = ["ULogSink", "open_flight_log", "open_tlog", "log_file_name", "config_parameters",
           "software_version"]

_log = logging.getLogger(__name__)

#: the PX4-standard topics are packed every this many seconds of flight (their
#: fixed cost per call is amortised; a crash loses at most this much of them)
PX4_BATCH_S = 0.5

# ---------------------------------------------------------------------------
# naming, version, config as parameters

def log_file_name(scenario_name: str, when: float | None = None) -> str:
    """``2026-12-12T08-00-00Z_paper-sim.ulg`` (UTC; ':' is not portable in names)."""
    stamp = time.strftime("%Y-%m-%dT%H-%M-%SZ", time.gmtime(time.time() if when is None else when))
    safe = re.sub(r"[^A-Za-z0-9_.-]+", "-", scenario_name).strip("-.") or "flight"
    return f"{stamp}_{safe}.ulg"


def _reserve(path: Path) -> Path:
    """``path``, or ``<stem>-1.ulg``... if taken; created empty now (at setup,
    not in the loop) so two flights started in the same second cannot
    collide.  If the directory is unusable the name is returned as is: the
    writer will warn once."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        for k in range(1000):
            p = path if k == 0 else path.with_name(f"{path.stem}-{k}{path.suffix}")
            try:
                os.close(os.open(p, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644))
                return p
            except FileExistsError:
                continue
    except OSError:
        pass
    return path


def software_version() -> tuple[str, str]:
    """(package version, git commit or "") without running git."""
    try:
        from importlib.metadata import version
        ver = version("hexa-interaction")
    except Exception:
        ver = "0+unknown"
    commit = ""
    try:
        git = Path(__file__).resolve().parents[1] / ".git"
        head = (git / "HEAD").read_text().strip()
        if head.startswith("ref: "):
            ref = head[5:]
            p = git / ref
            if p.is_file():
                commit = p.read_text().strip()
            elif (git / "packed-refs").is_file():
                for line in (git / "packed-refs").read_text().splitlines():
                    if line.endswith(" " + ref):
                        commit = line.split()[0]
        else:
            commit = head
    except OSError:
        pass
    return ver, commit if re.fullmatch(r"[0-9a-f]{40}", commit or "") else ""


def _release_code(ver: str) -> int:
    """PX4's ver_sw_release: major << 24 | minor << 16 | patch << 8 | type (255 = release)."""
    nums = [int(x) for x in re.findall(r"\d+", ver)[:3]] + [0, 0, 0]
    return (nums[0] & 0x7F) << 24 | (nums[1] & 0xFF) << 16 | (nums[2] & 0xFF) << 8 | 255


#: config keys whose value is not written to a log (logs get shared)
REDACTED_KEYS = ("link.signing_key",)


def _redacted(cfg):
    """The config with secrets replaced by "<set>" (nothing the controller reads)."""
    import dataclasses
    for key in REDACTED_KEYS:
        section, _, name = key.partition(".")
        sub = getattr(cfg, section, None)
        if sub is not None and getattr(sub, name, ""):
            cfg = dataclasses.replace(cfg, **{section: dataclasses.replace(sub, **{name: "<set>"})})
    return cfg


def config_parameters(cfg) -> tuple[dict[str, int | float], dict[str, str]]:
    """The Config as ULog parameters (numbers) and info (strings).

    Dotted keys (``controller.rate_hz``); lists expanded as ``key_0, key_1...``;
    bools as 0/1.  ULog stores parameters as float32: the exact values are in
    the ``config_toml`` info."""
    from ..config import flatten, to_dict
    params: dict[str, int | float] = {}
    infos: dict[str, str] = {}
    for key, value in flatten(to_dict(cfg)).items():
        items = [(f"{key}_{i}", v) for i, v in enumerate(value)] if isinstance(value, (list, tuple)) else [(key, value)]
        for k, v in items:
            if isinstance(v, bool):
                params[k] = int(v)
            elif isinstance(v, int) and -2**31 <= v < 2**31:
                params[k] = v
            elif isinstance(v, float):
                params[k] = v
            else:
                infos[k] = v if isinstance(v, str) else json.dumps(v)
    return params, infos


def _plain(obj):
    """Dataclasses / tuples -> dicts / lists (for TOML)."""
    if is_dataclass(obj):
        obj = asdict(obj)
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    return obj


def config_toml(cfg) -> str:
    return toml_text.dumps(_plain(cfg), "effective configuration of this flight (hexa sim --config accepts it)")


def scenario_toml(sc) -> str:
    return toml_text.dumps(_plain(sc), "effective scenario of this flight (overrides applied)")


def open_tlog(path: str | os.PathLike, on_warning: Callable[[str], None] | None = None) -> TLogWriter:
    """A .tlog writer for the raw MAVLink link: ``tlog.write(packet_bytes)``
    per packet (received or sent); never raises, warns once on I/O trouble."""
    return TLogWriter(path, on_warning=on_warning)


# ---------------------------------------------------------------------------

class _FlightWriter(ULogWriter):
    """The ULog writer plus what the recorder needs beyond the public API:
    a pre-packed batch of records, and info messages in the data section
    (the end-of-flight facts; pyulog reads them like header info)."""

    def write_packed(self, data: bytes, timestamp_us: int) -> None:
        self._append(data, timestamp_us)

    def info_late(self, key: str, value, timestamp_us: int, multiple: bool = False) -> None:
        try:
            if multiple:
                text = str(value)
                for i in range(0, max(1, len(text)), 15000):
                    self._append(_msg("M", bytes([i > 0]) + _info_payload(key, text[i:i + 15000])), timestamp_us)
            else:
                self._append(_msg("I", _info_payload(key, value)), timestamp_us)
        except (TypeError, ValueError) as e:
            self._reject(f"info {key!r}", e)


def _warm_up(packer: RowPacker, truth) -> None:
    """Compile / load the packing kernel now, not at the first row."""
    from ..flight import FlightRecord
    rec = FlightRecord(truth, capacity=2)      # two rows: the events' warm-up reads a batch of each size
    rec.n = 1
    packer.pack(_blocks(rec, packer), 0, 1)
    return rec


def _blocks(rec, packer: RowPacker) -> list:
    return [getattr(rec, name) for name in packer.sources]


def _any_finite(a) -> bool:
    """Any float of a structured array (nested too) finite?"""
    if a.dtype.names is None:
        return bool(np.isfinite(a).any())
    return any(_any_finite(a[name]) for name in a.dtype.names)


class ULogSink:
    """Streams a flight into a ULog file; see the module docstring.

    ``path``: the .ulg file (:meth:`for_flight` / :func:`open_flight_log`
    name it in a log dir).  ``cfg``/``scenario``: what is flown; the
    scenario's ``[config]`` table is applied on top of ``cfg`` as the flight
    loop does.  ``truth``: the dtype of the truth rows the harness records
    beside the flight (None: a real flight; no truth topics).  ``sim_truth``:
    log the FlightRecord's truth rows as ``sim_truth_<group>`` topics; None
    (default) decides on the first batch (0.1 s): truth is logged if the
    record has any there (a real flight's truth rows are NaN).  ``link_stats``: a callable returning a mapping
    (or dataclass/object) with any of ``rate_hz, latency_ms, drops,
    bad_packets, received, stale``; called on the control thread once per
    batch.  ``tlog``: also open ``<same name>.tlog`` as :attr:`tlog` for the
    raw link.  ``rate_hz``: the control rate if the loop overrides
    ``controller.rate_hz``.  ``batch_s``: packing period (also the link_stats
    rate); ``flush_interval_s`` and ``max_buffer_bytes``: see
    :class:`flight_logs.ulog.ULogWriter`.  ``on_warning(message)``: told once
    per kind of trouble (default: the logging module).
    """

    def __init__(self, path: str | os.PathLike, cfg, scenario, *, rate_hz: float | None = None,
                 transport: str = "inproc", lockstep: bool = True, truth=None, sim_truth: bool | None = None,
                 link_stats: Callable[[], Any] | None = None, tlog: bool = False,
                 batch_s: float = 0.1, flush_interval_s: float = 0.25,
                 max_buffer_bytes: int = 16 << 20, on_warning: Callable[[str], None] | None = None,
                 sys_name: str = "hexa-interaction", start_time: float | None = None):
        from offboard.mission import effective_config
        self.cfg = cfg = _redacted(effective_config(cfg, scenario))
        self.scenario = scenario
        self.path = os.fspath(path)
        self.rate_hz = float(rate_hz or cfg.controller.rate_hz)
        self.truth_dtype = truth
        self.sim_truth = sim_truth if truth is not None else False     # None until decided
        sim_truth = self.sim_truth
        self._warn_cb = on_warning if on_warning is not None else _log.warning
        self._warned: set[str] = set()
        self._link_stats = link_stats
        # phase indices len(phases)...: the loop's exit hold, landing, failsafe
        self._phase_names = phase_names([p.name for p in scenario.phases])
        v = cfg.vehicle
        self._events = EventDeriver(self._phase_names, 1.0 / self.rate_hz, v.rotor_min_thrust_N,
                                    v.rotor_max_thrust_N, int(math.ceil(cfg.log.saturation_gap_s * self.rate_hz)))
        self._batch = max(1, int(round(batch_s * self.rate_hz)))
        self._rec = None
        self._a = 0              # first row not yet packed
        self._next = 0           # pack when a row index reaches this
        self._last_phase = -1
        self._last_t_us = 0
        self._wall0 = self._wall1 = None
        self._closed = False
        self._broken = False
        self.rows = 0

        w = self._writer = _FlightWriter(self.path, start_timestamp_us=0, flush_interval_s=flush_interval_s,
                                         max_buffer_bytes=max_buffer_bytes, on_warning=self._warn_writer)
        ver, commit = software_version()
        start = time.time() if start_time is None else start_time
        w.add_info("sys_name", sys_name)
        w.add_info("ver_sw", commit or ver)
        w.add_info("ver_sw_release", _release_code(ver))
        w.add_info("sw_version", ver)
        w.add_info("time_ref_utc", 0)
        w.add_info("start_time_utc", time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(start)))
        w.add_info("start_time_unix_us", int(start * 1e6))
        w.add_info("hexa_log_format", layout.FORMAT_VERSION)
        w.add_info("scenario", scenario.name)
        w.add_info("transport", transport)
        w.add_info("lockstep", int(bool(lockstep)))
        w.add_info("control_rate_hz", self.rate_hz)
        w.add_info("phase_names", json.dumps(self._phase_names[:-len(EXTRA_PHASES)]))
        if sim_truth is not None:
            self._truth_infos(w.add_info)
        w.add_info_multiple("config_toml", config_toml(cfg))
        w.add_info_multiple("scenario_toml", scenario_toml(scenario))
        params, infos = config_parameters(cfg)
        for k, v in params.items():
            w.add_parameter(k, v)
        for k, v in infos.items():
            w.add_info(k, v)
        # every topic is declared (a declared topic without data costs nothing);
        # the truth topics get data only if the flight has truth
        specs = layout.row_topics(truth)
        topics = [w.add_topic(spec.name, spec.ulog_fields()) for spec in specs]
        self._link_topic = w.add_topic(layout.LINK_TOPIC.name, layout.LINK_TOPIC.ulog_fields())
        self._px4_a = 0                                  # first row not yet in the PX4 topics
        self._px4_rows = max(1, int(round(PX4_BATCH_S * self.rate_hz)))
        self._px4 = Px4Topics(w, len(scenario.phases),
                              every=max(1, int(round(self.rate_hz / min(cfg.log.px4_topics_hz, self.rate_hz)))))
        cap = self._batch + 1
        plain = [(sp, tp) for sp, tp in zip(specs, topics) if not sp.truth]
        self._packers = {False: RowPacker(*zip(*plain), layout.SOURCES[:-1], cap)}
        if truth is not None:
            self._packers[True] = RowPacker(specs, topics, layout.SOURCES, cap)
        for p in self._packers.values():   # compile / load the kernels now, not at the first row
            self._events.warm(_warm_up(p, truth))
        self._packer = self._packers[bool(sim_truth)]
        self._nan_truth = None
        w.start()
        self.tlog: TLogWriter | None = None
        if tlog:
            self.tlog = open_tlog(Path(self.path).with_suffix(".tlog"), on_warning=self._warn_writer)

    @classmethod
    def for_flight(cls, cfg, scenario, *, transport: str = "inproc", log_dir: str | os.PathLike | None = None,
                   tlog: bool | None = None, **kw) -> "ULogSink":
        """The flight log in ``log_dir`` (default ``cfg.log.dir``), named
        ``<UTC start>_<scenario>.ulg``; ``tlog`` default ``cfg.log.tlog``.
        Other keywords go to the constructor (``lockstep``, ``sim_truth``...)."""
        d = Path(cfg.log.dir if log_dir is None else log_dir)
        path = _reserve(d / log_file_name(scenario.name))
        return cls(path, cfg, scenario, transport=transport,
                   tlog=cfg.log.tlog if tlog is None else tlog, **kw)

    def _truth_infos(self, add) -> None:
        add("sim_truth", int(bool(self.sim_truth)))
        add("ver_hw", "SITL" if self.sim_truth else "PX4 offboard")

    # -- warnings -----------------------------------------------------------
    def _warn_writer(self, message: str) -> None:
        self._warn("io", f"flight log: {message} (the flight goes on)")

    def _warn(self, kind: str, message: str) -> None:
        if kind in self._warned:
            return
        self._warned.add(kind)
        try:
            self._warn_cb(message)
        except Exception:
            pass

    # -- control thread -----------------------------------------------------
    def on_row(self, rec, i: int) -> None:
        """Row ``i`` of ``rec`` is complete (called once per control period)."""
        if i < self._next and rec is self._rec:
            return
        self._on_row_slow(rec, i)

    def _on_row_slow(self, rec, i: int) -> None:
        try:
            if rec is not self._rec:
                if self._rec is not None:
                    self._flush_rows()
                    self._pack_px4(self._rec, self._a)
                self._rec, self._a = rec, i
                self._px4_a = i
                self._wall0 = time.perf_counter()
                if i + 1 < self._a + self._batch:
                    self._next = self._a + self._batch - 1
                    return
            self._flush_rows(i + 1)
        except Exception as e:   # a recorder bug must never stop the control loop
            self._broken = True
            self._next = 1 << 62
            self._warn("bug", f"flight log: recorder failed ({e!r}); logging stopped, the flight goes on")

    def _flush_rows(self, b: int | None = None) -> None:
        rec = self._rec
        if rec is None or self._broken:
            return
        a = self._a
        b = rec.n if b is None else min(b, rec.n)
        if b <= a:
            return
        w = self._writer
        t_last = int(round(float(rec.t[b - 1]) * 1e6))
        if self.sim_truth is None:
            self.sim_truth = rec.truth is not None and _any_finite(rec.truth[a:b])
            self._packer = self._packers[self.sim_truth]
            self._truth_infos(lambda k, v: w.info_late(k, v, t_last))
        w.write_packed(self._packer.pack(self._blocks(rec, b), a, b), t_last)
        if b - self._px4_a >= self._px4_rows or b < self._px4_a:
            self._pack_px4(rec, b)
        out = rec.out[a:b]
        for t_s, level, text in self._events.rows(rec.t[a:b], rec.phase[a:b], out["observer"]["contact"],
                                                  out["tank"]["alpha"], out["rotors"]["saturation"],
                                                  out["rotors"]["thrust_N"]):
            w.log(level, text, int(round(t_s * 1e6)))
        self._last_t_us = t_last
        w.write(self._link_topic, self._last_t_us, self._link_values())
        self.rows += b - a
        self._a = b
        self._next = b - 1 + self._batch
        self._wall1 = time.perf_counter()

    def _pack_px4(self, rec, b: int) -> None:
        a = min(self._px4_a, b)
        for data, t_us in self._px4.pack(rec, a, b):
            self._writer.write_packed(data, t_us)
        self._px4_a = b

    def set_link_stats(self, provider: Callable[[], Any] | None) -> None:
        """Who answers for the link (the flight session, once it runs)."""
        self._link_stats = provider

    def _blocks(self, rec, b: int) -> list:
        """The record's arrays the packer reads; truth asked for but absent
        from the record (no truth source) is logged as NaN."""
        blocks = _blocks(rec, self._packer)
        if "truth" in self._packer.sources and rec.truth is None:
            if self._nan_truth is None or len(self._nan_truth) < b:
                self._nan_truth = np.full(max(b, 2 * rec.cap), np.nan, self.truth_dtype)
            blocks[-1] = self._nan_truth
        return blocks

    def _link_values(self) -> list:
        stats: Mapping | None = None
        if self._link_stats is not None:
            try:
                s = self._link_stats()
                stats = s if isinstance(s, Mapping) else (asdict(s) if is_dataclass(s) else vars(s))
            except Exception as e:
                self._warn("link", f"flight log: link stats provider failed ({e!r})")
        stats = stats or {}
        vals = []
        for f in layout.LINK_TOPIC.fields:
            v = stats.get(f.name)
            try:
                if f.type == "float":
                    vals.append(math.nan if v is None else float(v))
                else:
                    vals.append(min(max(int(v or 0), 0), 2**32 - 1))
            except (TypeError, ValueError, OverflowError):
                vals.append(math.nan if f.type == "float" else 0)
        return vals

    def log(self, level: int | str, text: str, t_s: float | None = None) -> None:
        """An event in the log (failsafe, link loss, abort...; phase changes
        are logged by the sink itself), at flight time ``t_s`` (default: the
        latest row).  Level: 'ERROR', 'WARNING', 'INFO', 'DEBUG' or a syslog /
        logging int.  Thread-safe; never raises."""
        try:
            if t_s is None:
                rec = self._rec
                t_s = float(rec.t[rec.n - 1]) if rec is not None and rec.n else self._last_t_us / 1e6
            self._writer.log(level, text, int(round(t_s * 1e6)))
        except Exception as e:   # bad level/time: the writer counts it; anything else is ours
            self._warn("log", f"flight log: cannot log {text!r} ({e!r})")

    def on_event(self, t_s: float, level: int | str, text: str) -> None:
        """An event of the flight loop (mode, arming, watchdog, abort, errors...)
        at flight time ``t_s``, as the app hands it to its sinks."""
        self.log(level, text, t_s)
        try:
            self._px4.on_event(text)
        except Exception as e:
            self._warn("log", f"flight log: cannot follow the event {text!r} ({e!r})")

    # -- end of flight ------------------------------------------------------
    def close(self, summary: dict | None = None) -> None:
        """Write what is pending and close the file (idempotent).  With the
        flight's ``summary`` (as ``hexa sim`` prints it), its wall time and
        the summary itself go into the log, so a report can check itself."""
        if self._closed:
            return
        self._closed = True
        try:
            self._flush_rows()
            if self._rec is not None and not self._broken:
                self._pack_px4(self._rec, self._a)
                if self._rec.n:
                    for data, t_us in self._px4.final(int(round(self._rec.t[self._rec.n - 1] * 1e6)) + 1):
                        self._writer.write_packed(data, t_us)
        except Exception as e:
            self._warn("bug", f"flight log: recorder failed at close ({e!r})")
        w = self._writer
        ts = self._last_t_us
        try:
            for t_s, level, text in self._events.finish(ts / 1e6):
                w.log(level, text, int(round(t_s * 1e6)))
        except Exception as e:
            self._warn("bug", f"flight log: recorder failed at close ({e!r})")
        if self._rec is not None and self._rec.n:
            w.info_late("end_time_s", float(self._rec.t[self._rec.n - 1]) + 1.0 / self.rate_hz, ts)
        w.info_late("rows", int(self.rows), ts)
        if self._wall0 is not None and self._wall1 is not None:
            w.info_late("recorder_wall_time_s", self._wall1 - self._wall0, ts)
        if summary is not None:
            if summary.get("wall_time_s") is not None:
                w.info_late("wall_time_s", float(summary["wall_time_s"]), ts)
            try:
                w.info_late("summary_json", json.dumps(summary, allow_nan=True, default=str), ts, multiple=True)
            except (TypeError, ValueError):
                pass
        w.info_late("log_closed", 1, ts)
        w.close()
        if self.tlog is not None:
            self.tlog.close()

    @property
    def stats(self) -> dict:
        """The ULog writer's counters (records_written/dropped/rejected...)."""
        return self._writer.stats

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_flight_log(cfg, scenario, **kw) -> ULogSink | None:
    """:meth:`ULogSink.for_flight`, or None when ``cfg.log.enabled`` is false."""
    return ULogSink.for_flight(cfg, scenario, **kw) if cfg.log.enabled else None
