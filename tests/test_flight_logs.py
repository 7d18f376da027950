"""Flight logs: the recorder streams a ULog that PX4 tools (pyulog) read,
the report recomputes the flight's summary from it, the replay reproduces
the controller's commands, and a killed flight still leaves a log."""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import threading
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
import pyulog

from flight_logs.layout import NP_TYPES
from flight_logs.ulog import ULogWriter
from offboard.config import load_config
from offboard.control import records
from offboard.flightlog import topics as layout
from offboard.flightlog.cli import log_export_main, log_list_main, log_replay_main, log_report_main
from offboard.flightlog.reader import read_flight, summary_from_log
from offboard.flightlog.recorder import ULogSink, config_parameters, log_file_name, open_flight_log
from offboard.flightlog.replay import replay
from offboard.mission import load_scenario
from offboard.mission import effective_config
from sitl.inproc import run_inproc
from sitl.world import TRUTH

REPO = Path(__file__).resolve().parents[1]
RATE = 250.0
DURATION = 8.0


def _fly(path, sets=(), duration=DURATION, summary=True, **kw):
    cfg = load_config(sets=list(sets))
    sc = load_scenario("paper-sim", [f"scenario.duration_s={duration}"])
    warnings = []
    sink = ULogSink(path, cfg, sc, truth=TRUTH, on_warning=warnings.append, **kw)    # truth: detected
    res = run_inproc(cfg, sc, sinks=[sink])
    sink.close(res.summary if summary else None)
    return res, sink, warnings


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    path = tmp_path_factory.mktemp("flight") / "paper-sim.ulg"
    res, sink, warnings = _fly(path)
    assert warnings == []
    return path, res, sink


def _ns(**kw):
    return argparse.Namespace(**kw)


# --- what the log holds ---------------------------------------------------------

def test_sim_log_reads_whole_in_pyulog_with_every_topic_at_control_rate(flight):
    path, res, sink = flight
    u = pyulog.ULog(str(path))
    n = int(round(DURATION * RATE))
    data = {d.name: d.data for d in u.data_list}
    for spec in layout.row_topics(TRUTH):
        ts = data[spec.name]["timestamp"]
        assert len(ts) == n, spec.name
        assert ts[0] == 0 and np.all(np.diff(ts) == 4000), spec.name       # µs of flight time
    link = data["link_stats"]
    assert 0.09 < np.median(np.diff(link["timestamp"])) / 1e6 < 0.11     # 10 Hz
    assert np.all(np.isnan(link["rate_hz"])) and np.all(link["drops"] == 0)  # inproc: no link
    assert sink.stats["records_dropped"] == sink.stats["records_rejected"] == 0
    # the controller's view and the plant's truth are separate topics
    assert np.array_equal(data["rotors"]["command[3]"], res.record.view("out")["rotors"]["command"][:, 3])
    assert np.array_equal(data["sim_truth_contact"]["normal_force_N"],
                          res.record.view("truth")["contact"]["normal_force_N"])


def test_log_carries_the_config_as_parameters_and_the_facts_as_info(flight):
    path, res, _ = flight
    u = pyulog.ULog(str(path))
    p, info = u.initial_parameters, u.msg_info_dict
    cfg = res.cfg
    assert p["tank.min_J"] == pytest.approx(cfg.tank.min_J)
    assert p["controller.rate_hz"] == RATE
    assert p["vehicle.spin_1"] == cfg.vehicle.spin[1]
    assert p["controller.observer_gain_1_s_5"] == pytest.approx(cfg.controller.observer_gain_1_s[5])
    assert p["tank.enabled"] == 1 and isinstance(p["tank.enabled"], int)      # bools as int
    assert info["tank.topology"] == "wrench-only"                             # strings as info
    expected_params, expected_info = config_parameters(cfg)
    assert set(expected_params) <= set(p) and set(expected_info) <= set(info)
    assert info["sys_name"] == "hexa-interaction" and info["ver_sw"]
    assert info["time_ref_utc"] == 0 and re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ", info["start_time_utc"])
    assert info["scenario"] == "paper-sim" and info["control_rate_hz"] == RATE
    scen = tomllib.loads("".join(u.msg_info_multiple_dict["scenario_toml"][0]))
    assert scen["name"] == "paper-sim" and scen["duration_s"] == DURATION
    assert [m.message for m in u.logged_messages if m.message.startswith("phase ")] == ["phase 0 approach at t=0.000 s",
                                                      "phase 1 regulate at t=6.000 s"]
    assert [m.timestamp for m in u.logged_messages if m.message.startswith("phase ")][1] == 6_000_000


def _leaves(dtype, prefix=""):
    """(dotted name, element count) of every leaf field of a record dtype."""
    out = []
    for name in dtype.names:
        fdt = dtype.fields[name][0]
        base, shape = (fdt.base, fdt.shape) if fdt.subdtype is not None else (fdt, ())
        if base.names is not None:
            out += _leaves(base, f"{prefix}{name}.")
        else:
            out.append((prefix + name, int(np.prod(shape)) if shape else 1))
    return out


RECORDS = {"meas": records.MEASURED, "ref": records.REFERENCE, "out": records.OUTPUTS, "truth": TRUTH}


def test_every_field_of_every_record_is_logged_exactly_once():
    want = {src: sorted(_leaves(dt)) for src, dt in RECORDS.items()}
    got = {src: [] for src in RECORDS}
    for spec in layout.row_topics(TRUTH):
        names = [f.name for f in spec.fields]
        assert len(names) == len(set(names)), spec.name
        for f in spec.fields:
            if f.src in got:
                got[f.src].append((".".join(f.path), f.count))
        # truth lives only in sim_truth_* topics; the controller's inputs/outputs never in them
        assert spec.truth == spec.name.startswith("sim_truth_") == all(f.src == "truth" for f in spec.fields)
    assert {src: sorted(v) for src, v in got.items()} == want


def test_every_record_field_of_a_flight_is_in_its_log_file_with_the_recorded_values(flight):
    path, res, _ = flight
    data = {d.name: d.data for d in pyulog.ULog(str(path)).data_list}
    rec = res.record
    for spec in layout.row_topics(TRUTH):
        for f in spec.fields:
            want = f.get(getattr(rec, f.src)[:rec.n]).astype(NP_TYPES[f.type])   # as the log stores it
            for j, key in enumerate(f.ulog_keys()):
                assert np.array_equal(data[spec.name][key], want[:, j], equal_nan=True), f"{spec.name}.{key}"


def _with_new_fields(dtype):
    """OUTPUTS with one more field in the tank group and one more group."""
    groups = []
    for g in dtype.names:
        sub = dtype.fields[g][0]
        fields = [(n, sub.fields[n][0]) for n in sub.names]
        if g == "tank":
            fields.append(("new_thing_J", records.F8))
        groups.append((g, np.dtype(fields, align=True)))
    groups.append(("extra", np.dtype([("gain", records.F4, 2)], align=True)))
    return np.dtype(groups, align=True)


def test_a_field_added_to_a_record_is_in_the_log_without_naming_it(monkeypatch, tmp_path):
    import offboard.flight
    bigger = _with_new_fields(records.OUTPUTS)
    monkeypatch.setattr(layout, "OUTPUTS", bigger)
    monkeypatch.setattr(offboard.flight, "OUTPUTS", bigger)
    topics = {t.name: t for t in layout.row_topics(TRUTH)}
    tank = [(f.name, f.type) for f in topics["energy_tank"].fields]
    assert tank[-1] == ("new_thing_J", "double") and ("energy_J", "double") in tank
    assert [(f.name, f.type, f.count) for f in topics["extra"].fields] == [("gain", "float", 2)]
    # and it reaches the file: a flight record of the bigger dtype through the recorder
    cfg = load_config()
    sc = load_scenario("paper-sim", ["scenario.duration_s=1"])
    sink = ULogSink(tmp_path / "f.ulg", cfg, sc, truth=TRUTH, sim_truth=False)
    rec = offboard.flight.FlightRecord(TRUTH, capacity=8)
    meas, ref, out = records.new(records.MEASURED), records.new(records.REFERENCE), np.zeros((), bigger)
    for k in range(30):
        out["tank"]["new_thing_J"] = 0.5 * k
        out["extra"]["gain"] = (k, -k)
        rec.append(k / RATE, 0, meas, ref, out)
        sink.on_row(rec, rec.n - 1)
    sink.close()
    data = {d.name: d.data for d in pyulog.ULog(str(tmp_path / "f.ulg")).data_list}
    assert np.array_equal(data["energy_tank"]["new_thing_J"], 0.5 * np.arange(30))
    assert np.array_equal(data["extra"]["gain[1]"], -np.arange(30, dtype=np.float32))


def test_text_stored_as_toml_reads_back_to_the_same_values():
    from flight_logs import toml_text
    d = {"a": 0.1, "b": 1e-09, "c": [1.0, 2.5e16, -0.0], "s": 'quote " and \\ and é', "t": True,
         "i": 7, "n": float("inf"), "e": [], "sub": {"x": [[0.0, 10.0], [2.0, 12.0]], "deep": {"k": "v"}},
         "rows": [{"name": "p1", "v": 1.5}, {"name": "p2", "v": 3}]}
    assert tomllib.loads(toml_text.dumps(d, "header\nline")) == d


def test_config_and_scenario_read_back_exactly(flight):
    path, res, _ = flight
    f = read_flight(path)
    assert f.cfg == effective_config(res.cfg, res.scenario) and f.scenario == res.scenario
    assert f.closed and f.warnings == [] and f.n == res.record.n
    for name in layout.SOURCES:
        got, want = f.record.view(name), res.record.view(name)
        if name in ("t", "phase", "meas", "ref"):
            assert np.array_equal(got, want), name


def test_log_file_is_named_by_utc_start_time_and_scenario(tmp_path):
    assert log_file_name("paper-sim", when=1797062400) == "2026-12-12T08-00-00Z_paper-sim.ulg"
    assert log_file_name("my wall/test", when=0) == "1970-01-01T00-00-00Z_my-wall-test.ulg"
    cfg = load_config(sets=[f"log.dir={json.dumps(str(tmp_path / 'logs'))}"])
    sc = load_scenario("paper-sim", ["scenario.duration_s=0.2"])
    a = open_flight_log(cfg, sc, sim_truth=True)
    b = open_flight_log(cfg, sc, sim_truth=True)        # same second: no overwrite
    for s in (a, b):
        run_inproc(cfg, sc, sinks=[s])
        s.close()
    assert Path(a.path).parent == tmp_path / "logs" and a.path != b.path
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d-\d\d-\d\dZ_paper-sim(-1)?\.ulg", Path(b.path).name)
    assert open_flight_log(load_config(sets=["log.enabled=false"]), sc, sim_truth=True) is None


def test_events_and_link_stats_from_a_provider_are_logged(tmp_path):
    cfg = load_config()
    sc = load_scenario("paper-sim", ["scenario.duration_s=1"])
    stats = {"rate_hz": 249.5, "latency_ms": 3.25, "drops": 2, "bad_packets": 7}
    sink = ULogSink(tmp_path / "f.ulg", cfg, sc, link_stats=lambda: stats, transport="udp", lockstep=False,
                    sim_truth=False)
    run_inproc(cfg, sc, sinks=[sink])
    sink.log("WARNING", "offboard lost: autopilot holds")
    sink.close()
    u = pyulog.ULog(str(tmp_path / "f.ulg"))
    link = next(d for d in u.data_list if d.name == "link_stats").data
    assert np.all(link["rate_hz"] == np.float32(249.5)) and np.all(link["bad_packets"] == 7)
    assert not any(d.name.startswith("sim_truth") for d in u.data_list)      # truth forced off
    msg = u.logged_messages[-1]
    assert msg.message == "offboard lost: autopilot holds" and msg.log_level_str() == "WARNING"
    assert msg.timestamp == int(round((1.0 - 1 / RATE) * 1e6))


# --- report -----------------------------------------------------------------------

def test_log_report_gives_the_same_figures_as_the_flights_summary(flight, tmp_path, capsys):
    path, res, _ = flight
    out = tmp_path / "report.json"
    assert log_report_main(_ns(file=str(path), json=str(out), figures=None)) == 0
    got = json.loads(out.read_text())
    want = json.loads(json.dumps(res.summary))
    assert got.pop("log_path") == str(path)
    # the verdict judges the harness's truth, setup is wall time: the log copies them from the
    # flight and says so
    assert set(got.pop("keys_from_flight_summary")) == {"setup_wall_s", "verdict", "verdict_reason"}
    assert got == want                                  # exact: what the summary needs is logged as double
    text = capsys.readouterr().out
    assert "same figures as the flight's summary" in text and "regulate" in text


def test_a_sim_over_mavlink_udp_logs_the_same_summary_and_replays_bit_for_bit(tmp_path):
    sim_link = pytest.importorskip("sitl.linked")
    cfg = load_config()
    sc = load_scenario("paper-sim", ["scenario.duration_s=3"])
    sink = ULogSink.for_flight(cfg, sc, transport="udp", log_dir=tmp_path, truth=TRUTH)
    res = sim_link.run_sim(cfg, sc, transport="udp", sinks=[sink])
    sink.close(res.summary)
    f = read_flight(sink.path)
    assert f.n > int(3 * RATE)                           # the app's exit hold is logged too ...
    s = summary_from_log(f)
    for key in ("phases", "passivity", "tank", "saturation", "sim_time_s", "lockstep", "transport"):
        assert s[key] == res.summary[key], key          # ... but is not part of the summary
    r = replay(f)
    assert r.commands_match and not r.mismatches()


def test_report_recomputes_the_summary_when_the_flight_recorded_none(tmp_path):
    res, _, _ = _fly(tmp_path / "f.ulg", summary=False, duration=7.0)
    s = summary_from_log(read_flight(tmp_path / "f.ulg"))
    for key in ("phases", "passivity", "tank", "saturation", "sim_time_s", "control_rate_hz", "scenario"):
        assert s[key] == res.summary[key], key
    assert 0 < s["wall_time_s"] < 10          # measured by the recorder (first to last row)


def test_report_writes_the_papers_figures_as_png(flight, tmp_path):
    path, _, _ = flight
    figs = tmp_path / "figs"
    assert log_report_main(_ns(file=str(path), json=None, figures=str(figs))) == 0
    names = sorted(p.name for p in figs.iterdir())
    assert names == [f"paper-sim_{k}.png" for k in ("energy", "force", "rotors", "tank")]
    import matplotlib.image as mpimg
    for p in figs.iterdir():
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        img = mpimg.imread(p)
        assert img.shape[1] >= 1000 and img.std() > 0.05      # a drawn figure, not a blank page


def test_log_list_shows_scenario_duration_result_and_tank_minimum(flight, tmp_path, capsys):
    path, res, _ = flight
    (tmp_path / path.name).write_bytes(path.read_bytes())
    (tmp_path / "junk.ulg").write_bytes(b"not a log")
    out = tmp_path / "list.json"
    assert log_list_main(_ns(dir=str(tmp_path), json=str(out))) == 0
    rows = {r["file"]: r for r in json.loads(out.read_text())}
    r = rows[path.name]
    assert r["scenario"] == "paper-sim" and r["duration_s"] == pytest.approx(DURATION)
    assert r["result"] == "passive" and r["tank_min_J"] == pytest.approx(res.summary["tank"]["min_J"])
    assert "not a ULog" in rows["junk.ulg"]["error"]
    text = capsys.readouterr().out
    assert "passive" in text and "unreadable" in text


def test_export_writes_one_csv_per_topic(flight, tmp_path):
    path, res, _ = flight
    assert log_export_main(_ns(file=str(path), csv=str(tmp_path / "csv"))) == 0
    files = {p.name for p in (tmp_path / "csv").iterdir()}
    for spec in (*layout.row_topics(TRUTH), layout.LINK_TOPIC):
        assert f"paper-sim_{spec.name}_0.csv" in files
    lines = (tmp_path / "csv" / "paper-sim_energy_tank_0.csv").read_text().splitlines()
    assert lines[0].startswith("timestamp,energy_J,alpha")
    assert len(lines) == res.record.n + 1
    assert float(lines[-1].split(",")[1]) == res.record.view("out")["tank"]["energy_J"][-1]   # doubles exactly


def test_log_commands_parse_like_the_cli_documents_them():
    from offboard.flightlog.cli import add_log_commands
    ap = argparse.ArgumentParser(prog="hexa log")
    add_log_commands(ap.add_subparsers(dest="cmd", required=True))
    a = ap.parse_args(["report", "f.ulg", "--json", "s.json", "--figures", "figs"])
    assert (a.func, a.file, a.json, a.figures) == (log_report_main, "f.ulg", "s.json", "figs")
    a = ap.parse_args(["replay", "f.ulg", "--tolerance", "1e-6"])
    assert (a.func, a.tolerance) == (log_replay_main, 1e-6)
    assert ap.parse_args(["list"]).dir == "logs" and ap.parse_args(["list", "d"]).func is log_list_main
    assert ap.parse_args(["export", "f.ulg", "--csv", "out"]).csv == "out"


# --- replay --------------------------------------------------------------------------

def test_replay_of_a_lockstep_flight_reproduces_the_commands_bit_for_bit(flight, capsys):
    path, _, _ = flight
    assert log_replay_main(_ns(file=str(path), tolerance=0.0, json=None)) == 0
    out = capsys.readouterr().out
    assert "match the log bit for bit" in out and "result     match" in out


def test_replay_detects_a_controller_that_differs_from_the_flown_one(flight):
    path, _, _ = flight
    f = read_flight(path)
    f.cfg = dataclasses.replace(f.cfg, tracking=dataclasses.replace(f.cfg.tracking, kp=0.61))
    res = replay(f)
    assert not res.commands_match and res.commands.first_t_s == pytest.approx(6.0)
    assert res.commands.max_abs > 1e-4 and res.mismatches()


# --- crash safety and bad input -------------------------------------------------------

CHILD = """
import sys, time
from offboard.config import load_config
from offboard.mission import load_scenario
from sitl.inproc import run_inproc
from sitl.world import TRUTH
from offboard.flightlog.recorder import ULogSink

class RealTime:
    '''Paces the lockstep loop at real time; prints the flight time reached.'''
    t0 = None
    last = -1.0
    def on_row(self, rec, i):
        t = float(rec.t[i])
        if self.t0 is None:
            self.t0 = time.monotonic()
        delay = self.t0 + t - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        if t - self.last >= 0.05:
            print(f"t {t:.3f}", flush=True)
            self.last = t

cfg = load_config()
sc = load_scenario("paper-sim")
sink = ULogSink(sys.argv[1], cfg, sc, truth=TRUTH, sim_truth=True)
run_inproc(cfg, sc, sinks=[sink, RealTime()])
"""


def test_sigkill_mid_flight_leaves_a_log_missing_at_most_the_last_second(tmp_path):
    path = tmp_path / "killed.ulg"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    child = subprocess.Popen([sys.executable, "-c", textwrap.dedent(CHILD), str(path)], env=env,
                             cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    reached = []

    def read():
        for line in child.stdout:
            reached.append(float(line.split()[1]))
    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 60
        while not reached or reached[-1] < 3.0:
            assert child.poll() is None, child.stderr.read()
            assert time.monotonic() < deadline, "flight did not start"
            time.sleep(0.01)
        child.send_signal(signal.SIGKILL)
        child.wait(10)
        reader.join(10)                                  # every line printed before the kill
    finally:
        if child.poll() is None:
            child.kill()
    t_kill = reached[-1]
    u = pyulog.ULog(str(path))
    last = max(d.data["timestamp"][-1] for d in u.data_list) / 1e6
    assert t_kill - 1.0 <= last <= t_kill + 0.2
    f = read_flight(path)
    assert not f.closed and any("not closed" in w for w in f.warnings)
    assert f.n >= int((t_kill - 1.0) * RATE)


def test_truncated_log_still_reports_with_a_warning(flight, tmp_path, capsys):
    path, _, _ = flight
    cut = tmp_path / "cut.ulg"
    data = path.read_bytes()
    cut.write_bytes(data[: len(data) // 2 + 123])
    assert log_report_main(_ns(file=str(cut), json=None, figures=None)) == 0
    err = capsys.readouterr().err
    assert "warning" in err and "not closed" in err and "Traceback" not in err
    assert log_replay_main(_ns(file=str(cut), tolerance=0.0, json=None)) == 0


@pytest.mark.parametrize("content, message", [
    (None, "no such file"),
    (b"hello, not a log at all", "not a ULog file"),
    (b"", "not a ULog file"),
    (b"ULog\x01\x12\x35\x01", "cut inside its header"),
])
def test_bad_log_files_give_a_one_line_error_not_a_traceback(tmp_path, capsys, content, message):
    path = tmp_path / "x.ulg"
    if content is not None:
        path.write_bytes(content)
    for main in (log_report_main, log_replay_main):
        assert main(_ns(file=str(path), json=None, figures=None, tolerance=0.0)) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1 and "Traceback" not in err


def test_a_ulog_that_is_not_ours_is_refused_for_report_but_exported(tmp_path, capsys):
    path = tmp_path / "px4.ulg"
    w = ULogWriter(path)
    topic = w.add_topic("sensor_combined", [("float[3]", "gyro_rad")])
    w.start()
    for i in range(10):
        w.write(topic, i * 1000, [0.1, 0.2, 0.3])
    w.close()
    assert log_report_main(_ns(file=str(path), json=None, figures=None)) == 2
    assert "not a hexa flight log" in capsys.readouterr().err
    assert log_export_main(_ns(file=str(path), csv=str(tmp_path / "csv"))) == 0
    assert (tmp_path / "csv" / "px4_sensor_combined_0.csv").read_text().count("\n") == 11
    assert log_list_main(_ns(dir=str(tmp_path / "nope"), json=None)) == 2


def test_unwritable_log_dir_warns_once_and_the_flight_goes_on(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("a file where the log dir should be")
    res, sink, warnings = _fly(blocker / "logs" / "f.ulg", duration=2.0)
    assert len(warnings) == 1 and "the flight goes on" in warnings[0]
    assert res.summary["sim_time_s"] == pytest.approx(2.0)


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full")
def test_full_disk_warns_once_and_the_flight_goes_on():
    res, sink, warnings = _fly("/dev/full", duration=2.0)
    assert len(warnings) == 1 and "No space" in warnings[0]
    assert res.summary["sim_time_s"] == pytest.approx(2.0) and sink.stats["write_errors"] == 1


def test_truth_is_logged_only_when_the_flight_has_some(flight, tmp_path):
    from offboard.flight import FlightRecord
    path, _, _ = flight
    assert read_flight(path).sim_truth and pyulog.ULog(str(path)).msg_info_dict["ver_hw"] == "SITL"
    cfg = load_config()
    sc = load_scenario("paper-sim", ["scenario.duration_s=1"])
    sink = ULogSink(tmp_path / "real.ulg", cfg, sc, truth=TRUTH, transport="serial", lockstep=False)
    rec = FlightRecord(TRUTH, capacity=8)        # a real flight: truth rows stay NaN
    meas, ref, out = records.new(records.MEASURED), records.new(records.REFERENCE), records.new(records.OUTPUTS)
    for k in range(100):
        rec.append(k / RATE, 0, meas, ref, out)
        sink.on_row(rec, rec.n - 1)
    sink.close()
    u = pyulog.ULog(str(tmp_path / "real.ulg"))
    assert not any(d.name.startswith("sim_truth") for d in u.data_list)
    assert u.msg_info_dict["sim_truth"] == 0 and u.msg_info_dict["ver_hw"] == "PX4 offboard"
    f = read_flight(tmp_path / "real.ulg")
    s = summary_from_log(f)
    assert f.n == 100 and s["passivity"]["max_energy_excess_J"] is None


def test_a_failing_link_stats_provider_or_missing_truth_never_stops_the_flight(tmp_path):
    from offboard.flight import FlightRecord
    cfg = load_config()
    sc = load_scenario("paper-sim", ["scenario.duration_s=1"])
    warnings = []

    def broken():
        raise RuntimeError("socket gone")
    sink = ULogSink(tmp_path / "f.ulg", cfg, sc, truth=TRUTH, sim_truth=True, link_stats=broken,
                    on_warning=warnings.append)
    rec = FlightRecord(None, capacity=4)           # truth asked for, the record has none
    meas, ref, out = records.new(records.MEASURED), records.new(records.REFERENCE), records.new(records.OUTPUTS)
    for k in range(60):
        rec.append(k / RATE, 0, meas, ref, out)
        sink.on_row(rec, rec.n - 1)
    sink.close()
    assert len(warnings) == 1 and "socket gone" in warnings[0]
    f = read_flight(tmp_path / "f.ulg")
    tr = f.record.view("truth")
    assert f.n == 60 and all(np.all(np.isnan(fld.get(tr)))
                             for spec in layout.row_topics(TRUTH) if spec.truth for fld in spec.fields)


def test_tlog_hook_records_raw_mavlink_packets(tmp_path):
    from pymavlink import mavutil
    from pymavlink.dialects.v20 import common as mavlink2
    cfg = load_config()
    sc = load_scenario("paper-sim", ["scenario.duration_s=0.2"])
    sink = ULogSink(tmp_path / "f.ulg", cfg, sc, tlog=True)
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    for _ in range(3):
        sink.tlog.write(mav.heartbeat_encode(13, 12, 0, 0, 0).pack(mav))
    run_inproc(cfg, sc, sinks=[sink])
    sink.close()
    conn = mavutil.mavlink_connection(str(tmp_path / "f.tlog"))
    msgs = [conn.recv_match(type="HEARTBEAT") for _ in range(3)]
    assert all(m is not None and m.type == 13 for m in msgs)


def test_recorder_benchmark_reports_its_cost_and_drops_no_record():
    """The cost itself is a benchmark figure (`hexa bench --only recorder`),
    never a timed assertion: this machine is shared and noisy."""
    import math
    from sitl.bench.recorder import run
    r = run(seconds=4.0, speed=20.0)
    assert all(math.isfinite(r[k]) and r[k] > 0 for k in
               ("recorder_median_us_per_period", "burst_recorder_trimmed_mean_us_per_period"))
    assert r["records_dropped"] == 0
