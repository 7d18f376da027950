"""`hexa dashboard`: HTTP/SSE server fed by zenoh, and the page in headless Chromium."""

from __future__ import annotations

import http.client
import json
import math
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.parse
import urllib.request
from pathlib import Path

import pytest
from conftest import ctrl_c

from offboard.dashboard.server import DashboardServer, main, plotly_js_path
from offboard.telemetry import Energy, Force, Rotors, State, Status, TelemetryPublisher
from offboard.telemetry.bench import Chromium, find_chromium, free_port

REPO = Path(__file__).resolve().parents[1]
STATIC = REPO / "offboard" / "dashboard" / "static"


def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


def wait_until(pred, timeout=5.0, step=0.05):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        time.sleep(step)
    return pred()


class FakeVehicle:
    """Publishes plausible telemetry of one vehicle at 250 Hz (decimated to 50 Hz).

    A wall push: approach, then the commanded force ramps to 10 N and the
    estimate/truth follow it. With ``alarms`` the tank sits near E- and rotor 3
    is saturated; ``pause()`` stops samples while the vehicle stays live.
    """

    def __init__(self, vehicle_id: str, ep: str, alarms: bool = False):
        self.vehicle_id = vehicle_id
        self.alarms = alarms
        # a second vehicle on the same endpoint finds it taken and joins it instead
        self.pub = TelemetryPublisher(vehicle_id=vehicle_id, listen=[ep])
        self.paused = threading.Event()
        self._stop = threading.Event()
        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def messages(self, t: float) -> list:
        f_cmd = 10.0 * min(1.0, max(0.0, (t - 1.0) / 2.0))
        f_true = f_cmd + 0.15 * math.sin(7 * t)
        yaw = 0.1 * math.sin(0.5 * t)
        tank = 91.6 if self.alarms else 100.0 - 0.2 * t
        thrust = [6.2 + 1.5 * math.sin(t + i) for i in range(6)]
        sat = 0
        if self.alarms:
            thrust[2], sat = 16.0, 0b000100
        return [
            State(t, (0.05 * math.sin(t), 1.2 + 0.02 * math.sin(2 * t), -1.5),
                  (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)),
                  (0.05 * math.cos(t), 0.04 * math.cos(2 * t), 0.0), (0.0, 0.0, 0.05)),
            Force(t, f_cmd, f_true + 0.2 * math.sin(3 * t), f_true, t > 1.0),
            Energy(t, tank, 91.0, 101.0, 0.3, 0.05, 1, 1, -0.02),
            Rotors(t, thrust, [x / 16.0 for x in thrust], 16.0, sat),
            Status(t, self.vehicle_id, "OFFBOARD", True, "regulate" if t > 3 else "approach",
                   self.alarms, 250.0, 1.4, 0, 0, 4.0),
        ]

    def _run(self):
        while not self._stop.is_set():
            if not self.paused.is_set():
                for m in self.messages(time.monotonic() - self._t0):
                    self.pub.publish(m)
            time.sleep(0.004)

    def pause(self):
        self.paused.set()

    def close(self):
        self._stop.set()
        self._thread.join(timeout=2)
        self.pub.close()


@pytest.fixture
def link():
    """A zenoh endpoint, a fake vehicle 'hexa1' listening on it and a dashboard."""
    ep = endpoint()
    veh = FakeVehicle("hexa1", ep)
    srv = DashboardServer(port=0, connect=[ep]).start()
    yield ep, veh, srv
    srv.close()
    veh.close()


def get(url: str, timeout=5.0) -> tuple[int, bytes, str]:
    try:
        with urllib.request.urlopen(url, timeout=timeout) as r:
            return r.status, r.read(), r.headers.get("Content-Type", "")
    except urllib.error.HTTPError as e:
        return e.code, e.read(), ""


# ---------------------------------------------------------------------------
# Server (no browser)
# ---------------------------------------------------------------------------

def test_page_and_plotly_are_served_locally_from_our_files_and_the_plotly_package(link):
    _, _, srv = link
    status, body, ctype = get(srv.url)
    assert status == 200 and ctype.startswith("text/html")
    assert b'<script src="plotly.min.js"></script>' in body
    status, js, ctype = get(srv.url + "plotly.min.js")
    assert status == 200 and "javascript" in ctype
    assert js == plotly_js_path().read_bytes()           # the installed package's own file
    for name in ("app.js", "style.css"):
        assert get(srv.url + name)[0] == 200
    for f in STATIC.iterdir():                            # no CDN, nothing third-party
        text = f.read_text()
        assert "http://" not in text and "https://" not in text and "cdn" not in text.lower()
    assert sorted(p.name for p in STATIC.iterdir()) == ["app.js", "index.html", "style.css"]
    assert get(srv.url + "nope")[0] == 404
    assert get(srv.url + "../server.py")[0] == 404


def test_api_lists_live_vehicles_and_latest_sample_of_every_topic(link):
    _, veh, srv = link
    doc = wait_until(lambda: "hexa1" in (d := json.loads(get(srv.url + "api/vehicles")[1]))
                     ["vehicles"] and d)
    assert doc["vehicles"] == ["hexa1"]
    latest = wait_until(lambda: len((d := json.loads(
        get(srv.url + "api/latest?vehicle=hexa1")[1]))["hexa1"]) == 5 and d)
    topics = latest["hexa1"]
    assert sorted(topics) == ["energy", "force", "rotors", "state", "status"]
    assert topics["status"]["d"]["mode"] == "OFFBOARD"
    assert topics["rotors"]["d"]["limit_N"] == 16.0
    assert len(topics["state"]["d"]["quat"]) == 4


def _read_sse(url: str, seconds: float) -> list[tuple[str, str]]:
    u = urllib.parse.urlsplit(url)
    conn = http.client.HTTPConnection(u.hostname, u.port, timeout=5)
    conn.request("GET", u.path + "?" + u.query)
    resp = conn.getresponse()
    assert resp.status == 200 and resp.getheader("Content-Type") == "text/event-stream"
    events, ev, data = [], "message", []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        line = resp.fp.readline().decode().rstrip("\n")
        if line.startswith("event: "):
            ev = line[7:]
        elif line.startswith("data: "):
            data.append(line[6:])
        elif line == "" and data:
            events.append((ev, "\n".join(data)))
            ev, data = "message", []
    conn.close()
    return events


def test_event_stream_pushes_batches_of_the_selected_vehicle_only(link):
    ep, veh, srv = link
    other = FakeVehicle("hexa2", ep)
    try:
        assert wait_until(lambda: json.loads(get(srv.url + "api/vehicles")[1])["vehicles"]
                          == ["hexa1", "hexa2"])
        events = _read_sse(srv.url + "events?vehicle=hexa2", 1.0)
    finally:
        other.close()
    kinds = {e for e, _ in events}
    assert {"vehicles", "batch"} <= kinds
    vehicles = json.loads(next(d for e, d in events if e == "vehicles"))["vehicles"]
    assert vehicles == ["hexa1", "hexa2"]
    samples = [s for e, d in events if e == "batch" for s in json.loads(d)]
    assert len(samples) > 20
    assert {s["v"] for s in samples} == {"hexa2"}
    assert {s["k"] for s in samples} == {"state", "force", "energy", "rotors", "status"}
    assert len({s["d"]["t"] for s in samples if s["k"] == "state"}) > 10      # live, not a replay


def test_dashboard_main_reports_a_busy_http_port_in_one_line(capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        code = main(["--port", str(s.getsockname()[1]), "--connect", endpoint()])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hexa dashboard: cannot listen on 127.0.0.1:")


def test_dashboard_process_exits_cleanly_with_code_0_on_ctrl_c():
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    child = subprocess.Popen([sys.executable, "-m", "offboard.dashboard.server", "--port", "0",
                              "--connect", endpoint()],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                             cwd=REPO)
    try:
        line = child.stdout.readline()
        assert line.startswith("hexa dashboard: http://127.0.0.1:")
        url = line.split()[2]
        assert get(url + "api/vehicles")[0] == 200
    finally:
        out, err = ctrl_c(child)
    assert child.returncode == 0
    assert "Traceback" not in err


# ---------------------------------------------------------------------------
# The page in headless Chromium
# ---------------------------------------------------------------------------

needs_chromium = pytest.mark.skipif(find_chromium() is None,
                                    reason="chromium not installed (apt-get install chromium)")


@pytest.mark.browser
@needs_chromium
def test_page_draws_live_plots_shows_alerts_and_switches_vehicles(link, tmp_path):
    ep, veh, srv = link
    veh.alarms = True                                  # tank near E-, rotor 3 saturated, failsafe
    healthy = FakeVehicle("hexa2", ep)
    try:
        with Chromium(window=(1400, 1000), user_data_dir=str(tmp_path / "profile")) as ch:
            ch.open(srv.url + "?vehicle=hexa1")
            ch.wait_for("window.hexaDash && hexaDash.draws > 5 && hexaDash.samples > 50",
                        timeout=20)
            # every plot has a sliding window of live points
            n_points = ch.evaluate("""Object.fromEntries(['force','energy','rotors','pos','att']
                .map(n => [n, document.getElementById('plot-' + n).data[0].x.length]))""")
            assert all(v > 5 for v in n_points.values()), n_points
            assert ch.evaluate("document.getElementById('plot-rotors').data.length") == 7
            alerts = ch.wait_for("hexaDash.alerts.length >= 3 && hexaDash.alerts", timeout=5)
            assert any(a.startswith("TANK NEAR E⁻") for a in alerts), alerts
            assert "ROTOR SATURATION: rotor 3" in alerts
            assert "FAILSAFE" in alerts
            text = ch.evaluate("document.getElementById('status').innerText")
            assert "OFFBOARD" in text and "ARMED" in text and "250 Hz" in text
            assert ch.evaluate("document.querySelectorAll('#alerts .alert').length") >= 3
            options = ch.wait_for("""(() => { const o = [...document.getElementById('vehicle')
                .options].map(o => o.value); return o.length == 2 && o; })()""", timeout=5)
            assert options == ["hexa1", "hexa2"]
            assert float(ch.evaluate("hexaDash.lagMs")) < 2000     # samples drawn promptly
            ch.screenshot(str(tmp_path / "dashboard_alerts.png"))

            # pick the healthy vehicle: its data replaces hexa1's, its alerts clear
            ch.evaluate("""(() => { const s = document.getElementById('vehicle');
                s.value = 'hexa2'; s.dispatchEvent(new Event('change')); })()""")
            ch.wait_for("hexaDash.samples > 0 && document.getElementById('st-vehicle')"
                        ".textContent === 'hexa2' && hexaDash.alerts.length === 0", timeout=10)
            ch.wait_for("document.getElementById('plot-force').data[0].x.length > 5", timeout=10)
            ch.screenshot(str(tmp_path / "dashboard.png"))

            # hexa2 stops sending while still live: the stale-state alert shows
            healthy.pause()
            stale = ch.wait_for("hexaDash.alerts.find(a => a.startsWith('STALE STATE'))",
                                timeout=5)
            assert "no state for" in stale
            assert ch.console == [] or not any("exception" in c for c in ch.console), ch.console
    finally:
        healthy.close()
    png = (tmp_path / "dashboard.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    keep = os.environ.get("HEXA_SCREENSHOT_DIR")
    if keep:
        for name in ("dashboard.png", "dashboard_alerts.png"):
            shutil.copy(tmp_path / name, Path(keep) / name)


def test_a_connection_that_sends_nothing_is_dropped_and_many_clients_queue(monkeypatch):
    from offboard.dashboard import server as srv_mod
    monkeypatch.setattr(srv_mod._Handler, "timeout", 0.5)
    srv = DashboardServer("127.0.0.1", 0, connect=[f"tcp/127.0.0.1:{free_port()}"]).start()
    try:
        assert srv.httpd.request_queue_size >= 100
        idle = socket.create_connection(("127.0.0.1", srv.port), timeout=5)
        t0 = time.monotonic()
        assert idle.recv(1) == b""                      # the server hung up on the idle client
        assert time.monotonic() - t0 < 4.0
        idle.close()
        with urllib.request.urlopen(srv.url, timeout=5) as r:   # and still serves the next one
            assert r.status == 200
    finally:
        srv.close()
