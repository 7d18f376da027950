"""Python work per lockstep period, counted, not timed: ``python -m sitl.bench.bytecodes``.

On a shared VM a lockstep flight's wall time moves by 30 % between two runs
minutes apart; the number of Python bytecodes the two MAVLink stacks run
per period does not.  This flies paper-sim over UDP in lockstep (as
``hexa sim --transport udp``, no log, no telemetry) with an opcode tracer on
from the flight's t = 0 to its exit, and prints the bytecodes per period,
in all and for the functions that run the most.  It is a comparison tool
(A against B on the same machine), never a speed: compiled kernels and
system calls count as the one call that enters them, and the tracer slows
the flight ~50-fold, so the streams that run on the wall clock (heartbeats,
1 Hz telemetry) weigh more than in a real flight.
"""
from __future__ import annotations

import argparse
import collections
import os
import sys


def count(duration_s: float = 4.0, top: int = 25) -> dict:
    from offboard.config import load_config
    from offboard.mission import load_scenario
    import offboard.app.session as session
    from sitl.linked import run_sim

    cfg = load_config()
    run_sim(cfg, load_scenario("paper-sim", ["scenario.duration_s=2"]), "udp")      # every kernel loaded
    per_fn: collections.Counter = collections.Counter()
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

    def tracer(frame, event, arg):
        frame.f_trace_opcodes = True
        frame.f_trace_lines = False
        code = frame.f_code
        where = os.path.relpath(code.co_filename, root) if code.co_filename.startswith(root) else \
            os.path.basename(code.co_filename)
        key = f"{code.co_qualname} ({where})"

        def local(frame, event, arg):
            if event == "opcode":
                per_fn[key] += 1
            return local
        return local

    periods = [0]
    begin, end = session.OffboardApp._begin_flight, session.OffboardApp._begin_exit

    def begin_(self):
        begin(self)
        sys.settrace(tracer)

    def end_(self, k, x):
        sys.settrace(None)
        periods[0] = k
        end(self, k, x)

    session.OffboardApp._begin_flight, session.OffboardApp._begin_exit = begin_, end_
    try:
        run_sim(cfg, load_scenario("paper-sim", [f"scenario.duration_s={duration_s}"]), "udp")
    finally:
        sys.settrace(None)
        session.OffboardApp._begin_flight, session.OffboardApp._begin_exit = begin, end
    n = max(1, periods[0])
    return {"periods": periods[0], "bytecodes_per_period": sum(per_fn.values()) / n,
            "top": [(k, v / n) for k, v in per_fn.most_common(top)]}


def run() -> dict:
    """``hexa bench``'s group: the count and the five busiest functions."""
    r = count(4.0, 5)
    return {"lockstep_bytecodes_per_period": round(r["bytecodes_per_period"], 1),
            "busiest": {k: round(v, 1) for k, v in r["top"]}}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m sitl.bench.bytecodes", description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=4.0, help="flight seconds (default 4: 1000 periods at 250 Hz)")
    p.add_argument("--top", type=int, default=25, help="functions listed (default 25)")
    a = p.parse_args(argv)
    r = count(a.duration, a.top)
    print(f"{r['periods']} periods, {r['bytecodes_per_period']:.0f} Python bytecodes per period")
    for name, v in r["top"]:
        print(f"{v:8.1f}  {name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
