"""Replay: re-run the controller on what it read in flight and compare.

The controller (:class:`offboard.control.controller.Controller`) is rebuilt
from the exact config stored in the log and fed, period by period, the
logged measured state and reference.  For a lockstep simulation the outputs
must match the logged ones bit for bit (commands are logged as doubles;
float32 fields are compared after the same float32 rounding the recorder
applied), since the controller is deterministic.  A difference means the
flight loop did something else than one controller step per period
(skipped or repeated steps, a reset, stale state), or a different build
(compiler, CPU) of the controller.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from flight_logs.layout import NP_TYPES

from . import topics as layout
from .reader import LoggedFlight


@dataclass
class FieldDiff:
    name: str              # topic.field
    max_abs: float         # max |replayed - logged| over the flight (as logged)
    n_diff: int            # periods that differ
    first_t_s: float | None


@dataclass
class ReplayResult:
    n: int
    commands: FieldDiff
    fields: list = field(default_factory=list)   # FieldDiff for every controller output field

    @property
    def commands_match(self) -> bool:
        return self.commands.n_diff == 0

    def mismatches(self, tolerance: float = 0.0) -> list[FieldDiff]:
        return [d for d in self.fields if d.n_diff and not d.max_abs <= tolerance]


def replay(flight: LoggedFlight) -> ReplayResult:
    """Run the controller over the logged inputs; compare every output field."""
    from ..control.controller import Controller
    from ..control.records import MEASURED, OUTPUTS, REFERENCE, new

    from .events import PHASE_LANDING
    rec = flight.record
    n = rec.n
    # the rows after the commands stopped (landing, failsafe) have no controller output
    after = np.flatnonzero(rec.phase[:n] >= len(flight.phase_names) + PHASE_LANDING)
    if after.size:
        n = int(after[0])
    ctl = Controller(flight.cfg, flight.rate_hz, rotors_spinning=not flight.scenario.initial.on_ground)
    meas, ref = new(MEASURED), new(REFERENCE)
    out = new(OUTPUTS, n)
    for k in range(n):
        meas[...] = rec.meas[k]
        ref[...] = rec.ref[k]
        out[k] = ctl.step(meas, ref)
    t = rec.t[:n]
    diffs = []
    commands = None
    for spec in layout.row_topics():
        for f in spec.fields:
            if f.src != "out":
                continue
            with np.errstate(invalid="ignore", over="ignore"):
                mine = f.get(out).astype(NP_TYPES[f.type]).astype(np.float64)   # as the recorder stored it
            logged = f.get(rec.out[:n])
            same = (mine == logged) | (np.isnan(mine) & np.isnan(logged))
            bad = ~np.all(same, axis=1)
            with np.errstate(invalid="ignore"):
                err = np.where(same, 0.0, np.abs(mine - logged))
            nd = int(np.count_nonzero(bad))
            d = FieldDiff(f"{spec.name}.{f.name}", float(np.nanmax(err, initial=0.0)) if nd else 0.0, nd,
                          float(t[np.argmax(bad)]) if nd else None)
            if nd and np.isnan(err).any():
                d.max_abs = float("nan")
            diffs.append(d)
            if spec.name == "rotors" and f.name == "command":
                commands = d
    return ReplayResult(n=n, commands=commands, fields=diffs)
