"""`hexa bench`: the speed targets, measured as medians in one run.

Benchmarks live here (and in each layer's bench module), never as timed
assertions in tests: the machine is shared and noisy.
"""
from __future__ import annotations

import importlib
import json
import statistics
import time
from pathlib import Path

import numpy as np

from offboard.argtypes import writable_file
from offboard.errors import ConfigError


def bench_controller(n: int = 20000) -> dict:
    """One controller step (spring, damper, observer, tracking, tank and
    allocation), in contact with tracking on, µs median."""
    from offboard.config import Config
    from offboard.mission import Mission, load_scenario
    from offboard.control.controller import Controller
    from offboard.control.records import MEASURED, new
    cfg = Config()
    sc = load_scenario("paper-sim")
    ctl = Controller(cfg)
    mis = Mission(sc)
    x = new(MEASURED)
    x["position"] = [0.43, 0.0, -1.626]
    x["q"] = [0.985, 0.0, -0.173, 0.0]
    ref = mis.reference(10.0)
    for _ in range(200):
        ctl.step(x, ref)
    samples = []
    for _ in range(n):
        t0 = time.perf_counter_ns()
        ctl.step(x, ref)
        samples.append(time.perf_counter_ns() - t0)
    s = np.array(samples) / 1e3
    return {"controller_step_median_us": float(np.median(s)), "controller_step_p99_us": float(np.percentile(s, 99))}


def bench_inproc(repeats: int = 5) -> dict:
    """In-process paper-sim (30 s at 250 Hz control, 1 kHz physics)."""
    from offboard.config import Config
    from offboard.mission import load_scenario
    from sitl.inproc import run_inproc
    cfg, sc = Config(), load_scenario("paper-sim")
    run_inproc(cfg, sc)
    rtf = [run_inproc(cfg, sc).summary["real_time_factor"] for _ in range(repeats)]
    return {"inproc_paper_sim_real_time_factor_median": statistics.median(rtf)}


def bench_physics(n: int = 20000) -> dict:
    from offboard.config import Config
    from offboard.mission import load_scenario
    from sitl.world import walls_array
    from sitl.physics.vehicle import Plant
    cfg = Config()
    pl = Plant(cfg.vehicle, cfg.sim, walls_array(load_scenario("paper-sim")))
    pl.reset(np.array([0.0, 0.0, -1.5]), np.eye(3))
    lam = pl.hover_thrust()
    pl.advance(lam, 0.001)
    t0 = time.perf_counter()
    pl.advance(lam, n * 0.001)
    return {"physics_step_us": (time.perf_counter() - t0) / n * 1e6}


GROUPS = {
    "controller": bench_controller,
    "physics": bench_physics,
    "inproc": bench_inproc,
    "ulog": "flight_logs.bench_ulog",
    "recorder": "sitl.bench.recorder",
    "telemetry": "offboard.telemetry.bench",
    "link": "sitl.bench.link",
    "bytecodes": "sitl.bench.bytecodes",
    "sweep": "sitl.bench.sweep",
    "px4_zenoh": "offboard.px4_zenoh.bench",
    "px4_zenoh_link": "sitl.bench.zenoh",
    "flights": "sitl.bench.flights",
}


def add_arguments(p) -> None:
    """The flags of `hexa bench`."""
    p.add_argument("--only", action="append", default=[], help="run only these benchmark groups")
    p.add_argument("--json", metavar="PATH")


def bench_main(args) -> int:
    only = set(getattr(args, "only", None) or [])
    unknown = sorted(only - set(GROUPS))
    if unknown:
        raise ConfigError(f"--only {', '.join(unknown)}: no such benchmark group ({', '.join(GROUPS)})")
    if getattr(args, "json", None):
        writable_file(args.json, "--json")
    results = {}
    for name, fn in GROUPS.items():
        if only and name not in only:
            continue
        try:
            if isinstance(fn, str):
                fn = importlib.import_module(fn).run
            r = fn()
        except ImportError as e:
            r = {"skipped": str(e)}
        except Exception as e:  # noqa: BLE001 - one failing group must not hide the others
            r = {"error": f"{type(e).__name__}: {e}"}
        results[name] = r
        for k, v in r.items():
            print(f"{name:<11} {k:<48} {v:.3f}" if isinstance(v, float) else f"{name:<11} {k:<48} {v}", flush=True)
    if getattr(args, "json", None):
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n")
    return 0
