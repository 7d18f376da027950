"""The small pieces around the link: URL parsing, ``hexa status`` through
MAVSDK, ``hexa fly`` refusing to arm without a confirmation, ``hexa plant``
argument handling, and the operator's Ctrl-C mid-flight."""
from __future__ import annotations

import argparse
import asyncio
import io

import pytest

from offboard.app.fly import add_fly_arguments, fly_main
from offboard.config import load_config
from offboard.mavlink.transports import LinkError, LinkSpec, UdpTransport, parse_url
from offboard.mission import load_scenario
from sitl.linked import fly_linked
from offboard.status import add_status_arguments, gather_status, mavsdk_url, status_main
from sitl.autopilot import Autopilot
from sitl.runner import add_plant_arguments, plant_main

pytestmark = pytest.mark.timeout(90)


@pytest.mark.parametrize("url, spec", [
    ("udpin://0.0.0.0:14540", LinkSpec("udpin", "0.0.0.0", 14540)),
    ("udp://:14540", LinkSpec("udpin", "0.0.0.0", 14540)),
    ("udpin:127.0.0.1:14550", LinkSpec("udpin", "127.0.0.1", 14550)),
    ("udpout://127.0.0.1:14580", LinkSpec("udpout", "127.0.0.1", 14580)),
    ("serial:///dev/ttyACM0:921600", LinkSpec("serial", device="/dev/ttyACM0", baud=921600)),
    ("serial:/dev/ttyACM0:57600", LinkSpec("serial", device="/dev/ttyACM0", baud=57600)),
    ("serial:/dev/ttyUSB1", LinkSpec("serial", device="/dev/ttyUSB1", baud=921600)),
])
def test_link_urls_read_like_mavsdk_and_pymavlink(url, spec):
    assert parse_url(url) == spec


@pytest.mark.parametrize("url", ["", "tcp://1.2.3.4:5760", "udpin://nohost", "udpout://:14540", "serial:", "14540"])
def test_bad_link_urls_are_one_line_errors(url):
    with pytest.raises(LinkError) as e:
        parse_url(url)
    assert "\n" not in str(e.value)


def test_mavsdk_gets_its_own_spelling_of_serial_urls():
    assert mavsdk_url("serial:/dev/ttyACM0:921600") == "serial:///dev/ttyACM0:921600"
    assert mavsdk_url("udpin://0.0.0.0:14540") == "udpin://0.0.0.0:14540"


def _free_port():
    t = UdpTransport(("127.0.0.1", 0))
    p = t.local[1]
    t.close()
    return p


def test_status_reads_mode_armed_position_attitude_health_and_rates_through_mavsdk():
    async def go():
        ap = Autopilot(load_config(), load_scenario("paper-sim"), lockstep=False)
        port = _free_port()
        ap.add_link(UdpTransport(("127.0.0.1", 0), ("127.0.0.1", port)), "onboard")
        task = asyncio.get_running_loop().create_task(ap.run())
        try:
            return await gather_status(f"udpin://127.0.0.1:{port}", 3.0, 0.5)
        finally:
            task.cancel()
    s = asyncio.run(go())
    assert s["autopilot"] == "PX4" and s["flight_mode"] == "HOLD" and s["armed"] is False
    assert s["position_ned_m"][2] == pytest.approx(-1.5, abs=1e-3)
    assert s["health"]["is_local_position_ok"]
    assert s["rates_hz"]["odometry"] > 100 and s["rates_hz"]["attitude_quaternion"] > 20


def test_status_without_an_autopilot_says_so_and_exits_non_zero(capsys):
    args = add_status_arguments(argparse.ArgumentParser()).parse_args(
        ["--connect", f"udpin://127.0.0.1:{_free_port()}", "--timeout", "1"])
    assert status_main(args) == 1
    assert "no autopilot heartbeat" in capsys.readouterr().err


def test_fly_without_a_terminal_refuses_to_arm_unless_told_yes(monkeypatch, capsys):
    monkeypatch.setattr("sys.stdin", io.StringIO(""))
    args = add_fly_arguments(argparse.ArgumentParser()).parse_args(
        ["--connect", f"udpin://127.0.0.1:{_free_port()}", "--scenario", "paper-sim"])
    assert fly_main(args) == 2
    err = capsys.readouterr().err
    assert "refusing to arm" in err and "--yes" in err and "Traceback" not in err


def test_plant_and_fly_give_one_line_errors_for_bad_input(capsys):
    p = add_plant_arguments(argparse.ArgumentParser())
    assert plant_main(p.parse_args(["--scenario", "no-such-scenario"])) == 2
    assert plant_main(p.parse_args(["--set", "controller.rate_hz=5"])) == 2
    f = add_fly_arguments(argparse.ArgumentParser())
    assert fly_main(f.parse_args(["--connect", "tcp://x:1", "--scenario", "paper-sim", "--yes"])) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 3 and "Traceback" not in err


def test_ctrl_c_mid_contact_stops_tracking_backs_off_lands_and_disarms():
    cfg, sc = load_config(), load_scenario("paper-sim", ["scenario.duration_s=12.0"])

    class AbortAt:
        """Presses Ctrl-C (the app's SIGINT handler) at t = 7 s, pushing on the wall."""
        app = None

        def on_row(self, rec, i):
            if rec.t[i] >= 7.0 and not self.app._abort:
                self.app.request_abort()
    sink = AbortAt()
    res, ap, app = asyncio.run(fly_linked(cfg, sc, "udp", sinks=[sink], on_app=lambda a: setattr(sink, "app", a)))
    assert res.status == "aborted" and "SIGINT" in res.message
    assert not ap.armed and ap.landed
    rec = res.record
    after = rec.view("phase") == len(sc.phases)
    assert after.any() and (rec.view("ref")["tracking"][after] == 0.0).all()      # tracking off while holding
    assert rec.view("t")[after][0] == pytest.approx(7.0, abs=0.01)
    texts = " ".join(t for _, t in ap.events)
    assert "AUTO_LAND" in texts and "failsafe" not in texts


def test_hexa_fly_flies_a_hexa_plant_process_to_completion_and_leaves_its_log(tmp_path):
    # the operator's two commands as two processes (the plant in lockstep, so
    # a busy machine cannot fail the flight): connected, primed, armed, flown,
    # landed, disarmed, exit 0, a ULog file; on the flight's event loop
    import re
    import socket
    import subprocess
    import sys

    from offboard.app import eventloop
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    hexa = [sys.executable, "-m", "offboard.cli"]
    plant = subprocess.Popen(hexa + ["plant", "--lockstep", "--offboard-port", str(port), "--offboard-listen-port", "0",
                                     "--gcs-port", "0"], cwd=tmp_path, stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True)
    try:
        fly = subprocess.run(hexa + ["fly", "--connect", f"udpin://127.0.0.1:{port}", "--scenario", "paper-sim",
                                     "--set", "scenario.duration_s=1", "--yes"], cwd=tmp_path, capture_output=True,
                             text=True, timeout=80)
    finally:
        plant.terminate()
        plant_out, _ = plant.communicate(timeout=10)
    assert fly.returncode == 0, fly.stdout + fly.stderr[-600:] + plant_out[-600:]
    assert "hexa fly: completed" in fly.stdout
    assert f"({eventloop.loop_name()} event loop)" in fly.stdout
    log = re.search(r"flight log (\S+\.ulg)", fly.stdout).group(1)
    assert (tmp_path / log).read_bytes()[:4] == b"ULog"
    assert "Armed by external command" in plant_out and "Disarmed" in plant_out
