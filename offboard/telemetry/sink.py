"""Flight records -> telemetry: the sink the offboard app and `hexa sim`
attach.  Messages are built only when due (telemetry.max_rate_hz of wall
clock), so the control path pays a clock read on most periods."""
from __future__ import annotations

import functools
import math
import time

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
        # the harness's truth rows (if any) are read by name: contact.normal_force_N,
        # energy.storage_J, contact.env_energy_J (the summary's contract)
        # (the storage's origin is the first row that has it: looked at on every
        # row until then, on due rows only after)
        if self._h0 is None and rec.truth is not None:
            truth = rec.truth[i]
            if not math.isnan(truth["energy"]["storage_J"]):
                self._h0 = (truth["energy"]["storage_J"], truth["contact"]["env_energy_J"])
        now = time.monotonic()
        if now < self._next:
            return
        self._next = now + self.period_s
        truth = rec.truth[i] if rec.truth is not None else None
        t = float(rec.t[i])
        x, o, r = rec.meas[i], rec.out[i], rec.ref[i]
        pub = functools.partial(self.pub.publish, wake=False)     # one wake-up of the sender for the five
        pub(State(t, x["position"].tolist(), x["q"].tolist(), x["velocity"].tolist(), x["angular_velocity"].tolist()))
        track = r["tracking"] > 0.5
        f_true = float(truth["contact"]["normal_force_N"]) if truth is not None else math.nan
        pub(Force(t, float(r["force_cmd_N"]) if track else 0.0, float(o["observer"]["force_normal_N"]), f_true,
                  bool(track)))
        excess = math.nan
        if self._h0 is not None:
            excess = float(truth["energy"]["storage_J"] - self._h0[0] - (truth["contact"]["env_energy_J"] - self._h0[1]))
        tk, rot = o["tank"], o["rotors"]
        pub(Energy(t, float(tk["energy_J"]), self.e_min, self.e_max, float(tk["h_cl_J"]), float(o["observer"]["h_obs"]),
                   int(tk["alpha"] > 0.5), int(tk["beta"] > 0.5), excess))
        pub(Rotors(t, rot["thrust_N"].tolist(), rot["command"].tolist(), self.lam_max, int(rot["saturation"])))
        st = {"mode": "OFFBOARD", "armed": True, "failsafe": False}
        if self.status is not None:
            try:
                st.update(self.status())
            except Exception:  # noqa: BLE001 - telemetry never stops the loop
                pass
        ph = int(rec.phase[i])
        pub(Status(t=t, phase=self.phases[ph] if 0 <= ph < len(self.phases) else "", **st))
        self.pub.wake()

    def close(self) -> None:
        self.pub.close()
