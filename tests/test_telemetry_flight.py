"""Telemetry from a real `hexa sim --realtime` flight: another process
receives every topic, a slow subscriber does not slow the control loop, the
dashboard shows the live flight, and the app exits cleanly."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from offboard.telemetry import SubscriberSettings, TelemetrySubscriber
from offboard.telemetry.bench import Chromium, find_chromium, free_port

TOPICS = {"state", "force", "energy", "rotors", "status"}


def start_sim(port: int, seconds: float, tmp_path, *extra):
    cmd = [sys.executable, "-m", "offboard.cli", "sim", "--realtime", "--no-log",
           "--set", f"scenario.duration_s={seconds}",
           "--set", f'telemetry.listen=["tcp/127.0.0.1:{port}"]',
           "--json", str(tmp_path / "summary.json"), *extra]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_a_subscriber_in_another_process_receives_every_topic_and_a_slow_one_does_not_slow_the_loop(tmp_path):
    port = free_port()
    sim = start_sim(port, 6.0, tmp_path)
    seen: dict[str, int] = {}

    def slow(rx):                       # a deliberately slow subscriber: 20 ms per sample
        seen[rx.topic] = seen.get(rx.topic, 0) + 1
        time.sleep(0.02)

    sub = TelemetrySubscriber(SubscriberSettings(connect=[f"tcp/127.0.0.1:{port}"]), callback=slow)
    try:
        out, err = sim.communicate(timeout=90)
    finally:
        sub.close()
    assert sim.returncode == 0, err
    assert TOPICS <= set(seen), seen
    s = json.loads((tmp_path / "summary.json").read_text())
    # the control loop kept its rate: every period of the 6 s flown, on the wall clock
    assert s["sim_time_s"] == pytest.approx(6.0, abs=1e-9)
    assert 0.85 < s["real_time_factor"] < 1.1
    assert s["link"]["app_status"] == "completed"


def test_sim_with_telemetry_exits_promptly_on_ctrl_c(tmp_path):
    port = free_port()
    sim = start_sim(port, 30.0, tmp_path)
    time.sleep(6.0)                     # connected, armed, flying
    sim.send_signal(signal.SIGINT)
    t0 = time.monotonic()
    out, err = sim.communicate(timeout=30)
    assert time.monotonic() - t0 < 15
    assert sim.returncode in (0, 4, 130), (sim.returncode, err)
    assert "Traceback" not in err


def test_sim_with_telemetry_exits_cleanly_when_the_flight_fails(tmp_path):
    """An offboard-loss timeout no link can meet makes the autopilot take over
    at once: the flight fails -- one line, exit 3, and no hang at exit (the
    zenoh sessions are closed)."""
    port = free_port()
    t0 = time.monotonic()
    sim = start_sim(port, 5.0, tmp_path, "--set", "link.offboard_timeout_s=0.001")
    out, err = sim.communicate(timeout=60)
    assert sim.returncode == 3, (out, err)
    assert "hexa: flight failed:" in err and "Traceback" not in err
    assert time.monotonic() - t0 < 30


@pytest.mark.browser
@pytest.mark.skipif(find_chromium() is None, reason="chromium not installed (apt-get install chromium)")
def test_dashboard_in_headless_chromium_shows_the_live_simulation(tmp_path):
    from offboard.dashboard.server import DashboardServer
    port = free_port()
    sim = start_sim(port, 14.0, tmp_path)
    srv = DashboardServer("127.0.0.1", free_port(), connect=[f"tcp/127.0.0.1:{port}"]).start()
    try:
        with Chromium(window=(1400, 1000), user_data_dir=str(tmp_path / "profile")) as ch:
            ch.open(srv.url + "?vehicle=hexa1")
            try:
                ch.wait_for("window.hexaDash && hexaDash.samples > 200 && hexaDash.draws > 10", timeout=60)
            except Exception as e:                  # say what the simulation did, not only the page
                sim.kill()
                out, err = sim.communicate(timeout=10)
                status = ch.evaluate("document.getElementById('status').innerText")
                raise AssertionError(f"{e}; the simulation exited {sim.returncode}: "
                                     f"{(err or out)[-2000:]}; page status: {status!r}") from None
            n = ch.evaluate("document.getElementById('plot-force').data[0].x.length")
            assert n > 20
            text = ch.evaluate("document.getElementById('status').innerText")
            assert "OFFBOARD" in text and "hexa1" in text
            ch.screenshot(str(tmp_path / "dashboard_live.png"))
    finally:
        srv.close()
        sim.wait(timeout=90)
    png = (tmp_path / "dashboard_live.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    keep = os.environ.get("HEXA_SCREENSHOT_DIR")
    if keep:
        (tmp_path / "dashboard_live.png").replace(os.path.join(keep, "dashboard_live.png"))
