"""What the offboard app needs of its link to the autopilot, whatever the
transport (MAVLink today; PX4's zenoh bridge next to it).

The flight session (``session.py``) never sees a message: it gets validated
fused states, status changes, command acknowledgements and the autopilot's
text through the callbacks below, and asks for rotor commands, heartbeats and
the few vehicle commands of a flight (state rate, OFFBOARD, arm, disarm,
land).  A transport subclasses :class:`AutopilotLink` and implements the
``_send_*`` methods and the decoding that calls the ``_got_*`` methods.

Callbacks run synchronously in the transport's reader (no queue, no task
switch on the hot path), in the order the autopilot sent them: an ACK that
arms the vehicle is seen before the next state, so a lockstep flight starts
at the same state over every transport.
"""
from __future__ import annotations

import asyncio
from typing import Callable

import numpy as np

# the vehicle commands of a flight (transport-neutral)
CMD_STATE_RATE, CMD_OFFBOARD, CMD_ARM, CMD_DISARM, CMD_LAND = "state_rate", "offboard", "arm", "disarm", "land"

# command results, MAVLink's MAV_RESULT numbering (every transport maps onto it)
RESULT_ACCEPTED, RESULT_TEMPORARILY_REJECTED, RESULT_DENIED, RESULT_UNSUPPORTED, RESULT_FAILED = 0, 1, 2, 3, 4
RESULT_NAMES = {0: "accepted", 1: "temporarily rejected", 2: "denied", 3: "unsupported", 4: "failed",
                5: "in progress", 6: "cancelled"}

# landed state, as PX4 reports it
LANDED_UNKNOWN, LANDED_ON_GROUND, LANDED_IN_AIR = None, True, False


class AutopilotLink:
    """Base of every transport to the autopilot.  Attributes the session reads:

    ``name``          where the link goes, for messages
    ``found``         an autopilot answered (heartbeat/status seen)
    ``armed``         as the autopilot last said
    ``in_offboard``   the autopilot is in its offboard mode
    ``mode_name``     its mode, PX4's name (``OFFBOARD``, ``AUTO_LAND``...)
    ``landed``        LANDED_ON_GROUND / LANDED_IN_AIR / LANDED_UNKNOWN
    ``counters``      packet counters (``as_dict()``, ``bad_total()``)
    ``rx_time_ns``    perf_counter_ns of the read that carried the current message
    ``rx_stamp_ns``   CLOCK_REALTIME ns the current message reached this host (0: unknown)
    ``state_clock``   set by the session: a :class:`~offboard.app.state_clock.StateClock` the
                      transport feeds with what tells the fused state's age (TIMESYNC answers,
                      or the autopilot's own publication/sample stamps)
    ``measures_state_age``  the transport can tell the state's age at all
    """

    measures_state_age = False

    name = "link"

    def __init__(self) -> None:
        self.found = False
        self.armed = False
        self.in_offboard = False
        self.mode_name = "UNKNOWN"
        self.landed = LANDED_UNKNOWN
        self.rx_time_ns = 0
        self.rx_stamp_ns = 0
        # set by the session
        self.on_state: Callable[[int, np.ndarray, int], None] | None = None   # (time_usec, MEASURED record, t_in_ns)
        self.on_status: Callable[[], None] | None = None
        self.on_ack: Callable[[str, int], None] | None = None                   # (command, result)
        self.on_text: Callable[[str], None] | None = None
        self.on_event: Callable[[str], None] | None = None                      # link's own news (autopilot found...)
        self._acks: dict[str, asyncio.Future] = {}
        self.state_clock = None

    # -- what the session calls ---------------------------------------------
    def attach(self, loop) -> None:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def send_rotors(self, time_usec: int, cmd: np.ndarray) -> None:
        """Normalised rotor commands 1..6 in [0, 1]; ``time_usec`` echoes the
        state they answer (0: no state, e.g. the setpoints primed before
        OFFBOARD)."""
        raise NotImplementedError

    def send_heartbeat(self) -> None:
        raise NotImplementedError

    def request_timesync(self) -> None:
        """Ask the autopilot for its clock (MAVLink TIMESYNC); the answer goes
        to ``state_clock``.  Transports whose states carry the autopilot's
        publication time need none."""

    def warn(self, kind: str, msg: str, *args) -> None:
        """Rate-limited warning about bad input."""

    async def check_autopilot(self) -> str:
        """Why this autopilot will not take our rotor commands ('' if it will):
        its identity and capabilities, asked before arming."""
        return ""

    async def command(self, cmd: str, *params: float, retries: int = 3, timeout: float = 1.0) -> int | None:
        """A vehicle command (CMD_*), retried; the autopilot's result
        (RESULT_*), None when it never answered."""
        loop = asyncio.get_running_loop()
        for attempt in range(retries):
            fut = loop.create_future()
            self._acks[cmd] = fut
            self._send_command(cmd, attempt, params)
            try:
                return await asyncio.wait_for(fut, timeout)
            except asyncio.TimeoutError:
                continue
            finally:
                self._acks.pop(cmd, None)
        return None

    # -- what a transport implements ------------------------------------------
    def _send_command(self, cmd: str, attempt: int, params: tuple) -> None:
        raise NotImplementedError

    # -- what a transport calls as things arrive --------------------------------
    def _got_ack(self, cmd: str, result: int) -> None:
        if self.on_ack is not None:
            self.on_ack(cmd, result)
        fut = self._acks.get(cmd)
        if fut is not None and not fut.done():
            fut.set_result(result)

    def _got_status(self) -> None:
        if self.on_status is not None:
            self.on_status()

    def _got_text(self, text: str) -> None:
        if self.on_text is not None:
            self.on_text(text)

    def _got_event(self, text: str) -> None:
        if self.on_event is not None:
            self.on_event(text)
