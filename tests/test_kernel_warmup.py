"""Every compiled kernel a flight steps is loaded (on a fresh install:
compiled, tens of seconds) before the app serves the link: none is compiled
or loaded from the cache between the first heartbeat wait and the end of
the flight, where a stall would break the state stream the preflight and
the take-over judge (a cold cache once made the preflight refuse a flight
for too few age samples)."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

PROBE = r"""
import time
import numba.core.dispatcher as D
import offboard.app.session as S
from offboard.config import load_config
from offboard.mission import load_scenario
from sitl.linked import run_sim

seen, window = [], [False]
compile_ = D.Dispatcher.compile
def compile(self, sig):
    if window[0]:
        seen.append(f"{self.py_func.__module__}.{self.py_func.__qualname__}")
    return compile_(self, sig)
D.Dispatcher.compile = compile          # a cache load goes through compile too
connect, begin_exit = S.OffboardApp._connect, S.OffboardApp._begin_exit
async def connect_(self):
    window[0] = True
    return await connect(self)
def begin_exit_(self, k, x):
    window[0] = False
    return begin_exit(self, k, x)
S.OffboardApp._connect, S.OffboardApp._begin_exit = connect_, begin_exit_
r = run_sim(load_config(), load_scenario("paper-sim", ["scenario.duration_s=2"]), TRANSPORT)
print("STATUS", r.summary["verdict"])
print("COMPILED", ",".join(seen))
"""


@pytest.mark.timeout(300)
@pytest.mark.parametrize("transport", ["udp", "zenoh"])
def test_no_kernel_is_compiled_or_loaded_between_the_connect_and_the_end_of_the_flight(transport):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    p = subprocess.run([sys.executable, "-c", f"TRANSPORT = {transport!r}\n" + PROBE], cwd=ROOT, env=env, capture_output=True, text=True, timeout=280)
    out = dict(line.split(" ", 1) for line in p.stdout.splitlines() if line.startswith(("STATUS", "COMPILED")))
    assert p.returncode == 0, p.stderr[-2000:]
    assert out["STATUS"] == "completed"
    assert out["COMPILED"] == "", f"compiled or loaded inside the link session: {out['COMPILED']}"
