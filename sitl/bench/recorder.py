"""Benchmark of the flight recorder on the control thread.

``run()`` flies a short paper-sim once (to get realistic rows), tiles it into
a ``seconds``-long FlightRecord, then calls ``ULogSink.on_row`` for every
row as a flight loop would (paced at ``speed`` x real time), timing each call.  Reported in µs per control
period: the median (most periods only note the row), the mean (includes the
vectorised packing every ``batch_s``, i.e. the real average cost), p99 and
the worst call.  Target: <= 5 µs per record.  On a loaded machine the
mean is at the mercy of a few preempted calls, hence the trimmed mean.  The file
I/O runs on the ULog writer's thread and is not in these numbers.

    python -m sitl.bench.recorder
"""
from __future__ import annotations

import os
import statistics
import tempfile
import time

import numpy as np


def _rows(seconds: float):
    from offboard.config import load_config
    from offboard.flight import FlightRecord
    from offboard.mission import load_scenario
    from sitl.inproc import run_inproc
    from sitl.world import TRUTH
    cfg = load_config()
    sc = load_scenario("paper-sim", ["scenario.duration_s=8"])
    res = run_inproc(cfg, sc)
    src = res.record
    n = int(round(seconds * res.cfg.controller.rate_hz))
    reps = -(-n // src.n)
    rec = FlightRecord(TRUTH, capacity=n)
    Ts = 1.0 / res.cfg.controller.rate_hz
    rec.t[:n] = np.arange(n) * Ts
    for name in ("phase", "meas", "ref", "out", "truth"):
        getattr(rec, name)[:n] = np.concatenate([src.view(name)] * reps)[:n]
    rec.n = n
    return res.cfg, sc, rec


def _feed(sink, rec, period_s: float) -> tuple[list[int], int]:
    """on_row for every row, one every ``period_s`` of wall time (0: flat out);
    returns the per-call times (ns) and the loop's total (ns)."""
    clock = time.perf_counter_ns
    per = []
    start = clock()
    for i in range(rec.n):
        if period_s:
            delay = start * 1e-9 + i * period_s - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
        t0 = clock()
        sink.on_row(rec, i)
        per.append(clock() - t0)
    return per, clock() - start


def run(seconds: float = 20.0, speed: float = 10.0) -> dict[str, float]:
    """``seconds`` of flight at 250 Hz fed at ``speed`` x real time (the
    writer thread then sees a realistic data rate), plus the same flat out
    (``burst_*``: the writer is flooded, which shows as GIL contention)."""
    from offboard.flightlog.recorder import ULogSink
    from sitl.world import TRUTH
    cfg, sc, rec = _rows(seconds)
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for tag, period in (("", 1.0 / (cfg.controller.rate_hz * speed)), ("burst_", 0.0)):
            path = os.path.join(tmp, f"bench{tag}.ulg")
            sink = ULogSink(path, cfg, sc, truth=TRUTH, sim_truth=True, max_buffer_bytes=256 << 20)
            per, total = _feed(sink, rec, period)
            t0 = time.perf_counter()
            sink.close()
            close_s = time.perf_counter() - t0
            n = len(per)
            srt = sorted(per)
            batch_calls = srt[-max(1, n // sink._batch):]
            out.update({
                f"{tag}recorder_median_us_per_period": statistics.median(per) / 1e3,
                f"{tag}recorder_mean_us_per_period": sum(per) / n / 1e3,
                # the same without the slowest 0.1 % (preemption by other processes)
                f"{tag}recorder_trimmed_mean_us_per_period": sum(srt[:n - max(1, n // 1000)]) / (n - max(1, n // 1000)) / 1e3,
                f"{tag}recorder_p99_us": srt[int(0.99 * (n - 1))] / 1e3,
                f"{tag}recorder_max_us": srt[-1] / 1e3,
                f"{tag}recorder_batch_call_median_us": statistics.median(batch_calls) / 1e3,
                f"{tag}close_s": close_s,
                f"{tag}records_dropped": float(sink.stats["records_dropped"]),
            })
            if not tag:
                size = os.path.getsize(path)
                out.update({"rows_per_batch": float(sink._batch), "periods": float(n),
                            "speed_x_real_time": speed, "bytes_per_period": size / n,
                            "file_MB_per_flight_minute": size / seconds * 60 / 1e6})
    return out


if __name__ == "__main__":
    for key, value in run().items():
        print(f"{key:36s} {value:12.3f}")
