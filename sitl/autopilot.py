"""A PX4-like MAVLink 2 autopilot around the simulated vehicle (``Plant``).

What a client sees (SPEC.md, "MAVLink contract"): sysid 1 / compid 1,
HEARTBEAT at 1 Hz (MAV_TYPE_HEXAROTOR, MAV_AUTOPILOT_PX4, the true PX4
custom mode and the armed flag, one extra heartbeat right after every arm
or mode change), COMMAND_ACK for ARM_DISARM / DO_SET_MODE /
SET_MESSAGE_INTERVAL / REQUEST_MESSAGE (AUTOPILOT_VERSION, HOME_POSITION,
any stream), UNSUPPORTED for every other command.  Streams with settable
rates per link: ODOMETRY (the fused state, see ``offboard.mavlink.codec``
for frames), ATTITUDE_QUATERNION, ATTITUDE, LOCAL_POSITION_NED,
GLOBAL_POSITION_INT, EXTENDED_SYS_STATE, SYS_STATUS (with a battery model).

Rotor commands: SET_ACTUATOR_CONTROL_TARGET, controls[0..5] = rotors 1..6 in
[0, 1] through ``Plant.thrust_from_commands`` (the PX4 <= v1.13 pass-through
mixer).  SET_POSITION_TARGET_LOCAL_NED / SET_ATTITUDE_TARGET are accepted as
offboard setpoints too (MAVSDK's offboard uses them); the built-in hold
controller flies those.

PX4 offboard rules: OFFBOARD is refused (TEMPORARILY_REJECTED) unless
setpoints have been arriving at > 2 Hz for > 1 s.  Losing them for
COM_OF_LOSS_T (``link.offboard_timeout_s``) while armed in OFFBOARD starts the
failsafe: AUTO_LOITER (hold) for ``failsafe_hold_s``, then AUTO_LAND, then
disarm once landed.  Rotors stop when disarmed.  In-air disarm is denied
unless forced (param2 = 21196), like PX4.

Clocks.  The physics is *frozen* until the vehicle is armed (a scenario's t=0
is the moment the flight starts: for ``hexa sim`` the arm in OFFBOARD that
the first control period follows), and frozen again once disarmed and at
rest on the ground.  While frozen, the autopilot clock and every stream run
on the wall clock and ODOMETRY repeats the frozen state.  While the physics
runs it advances by exactly one control period ``Ts`` (1 / controller.rate_hz)
per step and publishes the new state; the autopilot clock is then the
physics clock (``time_usec`` of step k = start + k Ts).

- ``lockstep``: armed in OFFBOARD on actuator commands, a step happens when
  the command answering the last published state arrives (its ``time_usec``
  echoes the state's): deterministic and as fast as the CPU allows; a
  duplicate or stray command never steps twice.  If that command is late by
  more than ``lockstep_grace_s`` of wall time, the plant steps on its own at
  real-time pace holding the last command (so COM_OF_LOSS_T elapses and the
  failsafe engages exactly as on a real vehicle) until a matching command
  resyncs it.  When the autopilot itself flies (hold, land, position
  setpoints) or the vehicle falls disarmed, it steps as fast as it can.
- ``realtime``: one step per ``Ts`` of wall clock, commands are held
  (zero-order hold) between steps, like a real vehicle.
"""
from __future__ import annotations

import asyncio
import gc
import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mav

from offboard.airframe import Airframe
from offboard.geometry import quat_is_valid, quat_to_rot, rot_to_euler, rot_z, vee
from offboard.mavlink.codec import (PX4_AUTO_LAND, PX4_AUTO_LOITER, PX4_MAIN_ALTCTL, PX4_MAIN_AUTO,
                                    PX4_MAIN_OFFBOARD, PX4_MAIN_POSCTL, all_finite, odometry_fields,
                                    px4_custom_mode, px4_mode_name)
from offboard.mavlink.links import MavlinkEndpoint, Transport
from offboard.mission import effective_config
from sitl.world import TRUTH, TruthProbe, make_plant
from sitl.physics.sensors import FusedStateSensor

log = logging.getLogger("hexa.plant")

SYSID, COMPID = 1, 1
FORCE_DISARM_MAGIC = 21196
PX4_VERSION = (1, 13, 3)          # the last PX4 line with SET_ACTUATOR_CONTROL_TARGET pass-through
HOME_LAT_DEG, HOME_LON_DEG, HOME_ALT_M = 47.397742, 8.545594, 488.0   # PX4 SITL's default home
_M_PER_DEG_LAT = 111_320.0

# setpoint kinds
SP_NONE, SP_ACTUATOR, SP_POSITION, SP_ATTITUDE = 0, 1, 2, 3
_SETPOINT_IDS = {mav.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET: SP_ACTUATOR,
                 mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: SP_POSITION,
                 mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT: SP_POSITION,
                 mav.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET: SP_ATTITUDE}

# default stream rates (Hz) per link kind; ODOMETRY None = the control rate
_STREAMS = {
    "onboard": {mav.MAVLINK_MSG_ID_ODOMETRY: None, mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
                mav.MAVLINK_MSG_ID_ATTITUDE: 10.0, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
                mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0, mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
                mav.MAVLINK_MSG_ID_SYS_STATUS: 2.0},
    "gcs": {mav.MAVLINK_MSG_ID_ODOMETRY: 10.0, mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 10.0,
            mav.MAVLINK_MSG_ID_ATTITUDE: 10.0, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10.0,
            mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0, mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
            mav.MAVLINK_MSG_ID_SYS_STATUS: 1.0},
}
_SUPPORTED_MODES = {(PX4_MAIN_POSCTL, 0), (PX4_MAIN_ALTCTL, 0), (PX4_MAIN_OFFBOARD, 0),
                    (PX4_MAIN_AUTO, PX4_AUTO_LOITER), (PX4_MAIN_AUTO, PX4_AUTO_LAND)}

_SENSORS = (mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mav.MAV_SYS_STATUS_SENSOR_3D_MAG | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mav.MAV_SYS_STATUS_AHRS
            | mav.MAV_SYS_STATUS_PREARM_CHECK)
_NAN21 = [float("nan")] + [0.0] * 20


@dataclass
class _LinkState:
    ep: MavlinkEndpoint
    kind: str
    interval_us: dict = field(default_factory=dict)    # msgid -> µs (absent: off)
    next_due: dict = field(default_factory=dict)       # msgid -> wall clock µs
    odom_every_step: bool = True                       # ODOMETRY at the control rate


@dataclass
class HoldGains:
    """The autopilot's own position/attitude PD (failsafe hold, land, position setpoints)."""
    kp_1_s2: float = 4.0          # position, 1/s^2
    kd_1_s: float = 4.0           # velocity, 1/s
    acc_max_m_s2: float = 4.0
    att_wn_rad_s: float = 10.0    # attitude natural frequency
    att_zeta: float = 0.9


class Autopilot:
    """The simulated vehicle behind one or more MAVLink links."""

    def __init__(self, cfg, scenario, *, lockstep: bool = True, seed: int | None = None, true_vehicle=None,
                 signing_key: bytes | None = None, record_truth: bool = False, lockstep_grace_s: float = 0.25,
                 failsafe_hold_s: float = 1.0, land_speed_m_s: float = 0.7, disarm_after_land_s: float = 1.0):
        cfg = effective_config(cfg, scenario)
        self.cfg, self.scenario = cfg, scenario
        self.lockstep = lockstep
        self.signing_key = signing_key
        self.plant = make_plant(cfg, scenario, true_vehicle)
        self.rate_hz = float(cfg.controller.rate_hz)
        self.Ts = 1.0 / self.rate_hz
        self.sensor = FusedStateSensor(cfg.sensor, self.rate_hz, cfg.sim.seed if seed is None else seed)
        self.probe = TruthProbe(self.plant, None, scenario, cfg.vehicle.mass_kg)
        self.record_truth = record_truth
        self._truth: dict[int, np.ndarray] = {}
        self.offboard_timeout_us = int(cfg.link.offboard_timeout_s * 1e6)
        self.lockstep_grace_s = lockstep_grace_s
        self.failsafe_hold_us = int(failsafe_hold_s * 1e6)
        self.land_speed = land_speed_m_s
        self.disarm_after_land_us = int(disarm_after_land_s * 1e6)
        v = cfg.vehicle
        self.airframe = Airframe.from_params(v.tilt_deg, v.arm_length_m, v.drag_ratio_m, v.spin,
                                             v.rotor_max_thrust_N, v.thrust_curve_k,
                                             cfg.controller.allocation_weights, v.rotor_min_thrust_N)
        self.model_mass, self.g = float(v.mass_kg), float(v.gravity_m_s2)
        self.J = np.asarray(v.inertia_kg_m2, float)
        self.gains = HoldGains()
        self._idle = np.full(6, 0.1 * float(np.max(self.plant.hover_thrust())))
        self.links: list[_LinkState] = []
        self.events: list[tuple[float, str]] = []     # (autopilot time s, text)
        # vehicle state
        self.armed = False
        self.main, self.sub = PX4_MAIN_POSCTL, 0
        self.failsafe = False
        self.running = False          # physics advancing
        self.k = 0                    # steps since the physics (re)started
        self.steps_total = 0
        self.x = self.sensor.measure(0.0, self.plant.pos, self.plant.vel, self.plant.R, self.plant.omega)
        self._fields = odometry_fields(self.x)
        self._run_start_us = 0
        self._frozen_at_us = 0
        self._frozen_at_wall = time.monotonic()
        self._last_state_us = -1
        self._last_step_wall = 0.0
        self._last_publish_wall = 0.0
        self._last_answered_wall = 0.0
        self._answered = True
        self._rt_wall0 = 0.0
        # setpoints
        self._sp_kind = SP_NONE
        self._sp_last_us = -10**15
        self._sp_stream_start_us = 0
        self._cmd = np.zeros(6)
        self._cmd_time_us = 0
        self._pos_sp = None           # (p, v, yaw) for position setpoints
        self._hold = None             # (p, yaw) hold point
        self._mode_entered_us = 0
        self._landed_since_us = None
        self._landed = bool(scenario.initial.on_ground)
        self._charge_used_As = 0.0
        self._wake = None
        self._task = None
        self.overruns = 0
        self.answered_in_time = 0     # steps whose command answered the previous state
        self.answered_late = 0
        self._next_due_wall = 0
        self.home = np.array([self.plant.pos[0], self.plant.pos[1], 0.0])
        self._odom = mav.MAVLink_odometry_message(0, mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_BODY_FRD, 0, 0, 0,
                                                  [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, _NAN21, _NAN21, 0,
                                                  mav.MAV_ESTIMATOR_TYPE_MOCAP, 100)

    # ------------------------------------------------------------------
    # links
    def add_link(self, transport: Transport, kind: str = "onboard", name: str | None = None) -> MavlinkEndpoint:
        """Serve MAVLink on ``transport`` ("onboard": the offboard API link at
        high rate, "gcs": a ground station's)."""
        ep = MavlinkEndpoint(transport, SYSID, COMPID, signing_key=self.signing_key, name=name,
                             link_id=len(self.links))
        return self.add_endpoint(ep, kind)

    def add_endpoint(self, ep, kind: str = "onboard"):
        """Serve an endpoint that speaks in MAVLink messages (``send``,
        ``on_message``, ``counters``, ``warn``, ``attach``, ``close``): a
        MavlinkEndpoint, or a bridge that translates (``sitl.zenoh_bridge``)."""
        ls = _LinkState(ep, kind)
        ep.on_message = lambda m, ls=ls: self._on_message(ls, m)
        for msgid, hz in _STREAMS[kind].items():
            ls.interval_us[msgid] = self.Ts * 1e6 if hz is None else 1e6 / hz
        ls.interval_us[mav.MAVLINK_MSG_ID_HEARTBEAT] = 1e6
        self._update_odom(ls)
        self.links.append(ls)
        if self._task is not None:
            ep.attach(asyncio.get_running_loop())
        return ep

    @property
    def endpoints(self) -> list[MavlinkEndpoint]:
        return [ls.ep for ls in self.links]

    # ------------------------------------------------------------------
    # clock
    def now_us(self) -> int:
        if self.running:
            return self._run_start_us + int(round(self.k * self.Ts * 1e6))
        return self._frozen_at_us + int((time.monotonic() - self._frozen_at_wall) * 1e6)

    def _event(self, text: str, severity: int = mav.MAV_SEVERITY_INFO) -> None:
        t = self.now_us() * 1e-6
        self.events.append((t, text))
        log.info("[%.3f] %s", t, text)
        msg = mav.MAVLink_statustext_message(severity, text.encode()[:50])
        for ls in self.links:
            ls.ep.send(msg)

    @property
    def mode_name(self) -> str:
        return px4_mode_name(px4_custom_mode(self.main, self.sub))

    @property
    def landed(self) -> bool:
        return self._landed

    # ------------------------------------------------------------------
    # the run loop
    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        self._wake = asyncio.Event()
        self._task = asyncio.current_task()
        for ls in self.links:
            ls.ep.attach(loop)
        # everything imported and compiled so far is permanent: a full
        # collection must not scan it in the middle of a control period
        gc.collect()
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
            for ls in self.links:
                ls.ep.close()
            self._task = None

    def _tick_loop(self) -> float:
        """Do what is due now; return how long to wait (s)."""
        wall = time.monotonic()
        if not self.running:
            self._service()
            return min(0.05, max(0.0, self._next_due_wall * 1e-6 - time.monotonic()))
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
        if self._actuator_driven():
            # waiting for the command that answers the last state
            late = wall - max(self._last_answered_wall, self._last_publish_wall if self._answered else 0.0)
            # the first answer of a flight may wait for the client's first control step
            grace = self.lockstep_grace_s if self._cmd_time_us else max(1.0, self.lockstep_grace_s)
            if late < grace:
                return grace - late
            self._answered = False    # free-running until a command answers a state again
            if wall - self._last_step_wall >= self.Ts:
                self._step()
            return max(0.0, self._last_step_wall + self.Ts - time.monotonic())
        # the autopilot flies (or the vehicle falls): as fast as possible
        self._step()
        return 0.0

    def _actuator_driven(self) -> bool:
        return self.armed and self.main == PX4_MAIN_OFFBOARD and self._sp_kind == SP_ACTUATOR

    # ------------------------------------------------------------------
    # physics
    def _start_running(self) -> None:
        if self.running:
            return
        now = self.now_us()
        self._run_start_us = max(now, self._last_state_us + 1)
        self.k = 0
        self.running = True
        wall = time.monotonic()
        self._rt_wall0 = wall
        self._last_step_wall = wall
        self._last_answered_wall = wall
        self._answered = True
        self._event(f"physics running (t0 = {self._run_start_us} us)")
        self._publish_state()

    def _freeze(self) -> None:
        now = self.now_us()
        self.running = False
        self._frozen_at_us = now
        self._frozen_at_wall = time.monotonic()
        self._event("on the ground, disarmed: physics frozen")

    def _rotor_thrust(self) -> np.ndarray:
        if not self.armed:
            return np.zeros(6)
        if self.main == PX4_MAIN_OFFBOARD:
            if self._sp_kind == SP_ACTUATOR:
                return self.plant.thrust_from_commands(self._cmd)
            if self._sp_kind == SP_POSITION and self._pos_sp is not None:
                p, vel, yaw = self._pos_sp
                if vel is not None:
                    p = p + vel * self.Ts
                    self._pos_sp = (p, vel, yaw)
                return self._hold_thrust(p, vel if vel is not None else np.zeros(3), yaw)
        p, yaw = self._hold if self._hold is not None else (self.x[0:3].copy(), 0.0)
        vel = np.zeros(3)
        if self.main == PX4_MAIN_AUTO and self.sub == PX4_AUTO_LAND:
            dt = (self.now_us() - self._mode_entered_us) * 1e-6
            p = p.copy()
            p[2] = min(p[2] + self.land_speed * dt, 0.5)   # aim below the ground: settles on the feet
            vel = np.array([0.0, 0.0, self.land_speed if p[2] < 0.5 else 0.0])
        return self._hold_thrust(p, vel, yaw)

    def _hold_thrust(self, p_d, v_d, yaw_d) -> np.ndarray:
        """Level-attitude position hold on the fused state (fully actuated:
        force and torque are set independently).  Landed and not asked to
        climb: rotors at idle, the vehicle stays on its feet (like PX4's
        land detector keeping the thrust spooled down)."""
        g, x = self.gains, self.x
        if self._landed and p_d[2] > x[2] - 0.1 and v_d[2] > -0.1:
            return self._idle
        R = quat_to_rot(x[3:7])
        a = g.kp_1_s2 * (p_d - x[0:3]) + g.kd_1_s * (v_d - x[7:10])
        na = float(np.linalg.norm(a))
        if na > g.acc_max_m_s2:
            a *= g.acc_max_m_s2 / na
        f_ned = self.model_mass * (a - np.array([0.0, 0.0, self.g]))
        Rd = rot_z(yaw_d)
        eR = vee(0.5 * (Rd.T @ R - R.T @ Rd))
        wn, z = g.att_wn_rad_s, g.att_zeta
        tau = -(wn * wn * self.J) * eR - (2.0 * z * wn * self.J) * x[10:13]
        lam, _ = self.airframe.allocate(np.r_[tau, R.T @ f_ned])
        return lam

    def _step(self) -> None:
        if self._actuator_driven():
            # did the command for the state we published come back in time?
            if self._cmd_time_us == self._last_state_us:
                self.answered_in_time += 1
            else:
                self.answered_late += 1
        pl = self.plant
        lam = self._rotor_thrust()
        pl.advance(lam, self.Ts)
        self._charge_used_As += (0.3 + 0.45 * float(pl.rotor_thrust.sum())) * self.Ts
        self.k += 1
        self.steps_total += 1
        self._last_step_wall = time.monotonic()
        self.x = self.sensor.measure(self.k * self.Ts, pl.pos, pl.vel, pl.R, pl.omega)
        self._fields = odometry_fields(self.x)
        self._publish_state()
        self._supervise()

    def _publish_state(self) -> None:
        now = self.now_us()
        self._last_state_us = now
        if self.record_truth:
            self._truth[now] = self.probe.sample_plant(np.full((), np.nan, TRUTH))
        self._last_publish_wall = time.monotonic()
        self._service(now, stepped=True)

    def truth_for(self, time_usec: int):
        """The plant's truth row (a TRUTH record of sitl.loop, plant half) at the
        state stamped ``time_usec``; rows are handed out once."""
        return self._truth.pop(time_usec, None)

    # ------------------------------------------------------------------
    # supervision: land detector, failsafe sequence, auto-disarm
    def _supervise(self) -> None:
        now = self.now_us()
        pl = self.plant
        v = pl.ps[3:6]
        at_rest = pl.on_ground and v[0] * v[0] + v[1] * v[1] + v[2] * v[2] < 0.04
        if at_rest:
            if self._landed_since_us is None:
                self._landed_since_us = now
            if not self._landed and now - self._landed_since_us > 300_000:
                self._landed = True
                if self.armed:
                    self._event("landed")
        else:
            self._landed_since_us = None
            if self._landed and not pl.on_ground:
                self._landed = False
        if self.armed:
            if self.main == PX4_MAIN_OFFBOARD and now - self._sp_last_us > self.offboard_timeout_us:
                self.failsafe = True
                self._set_mode(PX4_MAIN_AUTO, PX4_AUTO_LOITER, reason="failsafe: offboard setpoints lost, holding")
            elif (self.failsafe and self.main == PX4_MAIN_AUTO and self.sub == PX4_AUTO_LOITER
                  and now - self._mode_entered_us > self.failsafe_hold_us):
                self._set_mode(PX4_MAIN_AUTO, PX4_AUTO_LAND, reason="failsafe: landing")
            elif (self.main == PX4_MAIN_AUTO and self.sub == PX4_AUTO_LAND and self._landed
                  and now - self._landed_since_us > self.disarm_after_land_us):
                self._set_armed(False, reason="landed: auto-disarm")
        elif self.running and self._landed and now - (self._landed_since_us or now) > self.disarm_after_land_us:
            self._freeze()

    def _set_mode(self, main: int, sub: int, reason: str = "") -> None:
        if (main, sub) == (self.main, self.sub):
            return
        self.main, self.sub = main, sub
        self._mode_entered_us = self.now_us()
        if main != PX4_MAIN_OFFBOARD or self._sp_kind != SP_POSITION:
            self._hold = (self.x[0:3].copy(), rot_to_euler(quat_to_rot(self.x[3:7]))[2])
        if not (main == PX4_MAIN_AUTO and sub == PX4_AUTO_LOITER):
            if not (main == PX4_MAIN_AUTO and sub == PX4_AUTO_LAND):
                self.failsafe = False
        self._event(f"mode {self.mode_name}" + (f" ({reason})" if reason else ""),
                    mav.MAV_SEVERITY_WARNING if self.failsafe else mav.MAV_SEVERITY_INFO)
        self._send_heartbeats()
        self._poke()

    def _set_armed(self, armed: bool, reason: str = "") -> None:
        """Arm or disarm; an arm's physics start waits for its ACK (``_ack``)."""
        if armed == self.armed:
            return
        self.armed = armed
        if armed:
            self.failsafe = False
            self._hold = (self.x[0:3].copy(), rot_to_euler(quat_to_rot(self.x[3:7]))[2])
            self._mode_entered_us = self.now_us()
        self._event(("armed" if armed else "disarmed") + (f" ({reason})" if reason else ""))
        self._send_heartbeats()
        self._poke()

    def _poke(self) -> None:
        if self._wake is not None:
            self._wake.set()

    # ------------------------------------------------------------------
    # incoming messages
    def _on_message(self, ls: _LinkState, m) -> None:
        mid = m.get_msgId()
        if mid in _SETPOINT_IDS:
            self._on_setpoint(ls, m, _SETPOINT_IDS[mid])
        elif mid == mav.MAVLINK_MSG_ID_COMMAND_LONG:
            self._on_command(ls, m)
        elif mid == mav.MAVLINK_MSG_ID_COMMAND_INT:
            if self._addressed(ls, m):
                self._ack(ls, m, m.command, mav.MAV_RESULT_UNSUPPORTED)
        elif mid == mav.MAVLINK_MSG_ID_SET_MODE:
            if m.target_system == SYSID and (m.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
                self._request_mode((m.custom_mode >> 16) & 0xFF, (m.custom_mode >> 24) & 0xFF)

    def _addressed(self, ls: _LinkState, m, broadcast_ok: bool = True) -> bool:
        ts, tc = m.target_system, m.target_component
        if (ts == SYSID or (broadcast_ok and ts == 0)) and (tc in (COMPID, 0)):
            return True
        ls.ep.counters.rx_wrong_target += 1
        ls.ep.warn("wrong target", "%s for %d/%d ignored (we are %d/%d)", m.get_type(), ts, tc, SYSID, COMPID)
        return False

    def _on_setpoint(self, ls: _LinkState, m, kind: int) -> None:
        if not self._addressed(ls, m, broadcast_ok=False):
            return
        c = ls.ep.counters
        if kind == SP_ACTUATOR:
            if m.group_mlx != 0:
                return
            ctl = m.controls
            if not all_finite(ctl[:6]) or min(ctl[:6]) < 0.0 or max(ctl[:6]) > 1.0:
                c.rx_invalid += 1
                ls.ep.warn("invalid command", "rotor controls %s outside [0, 1] or not finite: ignored",
                           [round(v, 3) for v in ctl[:6]])
                return
            tu = m.time_usec
            if tu and self._cmd_time_us:
                if tu == self._cmd_time_us:
                    c.rx_duplicate += 1
                    return
                if tu < self._cmd_time_us:
                    c.rx_out_of_order += 1
                    ls.ep.warn("out of order", "command for %d us after one for %d us: ignored", tu, self._cmd_time_us)
                    return
            self._cmd[:] = ctl[:6]
            if tu:
                self._cmd_time_us = tu
            if getattr(m, "keeps_offboard_alive", True):   # over zenoh only offboard_control_mode does (PX4)
                self._note_setpoint(kind)
            else:
                self._sp_kind = kind
            if (self.lockstep and self.running and tu == self._last_state_us and self._actuator_driven()):
                self._answered = True
                self._last_answered_wall = time.monotonic()
                self._step()
            return
        if kind == SP_POSITION:
            if m.get_msgId() != mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED:
                c.rx_invalid += 1    # global setpoints: no GPS in this world
                return
            mask = m.type_mask
            use_pos = not (mask & 0b111)
            use_vel = not (mask & 0b111000)
            use_yaw = not (mask & 1024)
            vals = ([m.x, m.y, m.z] if use_pos else []) + ([m.vx, m.vy, m.vz] if use_vel else []) + ([m.yaw] if use_yaw else [])
            if not all_finite(vals):
                c.rx_invalid += 1
                ls.ep.warn("invalid setpoint", "non-finite position setpoint ignored")
                return
            prev = self._pos_sp
            p = np.array([m.x, m.y, m.z]) if use_pos else (prev[0] if prev is not None else self.x[0:3].copy())
            vel = np.array([m.vx, m.vy, m.vz]) if use_vel else None
            yaw = float(m.yaw) if use_yaw else (prev[2] if prev is not None else rot_to_euler(quat_to_rot(self.x[3:7]))[2])
            self._pos_sp = (p, vel, yaw)
        elif kind == SP_ATTITUDE:
            if not all_finite(m.q) or not quat_is_valid(m.q):
                c.rx_invalid += 1
                ls.ep.warn("invalid setpoint", "attitude setpoint with a non-unit quaternion ignored")
                return
            if self._pos_sp is None:
                self._pos_sp = (self.x[0:3].copy(), None, rot_to_euler(quat_to_rot(self.x[3:7]))[2])
            kind = SP_POSITION      # flown as a hold at the current position
        self._note_setpoint(kind)

    def _note_setpoint(self, kind: int) -> None:
        now = self.now_us()
        if now - self._sp_last_us > 500_000:      # < 2 Hz: a new stream
            self._sp_stream_start_us = now
        self._sp_last_us = now
        if kind != self._sp_kind:
            self._sp_kind = kind

    def offboard_control_mode(self, kind: int = SP_ACTUATOR) -> None:
        """PX4's offboard_control_mode heartbeat (zenoh bridge): the setpoint
        stream is alive, of this kind."""
        self._note_setpoint(kind)

    def offboard_ready(self) -> bool:
        now = self.now_us()
        return now - self._sp_last_us <= 500_000 and now - self._sp_stream_start_us >= 1_000_000

    def _on_command(self, ls: _LinkState, m) -> None:
        if not self._addressed(ls, m):
            return
        cmd = m.command
        p = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        if cmd == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            self._ack(ls, m, cmd, self._arm_disarm(p))
        elif cmd == mav.MAV_CMD_DO_SET_MODE:
            if not math.isfinite(p[0]) or not (int(p[0]) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) or not math.isfinite(p[1]):
                self._ack(ls, m, cmd, mav.MAV_RESULT_DENIED)
                return
            sub = int(p[2]) if math.isfinite(p[2]) else 0
            self._ack(ls, m, cmd, self._request_mode(int(p[1]), sub))
        elif cmd == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            self._ack(ls, m, cmd, self._set_interval(ls, p[0], p[1]))
        elif cmd == mav.MAV_CMD_REQUEST_MESSAGE:
            msgid = int(p[0]) if math.isfinite(p[0]) else -1
            msg = self._message(msgid)
            self._ack(ls, m, cmd, mav.MAV_RESULT_ACCEPTED if msg is not None else mav.MAV_RESULT_DENIED)
            if msg is not None:
                ls.ep.send(msg)
        else:
            self._ack(ls, m, cmd, mav.MAV_RESULT_UNSUPPORTED)

    def _ack(self, ls: _LinkState, m, cmd: int, result: int) -> None:
        ls.ep.send(mav.MAVLink_command_ack_message(cmd, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()))
        if cmd in (mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_CMD_DO_SET_MODE) and result == mav.MAV_RESULT_ACCEPTED:
            # the flight may start now: state k = 0 follows the ACK
            if self.armed and not self.running:
                self._start_running()

    def _arm_disarm(self, p) -> int:
        if not math.isfinite(p[0]) or p[0] not in (0.0, 1.0):
            return mav.MAV_RESULT_DENIED
        if p[0] == 1.0:
            self._set_armed(True, "commanded")
            return mav.MAV_RESULT_ACCEPTED
        if not self.armed:
            return mav.MAV_RESULT_ACCEPTED
        if self._landed or self.plant.on_ground or p[1] == FORCE_DISARM_MAGIC:
            self._set_armed(False, "commanded")
            return mav.MAV_RESULT_ACCEPTED
        self._event("disarm denied: not landed", mav.MAV_SEVERITY_WARNING)
        return mav.MAV_RESULT_DENIED

    def _request_mode(self, main: int, sub: int) -> int:
        key = (main, sub if main == PX4_MAIN_AUTO else 0)
        if key not in _SUPPORTED_MODES:
            return mav.MAV_RESULT_DENIED
        if main == PX4_MAIN_OFFBOARD and (self.main != PX4_MAIN_OFFBOARD) and not self.offboard_ready():
            self._event("offboard denied: no setpoint stream > 2 Hz for > 1 s", mav.MAV_SEVERITY_WARNING)
            return mav.MAV_RESULT_TEMPORARILY_REJECTED
        self._set_mode(key[0], key[1], reason="commanded")
        return mav.MAV_RESULT_ACCEPTED

    def _set_interval(self, ls: _LinkState, msgid_f: float, interval_f: float) -> int:
        if not (math.isfinite(msgid_f) and math.isfinite(interval_f)):
            return mav.MAV_RESULT_DENIED
        msgid, iv = int(msgid_f), interval_f
        if msgid not in _STREAMS[ls.kind] and msgid != mav.MAVLINK_MSG_ID_HEARTBEAT:
            return mav.MAV_RESULT_DENIED
        if iv < 0:
            ls.interval_us.pop(msgid, None)
        elif iv == 0:
            hz = _STREAMS[ls.kind].get(msgid, 1.0)
            ls.interval_us[msgid] = self.Ts * 1e6 if hz is None else 1e6 / hz
        else:
            ls.interval_us[msgid] = max(float(iv), self.Ts * 1e6 * 0.999)   # never faster than the physics
        ls.next_due.pop(msgid, None)
        self._update_odom(ls)
        self._next_due_wall = 0
        return mav.MAV_RESULT_ACCEPTED

    def _update_odom(self, ls: _LinkState) -> None:
        iv = ls.interval_us.get(mav.MAVLINK_MSG_ID_ODOMETRY)
        ls.odom_every_step = iv is not None and iv <= self.Ts * 1e6 * 1.01

    # ------------------------------------------------------------------
    # outgoing messages
    def _send_heartbeats(self) -> None:
        hb = self._message(mav.MAVLINK_MSG_ID_HEARTBEAT)
        for ls in self.links:
            ls.ep.send(hb)

    def _service(self, now: int | None = None, stepped: bool = False) -> None:
        """Send what is due on every link.  ODOMETRY at the control rate goes
        with every physics step; the other streams are scheduled on the wall
        clock (so a lockstep flight at 50x real time does not flood the link,
        and heartbeats keep their meaning for link-loss detection)."""
        odom_id = mav.MAVLINK_MSG_ID_ODOMETRY
        if stepped:
            for ls in self.links:
                if ls.odom_every_step:
                    ls.ep.send(self._message(odom_id))
        wall = int(time.monotonic() * 1e6)
        if wall < self._next_due_wall:
            return
        nxt = wall + 50_000
        for ls in self.links:
            nd = ls.next_due
            for msgid, iv in ls.interval_us.items():
                if msgid == odom_id and ls.odom_every_step and self.running:
                    continue
                due = nd.get(msgid)
                if due is None or wall + 0.5 * iv >= due:
                    ls.ep.send(self._message(msgid))
                    # keep the schedule (the average rate) unless hopelessly behind
                    due = wall + iv if due is None or due < wall - 3 * iv else due + iv
                    nd[msgid] = due
                nxt = min(nxt, due)
        self._next_due_wall = nxt - 200

    def _message(self, msgid: int):
        x, now = self.x, self.now_us()
        ms = (now // 1000) & 0xFFFFFFFF
        if msgid == mav.MAVLINK_MSG_ID_ODOMETRY:
            f, o = self._fields, self._odom
            o.time_usec = now
            o.x, o.y, o.z = f.pos.tolist()
            o.q = f.q.tolist()
            o.vx, o.vy, o.vz = f.vel_body.tolist()
            o.rollspeed, o.pitchspeed, o.yawspeed = f.omega.tolist()
            return o
        if msgid == mav.MAVLINK_MSG_ID_HEARTBEAT:
            base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_STABILIZE_ENABLED | mav.MAV_MODE_FLAG_GUIDED_ENABLED
            if self.main in (PX4_MAIN_POSCTL, PX4_MAIN_ALTCTL):
                base |= mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
            if self.armed:
                base |= mav.MAV_MODE_FLAG_SAFETY_ARMED
            status = (mav.MAV_STATE_CRITICAL if self.failsafe else
                      mav.MAV_STATE_ACTIVE if self.armed else mav.MAV_STATE_STANDBY)
            return mav.MAVLink_heartbeat_message(mav.MAV_TYPE_HEXAROTOR, mav.MAV_AUTOPILOT_PX4, base,
                                                 px4_custom_mode(self.main, self.sub), status, 3)
        if msgid == mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            q = x[3:7]
            return mav.MAVLink_attitude_quaternion_message(ms, q[0], q[1], q[2], q[3], x[10], x[11], x[12])
        if msgid == mav.MAVLINK_MSG_ID_ATTITUDE:
            r, p, y = rot_to_euler(quat_to_rot(x[3:7]))
            return mav.MAVLink_attitude_message(ms, r, p, y, x[10], x[11], x[12])
        if msgid == mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return mav.MAVLink_local_position_ned_message(ms, x[0], x[1], x[2], x[7], x[8], x[9])
        if msgid == mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            lat = HOME_LAT_DEG + x[0] / _M_PER_DEG_LAT
            lon = HOME_LON_DEG + x[1] / (_M_PER_DEG_LAT * math.cos(math.radians(HOME_LAT_DEG)))
            hdg = int(math.degrees(rot_to_euler(quat_to_rot(x[3:7]))[2]) % 360 * 100)
            return mav.MAVLink_global_position_int_message(ms, int(lat * 1e7), int(lon * 1e7),
                                                           int((HOME_ALT_M - x[2]) * 1000), int(-x[2] * 1000),
                                                           int(x[7] * 100), int(x[8] * 100), int(x[9] * 100), hdg)
        if msgid == mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            if self._landed:
                ls_ = mav.MAV_LANDED_STATE_ON_GROUND
            elif self.armed and self.main == PX4_MAIN_AUTO and self.sub == PX4_AUTO_LAND:
                ls_ = mav.MAV_LANDED_STATE_LANDING
            else:
                ls_ = mav.MAV_LANDED_STATE_IN_AIR
            return mav.MAVLink_extended_sys_state_message(mav.MAV_VTOL_STATE_UNDEFINED, ls_)
        if msgid == mav.MAVLINK_MSG_ID_SYS_STATUS:
            cap_As = 5.0 * 3600.0
            rem = max(0.0, 1.0 - self._charge_used_As / cap_As)
            current = 0.3 + 0.45 * float(np.sum(self.plant.rotor_thrust))
            volt = 14.0 + 2.8 * rem - 0.01 * current
            return mav.MAVLink_sys_status_message(_SENSORS, _SENSORS, _SENSORS, 200, int(volt * 1000),
                                                  int(current * 100), int(rem * 100), 0, 0, 0, 0, 0, 0)
        if msgid == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            caps = (mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mav.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                    | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT)
            a, b, c = PX4_VERSION
            sw = (a << 24) | (b << 16) | (c << 8) | mav.FIRMWARE_VERSION_TYPE_OFFICIAL
            return mav.MAVLink_autopilot_version_message(caps, sw, sw, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                                         0, 0, 0x48455841, [0] * 18)
        if msgid == mav.MAVLINK_MSG_ID_HOME_POSITION:
            return mav.MAVLink_home_position_message(int(HOME_LAT_DEG * 1e7), int(HOME_LON_DEG * 1e7),
                                                     int(HOME_ALT_M * 1000), self.home[0], self.home[1], self.home[2],
                                                     [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, now)
        return None

    # ------------------------------------------------------------------
    def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
