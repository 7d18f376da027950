"""Sweep throughput: runs of the 10 s contact scenario per second on all
cores, and what that means for the target (>= 1000 runs in < 10 min on 2
cores).

Measured, not assumed: a batch of real sweep cases (the built-in
``passivity`` spec, every variation on, tank on) through the same
ProcessPoolExecutor path as ``hexa sweep``, pool start-up (worker spawn and
numba cache load) timed apart from the steady rate.  The extrapolation is
``startup + 1000 / rate``.
"""
from __future__ import annotations

import os
import time


def run(n_runs: int = 120, workers: int | None = None) -> dict:
    from concurrent.futures import ProcessPoolExecutor, wait

    from sitl.sweep.cases import make_cases
    from sitl.sweep.runner import _warm, run_case
    from sitl.sweep.spec import load_spec

    workers = workers or os.cpu_count() or 1
    spec = load_spec("passivity", samples=n_runs, groups=["tank:wrench-only"])
    t0 = time.perf_counter()
    cases = make_cases(spec)
    t_cases = time.perf_counter() - t0
    with ProcessPoolExecutor(max_workers=workers, initializer=_warm) as ex:
        t1 = time.perf_counter()
        wait([ex.submit(_warm) for _ in range(workers)])      # every worker up and warm
        t_start = time.perf_counter() - t1
        t2 = time.perf_counter()
        done = [f.result() for f in [ex.submit(run_case, c) for c in cases]]
        t_batch = time.perf_counter() - t2
    per_run = [v.get("wall_time_s", float("nan")) for _, v in done]
    sim_s = sum(c.scenario.duration_s for c in cases)
    rate = len(cases) / t_batch
    t_1000 = t_start + t_cases / len(cases) * 1000 + 1000 / rate
    return {
        "workers": workers,
        "batch_runs": len(cases),
        "batch_wall_s": t_batch,
        "pool_startup_s": t_start,
        "case_build_ms_per_run": 1e3 * t_cases / len(cases),
        "runs_per_s": rate,
        "run_wall_median_s": sorted(per_run)[len(per_run) // 2],
        "sim_seconds_per_wall_second": sim_s / t_batch,
        "extrapolated_1000_runs_s": t_1000,
        "target_1000_runs_s": 600.0,
        "meets_target": bool(t_1000 < 600.0),
    }


if __name__ == "__main__":
    for k, v in run().items():
        print(f"{k:<32} {v}")
