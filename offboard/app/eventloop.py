"""The event loop a flight runs on (layer 3, orchestration).

Every period of a flight is one or two rounds of the event loop (the state
in, the command out; in a linked simulation also the plant's turn), so the
loop's own cost per round is paid at the control rate.  uvloop (libuv, in
C) serves a round in about half the time of asyncio's pure-Python selector
loop on this kind of machine (a UDP ping-pong in one loop: ~6 against
~12 us per round trip), with the same asyncio API: readers, timers, tasks,
futures.  Where uvloop is not installed, the standard loop runs the very
same code.

The loop changes when things run, never what is computed: a lockstep flight
is the same flight on either loop (tests/test_link_sim.py).
"""
from __future__ import annotations

import asyncio
from typing import Awaitable, Callable, TypeVar

T = TypeVar("T")

try:
    import uvloop as _uvloop
except ImportError:            # optional: the standard loop does the same, slower
    _uvloop = None

# False: always the standard loop (tests compare the two)
USE_UVLOOP = True


def loop_factory() -> Callable[[], asyncio.AbstractEventLoop] | None:
    """What makes the flight's loop: uvloop's when installed (and not
    switched off with ``USE_UVLOOP``), else None (asyncio's default)."""
    if USE_UVLOOP and _uvloop is not None:
        return _uvloop.new_event_loop
    return None


def loop_name() -> str:
    """The loop a flight will run on."""
    return "uvloop" if loop_factory() is not None else "asyncio"


def running_loop_name() -> str:
    """The loop this code runs on now (call inside it)."""
    return "uvloop" if type(asyncio.get_running_loop()).__module__.startswith("uvloop") else "asyncio"


def run(main: Awaitable[T]) -> T:
    """``asyncio.run(main)`` on the flight's loop (Ctrl-C behaves as with
    ``asyncio.run``: the main task is cancelled, KeyboardInterrupt raised)."""
    with asyncio.Runner(loop_factory=loop_factory()) as runner:
        return runner.run(main)
