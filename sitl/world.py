"""The world of a scenario, as the harness builds it: the TRUE vehicle (the
controller's model with the scenario's ``[plant]`` overrides), its walls as
physics arrays, and the truth rows read from the plant beside the
controller's view (the controller never reads them)."""
from __future__ import annotations

import numpy as np

from flight_logs.summary import Series, passivity_tolerance_J, summarize
from offboard.config import Config, VehicleConfig, build, deep_merge, to_dict
from offboard.control.controller import O_ALPHA, O_ET, O_FEST, O_LAM, O_SAT, O_UNBOOKED, R_FCMD, R_TRACK
from offboard.flight import FlightComputer, FlightRecord
from offboard.geometry import euler_to_rot
from offboard.mission import Scenario
from sitl.loop import (TR_EENV, TR_FN, TR_HSPR, TR_KE, TR_LAM, TR_PENV, TR_POS, TR_QUAT,  # noqa: F401
                       TR_SIZE, TR_STORAGE, TR_VEL, TR_W, controller_truth_into, plant_truth_into)
from sitl.physics.contact import W_SIZE
from sitl.physics.vehicle import Plant

# names of the truth columns, for consumers that must not import the harness
# (telemetry, the log): FlightRecord.truth_fields
TRUTH_FIELDS = {"pos": TR_POS, "vel": TR_VEL, "quat": TR_QUAT, "omega": TR_W, "f_n": TR_FN,
                "p_env": TR_PENV, "e_env": TR_EENV, "kinetic": TR_KE, "h_spr": TR_HSPR,
                "storage": TR_STORAGE, "lam": TR_LAM}


def walls_array(sc: Scenario) -> np.ndarray:
    """The scenario's walls as the contact model's rows."""
    rows = []
    for w in sc.walls:
        n = np.asarray(w.normal, float)
        n /= np.linalg.norm(n)
        rows.append(np.r_[w.point_m, n, w.stiffness_N_m, w.damping_Ns_m, w.friction, w.velocity_m_s, w.t_on_s, w.t_off_s])
    return np.asarray(rows, float).reshape(-1, W_SIZE)


def truth_record(capacity: int) -> FlightRecord:
    """A flight record with the harness's truth columns."""
    return FlightRecord(TR_SIZE, capacity=capacity, truth_fields=TRUTH_FIELDS)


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


class AppTruth:
    """Truth for the offboard app flying against the linked plant: the plant's
    half of the row keyed by the state's time_usec, completed with the
    controller's half right after its step."""

    width = TR_SIZE
    fields = TRUTH_FIELDS

    def __init__(self, plant_half):
        self.plant_half = plant_half     # time_usec -> row | None

    def row(self, time_usec: int, controller):
        r = self.plant_half(time_usec)
        if r is not None:
            complete_truth(r, controller)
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


