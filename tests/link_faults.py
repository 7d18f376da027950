"""A transport wrapper that lets a test break a link on purpose."""
from __future__ import annotations

from offboard.mavlink.links import Transport


class FaultyTransport(Transport):
    """Wraps a transport.  ``rx_hook(datagrams) -> datagrams`` rewrites what
    is read, ``tx_hook(data) -> list of bytes`` what is written; ``cut_tx`` /
    ``cut_rx`` drop everything in that direction."""

    def __init__(self, inner: Transport, rx_hook=None, tx_hook=None):
        self.inner = inner
        self.name = f"faulty {inner.name}"
        self.rx_hook, self.tx_hook = rx_hook, tx_hook
        self.cut_tx = self.cut_rx = False
        self.dropped_tx = self.dropped_rx = 0
        self.datagrams = inner.datagrams

    def fileno(self):
        return self.inner.fileno()

    def read(self, limit=None):
        data = self.inner.read(limit)
        if self.cut_rx:
            self.dropped_rx += len(data)
            return []
        return self.rx_hook(data) if self.rx_hook else data

    def write(self, data):
        if self.cut_tx:
            self.dropped_tx += 1
            return True          # the sender cannot tell: the packet is lost on the way
        out = self.tx_hook(data) if self.tx_hook else [data]
        ok = True
        for d in out:
            ok = self.inner.write(d) and ok
        return ok

    def attach(self, loop):
        self.inner.attach(loop)

    def verified(self, data):
        self.inner.verified(data)

    def watch_foreign(self, fn):
        self.inner.watch_foreign(fn)

    def close(self):
        self.inner.close()

    def __getattr__(self, name):   # local, remote, _loop ... of the wrapped transport
        return getattr(self.inner, name)


def msgid(packet: bytes) -> int:
    """MAVLink 2 message id of one packet (-1 if it is none)."""
    if len(packet) >= 10 and packet[0] == 0xFD:
        return packet[7] | (packet[8] << 8) | (packet[9] << 16)
    return -1


def fly_against_a_plant_process(scenario: str = "paper-sim", sets=(), sinks=(), **app_kwargs):
    """``hexa plant`` (real time) in its own process, the app here, over UDP:
    a stall of this process leaves the plant running and its states queued.
    Returns (AppResult, OffboardApp, the plant's stdout)."""
    import asyncio
    import os
    import subprocess
    import sys

    from offboard.app.mavlink_link import APP_COMPID, APP_SYSID, MavlinkAutopilotLink
    from offboard.app.session import OffboardApp
    from offboard.config import load_config
    from offboard.mavlink.links import MavlinkEndpoint, UdpTransport
    from offboard.mission import load_scenario

    cfg_sets = [s for s in sets if not s.startswith("scenario.")]
    cfg, sc = load_config(None, cfg_sets), load_scenario(scenario, [s for s in sets if s.startswith("scenario.")])
    t_app = UdpTransport(("127.0.0.1", 0))
    port = t_app.local[1]
    cmd = [sys.executable, "-m", "sitl.runner", "--realtime", "--scenario", scenario, "--offboard-port", str(port),
           "--offboard-listen-port", "0", "--gcs-port", "0"] + [a for s in sets for a in ("--set", s)]
    plant = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                             env=dict(os.environ, PYTHONUNBUFFERED="1"))
    try:
        ep = MavlinkEndpoint(t_app, APP_SYSID, APP_COMPID, name=f"udpin://127.0.0.1:{port}")
        app_kwargs.setdefault("heartbeat_timeout_s", 90.0)      # a cold numba cache compiles first
        app = OffboardApp(cfg, sc, MavlinkAutopilotLink(ep), sinks=list(sinks), **app_kwargs)
        res = asyncio.run(app.run())
        ep.close()
    finally:
        plant.terminate()
        try:
            out, _ = plant.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            plant.kill()
            out, _ = plant.communicate()
    return res, app, out
