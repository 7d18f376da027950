"""The flight computer: mission + controller + what every period records.
The in-process simulator and the asyncio MAVLink app both drive this same
object, so they cannot fly differently.  Pure (no I/O): sinks get rows.
"""
from __future__ import annotations

import numpy as np
from .control.controller import Controller
from .control.records import MEASURED, OUTPUTS, REFERENCE
from .mission import Mission, Scenario


class FlightRecord:
    """Growable store of the flight, one row per control period and one
    structured array per record: ``t`` (s), ``phase`` (mission phase index),
    ``meas`` (MEASURED: what the controller read), ``ref`` (REFERENCE),
    ``out`` (OUTPUTS) and ``truth`` -- the harness's truth rows, of the dtype
    the harness gives (``truth``; None: a real flight, no truth), NaN where
    there is none.  The fields are the records' (offboard/control/records.py)."""

    BLOCKS = ("t", "phase", "meas", "ref", "out", "truth")

    def __init__(self, truth: np.dtype | None = None, capacity: int = 4096):
        self.n = 0
        self.truth_dtype = truth
        self._alloc(capacity)

    def _alloc(self, cap):
        old = getattr(self, "t", None)
        new = {
            "t": np.zeros(cap), "phase": np.zeros(cap, np.int32),
            "meas": np.zeros(cap, MEASURED), "ref": np.zeros(cap, REFERENCE), "out": np.zeros(cap, OUTPUTS),
        }
        if self.truth_dtype is not None:
            new["truth"] = np.full(cap, np.nan, self.truth_dtype)
        if old is not None:
            for k, v in new.items():
                v[: self.n] = getattr(self, k)[: self.n]
        for k, v in new.items():
            setattr(self, k, v)
        if self.truth_dtype is None:
            self.truth = None
        self.cap = cap

    def append(self, t, phase, meas, ref, out, truth=None):
        if self.n == self.cap:
            self._alloc(self.cap * 2)
        i = self.n
        self.t[i] = t
        self.phase[i] = phase
        self.meas[i] = meas
        self.ref[i] = ref
        self.out[i] = out
        if truth is not None and self.truth is not None:
            self.truth[i] = truth
        self.n = i + 1

    def view(self, name):
        a = getattr(self, name)
        return None if a is None else a[: self.n]


def series_from_record(rec: FlightRecord, phase_names, n: int | None = None, lam_limits=(0.0, float("inf"))):
    """The summary's series (:class:`flight_logs.summary.Series`) from the
    first ``n`` rows (default: all).  Without truth (a real flight) the truth
    series are NaN.  The truth fields are read by name: the harness's truth
    record (``contact.normal_force_N``, ``contact.env_energy_J``,
    ``energy.storage_J``) is the summary's contract (SPEC).  ``lam_limits``:
    the rotors' thrust limits (N), for saturation."""
    from flight_logs.summary import Series
    n = rec.n if n is None else min(n, rec.n)
    out, ref = rec.out[:n], rec.ref[:n]
    track = ref["tracking"] > 0.5
    if rec.truth is not None:
        tr = rec.truth[:n]
        f_true, storage, env = tr["contact"]["normal_force_N"], tr["energy"]["storage_J"], tr["contact"]["env_energy_J"]
    else:
        f_true = storage = env = np.full(n, np.nan)
    tk = out["tank"]
    return Series(t=rec.t[:n], phase=rec.phase[:n], phase_names=list(phase_names),
                  tracking=track, f_cmd=np.where(track, ref["force_cmd_N"], 0.0), f_true=f_true,
                  f_est=out["observer"]["force_normal_N"], storage=storage, env_energy=env,
                  tank=tk["energy_J"], sat=out["rotors"]["saturation"], alpha=tk["alpha"],
                  lam=out["rotors"]["thrust_N"], lam_limits=tuple(lam_limits), unbooked=tk["unbooked_J"])


def true_vehicle(cfg, sc: Scenario):
    """The TRUE vehicle of a simulated flight (a PlantConfig): the controller's
    model with the scenario's [plant] overrides (model errors and faults)."""
    from .config import PlantConfig, build, deep_merge, to_dict, validate_plant
    return validate_plant(build(PlantConfig, deep_merge(to_dict(cfg.vehicle), sc.plant or {}), "scenario.plant."))


def _wrench6(w) -> np.ndarray:
    return np.concatenate([w["torque"], w["force"]], axis=1)


def _body_twists(q: np.ndarray, w: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(n, 6) body twists (omega, R^T v) from attitude quaternions (w, x, y,
    z; normalised here), body rates and NED velocities: R^T v written out
    (the rotation matrices themselves are never needed)."""
    q = q / np.sqrt(np.sum(q * q, axis=1, keepdims=True))
    a, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    v0, v1, v2 = v[:, 0], v[:, 1], v[:, 2]
    T = np.empty((q.shape[0], 6))
    T[:, :3] = w
    T[:, 3] = (1 - 2 * (y * y + z * z)) * v0 + 2 * (x * y + a * z) * v1 + 2 * (x * z - a * y) * v2
    T[:, 4] = 2 * (x * y - a * z) * v0 + (1 - 2 * (x * x + z * z)) * v1 + 2 * (y * z + a * x) * v2
    T[:, 5] = 2 * (x * z + a * y) * v0 + 2 * (y * z - a * x) * v1 + (1 - 2 * (x * x + y * y)) * v2
    return T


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
    the energy of periods 0 .. k-1, as the tank's booking at step k.
    NaN without truth (a real flight)."""
    from .airframe import rotor_lag
    n = rec.n if n is None else min(n, rec.n)
    work = np.zeros(n)
    if rec.truth is None:
        return np.full(n, np.nan)
    if n < 2:
        return work
    out, st = rec.out[:n], rec.truth[:n]["state"]
    Ts = float(rec.t[1] - rec.t[0])
    T = _body_twists(st["q"], st["angular_velocity"], st["velocity"])
    lam = rec.truth[:n]["rotors"]["thrust_N"]
    c, k = rotor_lag(tau_motor_s, Ts)
    if c > 0.0:
        u = (lam[1:] - c * lam[:-1]) / (1.0 - c)       # the held command the lag followed
        mean = u + (lam[:-1] - u) * k
    else:
        mean = lam[1:]
    delivered = mean @ M_plant.T
    impedance = _wrench6(out["wrench"]["command"][:-1]) - _wrench6(out["wrench"]["tracking"][:-1])
    work[1:] = np.cumsum(np.sum((delivered - impedance) * 0.5 * (T[:-1] + T[1:]), axis=1) * Ts)
    return work


def tank_budget(rec: FlightRecord, cfg, n: int | None = None) -> np.ndarray:
    """J, per row: what the tank lets the physical port deliver so far,
    E_t(0) - E^- + credited, where credited is everything the tank received
    other than from that port: eta of the damper's dissipation (beta: not
    above E^+), in the paper topology the observer's net flow, minus
    command-frame moves -- from the tank's balance E_t(k) = E_t(0) - booked
    + credited + unbooked (energy it could not pay is NOT budget).  Without
    the tank: what it would have been credited, eta_1 of the damper's
    dissipation (no E^+ cap: a generous budget)."""
    n = rec.n if n is None else min(n, rec.n)
    tko = rec.out[:n]["tank"]
    tk = cfg.tank
    if tk.enabled:
        credited = (tko["energy_J"] - tk.initial_J) + np.cumsum(tko["port_energy_J"]) - tko["unbooked_J"]
    else:
        d = tko["d1_J"]
        credited = np.cumsum(np.where(d > 0.0, tk.eta1 * d, d))
    return tk.initial_J - tk.min_J + credited


def summary_of(rec: FlightRecord, cfg, sc: Scenario, meta: dict, n: int | None = None, vehicle=None) -> dict:
    """The SPEC summary of a recorded flight: the one routine ``hexa sim``,
    its linked variants and ``hexa log report`` share.  ``vehicle``: the true
    vehicle flown, when the caller has it (else the scenario's)."""
    from flight_logs.summary import passivity_tolerance_J, summarize
    from .airframe import allocation_matrix
    v = cfg.vehicle
    series = series_from_record(rec, [p.name for p in sc.phases], n, (v.rotor_min_thrust_N, v.rotor_max_thrust_N))
    if rec.truth is not None:
        pv = true_vehicle(cfg, sc) if vehicle is None else vehicle
        M = allocation_matrix(np.radians(pv.tilt_deg), pv.arm_length_m, pv.drag_ratio_m, np.asarray(pv.spin, float))
        series.port_work = port_energy_from_truth(rec, M, pv.motor_time_constant_s, n)
        series.tank_budget = tank_budget(rec, cfg, n)
    return summarize(series, tank_enabled=cfg.tank.enabled, meta=meta, tolerance_J=passivity_tolerance_J(cfg, sc))


class FlightComputer:
    """One control period: reference from the mission, controller step."""

    def __init__(self, cfg, scenario: Scenario, rate_hz: float | None = None):
        self.cfg = cfg
        self.scenario = scenario
        self.mission = Mission(scenario, cfg.mission, cfg.vehicle.tool_offset_m)
        self.controller = Controller(cfg, rate_hz, rotors_spinning=not scenario.initial.on_ground)
        self.Ts = self.controller.Ts
        self.phase = 0

    def tick(self, t: float, meas):
        """Controller output (OUTPUTS record) for the state ``meas`` (MEASURED
        record) measured at flight time t."""
        ref = self.mission.reference(t)
        self.phase = self.mission.phase
        return self.controller.step(meas, ref)

    @property
    def ref(self):
        return self.mission.ref
