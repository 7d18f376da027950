"""Flying a sweep's runs: one process per core or a Dask cluster; workers fly and judge."""
from __future__ import annotations

import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path


from offboard.config import load_config
from offboard.mission import Scenario, load_scenario

from sitl.sweep.spec import Spec
from sitl.sweep.cases import Case, make_cases


# ---------------------------------------------------------------------------
# running one case (worker side)

_CFG = None


def _base_config():
    global _CFG
    if _CFG is None:
        _CFG = load_config()
    return _CFG


def evaluate(sc: Scenario) -> dict:
    """Fly a scenario (its [config] and [plant] tables included) on the
    default config and judge it.  The one code path of sweeps and reruns."""
    from sitl.inproc import run_inproc
    from sitl.sweep.verdict import judge
    t0 = time.perf_counter()
    res = run_inproc(_base_config(), sc)
    v = judge(res)
    v["wall_time_s"] = time.perf_counter() - t0
    return v


def run_case(case: Case) -> tuple[int, dict]:
    try:
        v = evaluate(case.scenario)
        if case.max_tracking_rms_N is not None:
            rms = v.get("tracking_rms_error_N")
            v["tracks"] = bool(rms is not None and rms <= case.max_tracking_rms_N)
            v["ok"] = bool(v["ok"] and v["tracks"])
        return case.id, v
    except Exception as e:  # noqa: BLE001 - one bad run is a finding, not the end of the sweep
        return case.id, {"ok": False, "passive": False, "stable": False, "tank_ok": False,
                         "error": f"{type(e).__name__}: {e}"}


def _warm() -> None:
    """Pool initializer: load the numba cache once per worker, before the
    first timed case."""
    from sitl.inproc import run_inproc
    sc = load_scenario("contact-10s", ["scenario.duration_s=0.02"])
    run_inproc(_base_config(), sc)


# ---------------------------------------------------------------------------
# running a sweep


@dataclass
class SweepResult:
    spec: Spec
    cases: list
    verdicts: list
    wall_time_s: float
    engine: str
    workers: int

    def rows(self) -> list[dict]:
        return [{"id": c.id, "env": c.env, "group": c.group, "seed": c.seed, "values": c.values,
                 "overrides": c.overrides, **v} for c, v in zip(self.cases, self.verdicts)]


def run_sweep(spec: Spec, *, workers: int | None = None, dask: str | None = None, progress: bool = True,
              cases: list | None = None) -> SweepResult:
    """Fly every case of the spec; results in case order whatever the engine."""
    from tqdm import tqdm
    cases = make_cases(spec) if cases is None else cases
    verdicts: list = [None] * len(cases)
    pos = {c.id: k for k, c in enumerate(cases)}
    if len(pos) != len(cases):
        raise ValueError("run_sweep: case ids must be unique")
    t0 = time.perf_counter()
    bar = tqdm(total=len(cases), file=sys.stderr, disable=not progress, desc=f"sweep {spec.name}",
               unit="run", dynamic_ncols=True)
    try:
        if dask:
            from dask.distributed import Client
            from dask.distributed import as_completed as dask_completed
            client = dask if not isinstance(dask, str) else Client(dask, timeout="30s")
            try:
                n_workers = len(client.scheduler_info().get("workers", {}))
                futs = client.map(run_case, cases, pure=False)
                for fut in dask_completed(futs):
                    i, v = fut.result()
                    verdicts[pos[i]] = v
                    bar.update(1)
            finally:
                if isinstance(dask, str):
                    client.close()
            engine = f"dask {dask if isinstance(dask, str) else client.scheduler.address}"
        else:
            n_workers = max(1, workers or os.cpu_count() or 1)
            if n_workers == 1:
                for c in cases:
                    i, v = run_case(c)
                    verdicts[pos[i]] = v
                    bar.update(1)
            else:
                with ProcessPoolExecutor(max_workers=n_workers, initializer=_warm) as ex:
                    futs = [ex.submit(run_case, c) for c in cases]
                    for fut in as_completed(futs):
                        i, v = fut.result()
                        verdicts[pos[i]] = v
                        bar.update(1)
            engine = "local"
    finally:
        bar.close()
    return SweepResult(spec, cases, verdicts, time.perf_counter() - t0, engine, n_workers)


def rerun_case(path: str | Path) -> dict:
    """Verdict of a saved case flown alone (same code path as the sweep)."""
    return evaluate(load_scenario(str(path)))
