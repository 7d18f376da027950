"""Flight records -> telemetry: the sink the offboard app and `hexa sim`
attach.  Messages are built only when due (telemetry.max_rate_hz of wall
clock), so the control path pays a clock read on most periods."""
from __future__ import annotations

import math
import time

from ..control.controller import (O_ALPHA, O_BETA, O_CMD, O_ET, O_FEST, O_HCL, O_HOBS, O_LAM, O_SAT,
                                  R_FCMD, R_TRACK)
from .messages import Energy, Force, Rotors, State, Status
from .zenoh_link import TelemetryPublisher, TelemetrySettings


class TelemetrySink:
    """``on_row(rec, i)`` publishes the row; ``status`` may be a callable
    returning a dict of Status fields (mode, armed, failsafe, link health)."""

    def __init__(self, cfg, scenario, status=None, publisher: TelemetryPublisher | None = None):
        t = cfg.telemetry
        self.pub = publisher or TelemetryPublisher(TelemetrySettings(
            vehicle_id=t.vehicle_id, mode=t.mode, listen=list(t.listen), connect=list(t.connect),
            multicast_scouting=t.multicast_scouting, enabled=t.enabled, max_rate_hz=0.0))
        # decimated on the wall clock: the dashboard needs max_rate_hz of real
        # time, and a lockstep flight runs 30x faster than real time
        self.period_s = 1.0 / t.max_rate_hz
        self._next = 0.0
        self.phases = [p.name for p in scenario.phases]
        self.e_min, self.e_max = cfg.tank.min_J, cfg.tank.max_J
        self.lam_max = cfg.vehicle.rotor_max_thrust_N
        self.status = status
        self._h0 = None

    def on_row(self, rec, i: int) -> None:
        # truth (simulation only) by the names its supplier gave its columns
        tf, truth = rec.truth_fields, rec.truth[i]
        storage = float(truth[tf["storage"]]) if "storage" in tf else math.nan
        e_env = float(truth[tf["e_env"]]) if "e_env" in tf else math.nan
        f_true = float(truth[tf["f_n"]]) if "f_n" in tf else math.nan
        if self._h0 is None and not math.isnan(storage):
            self._h0 = (storage, e_env)
        now = time.monotonic()
        if now < self._next:
            return
        self._next = now + self.period_s
        t = float(rec.t[i])
        x, o, r = rec.x[i], rec.out[i], rec.ref[i]
        pub = self.pub.publish
        pub(State(t, x[0:3].tolist(), x[3:7].tolist(), x[7:10].tolist(), x[10:13].tolist()))
        track = r[R_TRACK] > 0.5
        pub(Force(t, float(r[R_FCMD]) if track else 0.0, float(o[O_FEST]), f_true, bool(track)))
        excess = math.nan
        if self._h0 is not None:
            excess = storage - self._h0[0] - (e_env - self._h0[1])
        pub(Energy(t, float(o[O_ET]), self.e_min, self.e_max, float(o[O_HCL]), float(o[O_HOBS]),
                   int(o[O_ALPHA] > 0.5), int(o[O_BETA] > 0.5), excess))
        pub(Rotors(t, o[O_LAM:O_LAM + 6].tolist(), o[O_CMD:O_CMD + 6].tolist(), self.lam_max, int(o[O_SAT])))
        st = {"mode": "OFFBOARD", "armed": True, "failsafe": False}
        if self.status is not None:
            try:
                st.update(self.status())
            except Exception:  # noqa: BLE001 - telemetry never stops the loop
                pass
        ph = int(rec.phase[i])
        pub(Status(t=t, phase=self.phases[ph] if 0 <= ph < len(self.phases) else "", **st))

    def close(self) -> None:
        self.pub.close()
