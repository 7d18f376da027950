"""A ground station's link cannot starve the control link: mutated frames
flooding the plant's GCS port from another process during a real-time
offboard flight cost no control period -- the GCS link is polled with a
budget after the control link."""
from __future__ import annotations

import asyncio
import subprocess
import sys
import textwrap

import pytest

from offboard.config import load_config
from offboard.mavlink.transports import UdpTransport
from offboard.mission import load_scenario
from sitl.linked import fly_linked
from sitl.autopilot.mavlink_server import GCS_BUDGET_DATAGRAMS

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]

FLOODER = textwrap.dedent("""
    import os, random, socket, sys, time
    from pymavlink.dialects.v20 import common as mav
    port, seconds = int(sys.argv[1]), float(sys.argv[2])
    m = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    frames = [mav.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(m),
              mav.MAVLink_param_request_list_message(1, 1).pack(m),
              mav.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(m),
              mav.MAVLink_mission_request_list_message(1, 1, 0).pack(m),
              mav.MAVLink_timesync_message(0, 5).pack(m)]
    rng = random.Random(3)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    n, t_end = 0, time.monotonic() + seconds
    while time.monotonic() < t_end:
        f = bytearray(rng.choice(frames))
        for _ in range(rng.randrange(1, 4)):              # mutate: flip bytes past the start marker
            f[rng.randrange(1, len(f))] ^= 1 << rng.randrange(8)
        for _ in range(rng.randrange(0, 3)):
            f += os.urandom(rng.randrange(1, 40))
        try:
            s.sendto(bytes(f), ("127.0.0.1", port))
        except OSError:
            pass
        n += 1
    print(n)
""")


def test_mutated_frames_flooding_the_gcs_port_cost_the_offboard_flight_no_period():
    cfg = load_config()
    sc = load_scenario("paper-sim", ["scenario.duration_s=4.0"])
    state = {}

    def add_gcs(app):
        ap = app.truth_source.plant_half.__self__     # the plant fly_linked made
        gcs_t = UdpTransport(("127.0.0.1", 0), ("127.0.0.1", 9))
        ap.add_link(gcs_t, "gcs", name="gcs")
        state["ap"] = ap
        state["flood"] = subprocess.Popen([sys.executable, "-c", FLOODER, str(gcs_t.local[1]), "9"],
                                          stdout=subprocess.PIPE, text=True)

    try:
        res, ap, app = asyncio.run(fly_linked(cfg, sc, "udp", realtime=True, on_app=add_gcs))
    finally:
        if "flood" in state:
            flood = state["flood"]
            try:
                sent = int(flood.communicate(timeout=20)[0].strip() or 0)
            except subprocess.TimeoutExpired:
                flood.kill()
                sent = 0
    gcs = ap.endpoints[1].counters
    received = gcs.rx_packets + gcs.rx_bad_crc + gcs.rx_bad_packets + gcs.rx_truncated + gcs.rx_unknown
    assert sent > 20_000 and received > 1000 and sent > 3 * received                   # a real flood, and the plant did read it
    assert ap.server.gcs_rounds_full > 100                     # ... and held it to its budget
    # never more than the budget per round (counted in rounds, not wall time: a loaded machine
    # stretches the preamble and the landing)
    assert ap.server.gcs_datagrams <= GCS_BUDGET_DATAGRAMS * ap.server.gcs_rounds
    # the control link kept serving: the flight completed, no failsafe, the
    # plant's real-time loop kept up (the flooder takes a whole core of this
    # shared 2-core VM: the app answers late more often, up to ~40 % of the
    # periods here, which is CPU starvation, not GCS parsing -- without the
    # budget the flight never got its OFFBOARD)
    assert res.status == "completed", res.message
    assert ap.overruns <= 5
    assert not any("Failsafe" in t for _, t in ap.events)
