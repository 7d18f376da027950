"""No input is silently lost, and bad input never flies: every case below
gets exit 2 and one clear line on stderr (naming what is wrong), before
anything flies or any work starts -- no traceback, no hang."""
from __future__ import annotations

import socket
import subprocess
import sys

import pytest

from offboard.cli import main

pytestmark = pytest.mark.timeout(60)

SIM = ["sim", "--transport", "inproc", "--no-log", "--no-telemetry"]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    (d / "bin.toml").write_bytes(bytes(range(256)) * 3)
    (d / "broken.toml").write_text("x = [\n")
    (d / "afile").write_text("not a folder\n")
    (d / "key16").write_bytes(b"0123456789abcdef")
    (d / "adir").mkdir()
    return d


def cases():
    # (name, argv with {d} for the fixture folder, what the one line must say)
    return [
        ("unknown config key", SIM + ["--set", "tank.bogus=1"], "tank.bogus"),
        ("unknown section", SIM + ["--set", "nosuch.key=1"], "nosuch"),
        ("eta above 1", SIM + ["--set", "tank.eta1=1.5"], "tank.eta1"),
        ("set without =", SIM + ["--set", "tank.eta1"], "KEY=VALUE"),
        ("set of a bad type", SIM + ["--set", "controller.rate_hz=fast"], "controller.rate_hz"),
        ("rate zero", SIM + ["--set", "controller.rate_hz=0"], "controller.rate_hz"),
        ("rate below the passive envelope", SIM + ["--set", "controller.rate_hz=50"], "controller.rate_hz"),
        ("eta1 above the passive envelope", SIM + ["--set", "tank.eta1=0.9"], "tank.eta1"),
        ("stiffness not positive definite", SIM + ["--set", "controller.stiffness_translational_N_m=[10, -1, 10]"],
         "stiffness_translational"),
        ("rotor limit below hover", SIM + ["--set", "vehicle.rotor_max_thrust_N=3"], "rotor_max_thrust_N"),
        ("scenario key unknown", SIM + ["--set", "scenario.bogus=1"], "scenario.bogus"),
        ("no such phase", SIM + ["--set", "scenario.phases.nosuch.force_N=3"], "nosuch"),
        ("no such wall", SIM + ["--set", "scenario.walls.5.stiffness_N_m=1"], "wall"),
        ("duration absurd", SIM + ["--set", "scenario.duration_s=1e9"], "scenario.duration_s"),
        ("duration negative", SIM + ["--set", "scenario.duration_s=-1"], "scenario.duration_s"),
        ("a bad key in the scenario's own plant table", SIM + ["--set", "scenario.plant.mass_kgg=2"], "mass_kgg"),
        ("scenario missing", SIM + ["--scenario", "/nonexistent/file.toml"], "/nonexistent/file.toml"),
        ("scenario not a built-in", SIM + ["--scenario", "nosuch"], "nosuch"),
        ("scenario binary", SIM + ["--scenario", "{d}/bin.toml"], "not a text file"),
        ("scenario broken TOML", SIM + ["--scenario", "{d}/broken.toml"], "not valid TOML"),
        ("scenario is a folder", SIM + ["--scenario", "{d}/adir"], "folder"),
        ("config missing", SIM + ["--config", "/nonexistent.toml"], "no such file"),
        ("config binary", SIM + ["--config", "{d}/bin.toml"], "not a text file"),
        ("config broken TOML", SIM + ["--config", "{d}/broken.toml"], "not valid TOML"),
        ("seed not a number", SIM + ["--seed", "abc"], "--seed"),
        ("seed negative", SIM + ["--seed", "-4"], "--seed"),
        ("unknown transport", SIM + ["--transport", "carrier-pigeon"], "--transport"),
        ("unknown topology", SIM + ["--topology", "ring"], "--topology"),
        ("signing key missing", SIM + ["--signing-key", "/nonexistent/key"], "signing key"),
        ("signing key wrong length", SIM + ["--signing-key", "{d}/key16"], "32 bytes"),
        ("log dir is a file", ["sim", "--transport", "inproc", "--no-telemetry", "--log-dir", "{d}/afile"], "--log-dir"),
        ("log dir unwritable", ["sim", "--transport", "inproc", "--no-telemetry", "--log-dir", "/proc/hexa-logs"],
         "--log-dir"),
        ("json under a file", SIM + ["--json", "{d}/afile/s.json"], "--json"),
        ("json unwritable", SIM + ["--json", "/proc/hexa/s.json"], "--json"),
        ("json is a folder", SIM + ["--json", "{d}/adir"], "--json"),
        ("telemetry endpoint malformed", SIM + ["--set", 'telemetry.listen=["garbage"]'], "telemetry.listen"),
        ("sweep spec missing", ["sweep", "nosuch"], "nosuch"),
        ("sweep spec binary", ["sweep", "{d}/bin.toml"], "not a text file"),
        ("sweep samples negative", ["sweep", "passivity", "--samples", "-3"], "--samples"),
        ("sweep no workers", ["sweep", "passivity", "--workers", "0"], "--workers"),
        ("sweep json unwritable", ["sweep", "passivity", "--samples", "1", "--json", "/proc/x.json"], "--json"),
        ("sweep plot unwritable", ["sweep", "passivity", "--samples", "1", "--plot", "/proc/x.png"], "--plot"),
        ("sweep out is a file", ["sweep", "passivity", "--samples", "1", "--no-plot", "--out", "{d}/afile"], "--out"),
        ("status timeout negative", ["status", "--timeout", "-1"], "--timeout"),
        ("status bad URL", ["status", "--connect", "bogus"], "bogus"),
        ("echo count negative", ["telemetry", "echo", "--count", "-3"], "--count"),
        ("echo endpoint malformed", ["telemetry", "echo", "--connect", "notanendpoint"], "notanendpoint"),
        ("echo nothing listening", ["telemetry", "echo", "--connect", "tcp/127.0.0.1:1", "--count", "1"],
         "tcp/127.0.0.1:1"),
        ("dashboard endpoint malformed", ["dashboard", "--connect", "garbage"], "garbage"),
        ("dashboard port out of range", ["dashboard", "--port", "70000"], "--port"),
        ("bench unknown group", ["bench", "--only", "nosuch"], "nosuch"),
        ("fly bad baud", ["fly", "--connect", "serial:/dev/ttyACM0:abc", "--scenario", "paper-sim", "--yes"],
         "baud"),
        ("fly unknown scheme", ["fly", "--connect", "nosuch://x", "--scenario", "paper-sim", "--yes"], "nosuch"),
        ("fly without scenario", ["fly", "--connect", "udpin://127.0.0.1:14999"], "--scenario"),
        ("log report missing", ["log", "report", "/nonexistent.ulg"], "no such file"),
        ("log report not a ULog", ["log", "report", "{d}/bin.toml"], "not a ULog"),
        ("log list of a file", ["log", "list", "{d}/afile"], "no such directory"),
        ("config unknown key", ["config", "--set", "nosuch=1"], "nosuch"),
        ("hexa config of a binary file", ["config", "--config", "{d}/bin.toml"], "not a text file"),
        ("plant unknown key", ["plant", "--set", "nosuch.x=1"], "nosuch"),
        ("plant unknown scenario", ["plant", "--scenario", "nosuch"], "nosuch"),
        ("unknown command", ["takeoff"], "takeoff"),
        ("stray argument", ["scenarios", "extra"], "extra"),
    ]


CASES = cases()


def test_the_table_holds_at_least_forty_bad_inputs():
    assert len(CASES) >= 40 and len({c[0] for c in CASES}) == len(CASES)


@pytest.mark.parametrize("name, argv, says", CASES, ids=[c[0] for c in CASES])
def test_bad_input_gets_exit_2_and_one_line(name, argv, says, files, capsys):
    argv = [a.replace("{d}", str(files)) for a in argv]
    try:
        rc = main(argv)
    except SystemExit as e:            # argparse usage errors
        rc = e.code
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2, (rc, err)
    assert len(lines) == 1, err
    assert says in lines[0], lines[0]
    assert "Traceback" not in err
    assert not (files / "afile").is_dir()


def test_a_busy_dashboard_port_is_one_line_and_exit_2(capsys):
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen(1)
    try:
        rc = main(["dashboard", "--port", str(s.getsockname()[1])])
    finally:
        s.close()
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "cannot listen" in err[0]


def test_bad_input_in_a_fresh_process_prints_no_traceback(files):
    r = subprocess.run([sys.executable, "-m", "offboard.cli", "sim", "--scenario", str(files / "bin.toml")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
