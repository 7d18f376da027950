"""In-process closed loop: the plant's physics and the flight computer in one
process, the controller at its rate under zero-order hold, physics at
>= 1 kHz.  What crosses the boundary goes through the same float32
quantisation as MAVLink, so a lockstep flight over a real link is identical.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from sitl.physics.sensors import FusedStateSensor
from sitl.physics.vehicle import T_FN, T_PENV, T_SIZE, Plant
from flight_logs.summary import Series, summarize

from .config import Config, VehicleConfig, build, config_from_dict, deep_merge, to_dict
from .control.controller import O_CMD, O_ET, O_FEST, O_HOBS, O_SAT, R_FCMD, R_TRACK
from .control.spring import spring_energy
from .flight import FlightComputer, FlightRecord
from .geometry import euler_to_rot, rot_to_quat
from .mission import Scenario, walls_array

# truth columns recorded beside the controller's view (the controller never reads them)
TR_POS, TR_VEL, TR_QUAT, TR_W = 0, 3, 6, 10
TR_FN = 13          # wall normal force along the contact normal, N
TR_PENV = 14        # power the environment delivers, W
TR_EENV = 15        # its integral, J
TR_KE = 16          # true kinetic energy, J
TR_HSPR = 17        # spring energy at the true pose, J
TR_STORAGE = 18     # H_a for the topology in use, truth state, J
TR_LAM = 19         # 6 true rotor thrusts, N
TR_SIZE = 25


def effective_config(cfg: Config, sc: Scenario) -> Config:
    """The scenario's [config] table applies on top of the user's config."""
    if not sc.config:
        return cfg
    return config_from_dict(deep_merge(to_dict(cfg), sc.config))


def quantize_state(x: np.ndarray) -> np.ndarray:
    """What ODOMETRY carries: float32 fields."""
    return x.astype(np.float32).astype(np.float64)


def quantize_command(cmd: np.ndarray) -> np.ndarray:
    """What SET_ACTUATOR_CONTROL_TARGET carries: float32 controls."""
    return cmd.astype(np.float32).astype(np.float64)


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
    """Reads the plant's truth each period into a TR_* row."""

    def __init__(self, plant: Plant, fc: FlightComputer, sc: Scenario, model_mass: float):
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

    def sample(self) -> np.ndarray:
        pl, r, ctl = self.plant, self.row, self.fc.controller
        r[TR_POS:TR_POS + 3] = pl.pos
        r[TR_VEL:TR_VEL + 3] = pl.vel
        r[TR_QUAT:TR_QUAT + 4] = rot_to_quat(np.ascontiguousarray(pl.R))
        r[TR_W:TR_W + 3] = pl.omega
        r[TR_FN] = pl.truth[T_FN]
        r[TR_PENV] = pl.truth[T_PENV]
        r[TR_EENV] = pl.env_energy + self.dm_g * (float(pl.pos[2]) - self.z0)
        r[TR_KE] = pl.kinetic_energy()
        pC, RC = ctl.command_frame
        R = pl.R
        pE = pl.pos + R @ ctl.r_tip
        r[TR_HSPR] = spring_energy(np.ascontiguousarray(RC.T @ R), RC.T @ (pE - pC), ctl.Kt, ctl.Go)
        r[TR_STORAGE] = ctl.storage(r[TR_KE], r[TR_HSPR])
        r[TR_LAM:TR_LAM + 6] = pl.rotor_thrust
        return r


def series_from_record(rec: FlightRecord, phase_names, tank_enabled) -> Series:
    out, ref, tr = rec.view("out"), rec.view("ref"), rec.view("truth")
    track = ref[:, R_TRACK] > 0.5
    return Series(t=rec.view("t"), phase=rec.view("phase"), phase_names=list(phase_names),
                  tracking=track, f_cmd=np.where(track, ref[:, R_FCMD], 0.0), f_true=tr[:, TR_FN],
                  f_est=out[:, O_FEST], storage=tr[:, TR_STORAGE], env_energy=tr[:, TR_EENV],
                  tank=out[:, O_ET], sat=out[:, O_SAT])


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
    wall0 = time.perf_counter()
    for k in range(n):
        t = k * Ts
        x = quantize_state(sensor.measure(t, plant.pos, plant.vel, plant.R, plant.omega))
        out = fc.tick(t, x)
        cmd = quantize_command(out[O_CMD:O_CMD + 6])
        rec.append(t, fc.phase, x, fc.ref, out, probe.sample())
        for s in sinks:
            try:
                s.on_row(rec, rec.n - 1)
            except Exception:  # noqa: BLE001 - a sink never stops the loop
                pass
        plant.advance(plant.thrust_from_commands(cmd), Ts)
        if realtime:
            lag = wall0 + (k + 1) * Ts - time.perf_counter()
            if lag > 0:
                time.sleep(lag)
    wall = time.perf_counter() - wall0
    meta = {"scenario": sc.name, "transport": "inproc", "lockstep": not realtime,
            "sim_time_s": n * Ts, "wall_time_s": wall, "real_time_factor": n * Ts / wall if wall > 0 else None,
            "control_rate_hz": fc.controller.rate_hz, "tank_topology": cfg.tank.topology}
    summary = summarize(series_from_record(rec, [p.name for p in sc.phases], cfg.tank.enabled),
                        tank_enabled=cfg.tank.enabled, meta=meta)
    return SimResult(summary, rec, cfg, sc)
