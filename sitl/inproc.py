"""In-process closed loop: the plant's physics and the flight computer in one
process, the controller at its rate under zero-order hold, physics at
>= 1 kHz, run as compiled chunks (``sitl.loop.fly_periods``).  What crosses
the boundary goes through the very ODOMETRY and actuator encodings the link
uses, so a lockstep flight over a real link is identical.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from sitl.physics.sensors import FusedStateSensor
from sitl.physics.vehicle import Q_LAM_MAX

from offboard.config import Config
from offboard.flight import FlightComputer, FlightRecord
from offboard.mission import Scenario, effective_config
from sitl.loop import fly_periods
from sitl.verdict import flight_verdict
from sitl.world import TruthProbe, make_plant, summary_of, truth_record


@dataclass
class SimResult:
    summary: dict
    record: FlightRecord
    cfg: Config
    scenario: Scenario




def run_inproc(cfg: Config, sc: Scenario, *, true_vehicle=None, sinks=(), seed: int | None = None,
               realtime: bool = False) -> SimResult:
    """Fly the scenario in one process; ``sinks`` get ``on_row(rec, i)``.
    ``realtime`` paces the loop on the wall clock (for live telemetry).
    Setup -- building the flight and compiling (or loading) the kernels -- is
    timed apart (``setup_wall_s``) and never counted in ``real_time_factor``."""
    setup0 = time.perf_counter()
    cfg = effective_config(cfg, sc)
    fc = FlightComputer(cfg, sc)
    Ts = fc.Ts
    plant = make_plant(cfg, sc, true_vehicle)
    sensor = FusedStateSensor(cfg.sensor, fc.controller.rate_hz, cfg.sim.seed if seed is None else seed)
    probe = TruthProbe(plant, fc, sc, cfg.vehicle.mass_kg)
    n = int(round(sc.duration_s / Ts))
    rec = truth_record(n + 1)
    # the whole flight's references and noise draws up front (the mission is a
    # function of time; the sensor draws 12 normals per period when on)
    mis = fc.mission
    for k in range(n):
        mis.reference(k * Ts, rec.ref[k])
        rec.phase[k] = mis.phase_index(k * Ts)
    noise = sensor.rng.standard_normal((n, 12)) if cfg.sensor.enabled else np.zeros((n, 12))
    ctl = fc.controller
    n_sub = max(1, int(round(Ts / plant.h)))
    # chunks of compiled periods; the sinks see every new row in between
    chunk = 1 if realtime else (max(1, int(round(0.1 / Ts))) if sinks else n)

    def fly(k, k1):
        fly_periods(k, k1, Ts, n_sub, ctl.state, ctl.params, ctl.model, ctl.tank_enabled, ctl.topology == "paper",
                    sensor.state, sensor.params, noise,
                    plant.ps, plant.q, plant.J, plant.J_inv, plant.M, plant.r_tip, plant.feet, plant.walls,
                    plant.truth, plant.q[Q_LAM_MAX], plant.curve_k, probe.dm_g, probe.z0,
                    rec.t, rec.meas, rec.ref, rec.out, rec.truth)

    fly(0, 0)               # compiles (or loads) the loop: setup, not flight
    for s in sinks:         # sinks with kernels of their own compile now too
        warm = getattr(s, "warm", None)
        if callable(warm):
            try:
                warm()
            except Exception:  # noqa: BLE001 - a sink never stops the loop
                pass
    wall0 = time.perf_counter()
    setup = wall0 - setup0
    k = 0
    while k < n:
        k1 = min(n, k + chunk)
        fly(k, k1)
        for i in range(k, k1):
            rec.n = i + 1
            for s in sinks:
                try:
                    s.on_row(rec, i)
                except Exception:  # noqa: BLE001 - a sink never stops the loop
                    pass
        k = k1
        if realtime:
            lag = wall0 + k * Ts - time.perf_counter()
            if lag > 0:
                time.sleep(lag)
    rec.n = n
    wall = time.perf_counter() - wall0
    meta = {"scenario": sc.name, "transport": "inproc", "lockstep": not realtime,
            "sim_time_s": n * Ts, "wall_time_s": wall, "real_time_factor": n * Ts / wall if wall > 0 else None,
            "control_rate_hz": fc.controller.rate_hz, "tank_topology": cfg.tank.topology, "setup_wall_s": setup}
    summary = summary_of(rec, cfg, sc, meta)
    summary.update(flight_verdict(cfg, sc, rec, n))
    return SimResult(summary, rec, cfg, sc)
