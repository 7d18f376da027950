"""The world of a scenario, as the harness builds it: the TRUE vehicle (the
controller's model with the scenario's ``[plant]`` overrides), its walls as
physics arrays, and the truth rows read from the plant beside the
controller's view (the controller never reads them)."""
from __future__ import annotations

import numpy as np

from offboard.config import Config, PlantConfig, build, deep_merge, to_dict, validate_plant
from offboard.flight import (FlightComputer, FlightRecord, port_energy_from_truth, series_from_record,  # noqa: F401 - re-exported
                             summary_of, true_vehicle)
from offboard._jit import compiled
from offboard.geometry import euler_to_rot
from offboard.mission import Scenario
# the truth record lives with the compiled loop; consumers that must not
# import the harness (telemetry, the log) read it by its field names
from sitl.loop import TRUTH, controller_truth_0d, plant_truth_0d  # noqa: F401
from sitl.physics.contact import W_SIZE
from sitl.physics.vehicle import Plant


def walls_array(sc: Scenario) -> np.ndarray:
    """The scenario's walls as the contact model's rows."""
    rows = []
    for w in sc.walls:
        n = np.asarray(w.normal, float)
        n /= np.linalg.norm(n)
        rows.append(np.r_[w.point_m, n, w.stiffness_N_m, w.damping_Ns_m, w.friction, w.velocity_m_s, w.t_on_s, w.t_off_s])
    return np.asarray(rows, float).reshape(-1, W_SIZE)


def truth_record(capacity: int) -> FlightRecord:
    """A flight record with the harness's truth rows."""
    return FlightRecord(TRUTH, capacity=capacity)


def plant_vehicle(cfg: Config, sc: Scenario):
    """The TRUE vehicle: the controller's model with the scenario's [plant]
    overrides (mass/inertia errors); the model itself when there are none."""
    return true_vehicle(cfg, sc)


def make_plant(cfg: Config, sc: Scenario, true_vehicle=None) -> Plant:
    plant = Plant(true_vehicle or plant_vehicle(cfg, sc), cfg.sim, walls_array(sc))
    R0 = euler_to_rot(*np.radians(sc.initial.rpy_deg))
    plant.reset(np.asarray(sc.initial.position_m, float), R0, rotors_spinning=not sc.initial.on_ground)
    return plant


class TruthProbe:
    """Reads the plant's truth each period into a TRUTH record.

    Two halves, so that the MAVLink plant (which has no controller) and the
    app (which has no plant) can each fill theirs: ``sample_plant`` (the
    plant's state, contact force and power) and :func:`complete_truth` (the
    spring energy at the true pose w.r.t. the command frame the controller
    accepted, and H_a)."""

    def __init__(self, plant: Plant, fc: FlightComputer | None, sc: Scenario, model_mass: float):
        self.plant = plant
        self.fc = fc
        self.row = np.zeros((), TRUTH)
        self.wall_n = None
        if sc.walls:
            n = np.asarray(sc.walls[sc.contact_wall].normal, float)
            self.wall_n = n / np.linalg.norm(n)
        # a model mass error leaves a residual gravity field: conservative,
        # so it belongs to the (passive) environment's port
        self.dm_g = (plant.mass - model_mass) * plant.q[1]
        self.e_grav = 0.0
        self.z0 = float(plant.pos[2])
        self._kernel = None       # plant_truth_0d's machine code (at the first sample: _jit.compiled)

    def sample_plant(self, r=None):
        pl = self.plant
        r = self.row if r is None else r
        k = self._kernel
        if r.dtype is not TRUTH:
            k = plant_truth_0d                # (numba's dispatch: it checks the row's type)
        elif k is None:
            k = self._kernel = compiled(plant_truth_0d, pl.ps, pl.truth, pl.q, pl.J, self.dm_g, self.z0, r)
        k(pl.ps, pl.truth, pl.q, pl.J, self.dm_g, self.z0, r)
        return r

    def sample(self):
        return complete_truth(self.sample_plant(), self.fc.controller)


def complete_truth(r, ctl, kernel=controller_truth_0d):
    """The controller's half of a truth row (right after its step);
    ``kernel``: controller_truth_0d, or its machine code for these types
    (``AppTruth``)."""
    kernel(r, ctl.state, ctl.out, ctl.model, ctl.tank_enabled, ctl.topology == "paper")
    return r


class AppTruth:
    """Truth for the offboard app flying against the linked plant: the plant's
    half of the row keyed by the state's time_usec, completed with the
    controller's half right after its step."""

    dtype = TRUTH

    def __init__(self, plant_half):
        self.plant_half = plant_half     # time_usec -> row | None
        self._kernel = None              # controller_truth_0d's machine code (_jit.compiled)

    def warm(self, controller) -> None:
        """Compile the truth kernel now, not in the first real-time period."""
        r = np.full((), np.nan, TRUTH)
        self._kernel = compiled(controller_truth_0d, r, controller.state, controller.out, controller.model,
                                controller.tank_enabled, controller.topology == "paper")
        complete_truth(r, controller)

    def row(self, time_usec: int, controller):
        r = self.plant_half(time_usec)
        if r is not None:
            k = self._kernel
            complete_truth(r, controller, controller_truth_0d if k is None or r.dtype is not TRUTH else k)
        return r
