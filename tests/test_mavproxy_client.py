"""MAVProxy, the ground station many PX4 users script, against ``hexa plant``
(two processes, headless): it finds the vehicle in Hold, fetches every
parameter, lists the (empty) mission, reads and sets a parameter that drives
the offboard-loss failsafe."""
from __future__ import annotations

import importlib.util
import os
import re
import select
import signal
import socket
import subprocess
import sys
import time

import pytest

pytestmark = [pytest.mark.slow, pytest.mark.timeout(90),
              pytest.mark.skipif(importlib.util.find_spec("MAVProxy") is None, reason="MAVProxy not installed")]


def _free_ports(n):
    socks = []
    for _ in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        socks.append(s)
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def test_mavproxy_fetches_parameters_lists_the_mission_and_sets_the_offboard_loss_action(tmp_path):
    off, off_listen, gcs, gcs_listen = _free_ports(4)
    plant = subprocess.Popen([sys.executable, "-m", "sitl.runner", "--scenario", "paper-experiment",
                              "--offboard-port", str(off), "--offboard-listen-port", str(off_listen),
                              "--gcs-port", str(gcs), "--gcs-listen-port", str(gcs_listen)],
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        # up when it says where it listens (a cold numba cache compiles first)
        ready, _, _ = select.select([plant.stdout], [], [], 80.0)
        first = plant.stdout.readline() if ready else ""
        assert "Ctrl-C stops" in first, first
        mp = subprocess.Popen([sys.executable, "-m", "MAVProxy.mavproxy", f"--master=udpin:127.0.0.1:{gcs}",
                               f"--state-basedir={tmp_path}", "--cmd=set heartbeat 1"],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                              env={**os.environ, "TERM": "dumb"})
        for delay, line in ((5.0, "wp list"), (1.5, "param show COM_OF_LOSS_T"), (0.2, "param show MAV_TYPE"),
                            (0.2, "param set COM_OBL_RC_ACT 4"), (1.0, "param show COM_OBL_RC_ACT"), (1.0, "exit")):
            time.sleep(delay)
            mp.stdin.write(line + "\n")
            mp.stdin.flush()
        try:
            out, _ = mp.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            mp.kill()
            out, _ = mp.communicate()
    finally:
        first = locals().get("first", "")
        plant.send_signal(signal.SIGINT)
        try:
            plant_out, _ = plant.communicate(timeout=10)
            plant_out = first + plant_out
        except subprocess.TimeoutExpired:
            plant.kill()
            plant_out, _ = plant.communicate()
            plant_out = first + plant_out
    text = re.sub(r"\x1b\[[0-9;]*m", "", out).replace("\r", "\n")
    from sitl.autopilot.params import SPECS
    assert "Detected vehicle 1:1" in text and "Mode LOITER" in text           # PX4 boots in Hold
    assert f"Received {len(SPECS)} parameters" in text
    assert "Requesting 0 waypoints" in text
    assert re.search(r"COM_OF_LOSS_T\s+0\.5", text) and re.search(r"MAV_TYPE\s+13\b", text)
    assert re.search(r"COM_OBL_RC_ACT\s+4\b", text)
    assert "parameter COM_OBL_RC_ACT = 4" in plant_out
    assert "Traceback" not in text + plant_out
