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


def series_from_record(rec: FlightRecord, phase_names, n: int | None = None):
    """The summary's series (:class:`flight_logs.summary.Series`) from the
    first ``n`` rows (default: all).  Without truth (a real flight) the truth
    series are NaN.  The truth fields are read by name: the harness's truth
    record (``contact.normal_force_N``, ``contact.env_energy_J``,
    ``energy.storage_J``) is the summary's contract (SPEC)."""
    from flight_logs.summary import Series
    n = rec.n if n is None else min(n, rec.n)
    out, ref = rec.out[:n], rec.ref[:n]
    track = ref["tracking"] > 0.5
    if rec.truth is not None:
        tr = rec.truth[:n]
        f_true, storage, env = tr["contact"]["normal_force_N"], tr["energy"]["storage_J"], tr["contact"]["env_energy_J"]
    else:
        f_true = storage = env = np.full(n, np.nan)
    return Series(t=rec.t[:n], phase=rec.phase[:n], phase_names=list(phase_names),
                  tracking=track, f_cmd=np.where(track, ref["force_cmd_N"], 0.0), f_true=f_true,
                  f_est=out["observer"]["force_normal_N"], storage=storage, env_energy=env,
                  tank=out["tank"]["energy_J"], sat=out["rotors"]["saturation"])


class FlightComputer:
    """One control period: reference from the mission, controller step."""

    def __init__(self, cfg, scenario: Scenario, rate_hz: float | None = None):
        self.cfg = cfg
        self.scenario = scenario
        self.mission = Mission(scenario)
        self.controller = Controller(cfg, rate_hz, rotors_spinning=not scenario.initial.on_ground)
        self.Ts = self.controller.Ts
        self.phase = 0

    def tick(self, t: float, meas):
        """Controller output (OUTPUTS record) for the state ``meas`` (MEASURED
        record) measured at flight time t."""
        self.phase = self.mission.phase_index(t)
        ref = self.mission.reference(t)
        return self.controller.step(meas, ref)

    @property
    def ref(self):
        return self.mission.ref
