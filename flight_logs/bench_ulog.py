"""Benchmark of the ULog writer's hot path (the caller's-thread cost).

``run()`` streams ``n`` records of a realistic topic (timestamp + 40 floats,
the size of our controller state topic) into a temporary file as fast as
possible, timing every ``write()`` call, and reports medians and tails in µs.
Target: median <= 5 µs per record. The disk work happens on the writer thread
and is not part of these numbers, but it competes for the GIL, which shows in
the tail (p99/max), not in the median.

    python -c "from flight_logs.bench_ulog import run; print(run())"
"""
from __future__ import annotations

import os
import statistics
import tempfile
import time

import numpy as np

from flight_logs.ulog import ULogWriter

N_FLOATS = 40
_BATCH = 100   # records per batch for the timer-overhead-free estimate


def _quantile(sorted_ns: list[int], q: float) -> float:
    return sorted_ns[min(len(sorted_ns) - 1, int(q * len(sorted_ns)))] / 1000.0


def run(n: int = 200_000) -> dict[str, float]:
    """Return per-record write cost on the caller's thread, in µs (medians)."""
    clock = time.perf_counter_ns
    with tempfile.TemporaryDirectory() as tmp:
        writer = ULogWriter(os.path.join(tmp, "bench.ulg"))
        topic = writer.add_topic("controller_state", [("float", f"x{i}") for i in range(N_FLOATS)])
        writer.start()
        values = [0.1 * i for i in range(N_FLOATS)]
        array = np.array(values)

        per_record = []
        for i in range(n):
            t0 = clock()
            writer.write(topic, i, values)
            per_record.append(clock() - t0)

        per_batch = []
        for start in range(0, n // 10, _BATCH):
            t0 = clock()
            for i in range(start, start + _BATCH):
                writer.write(topic, i, values)
            per_batch.append((clock() - t0) / _BATCH)

        ndarray = []
        for i in range(n // 10):
            t0 = clock()
            writer.write(topic, i, array)
            ndarray.append(clock() - t0)

        timer = []
        for _ in range(10_000):
            t0 = clock()
            timer.append(clock() - t0)

        t0 = time.perf_counter()
        writer.close()
        close_s = time.perf_counter() - t0
        stats = writer.stats
        size = os.path.getsize(writer.path)

    per_record.sort()
    return {
        "ulog_write_median_us_per_record": statistics.median(per_record) / 1000.0,
        "ulog_write_p99_us": _quantile(per_record, 0.99),
        "ulog_write_p999_us": _quantile(per_record, 0.999),
        "ulog_write_max_us": per_record[-1] / 1000.0,
        "ulog_write_batched_median_us_per_record": statistics.median(per_batch) / 1000.0,
        "ulog_write_ndarray_median_us_per_record": statistics.median(ndarray) / 1000.0,
        "timer_overhead_median_us": statistics.median(timer) / 1000.0,
        "record_bytes": float(topic.record_bytes),
        "file_MB": size / 1e6,
        "close_s": close_s,
        "records_written": float(stats["records_written"]),
        "records_dropped": float(stats["records_dropped"]),
    }


if __name__ == "__main__":
    for key, value in run().items():
        print(f"{key:42s} {value:10.3f}")
