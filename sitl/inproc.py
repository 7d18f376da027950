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
from sitl.world import TruthProbe, make_plant, plant_vehicle, summary_of, truth_record


@dataclass
class SimResult:
    summary: dict
    record: FlightRecord
    cfg: Config
    scenario: Scenario




def fill_references(mis, Ts: float, n: int, ref_rows, phase_rows) -> None:
    """Rows 0..n-1 exactly as ``mis.reference(k * Ts, ref_rows[k])`` and
    ``mis.phase_index(k * Ts)`` give them, the mission evaluated only where
    its reference can change -- phase starts, ramp periods, force steps,
    sinusoidal forces -- and every constant stretch copied as one block
    (~10 ms of Python per 10 s flight otherwise: a quarter of a sweep run)."""
    t = np.arange(n) * Ts
    t0 = np.asarray(mis.t0, float)
    idx = np.maximum(0, np.searchsorted(t0, t, side="right") - 1)
    phase_rows[:n] = idx
    starts = []
    for i, ph in enumerate(mis.phases):
        ks = np.flatnonzero(idx == i)
        if ks.size == 0:
            continue
        a, b = int(ks[0]), int(ks[-1]) + 1
        tr = t[a:b] - ph.t0_s
        if ph.tracking and not ph.force_steps_N and ph.force_amp_N and ph.force_freq_hz:
            starts.extend(range(a, b))              # the force changes every period
            continue
        starts.append(a)
        if ph.ramp_s > 0 and i > 0:
            starts.extend(int(k) for k in a + np.flatnonzero(tr < ph.ramp_s))
            ramp_end = a + int(np.count_nonzero(tr < ph.ramp_s))
            if ramp_end < b:
                starts.append(ramp_end)
        if ph.tracking and ph.force_steps_N:
            for ts, _ in ph.force_steps_N:
                hit = np.flatnonzero(tr >= ts)
                if hit.size:
                    starts.append(a + int(hit[0]))
    starts = sorted(set(starts))
    for j, a in enumerate(starts):
        b = starts[j + 1] if j + 1 < len(starts) else n
        mis.reference(t[a], ref_rows[a])
        if b > a + 1:
            ref_rows[a + 1:b] = ref_rows[a]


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
    vehicle = true_vehicle if true_vehicle is not None else plant_vehicle(cfg, sc)
    plant = make_plant(cfg, sc, vehicle)
    sensor = FusedStateSensor(cfg.sensor, fc.controller.rate_hz, cfg.sim.seed if seed is None else seed)
    probe = TruthProbe(plant, fc, sc, cfg.vehicle.mass_kg)
    n = int(round(sc.duration_s / Ts))
    rec = truth_record(n + 1)
    # the whole flight's references and noise draws up front (the mission is a
    # function of time; the sensor draws 12 normals per period when on)
    fill_references(fc.mission, Ts, n, rec.ref, rec.phase)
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
    summary = summary_of(rec, cfg, sc, meta, vehicle=vehicle)
    summary.update(flight_verdict(cfg, sc, rec, n))
    return SimResult(summary, rec, cfg, sc)
