"""The flight computer: mission + controller + what every period records.
The in-process simulator and the asyncio MAVLink app both drive this same
object, so they cannot fly differently.  Pure (no I/O): sinks get rows.
"""
from __future__ import annotations

import numpy as np

from .control.controller import O_SIZE, R_SIZE, Controller
from .mission import Mission, Scenario

# columns of one record row (control rate)
STATE_COLS = 13       # x: pos(3) quat(4) vel(3) omega(3)


class FlightRecord:
    """Growable column store of the flight, one row per control period."""

    def __init__(self, n_truth: int = 0, capacity: int = 4096, truth_fields: dict | None = None):
        self.n = 0
        self.n_truth = n_truth
        # name -> first column of the truth row, given by whoever supplies the
        # truth (the harness); empty on a real vehicle
        self.truth_fields = dict(truth_fields or {})
        self._alloc(capacity)

    def _alloc(self, cap):
        old = getattr(self, "t", None)
        new = {
            "t": np.zeros(cap), "phase": np.zeros(cap, np.int32),
            "x": np.zeros((cap, STATE_COLS)), "ref": np.zeros((cap, R_SIZE)),
            "out": np.zeros((cap, O_SIZE)), "truth": np.full((cap, self.n_truth), np.nan),
        }
        if old is not None:
            for k, v in new.items():
                v[: self.n] = getattr(self, k)[: self.n]
        for k, v in new.items():
            setattr(self, k, v)
        self.cap = cap

    def append(self, t, phase, x, ref, out, truth=None):
        if self.n == self.cap:
            self._alloc(self.cap * 2)
        i = self.n
        self.t[i] = t
        self.phase[i] = phase
        self.x[i] = x
        self.ref[i] = ref
        self.out[i] = out
        if truth is not None:
            self.truth[i] = truth
        self.n = i + 1

    def view(self, name):
        return getattr(self, name)[: self.n]


class FlightComputer:
    """One control period: reference from the mission, controller step."""

    def __init__(self, cfg, scenario: Scenario, rate_hz: float | None = None):
        self.cfg = cfg
        self.scenario = scenario
        self.mission = Mission(scenario)
        self.controller = Controller(cfg, rate_hz, rotors_spinning=not scenario.initial.on_ground)
        self.Ts = self.controller.Ts
        self.phase = 0

    def tick(self, t: float, x: np.ndarray) -> np.ndarray:
        """Controller output (O_* vector) for the state x measured at flight time t."""
        self.phase = self.mission.phase_index(t)
        ref = self.mission.reference(t)
        return self.controller.step(x, ref)

    @property
    def ref(self) -> np.ndarray:
        return self.mission.ref
