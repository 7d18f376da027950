"""The flight session (asyncio): the flight computer behind a link to the
autopilot (:class:`~offboard.app.link.AutopilotLink`: MAVLink or PX4's zenoh
bridge -- the session cannot tell them apart).

Sequence: wait for the autopilot's heartbeat -> the fused state at the control rate
-> preflight checks (config, state rate, estimator alive and finite, thrust
margin, start pose) -> stream rotor commands (PX4 wants a setpoint stream
before OFFBOARD) -> OFFBOARD -> (confirm) -> arm -> fly the scenario -> hold
with tracking off, backed away from the surface -> AUTO_LAND -> disarmed.

The control loop is driven by the fused state: every new state gets exactly
one ``FlightComputer.tick`` and one rotor command (whose ``time_usec`` echoes
the state's, so a lockstep plant knows which state it answers), sent from the
link's reader callback before anything is recorded.
The flight's t = 0 is the first state after the ACK that made the vehicle
armed in OFFBOARD; state k of the flight has t = k Ts.

Latency: the fused state's age (autopilot now minus its sample time) and
jitter are measured (``state_clock``) from the first state on; beyond the
stated envelope (``link.max_state_latency_s``, ``link.max_state_jitter_s``)
preflight refuses (exit 2), and in flight an age beyond it stops the
commands and the autopilot's failsafe takes over, as for the watchdog (a
burst of jitter in flight -- a stall -- is the late-state skip's and the
watchdog's business: it is logged).

Watchdog: a state older than ``link.state_timeout_periods`` periods (no new
state for that long, or a gap that long in ``time_usec``), the state clock
going backwards by more than that, or the autopilot leaving OFFBOARD stops
the commands for good -- nothing is ever re-sent -- and leaves the
autopilot's failsafe (hold, land, disarm) in charge; the app says so and
waits for the disarm.  A single duplicated or late (reordered) state, a
NaN/inf field or a non-unit quaternion is counted, logged and dropped.
SIGINT: tracking off, impedance hold backed away from the surface, land,
disarm; a second SIGINT lands at once.
"""
from __future__ import annotations

import asyncio
import gc
import logging
import time
from array import array
from dataclasses import dataclass, field

import numpy as np

from offboard.airframe import thrust_to_command
from offboard.control.records import (MEASURED, OUTPUTS, REFERENCE, all_finite, assign as assign_record,
                                      new as new_record)
from offboard.flight import FlightComputer, FlightRecord
from offboard.flightlog.events import PHASE_FAILSAFE, PHASE_LANDING, nan_record
from offboard.geometry import quat_to_rot
from offboard.mission import Scenario, effective_config
from offboard.safety import LossOfControl

from .state_clock import StateClock
from .link import (CMD_ARM, CMD_DISARM, CMD_LAND, CMD_OFFBOARD, CMD_STATE_RATE, LANDED_ON_GROUND, RESULT_ACCEPTED,
                   RESULT_NAMES, AutopilotLink)
from .watchdog import DUPLICATE, FRESH, STALE, StateWatchdog

log = logging.getLogger("hexa.app")

_STREAM_GAP_US = 500_000        # PX4: setpoints further apart than this (< 2 Hz) are no stream
_LANDING_ROOM_S = 8.0           # s of landing rows the flight record is sized for at the start (it grows beyond)

EXIT_CODES = {"completed": 0, "refused": 2, "failsafe": 3, "lost_control": 3, "aborted": 4, "error": 1}


class Refused(Exception):
    """Preflight said no: the message is one line for the user."""


@dataclass
class AppResult:
    status: str                    # completed | aborted | failsafe | lost_control | refused | error
    message: str
    record: FlightRecord
    n_flight: int                  # rows of the scenario proper (the rest: exit hold)
    events: list = field(default_factory=list)
    counters: dict = field(default_factory=dict)
    latency_ns: np.ndarray = field(default_factory=lambda: np.zeros(0))
    flight_wall_s: float = 0.0
    landed_disarmed: bool = False
    reason: str = ""               # why it did not complete, short (for the verdict)


class OffboardApp:
    """Fly ``scenario`` through ``link``; ``sinks`` get ``on_row(rec, i)``.

    ``truth_source`` (simulation only) supplies the truth row of each state:
    ``width``, ``fields`` (name -> column) and ``row(time_usec, controller)``; ``confirm()`` (awaitable -> bool) is asked
    before the vehicle is taken over."""

    def __init__(self, cfg, scenario: Scenario, link: AutopilotLink, *, sinks=(), truth_source=None,
                 confirm=None, state_timeout_s: float | None = None, heartbeat_timeout_s: float = 10.0,
                 exit_hold_s: float = 1.0, backoff_m: float = 0.1, land_timeout_s: float = 60.0,
                 prime_s: float = 1.2, link_lost_s: float = 5.0, command_timeout_s: float = 1.0,
                 max_state_age_s: float | None = ...):
        self.cfg = cfg = effective_config(cfg, scenario)
        self.sc = scenario
        self.link = link
        self.sinks = list(sinks)
        self.truth_source = truth_source
        self.confirm = confirm
        self.fc = FlightComputer(cfg, scenario)
        self.Ts = self.fc.Ts
        self.Ts_us = self.Ts * 1e6
        self.n_flight = int(round(scenario.duration_s / self.Ts))
        self.loss_of_control = LossOfControl(cfg.safety, scenario, self.Ts)
        ts = truth_source
        # room for the landing's rows too (recorded until disarm: a descent and
        # PX4's auto-disarm, a few seconds), so the record is not regrown --
        # a copy of the whole flight -- while the vehicle lands
        self.rec = FlightRecord(ts.dtype if ts else None,
                                capacity=self.n_flight + int((exit_hold_s + _LANDING_ROOM_S) / self.Ts) + 64)
        n_per = cfg.link.state_timeout_periods
        # a gap of n_per periods in the state clock is lost states; a wall-clock
        # stall_timeout_s without a command sent is a stalled app or link
        self.watchdog = StateWatchdog(max_gap_us=n_per * self.Ts_us,
                                      timeout_s=state_timeout_s if state_timeout_s is not None else cfg.link.stall_timeout_s)
        # never command from a state older than this (None: off, for a lockstep
        # plant that waits for every answer)
        age = cfg.link.max_state_age_s if max_state_age_s is ... else max_state_age_s
        self.max_state_age_ns = None if age is None else int(age * 1e9)
        self.stats = {"received": 0, "lost": 0, "late": 0, "late_answered": 0, "state_age_ms": float("nan"), "max_state_age_ms": 0.0}
        self._unsent_tu = -1                 # a command computed but held back for its state's age
        self._unsent_cmd = np.zeros(6)
        # the fused state's age and jitter against the envelope; TIMESYNC asked in state time
        lc = cfg.link
        self.clock = StateClock(lc.state_clock_window_s)
        self._ts_period_us = 1e6 / lc.timesync_rate_hz
        self._ts_last_us = None
        self._clock_seen = 0
        self._jitter_told = False
        self._last_cmd_wall = 0.0
        self._texts: list[tuple[float, str]] = []
        self.state_timeout_s = self.watchdog.timeout_s
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.exit_hold_periods = int(round(exit_hold_s / self.Ts))
        self.backoff_m = backoff_m
        self.land_timeout_s = land_timeout_s
        self.prime_s = prime_s
        self.stream_rate_hz = cfg.link.stream_rate_hz or self.fc.controller.rate_hz
        self.x = new_record(MEASURED)        # the latest fused state
        self._x_new = new_record(MEASURED)
        self.have_state = False
        self._last_tu = -1
        self._last_state_wall = 0.0
        self._n_states = 0
        self._window = None                # time_usec of the states of the preflight rate window
        self._window_full = None
        self._start_on_ack = None          # command whose ACCEPTED ack starts the flight
        self._stop_on_ack = None           # command whose ACCEPTED ack ends commanding (AUTO_LAND)
        # flight state
        self.stage = "connect"
        self.commanding = False
        self._t0_us = None
        self._exit_k0 = None
        self._exit_ref = new_record(REFERENCE)
        self._exit_reason = ""
        self._land_requested = False
        self._abort = 0
        self._status = None
        self._reason = ""
        self._message = ""
        self._priming = False
        self._hb_seen = None
        self._last_hb_wall = 0.0
        self.link_lost_s = link_lost_s
        self.command_timeout_s = command_timeout_s
        self.events: list[tuple[float, str]] = []
        self._wall0 = time.monotonic()
        self._flight_wall0 = None
        self._flight_wall1 = None
        self.latency = array("q")
        self.sink_errors = 0
        self._event_sinks = [s for s in self.sinks if callable(getattr(s, "on_event", None))]
        self._seen_status = None             # (mode, armed, landed) last reported by the autopilot
        self._nan_out = None                 # the outputs of a row not commanded (all NaN)
        self._n_commanded = 0                # rows recorded while commanding (the rest: landing, failsafe)
        self._prime_cmd = np.zeros(6)
        self._prime_t0_us = None             # time_usec of the first state a priming command answered
        self._prime_last_us = 0
        self._primed = None                  # set once prime_s of autopilot time has been primed
        self._last_prime_wall = 0.0
        self._rotors_src = self._rotors_view = None     # see _rotors_of

    # ------------------------------------------------------------------
        # sinks that show link health (telemetry) ask the app for it
        for snk in self.sinks:
            if getattr(snk, "status", "absent") is None:
                snk.status = self.link_status
            if hasattr(snk, "set_link_stats"):       # the flight log's link_stats topic
                snk.set_link_stats(self.link_stats)

    @property
    def armed(self) -> bool:
        return self.link.armed

    def link_status(self) -> dict:
        """Mode, armed, failsafe and link health, for the operator's telemetry."""
        c = self.link.counters
        lat = self.latency
        now = time.monotonic()
        return {"mode": self.link.mode_name, "armed": bool(self.link.armed),
                "failsafe": not self.commanding and self.stage == "flight",
                "state_rate_hz": float(self.stream_rate_hz if self._n_states else 0.0),
                "latency_ms": (lat[-1] / 1e6) if len(lat) else float("nan"),
                "drops": int(c.tx_dropped), "bad_packets": int(c.bad_total()),
                "state_age_ms": (now - self._last_state_wall) * 1e3 if self._last_state_wall else float("nan")}

    def link_stats(self) -> dict:
        """What the link delivered, for the flight log's ``link_stats`` topic:
        states received / lost (gaps in the state clock, in periods) / too late
        to command from, bad CRC / signature / all bad input, the age of the
        state the last command was computed from (ms)."""
        c = self.link.counters
        st = self.stats
        lat = self.latency
        return {"rate_hz": float(self.stream_rate_hz if self._n_states else 0.0),
                "latency_ms": (lat[-1] / 1e6) if len(lat) else float("nan"),
                "drops": st["lost"], "lost": st["lost"], "late": st["late"], "received": st["received"],
                "bad_packets": int(c.bad_total()), "bad_crc": int(getattr(c, "rx_bad_crc", 0)),
                "bad_signature": int(getattr(c, "rx_bad_signature", 0)) + int(getattr(c, "rx_unsigned_rejected", 0)),
                "stale": st["lost"] + st["late"], "state_age_ms": st["state_age_ms"],
                "max_state_age_ms": st["max_state_age_ms"]}

    def _event(self, text: str, level=logging.INFO) -> None:
        """An event of the flight: the operator's log, the result, and every
        sink that records events (the flight log, at the flight time)."""
        self.events.append((time.monotonic() - self._wall0, text))
        log.log(level, "%s", text)
        t = self._t_now()
        for s in self._event_sinks:
            try:
                s.on_event(t, level, text)
            except Exception:  # noqa: BLE001 - a sink never stops the flight
                self.sink_errors += 1

    def request_abort(self, reason: str = "aborted by the operator (SIGINT)") -> None:
        """First call: tracking off, hold backed away, land.  Second: land now."""
        self._abort += 1
        if self._abort == 1:
            self._exit_reason = reason
            self._event(f"ABORT: {reason}: tracking off, hold, land, disarm", logging.WARNING)
        else:
            self._event("ABORT again: landing now", logging.WARNING)
            if self.stage in ("flight", "exit") and not self._land_requested:
                self._request_land()
        if self._hb_seen is not None:
            self._hb_seen.set()

    # ------------------------------------------------------------------
    # incoming (the link's callbacks)
    def _on_link_event(self, text: str) -> None:
        self._event(text)

    def _on_text(self, text: str) -> None:
        self._texts = (self._texts + [(time.monotonic(), text)])[-8:]
        self._event(f"autopilot: {text}")

    def _refusal(self, what: str, res, since: float) -> str:
        """One line: what was refused, and why in the autopilot's own words
        (its STATUSTEXT since the request), never a bare result number."""
        said = [t for w, t in self._texts if w >= since - 0.05]
        name = RESULT_NAMES.get(res, "no answer") if res is not None else "no answer"
        return f"{what} refused by the autopilot: " + (f"{said[-1]} ({name})" if said else name)

    def _on_status(self) -> None:
        lk = self.link
        self._last_hb_wall = time.monotonic()
        seen = (lk.mode_name, lk.armed, lk.landed)
        if seen != self._seen_status:
            old, self._seen_status = self._seen_status, seen
            if old is None or old[0] != seen[0]:
                self._event(f"autopilot mode {seen[0]}")
            if old is not None and old[1] != seen[1]:
                self._event("armed" if seen[1] else "disarmed")
            if old is not None and old[2] != seen[2] and seen[2] is not None:
                self._event("landed" if seen[2] else "in the air")
        if self.stage in ("flight", "exit") and self.commanding and not self._land_requested:
            if not lk.in_offboard or not lk.armed:
                self._trip(f"the autopilot left OFFBOARD (now {lk.mode_name}, "
                           f"{'armed' if lk.armed else 'disarmed'}): failsafe or pilot takeover")
        if self._hb_seen is not None:
            self._hb_seen.set()

    def _on_ack(self, cmd: str, result: int) -> None:
        if result == RESULT_ACCEPTED:
            if self._start_on_ack == cmd:
                self._start_on_ack = None
                self._begin_flight()
            if self._stop_on_ack == cmd:
                self._stop_on_ack = None
                self.commanding = False
                self.stage = "landing"

    def _on_state(self, tu: int, x_in, t_in: int) -> None:
        try:
            self._control_step(tu, x_in, t_in or time.perf_counter_ns())
        except Exception as e:  # noqa: BLE001 - never a crashed loop: stop commanding, say why
            self._trip(f"internal error in the control step ({e!r})")
            raise

    def _control_step(self, tu: int, x_in, t_in: int) -> None:
        last = self._last_tu
        verdict, why = self.watchdog.check_state(tu, last, self.commanding, self._t0_us is not None)
        if verdict != FRESH:
            c = self.link.counters
            if verdict == STALE:
                self._trip(why)
            elif verdict == DUPLICATE:
                c.rx_duplicate += 1
            else:
                c.rx_out_of_order += 1
                self.link.warn("out of order", "state at %d us after %d us dropped", tu, last)
            return
        st = self.stats
        st["received"] += 1
        if last >= 0 and self._t0_us is not None and self.commanding:
            periods = int(round((tu - last) / self.Ts_us))     # since the last state: 1 unless states were lost
            if periods > 1:
                st["lost"] += periods - 1
        x = self._x_new
        assign_record(x, x_in)
        self._last_tu = tu
        self._last_state_wall = time.monotonic()
        self._n_states += 1
        win = self._window
        if win is not None:
            win.append(tu)
            if len(win) >= self.cfg.link.preflight_states:
                self._window_full.set()
        self._x_new, self.x = self.x, x
        self.have_state = True
        self.clock.on_state(tu, t_in)
        if not self.commanding:
            if self._priming:
                self._answer_prime(tu, x)
            self._ask_clock(tu)
            self._record_uncommanded(tu, x)
            return
        if self._t0_us is not None and self.clock.n_total != self._clock_seen:
            self._clock_seen = self.clock.n_total
            # in flight only the age hands over: a burst of jitter (a stall) is
            # the late-state skip's and the stall watchdog's, and is only told
            why = self.clock.verdict(self.cfg.link.max_state_latency_s, float("inf"))
            if why:
                self._trip(why, what="LATENCY")
                return
            self._feed_age()
            if not self._jitter_told and self.clock.jitter_s > self.cfg.link.max_state_jitter_s:
                self._jitter_told = True
                self._event(f"fused state jitter beyond its envelope in flight: {self.clock.describe()} "
                            f"(link.max_state_jitter_s {self.cfg.link.max_state_jitter_s * 1e3:.1f} ms)",
                            logging.WARNING)
        stamp = self.link.rx_stamp_ns
        age_ns = time.time_ns() - stamp if stamp else 0
        if self.max_state_age_ns is not None and age_ns > self.max_state_age_ns and self._t0_us is not None:
            # queued behind a stall: never a command computed on it -- unless
            # it stays the newest state (_command_held)
            st["late"] += 1
            self.link.warn("late state", "state at %d us reached us %.1f ms ago (limit %.1f ms): not commanded",
                           tu, age_ns / 1e6, self.max_state_age_ns / 1e6)
            self._hold_late(tu)
            return
        self._command_state(tu, x, t_in, stamp)

    def _hold_late(self, tu: int) -> None:
        """A late state, not answered now: look again half a period on."""
        asyncio.get_running_loop().call_later(0.5 * self.Ts, self._command_held, tu)

    def _command_held(self, tu: int) -> None:
        """Half a period after a late state was skipped: if no newer state
        came, the autopilot is waiting for this one's answer (a lockstep
        plant: its clock stands still until answered; a real vehicle behind
        our stall would have sent the next states long since, and they were
        queued behind it), so it is commanded after all: a stall of this
        machine then changes when a lockstep flight runs, never what it is.
        A state older than the stall watchdog's limit has tripped it by now."""
        if self._last_tu != tu or not self.commanding or self._t0_us is None or not self.have_state:
            return
        self.stats["late_answered"] += 1
        if self._unsent_tu == tu:        # computed, held back for its age: send it as it was
            self._unsent_tu = -1
            self.link.send_rotors(tu, self._unsent_cmd)
            self._last_cmd_wall = time.monotonic()
            return
        try:
            self._command_state(tu, self.x, time.perf_counter_ns(), 0)
        except Exception as e:  # noqa: BLE001 - never a crashed loop: stop commanding, say why
            self._trip(f"internal error in the control step ({e!r})")

    def _command_state(self, tu: int, x, t_in: int, stamp: int) -> None:
        """The control step on an admitted state; ``stamp`` (its receive time,
        ns; 0: not judged by its age) gates the command on the step's age."""
        st = self.stats
        gap = time.monotonic() - self._last_cmd_wall
        if self._t0_us is not None and gap > self.watchdog.timeout_s:
            # the vehicle flew on a held command that long: whatever stalled, stop
            self._trip(f"state stale: no command sent for {gap * 1e3:.0f} ms "
                       f"(limit {self.watchdog.timeout_s * 1e3:.0f} ms): the app or the link stalled")
            return
        if self._t0_us is None:
            self._t0_us = tu
            self._flight_wall0 = time.perf_counter()
            self._event(f"flight t = 0 at state time {tu} us")
        k = int(round((tu - self._t0_us) / self.Ts_us))
        t = k * self.Ts
        fc = self.fc
        flying = self.stage == "flight"
        if flying and (k >= self.n_flight or self._abort):
            self._begin_exit(k, x)
            flying = False
        if flying:
            out = fc.tick(t, x)
            phase, ref = fc.phase, fc.ref
        else:
            out = fc.controller.step(x, self._exit_ref)
            phase, ref = len(self.sc.phases), self._exit_ref
            if k - self._exit_k0 >= self.exit_hold_periods and not self._land_requested:
                self._request_land()
        # -- the command goes out first, unless control is lost ----------
        sat, command = self._rotors_of(out)
        lost = self.loss_of_control.check(x, sat)
        age_ns = time.time_ns() - stamp if stamp else 0      # the state's age as the command leaves
        if lost:
            self._trip(lost, status="lost_control", what="LOST CONTROL")
        elif self.max_state_age_ns is not None and stamp and age_ns > self.max_state_age_ns:
            st["late"] += 1              # the step itself was held up: this command is stale too
            self._unsent_tu = tu         # ... unless its state stays the newest (_command_held)
            self._unsent_cmd[:] = command
            self._hold_late(tu)
        else:
            a_ms = age_ns / 1e6 if stamp else float("nan")
            self.link.send_rotors(tu, command)
            self._last_cmd_wall = time.monotonic()
            st["state_age_ms"] = a_ms
            if a_ms > st["max_state_age_ms"]:
                st["max_state_age_ms"] = a_ms
        self.latency.append(time.perf_counter_ns() - t_in)
        if self._ts_last_us is None or tu - self._ts_last_us >= self._ts_period_us or tu < self._ts_last_us:
            self._ask_clock(tu)
        # -- then the record ------------------------------------------
        truth = None
        if self.truth_source is not None:
            truth = self.truth_source.row(tu, fc.controller)
        rec = self.rec
        rec.append(t, phase, x, ref, out, truth)
        self._n_commanded = rec.n
        if self.stage == "flight":          # (not if this period tripped)
            self._flight_wall1 = time.perf_counter()
        i = rec.n - 1
        for s in self.sinks:
            try:
                s.on_row(rec, i)
            except Exception:  # noqa: BLE001 - a sink never stops the control loop
                self.sink_errors += 1

    def _rotors_of(self, out):
        """(``out["rotors"]["saturation"]``, ``out["rotors"]["command"]``):
        views, made once per outputs record (the controller steps into the
        same record every period)."""
        if out is not self._rotors_src:
            r = out["rotors"]
            self._rotors_src, self._rotors_view = out, (r["saturation"], r["command"])
        return self._rotors_view

    def _feed_age(self) -> None:
        """The measured age to the controller's prediction (controller.latency_source)."""
        if self.cfg.controller.latency_source == "measured" and self.clock.n >= self.clock.min_samples:
            age = min(max(self.clock.age_s, 0.0), self.cfg.link.max_state_latency_s)
            self.fc.controller.params["state_latency_s"] = age

    def _ask_clock(self, tu: int) -> None:
        """A TIMESYNC request every 1/link.timesync_rate_hz of state time."""
        if self._ts_last_us is None or tu - self._ts_last_us >= self._ts_period_us or tu < self._ts_last_us:
            self._ts_last_us = tu
            self.link.request_timesync()

    def _record_uncommanded(self, tu: int, x) -> None:
        """After the commands stopped (AUTO_LAND or failsafe) and until disarm,
        the record goes on: the state (and truth), outputs NaN (not commanded),
        phase 'landing' or 'failsafe' (offboard.flightlog.events.EXTRA_PHASES)."""
        if self._t0_us is None or self.stage not in ("landing", "failsafe") or not self.link.armed:
            return
        if self._nan_out is None:
            self._nan_out = nan_record(OUTPUTS)
        k = int(round((tu - self._t0_us) / self.Ts_us))
        extra = PHASE_LANDING if self.stage == "landing" else PHASE_FAILSAFE
        ref = self._exit_ref if self._exit_k0 is not None else self.fc.ref
        truth = self.truth_source.row(tu, self.fc.controller) if self.truth_source is not None else None
        rec = self.rec
        rec.append(k * self.Ts, len(self.sc.phases) + extra, x, ref, self._nan_out, truth)
        i = rec.n - 1
        for s in self.sinks:
            try:
                s.on_row(rec, i)
            except Exception:  # noqa: BLE001 - a sink never stops the flight
                self.sink_errors += 1

    # ------------------------------------------------------------------
    # flight stages (called from the callbacks)
    def _begin_flight(self) -> None:
        self._priming = False
        self.stage = "flight"
        self.commanding = True
        self._t0_us = None
        self._last_cmd_wall = time.monotonic()
        self._event("armed in OFFBOARD: the flight starts with the next state")

    def _begin_exit(self, k: int, x) -> None:
        """Tracking off; the command frame where the end-effector is now,
        backed away from the surface; the controller keeps the vehicle there."""
        self.stage = "exit"
        self._exit_k0 = k
        ref = self._exit_ref
        assign_record(ref, self.fc.ref)
        _, RC = self.fc.controller.command_frame
        R = quat_to_rot(x["q"])
        pE = x["position"] + R @ self.fc.controller.model["r_tip"]
        ref["command_position"] = pE - self.backoff_m * ref["direction"]
        ref["command_rotation"] = RC
        ref["force_cmd_N"] = 0.0
        ref["tracking"] = 0.0
        why = self._exit_reason or "scenario complete"
        self._event(f"{why} at t = {k * self.Ts:.3f} s: tracking off, holding {self.backoff_m:.2f} m back "
                    f"for {self.exit_hold_periods * self.Ts:.1f} s, then landing")

    def _request_land(self) -> None:
        self._land_requested = True
        self._stop_on_ack = CMD_LAND
        asyncio.get_running_loop().create_task(self._land_command())

    async def _land_command(self) -> None:
        res = await self._command(CMD_LAND)
        if res != RESULT_ACCEPTED:
            # stop anyway: the autopilot's offboard-loss failsafe lands it
            self._event(f"AUTO_LAND not accepted ({res}): stopping the commands, the autopilot's failsafe lands",
                        logging.WARNING)
            self.commanding = False
            self.stage = "landing"
        else:
            self._event("AUTO_LAND accepted: commands stopped, the autopilot lands")
        if self._hb_seen is not None:
            self._hb_seen.set()

    def _trip(self, reason: str, status: str = "failsafe", what: str = "WATCHDOG") -> None:
        """Stop the commands for good and leave the autopilot's failsafe in charge."""
        if not self.commanding:
            return
        self.commanding = False
        self.stage = "failsafe"
        self._status = status
        self._reason = f"{reason} at t = {self._t_now():.2f} s"
        self._message = (f"{what}: {reason}. Commands stopped at "
                         f"t = {self._t_now():.3f} s; the autopilot's failsafe (hold, land, disarm) is in charge")
        self._event(self._message, logging.ERROR)
        if self._hb_seen is not None:
            self._hb_seen.set()

    def _t_now(self) -> float:
        if self._t0_us is None or self._last_tu < 0:
            return 0.0
        return (self._last_tu - self._t0_us) * 1e-6

    # ------------------------------------------------------------------
    # outgoing
    async def _heartbeat_loop(self) -> None:
        while True:
            self.link.send_heartbeat()
            await asyncio.sleep(1.0)

    async def _command(self, cmd: str, *params, retries: int = 3, timeout: float | None = None) -> int | None:
        """A vehicle command with retries; the autopilot's result (None: no answer)."""
        timeout = self.command_timeout_s if timeout is None else timeout
        return await self.link.command(cmd, *params, retries=retries, timeout=timeout)

    def _hover_command(self, x) -> np.ndarray:
        """Rotor commands for hover of the model at the attitude of ``x``."""
        a = self.fc.controller.airframe
        R = quat_to_rot(x["q"]) if x is not None and all_finite(x) else np.eye(3)
        W = np.zeros(6)
        W[3:] = R.T @ np.array([0.0, 0.0, -self.cfg.vehicle.mass_kg * self.cfg.vehicle.gravity_m_s2])
        lam_hover, _ = a.allocate(W)
        thrust_to_command(lam_hover, a.lam_max, a.curve_k, self._prime_cmd)
        return self._prime_cmd

    def _answer_prime(self, tu: int, x) -> None:
        """Before OFFBOARD (PX4 rule: a setpoint stream first), every state is
        answered by a hover command echoing its time_usec, and the priming
        lasts ``prime_s`` of the autopilot's clock (the states' time_usec):
        on a vehicle that is the wall clock; a lockstep plant lets it pass as
        fast as the two answer each other."""
        self.link.send_rotors(tu, self._hover_command(x))
        self._last_prime_wall = time.monotonic()
        # where the autopilot's clock stands as this answer leaves: the
        # state's time plus how long it waited in our receive queue.  After a
        # stall (the preflight's warm-up, a busy machine) a backlog of old
        # states is answered in a burst: counted from their own times, the
        # stream would look up to the stall longer than the one PX4 saw
        # begin when the first answer arrived, and its arming check refuses
        # ("no setpoint stream > 2 Hz for > 1 s").
        stamp = self.link.rx_stamp_ns
        t_ap = tu + (max(0, (time.time_ns() - stamp) // 1000) if stamp else 0)
        if self._prime_t0_us is None or t_ap - self._prime_last_us > _STREAM_GAP_US:
            self._prime_t0_us = t_ap      # PX4 counts a stream from its last gap > 0.5 s: so does the app
        self._prime_last_us = max(self._prime_last_us, t_ap)
        if tu - self._prime_t0_us >= self.prime_s * 1e6 and self._primed is not None:
            self._primed.set()

    async def _prime_loop(self) -> None:
        """The stream's floor: when no state was answered for 20 ms (the states
        paused), a hover command with time_usec 0 (it answers no state)."""
        while self._priming:
            if time.monotonic() - self._last_prime_wall >= 0.02:
                self.link.send_rotors(0, self._hover_command(self.x if self.have_state else None))
                self._last_prime_wall = time.monotonic()
            await asyncio.sleep(0.02)

    # ------------------------------------------------------------------
    # the sequence
    def _warm_kernels(self) -> None:
        """Load every compiled kernel a flight steps -- or, on a fresh install
        or after an upgrade, compile them: tens of seconds -- before the link is
        served, on a state at the scenario's start: a compile inside the
        preflight's measuring windows or the take-over would stall the very
        state stream they judge (and, against the built-in plant, the plant)."""
        t0 = time.perf_counter()
        x = new_record(MEASURED)
        x["position"] = self.sc.initial.position_m
        x["q"] = (1.0, 0.0, 0.0, 0.0)
        warm_fc = FlightComputer(self.cfg, self.sc)
        warm_fc.tick(0.0, x.copy())
        self._hover_command(x)            # the priming's kernels too (a compile there would break the stream)
        self.loss_of_control.warm(x)
        warm_truth = getattr(self.truth_source, "warm", None)     # simulation truth kernels, if any
        if callable(warm_truth):
            warm_truth(warm_fc.controller)
        for snk in self.sinks:             # sinks with compiled kernels (the flight log) compile now too
            warm = getattr(snk, "warm", None)
            if callable(warm):
                try:
                    warm()
                except Exception:  # noqa: BLE001 - a sink never stops the flight
                    self.sink_errors += 1
        took = time.perf_counter() - t0
        if took > 2.0:                     # nothing cached for this version: they were compiled
            self._event(f"compiled the flight's kernels in {took:.0f} s (a new install or version; "
                        "the next start loads them from the cache)")

    async def run(self) -> AppResult:
        loop = asyncio.get_running_loop()
        self._warm_kernels()
        self._hb_seen = asyncio.Event()
        lk = self.link
        lk.on_state, lk.on_status, lk.on_ack = self._on_state, self._on_status, self._on_ack
        lk.on_text, lk.on_event = self._on_text, self._on_link_event
        lk.state_clock = self.clock
        lk.attach(loop)
        tasks = [loop.create_task(self._heartbeat_loop())]
        status, message = "error", ""
        try:
            await self._connect()
            await self._preflight()
            tasks.append(loop.create_task(self._watchdog()))
            await self._take_over()
            await self._wait_flight_end()
            status, message = await self._wait_disarmed()
        except Refused as e:
            status, message = "refused", str(e)
            self._event(f"REFUSED: {e}", logging.ERROR)
            await self._safe_stop_preflight()
        except asyncio.CancelledError:
            status, message = "aborted", "cancelled"
            raise
        except (OSError, RuntimeError, ValueError) as e:
            status, message = "error", f"{type(e).__name__}: {e}"
            self._event(f"ERROR: {message}", logging.ERROR)
        finally:
            self._priming = False
            for t in tasks:
                t.cancel()
            lk.on_state = lk.on_status = lk.on_ack = lk.on_text = lk.on_event = None
        n = min(self.n_flight, self._n_commanded)      # the rows after the commands stopped are not the scenario's
        wall = ((self._flight_wall1 or 0.0) - (self._flight_wall0 or 0.0)) if self._flight_wall0 else 0.0
        return AppResult(status, message, self.rec, n, list(self.events), lk.counters.as_dict(),
                         np.frombuffer(self.latency, dtype=np.int64).copy(), wall,
                         landed_disarmed=(self._flight_wall0 is not None and not lk.armed
                                          and lk.landed == LANDED_ON_GROUND),
                         reason=self._reason or ("" if status == "completed" else message))

    async def _connect(self) -> None:
        self._event(f"waiting for an autopilot heartbeat on {self.link.name}")
        self.link.send_heartbeat()
        t_end = time.monotonic() + self.heartbeat_timeout_s
        while not self.link.found:
            if self._abort:
                raise Refused("aborted by the operator before connecting")
            left = t_end - time.monotonic()
            if left <= 0:
                raise Refused(getattr(self.link, "version_mismatch", "") or
                              f"no autopilot heartbeat on {self.link.name} within {self.heartbeat_timeout_s:.0f} s")
            self._hb_seen.clear()
            try:
                await asyncio.wait_for(self._hb_seen.wait(), min(left, 0.5))
            except asyncio.TimeoutError:
                self.link.send_heartbeat()

    async def _preflight(self) -> None:
        self.stage = "preflight"
        rate = self.stream_rate_hz
        res = await self._command(CMD_STATE_RATE, rate)
        if res != RESULT_ACCEPTED:
            self._event(f"state rate request not accepted ({res}); checking what arrives", logging.WARNING)
        # config sanity: thrust margin against hover at level attitude
        a = self.fc.controller.airframe
        W = np.zeros(6)
        W[5] = -self.cfg.vehicle.mass_kg * self.cfg.vehicle.gravity_m_s2
        lam = a.M_inv @ W
        margin = a.lam_max / float(np.max(lam))
        if margin < 1.3:
            raise Refused(f"thrust margin {margin:.2f} x hover (< 1.3): vehicle.rotor_max_thrust_N too low for the mass")
        # state rate and estimator health
        # the median interval: one scheduling hiccup of a busy machine is no slow stream
        # measured on the states' own clock (time_usec): N states, not a sleep
        n = self.cfg.link.preflight_states
        self._window, self._window_full = [], asyncio.Event()
        try:
            await asyncio.wait_for(self._window_full.wait(), max(1.0, 3.0 * n / rate))
        except asyncio.TimeoutError:
            pass
        arr, self._window = self._window, None
        dt_us = float(np.median(np.diff(arr))) if len(arr) > 5 else 0.0
        got = 1e6 / dt_us if dt_us > 0 else 0.0
        check = getattr(self.link, "preflight_problem", None)     # a zenoh link: PX4's message versions
        problem = (await check()) if check is not None else ""
        if problem:
            raise Refused(problem)
        if not self.have_state:
            raise Refused("no fused state from the autopilot: the estimator is not running (or not streamed)")
        if got < 0.7 * rate:
            raise Refused(f"the fused state arrives at {got:.0f} Hz, the controller needs {rate:.0f} Hz")
        if time.monotonic() - self._last_state_wall > 0.5:
            raise Refused("the estimator stopped: no fused state for > 0.5 s")
        x = self.x
        if not all_finite(x) or np.max(np.abs(x["position"])) > 1e4:
            raise Refused("the estimate is not finite or not local (|position| > 10 km)")
        R = quat_to_rot(x["q"])
        pE = x["position"] + R @ self.fc.controller.model["r_tip"]
        pC = np.asarray(self.sc.phases[0].command_position_m, float)
        off = float(np.linalg.norm(pE - pC))
        if off > 1.0:
            raise Refused(f"the first command frame is {off:.2f} m from the end-effector (> 1 m): "
                          "start closer to the scenario's initial pose")
        why = await self.link.check_autopilot()
        if why:
            raise Refused(why)
        # (the kernels were loaded before the link was served: _warm_kernels)
        # keep what exists out of the garbage collector's full passes
        gc.collect()
        gc.freeze()
        self._event(f"preflight ok: state {got:.0f} Hz, thrust margin {margin:.1f} x hover, "
                    f"end-effector {off:.2f} m from the first command frame")

    async def _take_over(self) -> None:
        self.stage = "prime"
        self._prime_t0_us = None
        self._primed = asyncio.Event()
        self._priming = True
        loop = asyncio.get_running_loop()
        loop.create_task(self._prime_loop())
        await self._wait_primed()
        self._check_state_clock()
        if self.confirm is not None:
            ok = await self.confirm()
            if not ok:
                raise Refused("not confirmed by the operator")
        if self._abort:
            raise Refused("aborted by the operator before arming")
        self.stage = "arming"
        # the setpoint stream goes on until the ACK that starts the flight
        # (_begin_flight stops it), and a lost command is retried well within
        # COM_OF_LOSS_T: one lost packet must not hand the vehicle to the failsafe
        retry = min(self.cfg.link.command_retry_s, 0.5 * self.cfg.link.offboard_timeout_s)
        tries = max(3, int(round(min(3.0, 3 * self.command_timeout_s) / retry)))
        if not self.link.in_offboard:
            if self.armed:            # in the air already (pilot took off): this switch takes over
                self._start_on_ack = CMD_OFFBOARD
            t_ask = time.monotonic()
            res = await self._command(CMD_OFFBOARD, retries=tries, timeout=retry)
            if res != RESULT_ACCEPTED:
                self._start_on_ack = None
                raise Refused(self._refusal("OFFBOARD", res, t_ask))
        if not self.armed and self.stage != "flight":
            self._start_on_ack = CMD_ARM
            t_ask = time.monotonic()
            res = await self._command(CMD_ARM, retries=tries, timeout=retry)
            if res != RESULT_ACCEPTED:
                self._start_on_ack = None
                raise Refused(self._refusal("arming", res, t_ask))
        elif self.stage != "flight":
            self._begin_flight()

    def _check_state_clock(self) -> None:
        """The fused state's age and jitter against the envelope, judged once
        prime_s of the autopilot's clock has been primed (enough TIMESYNC
        answers at link.timesync_rate_hz of state time, in lockstep too, where
        the state-rate window is only link.preflight_states states): refused
        before OFFBOARD and arming, after the autopilot's identity check."""
        lc, clk = self.cfg.link, self.clock
        if self.link.measures_state_age:
            if clk.n < clk.min_samples:
                raise Refused(f"the fused state's age cannot be measured ({clk.n} age samples in "
                              f"{lc.state_clock_window_s:.1f} s: no TIMESYNC answers / publication stamps)")
            why = clk.verdict(lc.max_state_latency_s, lc.max_state_jitter_s)
            if why:
                raise Refused(why)
            self._feed_age()
            self._event(f"fused state within the latency envelope after priming: {clk.describe()}")

    async def _wait_primed(self) -> None:
        """Until ``prime_s`` of the autopilot's clock has been primed (or an abort)."""
        t_start = time.monotonic()
        while not self._abort and not self._primed.is_set():
            if time.monotonic() - max(self._last_state_wall, t_start) > 0.5:
                raise Refused("the estimator stopped while priming: no fused state for > 0.5 s")
            try:
                await asyncio.wait_for(self._primed.wait(), 0.05)
            except asyncio.TimeoutError:
                pass

    async def _watchdog(self) -> None:
        while True:
            await asyncio.sleep(max(self.Ts, min(0.005, self.state_timeout_s / 4)))
            if self.commanding and self._t0_us is not None:
                why = self.watchdog.check_age(time.monotonic() - max(self._last_cmd_wall, self._last_state_wall
                                                                     if self.max_state_age_ns is None else 0.0))
                if why:
                    self._trip(why)
            elif (self.commanding and self._t0_us is None
                  and time.monotonic() - self._last_state_wall > max(1.5, self.state_timeout_s)):
                # a lockstep plant re-sends a lost first state after its 1 s grace
                self._trip("no state after arming")

    async def _wait_flight_end(self) -> None:
        while self.stage in ("flight", "exit"):
            self._hb_seen.clear()
            try:
                await asyncio.wait_for(self._hb_seen.wait(), 0.2)
            except asyncio.TimeoutError:
                pass

    async def _wait_disarmed(self) -> tuple[str, str]:
        t_end = time.monotonic() + self.land_timeout_s
        asked_disarm = False
        landed_wall = None
        while self.armed:
            silent = time.monotonic() - self._last_hb_wall
            if silent > self.link_lost_s:
                msg = (f"link lost: no heartbeat from the autopilot for {silent:.0f} s, the landing cannot be "
                       "confirmed; the autopilot's failsafe should land and disarm the vehicle")
                self._event(msg, logging.ERROR)
                return (self._status or "failsafe"), (self._message + "; " if self._message else "") + msg
            if time.monotonic() > t_end:
                msg = f"still armed {self.land_timeout_s:.0f} s after the end of the flight: take over manually"
                self._event(msg, logging.ERROR)
                return (self._status or "error"), (self._message + "; " if self._message else "") + msg
            wait = 0.5
            if self.link.landed == LANDED_ON_GROUND and not asked_disarm and self.stage == "landing":
                # the autopilot disarms by itself (COM_DISARM_LAND); asked after 2 s only if it did not
                landed_wall = landed_wall or time.monotonic()
                wait = 2.0 - (time.monotonic() - landed_wall)
                if wait <= 0:
                    asked_disarm = True
                    await self._command(CMD_DISARM)
                    continue
            else:
                landed_wall = None
            self._hb_seen.clear()
            try:
                await asyncio.wait_for(self._hb_seen.wait(), min(0.5, wait))
            except asyncio.TimeoutError:
                pass
        self.stage = "done"
        if self._status in ("failsafe", "lost_control"):
            msg = self._message + ". The vehicle landed and disarmed under the autopilot's failsafe"
            self._event("vehicle disarmed (autopilot failsafe)")
            return self._status, msg
        if self._abort:
            self._event("vehicle landed and disarmed after the abort")
            return "aborted", f"{self._exit_reason}; landed and disarmed"
        self._event("vehicle landed and disarmed: flight complete")
        return "completed", f"scenario {self.sc.name} flown ({self.n_flight * self.Ts:.2f} s), landed and disarmed"

    async def _safe_stop_preflight(self) -> None:
        """Refused before the flight: stop priming; leave a vehicle we armed disarmed."""
        self._priming = False
        if self.link.found and self.armed and self.stage in ("arming",) and self.link.landed == LANDED_ON_GROUND:
            await self._command(CMD_DISARM, retries=2)
