"""The vehicle's mode, arming and offboard-failsafe state machine, like PX4's
commander -- with no MAVLink in it, so every front end (the MAVLink server,
a zenoh bridge) drives the very same rules.

What PX4 does, and so this does:

- It boots in Hold (AUTO_LOITER).  The mode a client asks for is the *user
  intended* mode; the mode flown (``mode``) differs from it only while a
  failsafe is active.  After a disarm the failsafe clears and the vehicle is
  back in the mode last requested.
- Disarmed, any known mode is accepted; whether the vehicle can *arm* in it
  is decided at ARM (OFFBOARD needs a setpoint stream at > 2 Hz for > 1 s).
  Meanwhile the system status is UNINIT.  Armed, OFFBOARD without that
  stream is refused (temporarily rejected).
- Armed in OFFBOARD, no setpoint for ``COM_OF_LOSS_T``: failsafe, with the
  action of ``COM_OBL_RC_ACT`` (Position / Altitude / Manual need a pilot:
  without RC they fall back to Return, as PX4 does; Return, Land, Hold,
  Terminate, Disarm as named).
- Landed: auto-disarm after ``COM_DISARM_LAND`` once it had flown, after
  ``COM_DISARM_PRFLT`` if it never took off; in-air disarm only when forced.

Time is the caller's clock in microseconds (the autopilot clock); the
caller tells whether the vehicle is landed.  Every decision says why in one
line (``Verdict.reason``) and every change goes to ``on_event(text, level)``.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Callable


class Mode(enum.Enum):
    """PX4 flight modes (the navigation states a client can see)."""
    MANUAL = "MANUAL"
    STABILIZED = "STABILIZED"
    ACRO = "ACRO"
    ALTCTL = "ALTCTL"
    POSCTL = "POSCTL"
    OFFBOARD = "OFFBOARD"
    AUTO_READY = "AUTO_READY"
    AUTO_TAKEOFF = "AUTO_TAKEOFF"
    AUTO_LOITER = "AUTO_LOITER"        # "Hold"
    AUTO_MISSION = "AUTO_MISSION"
    AUTO_RTL = "AUTO_RTL"              # "Return"
    AUTO_LAND = "AUTO_LAND"


HOLD = Mode.AUTO_LOITER
AUTO_MODES = frozenset({Mode.AUTO_READY, Mode.AUTO_TAKEOFF, Mode.AUTO_LOITER, Mode.AUTO_MISSION,
                        Mode.AUTO_RTL, Mode.AUTO_LAND})
# what this vehicle flies; the rest is refused (it has no RC and no mission)
FLYABLE = frozenset({Mode.POSCTL, Mode.ALTCTL, Mode.OFFBOARD, Mode.AUTO_TAKEOFF, Mode.AUTO_LOITER,
                     Mode.AUTO_RTL, Mode.AUTO_LAND})


class Result(enum.Enum):
    ACCEPTED = "accepted"
    TEMPORARILY_REJECTED = "temporarily rejected"
    DENIED = "denied"
    UNSUPPORTED = "unsupported"
    FAILED = "failed"


class Status(enum.Enum):
    """System status as PX4 reports it."""
    UNINIT = "UNINIT"            # disarmed in a mode it cannot arm in
    STANDBY = "STANDBY"          # ready to arm
    ACTIVE = "ACTIVE"            # armed
    CRITICAL = "CRITICAL"        # armed, failsafe active


@dataclass(frozen=True)
class Verdict:
    result: Result
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.result is Result.ACCEPTED


# COM_OBL_RC_ACT (PX4): what offboard loss does
OBL_POSITION, OBL_ALTITUDE, OBL_MANUAL, OBL_RETURN, OBL_LAND, OBL_HOLD, OBL_TERMINATE, OBL_DISARM = range(8)
_OBL_NAMES = ("Position", "Altitude", "Manual", "Return", "Land", "Hold", "Terminate", "Disarm")

# setpoint kinds
SP_NONE, SP_ACTUATOR, SP_POSITION, SP_ATTITUDE = 0, 1, 2, 3

INFO, WARNING, CRITICAL = "info", "warning", "critical"

_STREAM_GAP_US = 500_000        # setpoints slower than 2 Hz are no stream
_STREAM_MIN_US = 1_000_000      # ... and it must have lasted 1 s


@dataclass
class CommanderParams:
    """The PX4 parameters the state machine reads (seconds, PX4 enums)."""
    offboard_loss_timeout_s: float = 1.0      # COM_OF_LOSS_T
    offboard_loss_action: int = OBL_POSITION  # COM_OBL_RC_ACT
    disarm_land_s: float = 2.0                # COM_DISARM_LAND (<= 0: off)
    disarm_preflight_s: float = 10.0          # COM_DISARM_PRFLT (<= 0: off)
    rc_available: bool = False                # no RC in this world


class Commander:
    """Modes, arming, setpoint-stream supervision and the offboard failsafe."""

    def __init__(self, params: CommanderParams | None = None,
                 on_event: Callable[[str, str], None] | None = None,
                 on_change: Callable[[], None] | None = None):
        self.params = params or CommanderParams()
        self.on_event = on_event or (lambda text, level: None)
        self.on_change = on_change or (lambda: None)
        self.armed = False
        self.user_mode = HOLD          # what the clients asked for last
        self.mode = HOLD               # what is flown (differs during a failsafe)
        self.failsafe = False
        self.flew = False              # took off since arming
        self.mode_since_us = 0
        self.armed_since_us = 0
        self.landed_since_us: int | None = None
        self.sp_kind = SP_NONE
        self.sp_last_us = -10 ** 15
        self.sp_stream_start_us = 0

    # ------------------------------------------------------------------
    # setpoints
    def note_setpoint(self, kind: int, now_us: int) -> None:
        if now_us - self.sp_last_us > _STREAM_GAP_US:
            self.sp_stream_start_us = now_us
        self.sp_last_us = now_us
        self.sp_kind = kind

    def offboard_ready(self, now_us: int) -> bool:
        """A setpoint stream at > 2 Hz for > 1 s (PX4's offboard signal)."""
        return now_us - self.sp_last_us <= _STREAM_GAP_US and now_us - self.sp_stream_start_us >= _STREAM_MIN_US

    def actuator_driven(self) -> bool:
        return self.armed and self.mode is Mode.OFFBOARD and self.sp_kind == SP_ACTUATOR

    # ------------------------------------------------------------------
    def status(self, now_us: int) -> Status:
        if self.armed:
            return Status.CRITICAL if self.failsafe else Status.ACTIVE
        return Status.STANDBY if self.can_arm(now_us).ok else Status.UNINIT

    def can_arm(self, now_us: int) -> Verdict:
        if self.user_mode is Mode.OFFBOARD and not self.offboard_ready(now_us):
            return Verdict(Result.DENIED, "Arming denied: offboard signal lost (no setpoint stream > 2 Hz for > 1 s)")
        if self.user_mode not in FLYABLE:
            return Verdict(Result.DENIED, f"Arming denied: {self.user_mode.value} not available")
        return Verdict(Result.ACCEPTED)

    def request_mode(self, mode: Mode, now_us: int) -> Verdict:
        if mode not in FLYABLE:
            return self._say(Verdict(Result.DENIED, f"Switching to {mode.value} is not available on this vehicle"))
        if self.armed and mode is Mode.OFFBOARD and self.mode is not Mode.OFFBOARD and not self.offboard_ready(now_us):
            return self._say(Verdict(Result.TEMPORARILY_REJECTED,
                                     "Switching to OFFBOARD is currently not available: no setpoint stream > 2 Hz for > 1 s"))
        self.user_mode = mode
        if self.failsafe and self.armed and mode not in (Mode.AUTO_LAND, Mode.AUTO_LOITER, Mode.AUTO_RTL):
            # a failsafe is left only for a safer mode (PX4: user takeover needs a pilot)
            self.on_event(f"{mode.value} requested: held until the failsafe clears", WARNING)
            return Verdict(Result.ACCEPTED)
        if self.failsafe:
            self.failsafe = False
        self._fly(mode, now_us, "commanded")
        return Verdict(Result.ACCEPTED)

    def request_arm(self, now_us: int) -> Verdict:
        if self.armed:
            return Verdict(Result.ACCEPTED)
        v = self.can_arm(now_us)
        if not v.ok:
            return self._say(v)
        self.armed = True
        self.failsafe = False
        self.flew = False
        self.armed_since_us = now_us
        self.landed_since_us = None
        self._fly(self.user_mode, now_us, "", announce=False)
        self.on_event("Armed by external command", INFO)
        self.on_change()
        return v

    def request_disarm(self, now_us: int, *, landed: bool, forced: bool = False, reason: str = "commanded") -> Verdict:
        if not self.armed:
            return Verdict(Result.ACCEPTED)
        if not (landed or forced):
            return self._say(Verdict(Result.DENIED, "Disarming denied: not landed"))
        self._disarm(now_us, reason)
        return Verdict(Result.ACCEPTED)

    def auto_transition(self, mode: Mode, now_us: int, reason: str) -> None:
        """The autopilot's own next mode (take-off done: Hold), as PX4 makes it
        the user intended mode too."""
        self.user_mode = mode
        self._fly(mode, now_us, reason)

    # ------------------------------------------------------------------
    def update(self, now_us: int, *, landed: bool) -> None:
        """Supervise: offboard loss, auto-disarm after landing."""
        p = self.params
        if landed:
            if self.landed_since_us is None:
                self.landed_since_us = now_us
        else:
            self.landed_since_us = None
            if self.armed:
                self.flew = True
        if not self.armed:
            return
        if (self.mode is Mode.OFFBOARD and not self.failsafe
                and now_us - self.sp_last_us > p.offboard_loss_timeout_s * 1e6):
            self._offboard_lost(now_us)
            if not self.armed:
                return
        if self.landed_since_us is not None:
            wait = p.disarm_land_s if self.flew else p.disarm_preflight_s
            if wait > 0 and now_us - self.landed_since_us > wait * 1e6:
                self._disarm(now_us, "landed: auto-disarm" if self.flew else "not taken off: auto-disarm")

    def _offboard_lost(self, now_us: int) -> None:
        act = self.params.offboard_loss_action
        if not 0 <= act < len(_OBL_NAMES):
            act = OBL_POSITION
        name = _OBL_NAMES[act]
        if act in (OBL_POSITION, OBL_ALTITUDE, OBL_MANUAL) and not self.params.rc_available:
            act, name = OBL_RETURN, f"Return ({name} needs a pilot: no RC)"
        self.failsafe = True
        self.on_event(f"Failsafe activated: offboard setpoints lost for > {self.params.offboard_loss_timeout_s:g} s, "
                      f"action {name}", CRITICAL)
        if act in (OBL_TERMINATE, OBL_DISARM):
            self._disarm(now_us, "failsafe: " + ("flight termination" if act == OBL_TERMINATE else "disarm"))
            return
        target = {OBL_RETURN: Mode.AUTO_RTL, OBL_LAND: Mode.AUTO_LAND, OBL_HOLD: HOLD,
                  OBL_POSITION: Mode.POSCTL, OBL_ALTITUDE: Mode.ALTCTL, OBL_MANUAL: Mode.POSCTL}[act]
        self._fly(target, now_us, "failsafe")

    def _disarm(self, now_us: int, reason: str) -> None:
        self.armed = False
        was_failsafe = self.failsafe
        self.failsafe = False
        self.on_event(f"Disarmed ({reason})", INFO)
        if self.mode is not self.user_mode:
            self._fly(self.user_mode, now_us, "back to the mode last requested" if was_failsafe else "")
        self.on_change()

    def _fly(self, mode: Mode, now_us: int, reason: str, announce: bool = True) -> None:
        if mode is self.mode:
            return
        self.mode = mode
        self.mode_since_us = now_us
        if announce:
            self.on_event(f"mode {mode.value}" + (f" ({reason})" if reason else ""),
                          WARNING if self.failsafe else INFO)
        self.on_change()

    def _say(self, v: Verdict) -> Verdict:
        if v.reason:
            self.on_event(v.reason, WARNING)
        return v
