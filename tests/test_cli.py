"""The operator's CLI: validated input, one-line errors, the summary contract."""
import json
import subprocess
import sys

import pytest


def hexa(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "offboard.cli", *args], capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.parametrize("args, key", [
    (["--set", "tank.eta1=1.5"], "tank.eta1"),
    (["--set", "tank.eta1=0"], "tank.eta1"),
    (["--set", "tank.bogus=1"], "tank.bogus"),
    (["--set", "controller.stiffness_translational_N_m=[10, -1, 10]"], "controller.stiffness_translational_N_m"),
    (["--set", "vehicle.rotor_max_thrust_N=3"], "vehicle.rotor_max_thrust_N"),
    (["--set", "controller.rate_hz=fast"], "controller.rate_hz"),
    (["--set", "scenario.phases.nosuch.force_N=3"], "scenario.phases.nosuch.force_N"),
    (["--set", "noequals"], "noequals"),
    (["--scenario", "/nonexistent/file.toml"], "/nonexistent/file.toml"),
])
def test_bad_config_gets_a_one_line_error_naming_the_key(args, key):
    r = hexa("sim", "--transport", "inproc", "--no-log", "--no-telemetry", *args)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and key in lines[0], r.stderr
    assert "Traceback" not in r.stderr


def test_unknown_keys_in_a_config_file_are_rejected_by_name(tmp_path):
    f = tmp_path / "my.toml"
    f.write_text("[tank]\neta1 = 0.7\n[trackng]\nkp = 1\n")
    r = hexa("sim", "--transport", "inproc", "--no-log", "--config", str(f))
    assert r.returncode == 2 and "trackng" in r.stderr and "Traceback" not in r.stderr


def test_config_describe_lists_every_tunable_with_its_unit():
    r = hexa("config", "--describe")
    assert r.returncode == 0
    rows = {line.split()[0]: line for line in r.stdout.splitlines()}
    assert "N/m" in rows["controller.stiffness_translational_N_m"]
    assert "tank.eta1" in rows and "vehicle.mass_kg" in rows


def test_sim_inproc_writes_the_summary_contract_as_json(tmp_path):
    out = tmp_path / "s.json"
    r = hexa("sim", "--transport", "inproc", "--no-log", "--no-telemetry", "--set", "scenario.duration_s=8",
             "--json", str(out))
    assert r.returncode == 0, r.stderr
    s = json.loads(out.read_text())
    for key in ["scenario", "transport", "lockstep", "sim_time_s", "wall_time_s", "real_time_factor",
                "control_rate_hz", "phases", "passivity", "tank", "saturation"]:
        assert key in s
    assert {"max_energy_excess_J", "active_generation_s"} <= set(s["passivity"])
    assert {"enabled", "min_J", "max_J", "final_J"} <= set(s["tank"])
    reg = [p for p in s["phases"] if p["name"] == "regulate"][0]
    assert {"t0", "t1", "force_cmd_mean_N", "force_rms_error_N", "estimate_rms_error_N"} <= set(reg)
    assert "PASSIVE" in r.stdout


def test_no_tank_flag_disables_the_tank():
    r = hexa("sim", "--transport", "inproc", "--no-log", "--no-telemetry", "--no-tank", "--set", "scenario.duration_s=2")
    assert r.returncode == 0 and "tank       off" in r.stdout


def test_set_wins_over_the_scenarios_own_config_table():
    """paper-experiment's [config] sets sensor.enabled, controller.rate_hz and
    tank.initial_J: an operator's --set of those keys is never silently lost."""
    from offboard.mission import effective_config, load_flight
    cfg, sc = load_flight(None, ["controller.rate_hz=250", "tank.initial_J=42", "sensor.enabled=false"],
                          "paper-experiment")
    assert sc.config["controller"]["rate_hz"] == 250       # the scenario's own value was 100
    eff = effective_config(cfg, sc)
    assert (eff.controller.rate_hz, eff.tank.initial_J, eff.sensor.enabled) == (250.0, 42.0, False)
    _, plain = load_flight(None, [], "paper-experiment")
    assert effective_config(cfg, plain).controller.rate_hz == 100.0


def test_hexa_config_writes_toml_that_config_reads_back_unchanged(tmp_path):
    r = hexa("config", "--set", "tank.eta1=0.7", "--set", "tracking.kp=0.123456789012345")
    assert r.returncode == 0, r.stderr
    f = tmp_path / "c.toml"
    f.write_text(r.stdout)
    back = hexa("config", "--config", str(f))
    assert back.returncode == 0 and back.stdout == r.stdout
    import tomllib
    assert tomllib.loads(r.stdout)["tank"]["eta1"] == 0.7
