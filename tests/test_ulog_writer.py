"""ULog writer: pyulog round-trips, crash safety, failure handling, shutdown."""
from __future__ import annotations

import errno
import math
import os
import random
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import pyulog

from flight_logs import ulog
from flight_logs.ulog import ULogWriter

REPO = Path(__file__).resolve().parents[1]
ALL_TYPES = [("float", "f32"), ("double", "f64"), ("uint8_t", "u8"), ("int8_t", "i8"),
             ("uint16_t", "u16"), ("int16_t", "i16"), ("uint32_t", "u32"), ("int32_t", "i32"),
             ("uint64_t", "u64"), ("int64_t", "i64"), ("bool", "flag"), ("char", "letter"),
             ("float[6]", "thrust")]


def _values(i: int) -> list:
    return [i + 0.25, -i / 3, i % 256, -(i % 128), 60000 - i, -30000 + i, 4_000_000_000 - i,
            -2_000_000_000 + i, 2**63 + i, -2**62 - i, i % 2 == 0, ord("a") + i % 26,
            *[0.1 * i + k for k in range(6)]]


def _wait_for(predicate, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, "condition not reached"
        time.sleep(0.005)


def _run_python(code: str, *args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code), *args], env=env,
                          cwd=REPO, capture_output=True, text=True, timeout=timeout)


class _Warnings(list):
    def __call__(self, message: str) -> None:
        self.append(message)


# --- round trip through pyulog ------------------------------------------------

def test_every_field_type_info_parameter_and_message_round_trips_through_pyulog(tmp_path):
    path = tmp_path / "flight.ulg"
    w = ULogWriter(path, start_timestamp_us=123)
    w.add_info("sys_name", "hexa-sim")
    w.add_info("ver_sw", "0123abcd")
    w.add_info("scenario", "paper-sim")
    w.add_info("seed", 7)
    w.add_info("mass_kg", 1.6)
    w.add_parameter("MC_ROLL_P", 6.5)
    w.add_parameter("COM_OF_LOSS_T", 1)
    w.add_parameter("TANK_INITIAL_ENERGY_J", 100.0)   # longer than PX4's 16 chars: kept as is
    everything = w.add_topic("everything", ALL_TYPES)
    w.start()
    for i in range(50):
        w.write(everything, 1000 + 10 * i, _values(i))
    w.log("ERR", "rotor 3 saturated", 1200)
    w.log("INFO", "offboard engaged", 1300)
    w.close()
    assert w.stats["records_written"] == 52
    assert w.stats["records_dropped"] == w.stats["records_rejected"] == w.stats["write_errors"] == 0

    log = pyulog.ULog(str(path))
    assert not log.file_corruption
    assert log.start_timestamp == 123
    assert {k: log.msg_info_dict[k] for k in ("sys_name", "ver_sw", "scenario", "seed")} == {
        "sys_name": "hexa-sim", "ver_sw": "0123abcd", "scenario": "paper-sim", "seed": 7}
    assert log.msg_info_dict["mass_kg"] == 1.6
    assert log.initial_parameters == {"MC_ROLL_P": 6.5, "COM_OF_LOSS_T": 1,
                                      "TANK_INITIAL_ENERGY_J": 100.0}
    assert [(m.log_level_str(), m.timestamp, m.message) for m in log.logged_messages] == [
        ("ERROR", 1200, "rotor 3 saturated"), ("INFO", 1300, "offboard engaged")]

    (data,) = log.data_list
    assert data.name == "everything" and data.multi_id == 0
    assert [f.field_name for f in data.field_data] == (
        ["timestamp"] + [n for _, n in ALL_TYPES[:-1]] + [f"thrust[{k}]" for k in range(6)])
    np.testing.assert_array_equal(data.data["timestamp"], 1000 + 10 * np.arange(50))
    expected = np.array([_values(i) for i in range(50)], dtype=object)
    for column, name in enumerate([n for _, n in ALL_TYPES[:-1]] + [f"thrust[{k}]" for k in range(6)]):
        got = data.data[name]
        want = expected[:, column]
        if got.dtype.kind == "f":
            np.testing.assert_array_equal(got, np.array(want, dtype=got.dtype), err_msg=name)
        else:
            assert [int(v) for v in got] == [int(v) for v in want], name


def test_several_topics_and_multi_instances_are_separate_datasets_in_pyulog(tmp_path):
    path = tmp_path / "multi.ulg"
    w = ULogWriter(path)
    odom = w.add_topic("vehicle_odometry", [("float[3]", "position"), ("float[4]", "q")])
    motor0 = w.add_topic("actuator_motors", [("float[6]", "control")], multi_id=0)
    motor1 = w.add_topic("actuator_motors", [("float[6]", "control")], multi_id=1)
    w.start()
    for i in range(100):
        w.write(odom, 4000 * i, [i, 2 * i, 3 * i, 1, 0, 0, 0])
        w.write(motor0, 4000 * i + 1, [0.5] * 6)
        if i % 2:
            w.write(motor1, 4000 * i + 2, [0.1 * k for k in range(6)])
    w.close()

    log = pyulog.ULog(str(path))
    by_key = {(d.name, d.multi_id): d for d in log.data_list}
    assert set(by_key) == {("vehicle_odometry", 0), ("actuator_motors", 0), ("actuator_motors", 1)}
    o = by_key["vehicle_odometry", 0].data
    np.testing.assert_array_equal(o["position[2]"], 3 * np.arange(100, dtype=np.float32))
    np.testing.assert_array_equal(o["q[0]"], np.ones(100, dtype=np.float32))
    assert len(by_key["actuator_motors", 0].data["timestamp"]) == 100
    m1 = by_key["actuator_motors", 1].data
    np.testing.assert_array_equal(m1["timestamp"], 4000 * np.arange(1, 100, 2) + 2)
    np.testing.assert_array_equal(m1["control[5]"], np.full(50, 0.5, dtype=np.float32))


def test_numpy_arrays_and_nan_values_are_accepted_as_record_values(tmp_path):
    path = tmp_path / "np.ulg"
    with ULogWriter(path) as w:
        t = w.add_topic("est", [("double[3]", "force"), ("float", "energy")])
        w.start()
        w.write(t, 10, np.array([1.0, np.nan, -np.inf, 4.0]))
    d = pyulog.ULog(str(path)).data_list[0].data
    assert d["force[0]"][0] == 1.0 and math.isnan(d["force[1]"][0])
    assert d["force[2]"][0] == -np.inf and d["energy"][0] == 4.0


def test_floats_beyond_float32_range_are_logged_as_infinities_not_rejected(tmp_path):
    path = tmp_path / "diverged.ulg"
    with ULogWriter(path) as w:
        t = w.add_topic("state", [("float[2]", "x"), ("double", "y"), ("uint8_t", "n")])
        w.start()
        w.write(t, 1, [1e300, -1e39, 1e300, 7])
    assert w.stats["records_rejected"] == 0
    d = pyulog.ULog(str(path)).data_list[0].data
    assert (d["x[0]"][0], d["x[1]"][0], d["y"][0], d["n"][0]) == (np.inf, -np.inf, 1e300, 7)


def test_long_text_is_stored_as_continued_info_multiple_messages(tmp_path):
    path = tmp_path / "m.ulg"
    scenario = "".join(f"[phase.{i}]\nforce_N = {i}.0  # é\n" for i in range(3000))
    assert len(scenario.encode()) > 65535           # too long for a single message
    with ULogWriter(path) as w:
        w.add_info_multiple("scenario_toml", scenario)
        w.start()
    log = pyulog.ULog(str(path))
    (chunks,) = log.msg_info_multiple_dict["scenario_toml"]
    assert len(chunks) > 1 and "".join(chunks) == scenario


def test_log_levels_accept_px4_names_syslog_and_python_logging_levels(tmp_path):
    path = tmp_path / "levels.ulg"
    with ULogWriter(path) as w:
        w.start()
        for level in ("EMERG", "ALERT", "CRIT", "ERR", "WARNING", "NOTICE", "INFO", "DEBUG",
                      3, 40, 30, 20, 10, "warn"):
            w.log(level, f"level {level}", 1)
        w.log("LOUD", "unknown level: rejected, not raised", 1)
    assert w.stats["records_rejected"] == 1
    levels = [m.log_level_str() for m in pyulog.ULog(str(path)).logged_messages]
    assert levels == ["EMERGENCY", "ALERT", "CRITICAL", "ERROR", "WARNING", "NOTICE", "INFO",
                      "DEBUG", "ERROR", "ERROR", "WARNING", "INFO", "DEBUG", "WARNING"]


def test_parameter_changed_in_flight_is_dated_by_the_preceding_record(tmp_path):
    path = tmp_path / "p.ulg"
    with ULogWriter(path) as w:
        w.add_parameter("MPC_XY_P", 0.875)   # params are float32: exact values
        t = w.add_topic("tick", [])
        w.start()
        w.write(t, 5_000_000, [])
        w.parameter_changed("MPC_XY_P", 1.25, 5_000_000)
        w.parameter_changed("NEW_INT", 3, 5_000_000)
    log = pyulog.ULog(str(path))
    assert log.initial_parameters == {"MPC_XY_P": 0.875}
    assert log.changed_parameters == [(5_000_000, "MPC_XY_P", 1.25), (5_000_000, "NEW_INT", 3)]


def test_bad_declarations_raise_at_setup_and_definitions_after_start_are_refused(tmp_path):
    w = ULogWriter(tmp_path / "x.ulg")
    bad_fields = [[("float", "timestamp")], [("float", "a"), ("float", "a")],
                  [("float16", "a")], [("float[0]", "a")], [("float", "has space")],
                  [("float[20000]", "a")]]
    for fields in bad_fields:
        with pytest.raises(ValueError):
            w.add_topic("t", fields)
    for bad in ("a:b", "with space", ""):
        with pytest.raises(ValueError):
            w.add_topic(bad, [])
    with pytest.raises(ValueError):
        w.add_parameter("X" * 250, 1)                     # ULog key length is a uint8
    with pytest.raises(ValueError):
        w.add_parameter("BIG", 2**31)                     # int parameters are int32_t
    with pytest.raises(ValueError):
        w.add_info("bad key", "x")
    w.add_topic("t", [("float", "a")])
    with pytest.raises(ValueError):
        w.add_topic("t", [("float", "a")])                # same instance twice
    with pytest.raises(ValueError):
        w.add_topic("t", [("double", "a")], multi_id=1)   # instances must share the format
    with pytest.raises(ValueError):
        w.add_topic("u", [], multi_id=256)
    t = w.add_topic("u", [])
    with pytest.raises(RuntimeError):
        w.write(t, 0, [])                                 # before start()
    w.start()
    for late in (lambda: w.add_topic("v", []), lambda: w.add_info("k", 1),
                 lambda: w.add_parameter("P", 1), w.start):
        with pytest.raises(RuntimeError):
            late()
    w.close()


def test_records_that_do_not_fit_the_topic_are_counted_and_warned_once_not_raised(tmp_path):
    warnings = _Warnings()
    path = tmp_path / "r.ulg"
    with ULogWriter(path, on_warning=warnings) as w:
        t = w.add_topic("t", [("float", "a"), ("uint8_t", "b")])
        w.start()
        w.write(t, 1, [1.0, 2])
        w.write(t, 2, [1.0])             # too few values
        w.write(t, 3, [1.0, 300])        # out of range for uint8_t
        w.write(t, 4, [1.0, 2.5])        # float for an integer field
        w.write(t, -5, [1.0, 2])         # negative timestamp
        w.write(t, 6, None)              # not a sequence
        w.log("INFO", "negative time", -1)
        w.write(t, 7, [3.0, 4])
    assert w.stats["records_rejected"] == 6
    assert w.stats["records_written"] == 2
    assert len(warnings) == 1 and "takes 2 values" in warnings[0]
    np.testing.assert_array_equal(pyulog.ULog(str(path)).data_list[0].data["timestamp"], [1, 7])


# --- crash safety ----------------------------------------------------------------

def test_sigkill_mid_flight_leaves_a_log_pyulog_reads(tmp_path):
    path = tmp_path / "killed.ulg"
    child = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent("""
            import sys, time
            from flight_logs.ulog import ULogWriter
            w = ULogWriter(sys.argv[1], flush_interval_s=0.25)
            t = w.add_topic("controller_state", [("float[40]", "x"), ("uint32_t", "seq")])
            w.start()
            print("started", flush=True)
            seq = 0
            while True:
                w.write(t, time.monotonic_ns() // 1000, [float(seq)] * 40 + [seq])
                seq += 1
                time.sleep(0.0005)
        """), str(path)],
        env=dict(os.environ, PYTHONPATH=str(REPO)), cwd=REPO, stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "started"
        time.sleep(2.0)
        kill_us = time.monotonic_ns() // 1000          # CLOCK_MONOTONIC is system-wide
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=30)
    finally:
        child.kill()
        child.stdout.close()

    log = pyulog.ULog(str(path))
    (data,) = log.data_list
    t, seq = data.data["timestamp"].astype(np.int64), data.data["seq"].astype(np.int64)
    assert len(t) > 100
    assert 0 <= kill_us - t[-1] < 1_000_000, "last record is more than 1 s before the kill"
    np.testing.assert_array_equal(seq, np.arange(len(seq)))   # no gap, no garbage
    np.testing.assert_array_equal(data.data["x[39]"], seq.astype(np.float32))
    assert log._sync_seq_cnt >= 2                              # periodic 'S' messages


def _small_log(path: Path) -> tuple[bytes, int, list[int]]:
    """A log with definitions and 60 records; returns bytes, data-section offset,
    and the end offset of each record."""
    w = ULogWriter(path)
    w.add_info("sys_name", "hexa")
    w.add_parameter("MC_ROLL_P", 6.5)
    t = w.add_topic("state", [("float[3]", "p"), ("uint16_t", "seq")])
    w.start()
    for i in range(30):
        w.write(t, 100 + i, [i, i, i, i])
    _wait_for(lambda: w.stats["records_written"] == 30)      # two batches, two syncs
    for i in range(30, 60):
        w.write(t, 100 + i, [i, i, i, i])
    w.close()
    raw = path.read_bytes()
    record = ulog._HEAD.size + 2 + 8 + 3 * 4 + 2
    sync = len(ulog._SYNC_RECORD)
    end = len(raw) - 2 * sync - 60 * record
    ends, pos = [], end + sync
    for i in range(60):
        pos += record
        ends.append(pos)
        if i == 29:
            pos += sync
    assert ends[-1] == len(raw)
    return raw, end, ends


def test_file_cut_at_any_byte_still_opens_with_every_complete_record(tmp_path):
    raw, data_start, record_ends = _small_log(tmp_path / "full.ulg")
    cut_path = tmp_path / "cut.ulg"
    rng = random.Random(1234)
    # every byte of the definitions, and random cuts in the data section
    cuts = list(range(16, data_start + 1)) + rng.sample(range(data_start, len(raw)), 150)
    for cut in cuts:
        cut_path.write_bytes(raw[:cut])
        log = pyulog.ULog(str(cut_path))                  # must not raise
        complete = sum(end <= cut for end in record_ends)
        seqs = [list(d.data["seq"]) for d in log.data_list]
        assert seqs == ([list(range(complete))] if complete else []), f"cut at {cut}"


def test_sync_messages_let_pyulog_recover_records_after_a_zeroed_region(tmp_path):
    # zero-filled blocks are what a filesystem typically leaves after a power cut
    raw, data_start, record_ends = _small_log(tmp_path / "full.ulg")
    damaged = bytearray(raw)
    damaged[record_ends[5]:record_ends[12]] = bytes(record_ends[12] - record_ends[5])
    path = tmp_path / "damaged.ulg"
    path.write_bytes(bytes(damaged))
    log = pyulog.ULog(str(path))
    seq = list(log.data_list[0].data["seq"])
    assert seq[:6] == list(range(6))
    assert seq[-30:] == list(range(30, 60))               # everything after the next sync


# --- failures: never raise, warn once, count -----------------------------------

def test_unwritable_path_warns_once_and_keeps_accepting_records(tmp_path):
    (tmp_path / "a_file").write_text("not a directory")
    warnings = _Warnings()
    w = ULogWriter(tmp_path / "a_file" / "logs" / "flight.ulg", on_warning=warnings)
    t = w.add_topic("t", [("float", "a")])
    w.start()
    for i in range(1000):
        w.write(t, i, [i])
        w.log("INFO", "still flying", i)
    _wait_for(lambda: warnings)
    for i in range(1000):
        w.write(t, i, [i])
    w.close()
    w.close()
    assert len(warnings) == 1 and "cannot open log file" in warnings[0]
    stats = w.stats
    assert stats["records_written"] == 0 and stats["write_errors"] == 1
    assert stats["records_dropped"] == 3000


def test_full_disk_warns_once_and_drops_records(tmp_path):
    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full")
    warnings = _Warnings()
    w = ULogWriter("/dev/full", on_warning=warnings)
    t = w.add_topic("t", [("float", "a")])
    w.start()
    for i in range(500):
        w.write(t, i, [i])
    w.close()
    assert len(warnings) == 1 and "No space left" in warnings[0]
    assert w.stats["records_dropped"] == 500 and w.stats["write_errors"] == 1


class _FillingFile:
    """A file that reports ENOSPC once ``capacity`` bytes are written."""

    def __init__(self, path, capacity: int):
        self._f, self._room = open(path, "wb"), capacity

    def write(self, data: bytes) -> int:
        if len(data) > self._room:
            self._f.write(data[:self._room])
            self._room = 0
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self._room -= len(data)
        return self._f.write(data)

    def flush(self) -> None:
        self._f.flush()

    def close(self) -> None:
        self._f.close()


def test_disk_filling_up_mid_flight_warns_once_and_keeps_earlier_records_readable(
        tmp_path, monkeypatch):
    path = tmp_path / "full_disk.ulg"
    monkeypatch.setattr(ulog, "_open_log_file", lambda p: _FillingFile(p, capacity=4000))
    warnings = _Warnings()
    w = ULogWriter(path, on_warning=warnings)
    t = w.add_topic("t", [("float[4]", "a"), ("uint32_t", "seq")])
    w.start()
    seq = 0
    for _ in range(3):        # several batches: the disk fills up during one of them
        for _ in range(40):
            w.write(t, seq, [1, 2, 3, 4, seq])
            seq += 1
        _wait_for(lambda: sum(w.stats[k] for k in ("records_written", "records_dropped")) == seq)
    w.close()
    assert len(warnings) == 1 and "No space left" in warnings[0]
    stats = w.stats
    assert stats["write_errors"] == 1
    assert stats["records_written"] + stats["records_dropped"] == seq
    assert 0 < stats["records_written"] < seq
    log = pyulog.ULog(str(path))                           # partial record at the end is fine
    got = list(log.data_list[0].data["seq"])
    # the batch that hit the full disk is counted as dropped, though part of it got out
    assert got == list(range(len(got))) and stats["records_written"] <= len(got) < seq


class _HungFile:
    """A file whose writes block until ``release`` is set (a stuck disk)."""

    def __init__(self, path, release: threading.Event):
        self._f, self._release = open(path, "wb"), release

    def write(self, data: bytes) -> int:
        self._release.wait()
        return self._f.write(data)

    def flush(self) -> None:
        self._f.flush()

    def close(self) -> None:
        self._f.close()


def test_stalled_disk_bounds_memory_drops_records_and_marks_a_dropout(tmp_path, monkeypatch):
    release = threading.Event()
    monkeypatch.setattr(ulog, "_open_log_file", lambda p: _HungFile(p, release))
    path = tmp_path / "stalled.ulg"
    warnings = _Warnings()
    w = ULogWriter(path, max_buffer_bytes=10_000, on_warning=warnings)
    t = w.add_topic("t", [("float[10]", "a")])
    w.start()
    for i in range(1000):                                  # 53 kB of records
        w.write(t, 1000 * i, [i] * 10)
        assert w._pending <= 10_000
    release.set()
    w.close()
    stats = w.stats
    assert stats["records_dropped"] > 0
    assert stats["records_written"] + stats["records_dropped"] == 1000
    assert any("cannot keep up" in m for m in warnings)
    log = pyulog.ULog(str(path))
    assert len(log.data_list[0].data["timestamp"]) == stats["records_written"]
    assert log.dropouts and log.dropouts[0].duration > 0   # the gap is visible in the log


@pytest.mark.timeout(60)
def test_close_returns_even_when_the_disk_hangs(tmp_path, monkeypatch):
    release = threading.Event()
    monkeypatch.setattr(ulog, "_open_log_file", lambda p: _HungFile(p, release))
    warnings = _Warnings()
    w = ULogWriter(tmp_path / "hung.ulg", on_warning=warnings)
    w.start()
    w.close(timeout_s=0.1)
    assert any("still busy" in m for m in warnings)
    release.set()
    w._thread.join(10)


def test_close_is_idempotent_and_later_records_are_dropped_not_raised(tmp_path):
    path = tmp_path / "c.ulg"
    w = ULogWriter(path)
    t = w.add_topic("t", [("float", "a")])
    w.start()
    w.write(t, 1, [1.0])
    w.close()
    w.close()
    w.write(t, 2, [2.0])
    w.log("INFO", "after close", 3)
    assert w.stats["records_written"] == 1 and w.stats["records_dropped"] == 2
    assert list(pyulog.ULog(str(path)).data_list[0].data["timestamp"]) == [1]


def test_closing_an_unstarted_writer_creates_no_file(tmp_path):
    w = ULogWriter(tmp_path / "never.ulg")
    w.close()
    assert not (tmp_path / "never.ulg").exists()


def test_pending_records_are_flushed_at_interpreter_exit_without_close(tmp_path):
    path = tmp_path / "exit.ulg"
    result = _run_python("""
        import sys
        from flight_logs.ulog import ULogWriter
        w = ULogWriter(sys.argv[1], flush_interval_s=60)   # no periodic flush before exit
        t = w.add_topic("t", [("uint32_t", "seq")])
        w.start()
        for i in range(5000):
            w.write(t, i, [i])
    """, str(path))
    assert result.returncode == 0, result.stderr
    assert list(pyulog.ULog(str(path)).data_list[0].data["seq"]) == list(range(5000))


def test_interpreter_exit_does_not_hang_on_a_stuck_disk(tmp_path):
    result = _run_python("""
        import sys, threading
        from flight_logs import ulog
        class Stuck:
            def write(self, data): threading.Event().wait()
        ulog._open_log_file = lambda path: Stuck()
        w = ulog.ULogWriter(sys.argv[1])
        w.start()
        print("exiting", flush=True)
    """, str(tmp_path / "stuck.ulg"), timeout=60)
    assert result.returncode == 0 and "exiting" in result.stdout, result.stderr


def test_writes_from_several_threads_all_arrive(tmp_path):
    path = tmp_path / "threads.ulg"
    with ULogWriter(path) as w:
        topics = [w.add_topic("t", [("uint32_t", "seq")], multi_id=k) for k in range(4)]
        w.start()
        threads = [threading.Thread(target=lambda tp=tp: [w.write(tp, i, [i]) for i in range(5000)])
                   for tp in topics]
        for th in threads:
            th.start()
        for th in threads:
            th.join()
    log = pyulog.ULog(str(path))
    assert sorted(d.multi_id for d in log.data_list) == [0, 1, 2, 3]
    for d in log.data_list:
        assert list(d.data["seq"]) == list(range(5000))


def test_benchmark_reports_median_and_tail_write_cost():
    from flight_logs.bench_ulog import run
    result = run(n=2000)
    assert {"ulog_write_median_us_per_record", "ulog_write_p99_us"} <= result.keys()
    assert 0 < result["ulog_write_median_us_per_record"] <= result["ulog_write_p99_us"]
    assert result["records_written"] + result["records_dropped"] == 2000 + 200 + 200
