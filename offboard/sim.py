"""In-process closed loop: the plant's physics and the flight computer in one
process, the controller at its rate under zero-order hold, physics at
>= 1 kHz, run as compiled chunks (``sim_fast.fly_periods``).  What crosses
the boundary goes through the very ODOMETRY and actuator encodings the link
uses, so a lockstep flight over a real link is identical.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from sitl.physics.sensors import FusedStateSensor
from sitl.physics.vehicle import Q_LAM_MAX, Plant
from flight_logs.summary import Series, passivity_tolerance_J, summarize

from .config import Config, VehicleConfig, build, config_from_dict, deep_merge, to_dict
from .control.controller import O_ALPHA, O_ET, O_FEST, O_LAM, O_SAT, O_UNBOOKED, R_FCMD, R_TRACK
from .flight import FlightComputer, FlightRecord
from .geometry import euler_to_rot
from .mission import Scenario, walls_array

# truth columns recorded beside the controller's view (the controller never
# reads them): the layout lives with the compiled loop
from .sim_fast import (TR_EENV, TR_FN, TR_HSPR, TR_KE, TR_LAM, TR_PENV, TR_POS, TR_QUAT,  # noqa: E402,F401
                       TR_SIZE, TR_STORAGE, TR_VEL, TR_W, controller_truth_into, fly_periods,
                       plant_truth_into)


def effective_config(cfg: Config, sc: Scenario) -> Config:
    """The scenario's [config] table applies on top of the user's config."""
    if not sc.config:
        return cfg
    return config_from_dict(deep_merge(to_dict(cfg), sc.config))


@dataclass
class SimResult:
    summary: dict
    record: FlightRecord
    cfg: Config
    scenario: Scenario


def plant_vehicle(cfg: Config, sc: Scenario):
    """The TRUE vehicle: the controller's model with the scenario's [plant]
    overrides (mass/inertia errors); the model itself when there are none."""
    if not sc.plant:
        return cfg.vehicle
    return build(VehicleConfig, deep_merge(to_dict(cfg.vehicle), sc.plant), "scenario.plant.")


def make_plant(cfg: Config, sc: Scenario, true_vehicle=None) -> Plant:
    plant = Plant(true_vehicle or plant_vehicle(cfg, sc), cfg.sim, walls_array(sc))
    R0 = euler_to_rot(*np.radians(sc.initial.rpy_deg))
    plant.reset(np.asarray(sc.initial.position_m, float), R0, rotors_spinning=not sc.initial.on_ground)
    return plant


class TruthProbe:
    """Reads the plant's truth each period into a TR_* row.

    Two halves, so that the MAVLink plant (which has no controller) and the
    app (which has no plant) can each fill theirs: ``sample_plant`` (the
    plant's state, contact force and power) and :func:`complete_truth` (the
    spring energy at the true pose w.r.t. the command frame the controller
    accepted, and H_a)."""

    def __init__(self, plant: Plant, fc: FlightComputer | None, sc: Scenario, model_mass: float):
        self.plant = plant
        self.fc = fc
        self.row = np.zeros(TR_SIZE)
        self.wall_n = None
        if sc.walls:
            n = np.asarray(sc.walls[sc.contact_wall].normal, float)
            self.wall_n = n / np.linalg.norm(n)
        # a model mass error leaves a residual gravity field: conservative,
        # so it belongs to the (passive) environment's port
        self.dm_g = (plant.mass - model_mass) * plant.q[1]
        self.e_grav = 0.0
        self.z0 = float(plant.pos[2])

    def sample_plant(self, r: np.ndarray | None = None) -> np.ndarray:
        pl = self.plant
        r = self.row if r is None else r
        plant_truth_into(pl.ps, pl.truth, pl.mass, pl.J, self.dm_g, self.z0, r)
        return r

    def sample(self) -> np.ndarray:
        return complete_truth(self.sample_plant(), self.fc.controller)


def complete_truth(r: np.ndarray, ctl) -> np.ndarray:
    """The controller's half of a truth row (right after its step)."""
    controller_truth_into(r, ctl.state, ctl.out, ctl.r_tip, ctl.Kt, ctl.Go, ctl.tank_enabled,
                          ctl.topology == "paper")
    return r


def series_from_record(rec: FlightRecord, phase_names, tank_enabled, n: int | None = None,
                       lam_limits=(0.0, float("inf"))) -> Series:
    """The summary's series from the first ``n`` rows (default: all);
    ``lam_limits`` the rotors' thrust limits (N), for saturation."""
    n = rec.n if n is None else min(n, rec.n)
    out, ref, tr = rec.view("out")[:n], rec.view("ref")[:n], rec.view("truth")[:n]
    track = ref[:, R_TRACK] > 0.5
    return Series(t=rec.view("t")[:n], phase=rec.view("phase")[:n], phase_names=list(phase_names),
                  tracking=track, f_cmd=np.where(track, ref[:, R_FCMD], 0.0), f_true=tr[:, TR_FN],
                  f_est=out[:, O_FEST], storage=tr[:, TR_STORAGE], env_energy=tr[:, TR_EENV],
                  tank=out[:, O_ET], sat=out[:, O_SAT], alpha=out[:, O_ALPHA], lam=out[:, O_LAM:O_LAM + 6],
                  lam_limits=tuple(lam_limits), unbooked=out[:, O_UNBOOKED])


def summary_of(rec: FlightRecord, cfg: Config, sc: Scenario, meta: dict, n: int | None = None) -> dict:
    """The SPEC summary of a recorded flight (the one routine ``hexa sim``,
    its linked variant and ``hexa log report`` share)."""
    v = cfg.vehicle
    series = series_from_record(rec, [p.name for p in sc.phases], cfg.tank.enabled, n=n,
                                lam_limits=(v.rotor_min_thrust_N, v.rotor_max_thrust_N))
    return summarize(series, tank_enabled=cfg.tank.enabled, meta=meta, tolerance_J=passivity_tolerance_J(cfg, sc))


def run_inproc(cfg: Config, sc: Scenario, *, true_vehicle=None, sinks=(), seed: int | None = None,
               realtime: bool = False) -> SimResult:
    """Fly the scenario in one process; ``sinks`` get ``on_row(rec, i)``.
    ``realtime`` paces the loop on the wall clock (for live telemetry)."""
    cfg = effective_config(cfg, sc)
    fc = FlightComputer(cfg, sc)
    Ts = fc.Ts
    plant = make_plant(cfg, sc, true_vehicle)
    sensor = FusedStateSensor(cfg.sensor, fc.controller.rate_hz, cfg.sim.seed if seed is None else seed)
    probe = TruthProbe(plant, fc, sc, cfg.vehicle.mass_kg)
    n = int(round(sc.duration_s / Ts))
    rec = FlightRecord(TR_SIZE, capacity=n + 1)
    # the whole flight's references and noise draws up front (the mission is a
    # function of time; the sensor draws 12 normals per period when on)
    mis = fc.mission
    refs = np.empty((n, rec.ref.shape[1]))
    for k in range(n):
        refs[k] = mis.reference(k * Ts)
        rec.phase[k] = mis.phase_index(k * Ts)
    noise = sensor.rng.standard_normal((n, 12)) if cfg.sensor.enabled else np.zeros((n, 12))
    ctl, af = fc.controller, fc.controller.airframe
    n_sub = max(1, int(round(Ts / plant.h)))
    # chunks of compiled periods; the sinks see every new row in between
    chunk = 1 if realtime else (max(1, int(round(0.1 / Ts))) if sinks else n)
    wall0 = time.perf_counter()
    k = 0
    while k < n:
        k1 = min(n, k + chunk)
        fly_periods(k, k1, Ts, n_sub, ctl.state, ctl.sp, ctl.J, ctl.r_tip, ctl.Kt, ctl.Go, ctl.Kd, ctl.Ko,
                    af.M, af.M_inv, af.weights, ctl.tank_enabled, ctl.topology == "paper",
                    sensor.state, sensor.params, noise,
                    plant.ps, plant.q, plant.J, plant.J_inv, plant.M, plant.r_tip, plant.feet, plant.walls,
                    plant.truth, plant.q[Q_LAM_MAX], plant.curve_k, probe.dm_g, probe.z0,
                    refs, rec.t, rec.x, rec.ref, rec.out, rec.truth)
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
            "control_rate_hz": fc.controller.rate_hz, "tank_topology": cfg.tank.topology}
    summary = summary_of(rec, cfg, sc, meta)
    return SimResult(summary, rec, cfg, sc)
