"""MAVLink .tlog writer: pymavlink round-trip, layout, crash safety, failures."""
from __future__ import annotations

import os
import struct
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from flight_logs.tlog import TLogWriter

REPO = Path(__file__).resolve().parents[1]
T0_US = 1_765_526_400_000_000          # 2025-12-12T08:00:00Z in unix µs


def _heartbeat(custom_mode: int) -> bytes:
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    return mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_HEXAROTOR, mavlink2.MAV_AUTOPILOT_PX4, 0, custom_mode, 4, 3).pack(mav)


def _read_all(path: Path) -> list:
    conn = mavutil.mavlink_connection(str(path))
    messages = []
    while (msg := conn.recv_match()) is not None:
        messages.append(msg)
    conn.close()
    return messages


class _Warnings(list):
    def __call__(self, message: str) -> None:
        self.append(message)


def test_packets_and_their_timestamps_round_trip_through_pymavlink(tmp_path):
    path = tmp_path / "flight.tlog"
    with TLogWriter(path) as w:
        for i in range(20):
            w.write(_heartbeat(i), T0_US + 10_000 * i)
    assert w.stats["records_written"] == 20
    messages = _read_all(path)
    assert [m.custom_mode for m in messages] == list(range(20))
    assert all(m.get_type() == "HEARTBEAT" and m.type == mavlink2.MAV_TYPE_HEXAROTOR
               for m in messages)
    assert [round(m._timestamp * 1e6) for m in messages] == [T0_US + 10_000 * i for i in range(20)]


def test_each_record_is_big_endian_unix_microseconds_then_the_raw_packet(tmp_path):
    path = tmp_path / "layout.tlog"
    packets = [_heartbeat(1), bytes(range(12)), bytearray(b"\xfd\x00"), memoryview(b"xyz")]
    with TLogWriter(path) as w:
        for i, packet in enumerate(packets):
            w.write(packet, T0_US + i)
    expected = b"".join(struct.pack(">Q", T0_US + i) + bytes(p) for i, p in enumerate(packets))
    assert path.read_bytes() == expected


def test_default_timestamp_is_the_current_unix_time(tmp_path):
    path = tmp_path / "now.tlog"
    before = time.time_ns() // 1000
    with TLogWriter(path) as w:
        w.write(_heartbeat(0))
    after = time.time_ns() // 1000
    (stamp,) = struct.unpack(">Q", path.read_bytes()[:8])
    assert before <= stamp <= after


def test_bad_packets_and_timestamps_are_counted_and_warned_once_not_raised(tmp_path):
    warnings = _Warnings()
    path = tmp_path / "bad.tlog"
    with TLogWriter(path, on_warning=warnings) as w:
        w.write("not bytes", T0_US)
        w.write(_heartbeat(0), -1)
        w.write(None, T0_US)
        w.write(5, T0_US)                  # an int is not a packet (bytes(5) would be)
        w.write(_heartbeat(7), T0_US)
    assert w.stats["records_rejected"] == 4 and w.stats["records_written"] == 1
    assert len(warnings) == 1
    assert [m.custom_mode for m in _read_all(path)] == [7]


def test_tlog_cut_mid_record_still_reads_every_complete_packet(tmp_path):
    path = tmp_path / "full.tlog"
    with TLogWriter(path) as w:
        for i in range(10):
            w.write(_heartbeat(i), T0_US + i)
    raw = path.read_bytes()
    record = len(raw) // 10
    for cut in range(record * 6, record * 7 + 1):
        cut_path = tmp_path / "cut.tlog"
        cut_path.write_bytes(raw[:cut])
        assert [m.custom_mode for m in _read_all(cut_path)] == list(range(cut // record))


def test_sigkill_mid_stream_leaves_the_last_second_of_packets_on_disk(tmp_path):
    path = tmp_path / "killed.tlog"
    child = subprocess.Popen([sys.executable, "-c", textwrap.dedent("""
        import sys, time
        from pymavlink.dialects.v20 import common as m
        from flight_logs.tlog import TLogWriter
        mav = m.MAVLink(None, srcSystem=1, srcComponent=1)
        w = TLogWriter(sys.argv[1], flush_interval_s=0.25)
        print("started", flush=True)
        i = 0
        while True:
            w.write(m.MAVLink_heartbeat_message(13, 12, 0, i, 4, 3).pack(mav))
            i += 1
            time.sleep(0.001)
    """), str(path)], env=dict(os.environ, PYTHONPATH=str(REPO)), cwd=REPO,
        stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "started"
        time.sleep(2.0)
        kill_s = time.time()
        child.kill()
        child.wait(timeout=30)
    finally:
        child.kill()
        child.stdout.close()
    messages = _read_all(path)
    assert [m.custom_mode for m in messages] == list(range(len(messages)))
    assert 0 <= kill_s - messages[-1]._timestamp < 1.0


def test_unwritable_path_warns_once_and_keeps_accepting_packets(tmp_path):
    (tmp_path / "a_file").write_text("")
    warnings = _Warnings()
    w = TLogWriter(tmp_path / "a_file" / "x.tlog", on_warning=warnings)
    for i in range(100):
        w.write(_heartbeat(i), T0_US + i)
    w.close()
    w.close()
    assert len(warnings) == 1 and "cannot open log file" in warnings[0]
    assert w.stats["records_dropped"] == 100 and w.stats["write_errors"] == 1


def test_full_disk_warns_once_and_drops_packets():
    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full")
    warnings = _Warnings()
    w = TLogWriter("/dev/full", on_warning=warnings)
    for i in range(100):
        w.write(_heartbeat(i), T0_US + i)
    w.close()
    assert len(warnings) == 1 and "No space left" in warnings[0]
    assert w.stats["records_dropped"] == 100


def test_packets_written_after_close_are_dropped_not_raised(tmp_path):
    path = tmp_path / "closed.tlog"
    w = TLogWriter(path)
    w.write(_heartbeat(1), T0_US)
    w.close()
    w.write(_heartbeat(2), T0_US + 1)
    assert w.stats["records_written"] == 1 and w.stats["records_dropped"] == 1
    assert [m.custom_mode for m in _read_all(path)] == [1]


def test_pending_packets_are_flushed_at_interpreter_exit_without_close(tmp_path):
    path = tmp_path / "exit.tlog"
    result = subprocess.run([sys.executable, "-c", textwrap.dedent("""
        import sys
        from flight_logs.tlog import TLogWriter
        w = TLogWriter(sys.argv[1], flush_interval_s=60)
        for i in range(1000):
            w.write(bytes([0xfe, 0, i % 256]), 1000 + i)
    """), str(path)], env=dict(os.environ, PYTHONPATH=str(REPO)), cwd=REPO,
        capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert len(path.read_bytes()) == 1000 * 11
