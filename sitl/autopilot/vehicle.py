"""The simulated vehicle behind its front ends: physics, fused-state sensor,
the autopilot clocks (lockstep / real time), rotor commands, the land
detector -- the commander (``commander``) decides, the navigator flies the
autopilot's own modes, the MAVLink server (``mavlink_server``) talks.

Clocks.  The physics is *frozen* until the vehicle is armed (a scenario's t=0
is the moment the flight starts: for ``hexa sim`` the arm in OFFBOARD that
the first control period follows), and frozen again once disarmed and at
rest on the ground.  While frozen, the autopilot clock and every stream run
on the wall clock and ODOMETRY repeats the frozen state.  While the physics
runs it advances by exactly one control period ``Ts`` per step and
publishes the new state; the autopilot clock is then the physics clock
(``now`` of step k = start + k Ts).  A state is stamped with the time of the
sample it describes (PX4: ODOMETRY ``time_usec`` = the estimate's
``timestamp_sample``), the sensor's latency before ``now``; a step whose
sensor gives no fresh sample (its latency growing) publishes nothing, as PX4
sends only updated estimates, and in lockstep the plant steps on at once,
holding the command.

- ``lockstep``: armed in OFFBOARD on actuator commands, a step happens when
  the command answering the last published state arrives (its ``time_usec``
  echoes the state's sample stamp): deterministic and as fast as the CPU allows; a
  duplicate or stray command never steps twice.  If that command is late by
  more than ``lockstep_grace_s`` of wall time, the plant steps on its own at
  real-time pace holding the last command (so COM_OF_LOSS_T elapses and the
  failsafe engages exactly as on a real vehicle) until a matching command
  resyncs it.  Frozen (disarmed, before the flight), a command answering
  the last published state advances the autopilot clock by one period and
  publishes the (frozen) state again, so a client's setpoint stream before
  OFFBOARD (PX4 wants > 1 s of it) passes in the autopilot's time, as fast
  as client and plant answer each other -- never slower than the wall
  clock, which keeps running when nobody answers.  When the autopilot itself flies (hold, land, return, position
  setpoints) or the vehicle falls disarmed, it steps as fast as it can.
- ``realtime``: one step per ``Ts`` of wall clock, commands are held
  (zero-order hold) between steps, like a real vehicle.
"""
from __future__ import annotations

import asyncio
import gc
import logging
import time

import numpy as np

from offboard._jit import compiled, njit
from offboard.airframe import Airframe, command_to_thrust
from offboard.mavlink import frames
from offboard.mavlink.codec import encode_odometry
from offboard.mission import effective_config
from sitl.world import TRUTH, TruthProbe, make_plant
from sitl.physics.sensors import SS_FRESH, FusedStateSensor, sensor_sample
from sitl.physics.vehicle import Q_LAM_MAX, X_LAM, X_P, X_R, X_V, X_W, plant_advance

from .commander import CRITICAL, INFO, SP_ACTUATOR, WARNING, Commander, CommanderParams, Mode
from .mavlink_server import MavlinkServer
from .navigator import Navigator
from .params import Params

log = logging.getLogger("hexa.plant")


@njit
def vehicle_period(cmd, curve_k, ps, n_sub, h, q, J, J_inv, M, r_tip, feet, walls, ptruth, ss, sp, fields,
                   from_cmd, lam, noise, x):
    """One control period of the simulated vehicle in one compiled call (the
    arguments that stay the same buffers first, those of the period last): the
    rotor thrust (from the normalised offboard commands ``cmd`` on the thrust
    curve when ``from_cmd``, else ``lam`` as given), the physics for the
    period under zero-order hold, the fused-state sensor's sample ``x`` (13)
    and, when it is a fresh one, its ODOMETRY floats ``fields`` (13).  The
    same compiled pieces, in the same order, as the in-process loop
    (``sitl.loop.fly_periods``): the same numbers.  Returns (fresh, the sum
    of the true rotor thrusts after the period, N)."""
    if from_cmd:
        command_to_thrust(cmd, q[Q_LAM_MAX], curve_k, lam)
    plant_advance(ps, lam, n_sub, h, q, J, J_inv, M, r_tip, feet, walls, ptruth)
    total = 0.0
    for i in range(6):
        total += ps[X_LAM + i]
    R = ps[X_R:X_R + 9].copy().reshape(3, 3)
    sensor_sample(ss, sp, noise, ps[X_P:X_P + 3], ps[X_V:X_V + 3], R, ps[X_W:X_W + 3], x)
    fresh = ss[SS_FRESH] > 0.5
    if fresh:
        encode_odometry(x, fields)
    return fresh, total


_TRUTH_RING = 256       # truth rows kept for the app (lockstep hands each out within one period)

# what a rotor command did (the front end counts it)
CMD_USED, CMD_DUPLICATE, CMD_OUT_OF_ORDER = "used", "duplicate", "out of order"


class Autopilot:
    """The simulated vehicle behind one or more links (a PX4-like autopilot)."""

    def __init__(self, cfg, scenario, *, lockstep: bool = True, seed: int | None = None, true_vehicle=None,
                 signing_key: bytes | None = None, record_truth: bool = False, lockstep_grace_s: float = 0.25,
                 params: dict | None = None):
        cfg = effective_config(cfg, scenario)
        self.cfg, self.scenario = cfg, scenario
        self.lockstep = lockstep
        self.plant = make_plant(cfg, scenario, true_vehicle)
        self.rate_hz = float(cfg.controller.rate_hz)
        self.Ts = 1.0 / self.rate_hz
        self.sensor = FusedStateSensor(cfg.sensor, self.rate_hz, cfg.sim.seed if seed is None else seed)
        self.probe = TruthProbe(self.plant, None, scenario, cfg.vehicle.mass_kg)
        self.record_truth = record_truth
        self._truth: dict[int, np.ndarray] = {}       # time_usec -> a row of the ring, until handed out
        # the truth rows live in a ring (no allocation per step); a row not
        # handed out before the ring comes round again is dropped
        self._truth_ring = np.full(_TRUTH_RING, np.nan, TRUTH)
        self._truth_raw = self._truth_ring.view(np.uint8).reshape(_TRUTH_RING, TRUTH.itemsize)
        self._truth_nan = np.full(1, np.nan, TRUTH).view(np.uint8)      # a NaN row's bytes (reset by a byte copy)
        self._truth_key = [None] * _TRUTH_RING
        self._truth_rows = [self._truth_ring[i, ...] for i in range(_TRUTH_RING)]      # 0-d views, made once
        self._truth_raw_rows = [self._truth_raw[i] for i in range(_TRUTH_RING)]
        self._truth_i = 0
        self.lockstep_grace_s = lockstep_grace_s
        self.events: list[tuple[float, str]] = []     # (autopilot time s, text)
        # parameters, declared once; the config's COM_OF_LOSS_T is the default
        self.params = Params({"COM_OF_LOSS_T": float(cfg.link.offboard_timeout_s), **(params or {})})
        self.commander = Commander(self._commander_params(), on_event=self._event, on_change=self._on_change)
        self.params.on_set = self._on_param_set
        v = cfg.vehicle
        self.airframe = Airframe.from_params(v.tilt_deg, v.arm_length_m, v.drag_ratio_m, v.spin,
                                             v.rotor_max_thrust_N, v.thrust_curve_k,
                                             cfg.controller.allocation_weights, v.rotor_min_thrust_N)
        self.home = np.array([self.plant.pos[0], self.plant.pos[1], 0.0])
        idle = np.full(6, 0.1 * float(np.max(self.plant.hover_thrust())))
        self.nav = Navigator(self.airframe, float(v.mass_kg), float(v.gravity_m_s2),
                             np.asarray(v.inertia_kg_m2, float), idle, self.home, self.params)
        self.running = False          # physics advancing
        self.k = 0                    # steps since the physics (re)started
        self.steps_total = 0
        self.x = self.sensor.measure(0.0, self.plant.pos, self.plant.vel, self.plant.R, self.plant.omega)
        self.odom_fields = np.empty(13)              # the ODOMETRY floats of the state last published (float32 values)
        encode_odometry(self.x, self.odom_fields)
        self._lam = np.empty(6)                       # rotor thrust from the offboard command (N)
        self._period = vehicle_period                 # vehicle_period's machine code (_warm_kernels binds it)
        self._period_held = None                      # its arguments that stay the same buffers (at the first step)
        self._n_sub = max(1, int(round(self.Ts / self.plant.h)))     # physics steps per period (Plant.advance)
        self._run_start_us = 0
        self._run_now_us = 0          # now_us() while running: start + k Ts, kept as k moves
        self._frozen_at_us = 0
        self._frozen_at_wall = time.monotonic()
        self.last_state_us = -1
        self._last_step_wall = 0.0
        self._last_publish_wall = 0.0
        self._last_answered_wall = 0.0
        self._answered = True
        self._rt_wall0 = 0.0
        self._first_answer = True     # the flight's first answer may wait for the client's first control step
        self._Ts_us = int(round(self.Ts * 1e6))
        self._cmd = np.zeros(6)
        self._cmd_time_us = 0
        self._nav_mode = self.commander.mode
        self._landed_since_us = None
        self._landed = bool(scenario.initial.on_ground)
        self.nav.landed = self._landed
        self.charge_used_As = 0.0
        self._wake = None
        self._task = None
        self.overruns = 0
        self.frozen_steps = 0         # lockstep, frozen: periods of autopilot time passed on answers
        self.answered_in_time = 0     # steps whose command answered the previous state
        self.answered_late = 0
        self.server = MavlinkServer(self, signing_key)
        self._warm_kernels(cfg, scenario, true_vehicle)

    def _warm_kernels(self, cfg, scenario, true_vehicle) -> None:
        """Compile (or load) every kernel a flight steps now, never in its
        first real-time period: a throwaway plant and sensor step once each
        way (offboard command, autopilot's thrust), the autopilot's own
        controller allocates once."""
        spare = make_plant(cfg, scenario, true_vehicle)
        sn = FusedStateSensor(cfg.sensor, self.rate_hz, 0)
        for from_cmd in (True, False):
            args = (np.full(6, 0.5), spare.curve_k, spare.ps, self._n_sub, self.Ts / self._n_sub, spare.q, spare.J,
                    spare.J_inv, spare.M, spare.r_tip, spare.feet, spare.walls, spare.truth, sn.state, sn.params,
                    np.empty(13), from_cmd, np.asarray(self.plant.hover_thrust(), float), np.zeros(12), np.empty(13))
            vehicle_period(*args)
        self._period = compiled(vehicle_period, *args)     # (a plant like the flight's: the same types)
        TruthProbe(spare, None, scenario, cfg.vehicle.mass_kg).sample_plant(np.full((), np.nan, TRUTH))
        self.nav.hold_thrust(self.x, self.x[0:3].copy(), np.zeros(3), 0.0)
        frames.warm_kernels()

    # ------------------------------------------------------------------
    # front ends
    def add_link(self, transport, kind: str = "onboard", name: str | None = None):
        """Serve MAVLink on ``transport`` ("onboard": the offboard API link,
        served first, at high rate; "gcs": a ground station's)."""
        return self.server.add_link(transport, kind, name)

    def add_endpoint(self, ep, kind: str = "onboard"):
        """Serve an endpoint that speaks in MAVLink messages (a bridge, e.g.
        ``sitl.zenoh_bridge``) as one more link."""
        return self.server.add_endpoint(ep, kind)

    @property
    def endpoints(self):
        return self.server.endpoints

    # ------------------------------------------------------------------
    # state a front end reads
    @property
    def armed(self) -> bool:
        return self.commander.armed

    @property
    def mode(self) -> Mode:
        return self.commander.mode

    @property
    def mode_name(self) -> str:
        return self.commander.mode.value

    @property
    def failsafe(self) -> bool:
        return self.commander.failsafe

    @property
    def landed(self) -> bool:
        return self._landed

    def now_us(self) -> int:
        if self.running:
            return self._run_now_us
        return self._frozen_at_us + int((time.monotonic() - self._frozen_at_wall) * 1e6)

    def clock_ns(self) -> int:
        """The autopilot's clock now, ns (TIMESYNC answers): in lockstep the
        physics clock, which stands still between steps; on the wall clock
        (real time, or a lockstep plant free-running on a late answer) it
        runs on between steps, as PX4's does."""
        t = self.now_us() * 1000
        if self.running and (not self.lockstep or not self._answered):
            t += int(min(self.Ts, max(0.0, time.monotonic() - self._last_step_wall)) * 1e9)
        return t

    def state_age_us(self) -> int:
        """Age of the fused state the plant hands out now (the sensor's delay)."""
        return int(round(self.sensor.age_periods * self.Ts * 1e6))

    def odometry_stamp_us(self) -> int:
        """``time_usec`` of the ODOMETRY sent now: the time of the sample it
        describes.  Frozen, the stream repeats the state at rest: each message
        is a new sample of it, as old as the sensor's delay."""
        if self.running:
            return self.last_state_us
        stamp = self.now_us() - self.state_age_us()
        if stamp <= self.last_state_us:
            stamp = self.last_state_us + 1
        self.last_state_us = stamp
        return stamp

    def rotor_thrust(self) -> np.ndarray:
        return self.plant.rotor_thrust

    @property
    def odom_values(self) -> list:
        """The ODOMETRY fields of the state last published (pos, q, body
        velocity, rates; float32 values) as floats: for a message object (the
        zenoh bridge, a GCS stream); a MAVLink link packs ``odom_fields``."""
        return self.odom_fields.tolist()

    # ------------------------------------------------------------------
    # commander glue
    def _commander_params(self) -> CommanderParams:
        p = self.params
        return CommanderParams(offboard_loss_timeout_s=float(p["COM_OF_LOSS_T"]),
                               offboard_loss_action=int(p["COM_OBL_RC_ACT"]),
                               disarm_land_s=float(p["COM_DISARM_LAND"]),
                               disarm_preflight_s=float(p["COM_DISARM_PRFLT"]),
                               rc_available=False)

    def _on_param_set(self, name: str, value) -> None:
        self.commander.params = self._commander_params()

    def _event(self, text: str, level: str = INFO) -> None:
        t = self.now_us() * 1e-6
        self.events.append((t, text))
        log.info("[%.3f] %s", t, text)
        self.server.statustext(text, level)

    def _on_change(self) -> None:
        c = self.commander
        if c.mode is not self._nav_mode:
            self._nav_mode = c.mode
            self.nav.enter(c.mode, self.sensor.current)
        self.server.send_heartbeats()
        self._poke()

    def _poke(self) -> None:
        if self._wake is not None:
            self._wake.set()

    def command_accepted(self) -> None:
        """An ARM or mode change was ACKed ACCEPTED: the flight may start now
        (state k = 0 follows the ACK)."""
        if self.commander.armed and not self.running:
            self._start_running()

    # ------------------------------------------------------------------
    # setpoints from any front end
    def setpoint(self, kind: int) -> None:
        self.commander.note_setpoint(kind, self.now_us())

    def offboard_control_mode(self, kind: int = SP_ACTUATOR) -> None:
        """PX4's offboard_control_mode heartbeat (zenoh bridge): the setpoint
        stream is alive, of this kind."""
        self.setpoint(kind)

    def actuator_command(self, controls6, time_usec: int, keeps_offboard_alive: bool = True) -> str:
        """Rotor commands in [0, 1] (checked by the front end); in lockstep the
        one that answers the last published state steps the physics."""
        tu = int(time_usec)
        if tu and self._cmd_time_us:
            if tu == self._cmd_time_us:
                return CMD_DUPLICATE
            if tu < self._cmd_time_us:
                return CMD_OUT_OF_ORDER
        self._cmd[:] = controls6
        if tu:
            self._cmd_time_us = tu
        if keeps_offboard_alive:
            self.setpoint(SP_ACTUATOR)
        else:
            self.commander.sp_kind = SP_ACTUATOR
        if self.lockstep and tu == self.last_state_us:
            if self.running:
                if self.commander.actuator_driven():
                    self._answered = True
                    self._first_answer = False
                    self._last_answered_wall = time.monotonic()
                    self._step()
            else:
                self._frozen_step()
        return CMD_USED

    def _frozen_step(self) -> None:
        """Lockstep, physics frozen: one period of autopilot time passes (at
        least: the clock never runs slower than the wall clock) and the frozen
        state goes out again, stamped with the new time."""
        self._frozen_at_us = max(self.now_us(), self.last_state_us + self.state_age_us() + self._Ts_us)
        self._frozen_at_wall = time.monotonic()
        self.frozen_steps += 1
        self.commander.update(self._frozen_at_us, landed=self._landed)
        if not self.running:
            self._publish_state()

    # ------------------------------------------------------------------
    # the run loop
    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        self._wake = asyncio.Event()
        self._task = asyncio.current_task()
        self.server.attach(loop)
        # everything imported and compiled so far is permanent: a full
        # collection must not scan it in the middle of a control period
        # (frozen, not collected first: a full pass over ~120k import-time
        # objects costs 60 ms of start-up and frees next to nothing)
        gc.collect(1)
        gc.freeze()
        self._frozen_at_wall = time.monotonic()
        try:
            while True:
                wait = self._tick_loop()
                if wait <= 0:
                    await asyncio.sleep(0)
                    continue
                self._wake.clear()
                try:
                    await asyncio.wait_for(self._wake.wait(), wait)
                except asyncio.TimeoutError:
                    pass
        finally:
            self.server.close()
            self._task = None

    def _tick_loop(self) -> float:
        """Do what is due now; return how long to wait (s)."""
        wall = time.monotonic()
        if not self.running:
            self.commander.update(self.now_us(), landed=self._landed)
            return min(0.05, self.server.service())
        if not self.lockstep:
            n = 0
            while self.running and wall >= self._rt_wall0 + (self.k + 1) * self.Ts:
                if n == 10:   # too far behind: resync, never run away
                    self.overruns += 1
                    self._rt_wall0 = wall - self.k * self.Ts
                    break
                self._step()
                n += 1
            left = self._rt_wall0 + (self.k + 1) * self.Ts - time.monotonic()
            # epoll sleeps in whole milliseconds: sleep to 1 ms before the
            # step, then poll (I/O keeps being served) until it is due
            return left - 0.001 if left > 0.0015 else 0.0
        if self.commander.actuator_driven():
            # waiting for the command that answers the last state
            late = wall - max(self._last_answered_wall, self._last_publish_wall if self._answered else 0.0)
            # the first answer of a flight may wait for the client's first control step
            grace = max(1.0, self.lockstep_grace_s) if self._first_answer else self.lockstep_grace_s
            if late < grace:
                return grace - late
            self._answered = False    # free-running until a command answers a state again
            if wall - self._last_step_wall >= self.Ts:
                self._step()
            return max(0.0, self._last_step_wall + self.Ts - time.monotonic())
        # the autopilot flies (or the vehicle falls): as fast as possible
        self._step()
        return 0.0

    # ------------------------------------------------------------------
    # physics
    def _start_running(self) -> None:
        if self.running:
            return
        now = self.now_us()
        self._run_start_us = max(now, self.last_state_us + 1 + self.state_age_us())
        self.k = 0
        self._run_now_us = self._run_start_us
        self.running = True
        wall = time.monotonic()
        self._rt_wall0 = wall
        self._last_step_wall = wall
        self._last_answered_wall = wall
        self._answered = True
        self._first_answer = True
        self._event(f"physics running (t0 = {self._run_start_us} us)")
        self._publish_state()

    def _freeze(self) -> None:
        now = self.now_us()
        self.running = False
        self._frozen_at_us = now
        self._frozen_at_wall = time.monotonic()
        self._event("on the ground, disarmed: physics frozen")

    def _rotor_thrust(self):
        """(from the offboard command, thrust N): the thrust the period holds
        is the offboard command's on the thrust curve (computed in
        ``vehicle_period``), or the autopilot's own, or none."""
        c = self.commander
        if not c.armed:
            return False, np.zeros(6)
        if c.mode is Mode.OFFBOARD and c.sp_kind == SP_ACTUATOR:
            return True, self._lam
        return False, np.ascontiguousarray(self.nav.thrust(c.mode, self.sensor.current, self.Ts), float)   # PX4's loops: its newest estimate

    def _step(self) -> None:
        """One period of physics (and on until a fresh state is out)."""
        if self.commander.actuator_driven():
            # did the command for the state we published come back in time?
            if self._cmd_time_us == self.last_state_us:
                self.answered_in_time += 1
            else:
                self.answered_late += 1
        sn, Ts = self.sensor, self.Ts
        period, held = self._period, self._period_held
        if held is None:                    # vehicle_period's buffers: the plant's, the sensor's, ours (set once)
            pl = self.plant
            held = self._period_held = (self._cmd, pl.curve_k, pl.ps, self._n_sub, Ts / self._n_sub, pl.q, pl.J,
                                        pl.J_inv, pl.M, pl.r_tip, pl.feet, pl.walls, pl.truth, sn.state, sn.params,
                                        self.odom_fields)
        for _ in range(64):
            from_cmd, lam = self._rotor_thrust()
            x = np.empty(13)
            fresh, thrust = period(*held, from_cmd, lam, sn.noise(), x)
            self.charge_used_As += (0.3 + 0.45 * thrust) * Ts
            k = self.k = self.k + 1
            self._run_now_us = self._run_start_us + int(round(k * Ts * 1e6))
            self.steps_total += 1
            self._last_step_wall = time.monotonic()
            if fresh:
                self.x = x
                self._publish_state()
                self._supervise()
                return
            # no fresh estimate this period (the latency grows): nothing is sent;
            # in lockstep nobody will answer, so the plant steps on, command held
            self._supervise()
            if not (self.running and self.lockstep and self._answered and self.commander.actuator_driven()):
                return

    def _publish_state(self) -> None:
        now = self.now_us() - self.state_age_us()
        self.last_state_us = now
        if self.record_truth and self.running:
            i = self._truth_i
            self._truth_i = (i + 1) % _TRUTH_RING
            old = self._truth_key[i]
            if old is not None:
                self._truth.pop(old, None)
            r = self._truth_rows[i]
            self._truth_raw_rows[i][:] = self._truth_nan
            self._truth_key[i] = now
            self._truth[now] = self.probe.sample_plant(r)
        self._last_publish_wall = time.monotonic()
        self.server.state_published()

    def truth_for(self, time_usec: int) -> np.ndarray | None:
        """The plant's truth row (a TRUTH record of sitl.loop, plant half) when
        the state stamped ``time_usec`` was published (the vehicle then, not at
        the sample time); rows are handed out once."""
        return self._truth.pop(time_usec, None)

    # ------------------------------------------------------------------
    # land detector, take-off completion, the commander's supervision
    def _supervise(self) -> None:
        now = self.now_us()
        pl = self.plant
        at_rest = pl.on_ground
        if at_rest:
            vx, vy, vz = pl.ps[3:6].tolist()
            at_rest = vx * vx + vy * vy + vz * vz < 0.04
        if at_rest:
            if self._landed_since_us is None:
                self._landed_since_us = now
            if not self._landed and now - self._landed_since_us > 300_000:
                self._landed = True
                self.server.send_landed_state()
                if self.armed:
                    self._event("Landing detected")
        else:
            self._landed_since_us = None
            if self._landed and not pl.on_ground:
                self._landed = False
                self.server.send_landed_state()
        self.nav.landed = self._landed
        c = self.commander
        if c.armed and c.mode is Mode.AUTO_TAKEOFF and self.nav.takeoff_done(self.sensor.current):
            c.auto_transition(Mode.AUTO_LOITER, now, "takeoff complete")
        c.update(now, landed=self._landed)
        if not c.armed and self._landed and now - (self._landed_since_us or now) > 1_000_000:
            self._freeze()

    def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()


__all__ = ["Autopilot", "CMD_USED", "CMD_DUPLICATE", "CMD_OUT_OF_ORDER", "CRITICAL", "INFO", "WARNING"]
