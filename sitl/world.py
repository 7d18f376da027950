"""The world of a scenario, as the harness builds it: the TRUE vehicle (the
controller's model with the scenario's ``[plant]`` overrides), its walls as
physics arrays, and the truth rows read from the plant beside the
controller's view (the controller never reads them)."""
from __future__ import annotations

import numpy as np

from flight_logs.summary import Series, passivity_tolerance_J, summarize
from offboard.config import Config, VehicleConfig, build, deep_merge, to_dict
from offboard.airframe import allocation_matrix, rotor_lag
from offboard.control.controller import (O_ALPHA, O_D1, O_E1, O_ET, O_FEST, O_LAM, O_SAT, O_UNBOOKED, O_WC, O_WTR,
                                        R_FCMD, R_TRACK)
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


def _quats_to_rots(q: np.ndarray) -> np.ndarray:
    """(n, 4) quaternions w, x, y, z (normalised here) -> (n, 3, 3) rotations."""
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
                     np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
                     np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


def port_energy_from_truth(rec: FlightRecord, M_plant: np.ndarray, tau_motor_s: float,
                           n: int | None = None) -> np.ndarray:
    """J, per row: the energy the controller's active ports delivered to the
    physical world so far -- the wrench the TRUE rotors delivered beyond the
    passive impedance law (M lambda_true - (W_c - W_tr): tracking, and
    saturation/lag residuals) dotted with the TRUE body twist, integrated.

    Period k (rows k -> k+1) holds the impedance law and the rotor command;
    the true rotors follow it with their first-order lag, so the command and
    the exact mean thrust over the period follow from the true thrusts at
    its two ends; the twist is the trapezoid of the true twists.  Row k has
    the energy of periods 0 .. k-1, as the tank's booking at step k."""
    n = rec.n if n is None else min(n, rec.n)
    out = rec.view("out")[:n]
    tr = rec.view("truth")[:n]
    t = rec.view("t")[:n]
    work = np.zeros(n)
    if n < 2:
        return work
    Ts = float(t[1] - t[0])
    R = _quats_to_rots(tr[:, TR_QUAT:TR_QUAT + 4])
    T = np.concatenate([tr[:, TR_W:TR_W + 3], np.einsum("nji,nj->ni", R, tr[:, TR_VEL:TR_VEL + 3])], axis=1)
    lam = tr[:, TR_LAM:TR_LAM + 6]
    c, k = rotor_lag(tau_motor_s, Ts)
    if c > 0.0:
        u = (lam[1:] - c * lam[:-1]) / (1.0 - c)       # the held command the lag followed
        mean = u + (lam[:-1] - u) * k
    else:
        mean = lam[1:]
    delivered = mean @ M_plant.T
    impedance = out[:-1, O_WC:O_WC + 6] - out[:-1, O_WTR:O_WTR + 6]
    p = np.sum((delivered - impedance) * 0.5 * (T[:-1] + T[1:]), axis=1) * Ts
    work[1:] = np.cumsum(p)
    return work


def tank_budget(rec: FlightRecord, cfg: Config, n: int | None = None) -> np.ndarray:
    """J, per row: what the tank lets the physical port deliver so far,
    E_t(0) - E^- + credited, where credited is everything the tank received
    other than from that port: eta of the damper's dissipation (beta: not
    above E^+), in the paper topology the observer's net flow, minus
    command-frame moves -- from the tank's balance E_t(k) = E_t(0) - booked
    + credited + unbooked (energy it could not pay is NOT budget).  Without
    the tank: what it would have been credited, eta_1 of the damper's
    dissipation (no E^+ cap: a generous budget)."""
    n = rec.n if n is None else min(n, rec.n)
    out = rec.view("out")[:n]
    tk = cfg.tank
    if tk.enabled:
        credited = (out[:, O_ET] - tk.initial_J) + np.cumsum(out[:, O_E1]) - out[:, O_UNBOOKED]
    else:
        d = out[:, O_D1]
        credited = np.cumsum(np.where(d > 0.0, tk.eta1 * d, d))
    return tk.initial_J - tk.min_J + credited


def summary_of(rec: FlightRecord, cfg: Config, sc: Scenario, meta: dict, n: int | None = None) -> dict:
    """The SPEC summary of a recorded flight (the one routine ``hexa sim``,
    its linked variant and ``hexa log report`` share)."""
    v = cfg.vehicle
    series = series_from_record(rec, [p.name for p in sc.phases], cfg.tank.enabled, n=n,
                                lam_limits=(v.rotor_min_thrust_N, v.rotor_max_thrust_N))
    pv = plant_vehicle(cfg, sc)
    M = allocation_matrix(np.radians(pv.tilt_deg), pv.arm_length_m, pv.drag_ratio_m, np.asarray(pv.spin, float))
    series.port_work = port_energy_from_truth(rec, M, pv.motor_time_constant_s, n)
    series.tank_budget = tank_budget(rec, cfg, n)
    return summarize(series, tank_enabled=cfg.tank.enabled, meta=meta, tolerance_J=passivity_tolerance_J(cfg, sc))


