"""`hexa sweep`: contact stability against many passive environments (issue 6).

One module-scoped sweep of the built-in ``passivity`` spec (200 random
environments of contact-10s, every variation of the issue except the fused-
state errors, each flown with both tank topologies; the no-tank group on a
quarter of them) serves the claims below; a small sweep with state noise and
latency documents where passivity is lost today.  ~2 minutes on 2 cores.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os

import numpy as np
import pytest

from offboard.mission import load_scenario
from sitl.sweep.cases import make_cases, save_case, to_scenario_sets
from sitl.sweep.cli import add_arguments, sweep_main
from sitl.sweep.runner import rerun_case, run_sweep
from sitl.sweep.spec import GROUPS, load_spec

SENSOR = ("sensor_noise_scale", "sensor_latency_s")
TANK = ("tank:wrench-only", "tank:paper")


def _without_sensor_errors(spec):
    return dataclasses.replace(spec, params=tuple(q for q in spec.params if q.name not in SENSOR))


@pytest.fixture(scope="module")
def spec():
    return _without_sensor_errors(load_spec("passivity", samples=200))


@pytest.fixture(scope="module")
def sweep(spec):
    cases = make_cases(spec)
    cases = [c for c in cases if c.group != "no-tank" or c.env % 4 == 0]
    for i, c in enumerate(cases):
        c.id = i
    return run_sweep(spec, cases=cases, workers=os.cpu_count(), progress=False)


def _tank_runs(res):
    return [(c, v) for c, v in zip(res.cases, res.verdicts) if c.group in TANK]


def _describe(c, v):
    vals = {k: x for k, x in c.values.items() if x is not None}
    return (f"case {c.id} env {c.env} {c.group}: excess {v.get('max_energy_excess_J')}, "
            f"generation {v.get('max_generation_J')}, checks {v.get('checks')}, {vals}")


# ---------------------------------------------------------------------------
# the spec and its runs are fully described by (spec, overrides, seed)

def test_cases_are_reproducible_from_spec_and_overrides_alone(spec):
    a, b = make_cases(spec)[:30], make_cases(spec)[:30]
    assert [c.overrides for c in a] == [c.overrides for c in b]
    for c in a:
        rebuilt = load_scenario(spec.scenario, to_scenario_sets(c.overrides))
        assert dataclasses.replace(rebuilt, name=c.scenario.name, description=c.scenario.description) == c.scenario
    assert len({tuple(c.overrides) for c in a}) == len(a)


def test_tilt_turns_wall_normal_and_pushing_direction_together(spec):
    tilted = [c for c in make_cases(spec)[:150] if c.values.get("wall_tilt_deg")]
    assert {c.values["wall_tilt_axis"] for c in tilted} == {"horizontal", "vertical"}
    for c in tilted:
        sc = c.scenario
        n = np.asarray(sc.walls[0].normal)
        for ph in sc.phases:
            assert np.allclose(np.asarray(ph.direction), -n, atol=1e-5)
        assert np.allclose(sc.walls[0].point_m, [0.55, 0.0, -1.5])        # the axis passes through the contact point
        tilt = np.degrees(np.arccos(np.clip(-n[0], -1, 1)))
        assert tilt == pytest.approx(abs(c.values["wall_tilt_deg"]), abs=1e-3)
        if c.values["wall_tilt_axis"] == "vertical":
            assert n[2] == pytest.approx(0.0, abs=1e-9)


def test_every_variation_of_the_issue_is_in_the_sweep(sweep):
    vals = [c.values for c in sweep.cases]
    k = [v["wall_stiffness_N_m"] for v in vals]
    assert min(k) < 2e2 and max(k) > 5e4
    assert max(v["wall_damping_Ns_m"] for v in vals) > 40 and max(v["wall_friction"] for v in vals) > 0.7
    for name in ("wall_tilt_deg", "wall_speed_m_s", "wall_slide_m_s", "contact_loss_at_s", "force_N"):
        assert sum(v[name] is not None for v in vals) > 20, name
    assert max(abs(v["mass_error"]) for v in vals) > 0.19 and max(abs(v["inertia_error"]) for v in vals) > 0.19
    assert {c.group for c in sweep.cases} == set(GROUPS)
    assert len({c.env for c in sweep.cases if c.group in TANK}) >= 200


# ---------------------------------------------------------------------------
# the claims

def test_with_tank_every_run_is_passive(sweep):
    runs = _tank_runs(sweep)
    assert len(runs) >= 400
    # passive = no generation above the fixed 1 mJ over ANY interval [t0, t1]
    bad = [_describe(c, v) for c, v in runs if not v["passive"]]
    assert not bad, "\n".join(bad)
    assert all(v["passive_tol_J"] == 1e-3 for c, v in runs)        # exact state: the fixed tolerance


def test_with_tank_the_tank_stays_within_its_bounds(sweep):
    bad = [_describe(c, v) for c, v in _tank_runs(sweep) if not v["tank_ok"]]
    assert not bad, "\n".join(bad)


def test_with_tank_every_run_is_stable(sweep):
    bad = [_describe(c, v) for c, v in _tank_runs(sweep) if not v["stable"]]
    assert not bad, "\n".join(bad)


def test_without_tank_the_sweep_finds_active_generation(sweep):
    off = [v for c, v in zip(sweep.cases, sweep.verdicts) if c.group == "no-tank"]
    assert len(off) >= 50
    active = [v for v in off if not v["passive"]]
    assert len(active) >= len(off) // 2
    assert max(v["max_energy_excess_J"] for v in active) > 1.0      # joules, not integration noise


def test_contact_loss_variations_really_lose_and_mostly_regain_contact_by_truth(sweep):
    runs = [(c, v) for c, v in _tank_runs(sweep) if c.values.get("contact_loss_at_s") is not None]
    assert len(runs) >= 60
    lost = [v for c, v in runs if v["contact_made"] and v["contact_lost"]]
    regained = [v for v in lost if v["contact_regained"]]
    assert len(lost) >= 0.7 * len(runs)
    assert len(regained) >= 0.7 * len(lost)          # was 10 of 40 with the surface up to 0.3 m behind


def test_latency_is_sampled_in_whole_control_periods():
    spec = load_spec("passivity")
    lat = next(q for q in spec.params if q.name == "sensor_latency_s")
    Ts = 1.0 / 250.0                                   # contact-10s's rate
    assert lat.dist == "choice" and all(abs(v / Ts - round(v / Ts)) < 1e-9 and v > 0 for v in lat.values)


def test_with_tank_runs_with_state_noise_and_latency_are_passive_and_stable():
    base = load_spec("passivity", samples=40, seed=11, groups=["tank:wrench-only"])
    spec = dataclasses.replace(base, params=tuple(q if q.name not in SENSOR else dataclasses.replace(q, p=1.0)
                                                  for q in base.params if q.name in SENSOR + ("wall_stiffness_N_m",)))
    res = run_sweep(spec, progress=False)
    bad = [_describe(c, v) for c, v in zip(res.cases, res.verdicts)
           if not (v["passive"] and v["stable"])]
    assert not bad, "\n".join(bad)


# ---------------------------------------------------------------------------
# failing runs reproduce alone; engines agree

def test_a_saved_failing_case_reproduces_its_verdict_alone(sweep, tmp_path):
    fails = [(c, v) for c, v in zip(sweep.cases, sweep.verdicts) if not v["ok"]]
    assert fails
    picks = [next((cv for cv in fails if cv[0].group == "no-tank")),
             next((cv for cv in fails if cv[0].group in TANK), fails[-1])]
    for c, v in picks:
        path = save_case(c, v, tmp_path, sweep.spec)
        assert load_scenario(str(path)) == c.scenario               # the file IS the run
        again = rerun_case(path)
        for key in ("ok", "passive", "passive_from_t0", "stable", "tank_ok", "checks"):
            assert again[key] == v[key], key
        for key in ("max_energy_excess_J", "max_generation_J", "peak_force_N", "final_force_error_N", "tank_min_J"):
            assert again[key] == v[key], key                         # bit for bit


def test_dask_and_local_runs_of_the_same_sweep_give_identical_verdicts(sweep):
    from dask.distributed import LocalCluster
    picked = set(range(12))                        # incl. env 2, which fails (unstable)
    cases = [c for c in sweep.cases if c.env in picked]
    with LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=None,
                      processes=True) as cluster:
        res = run_sweep(sweep.spec, cases=cases, dask=cluster.scheduler_address, progress=False)
    assert res.engine.startswith("dask") and res.workers == 2
    local = {c.id: v for c, v in zip(sweep.cases, sweep.verdicts)}
    assert len(res.verdicts) == len(cases) >= 20
    for c, v in zip(res.cases, res.verdicts):
        ref = local[c.id]
        for key in ("ok", "passive", "passive_from_t0", "stable", "tank_ok", "checks",
                    "max_energy_excess_J", "max_generation_J", "final_force_error_N"):
            assert v[key] == ref[key], (c.id, key)


# ---------------------------------------------------------------------------
# the command

def test_sweep_command_writes_table_json_plot_and_failures(tmp_path, capsys):
    spec_file = tmp_path / "tiny.toml"
    spec_file.write_text('name = "tiny"\nscenario = "contact-10s"\nsamples = 2\nseed = 3\n'
                         'groups = ["tank:wrench-only", "no-tank"]\nset = ["scenario.duration_s=4.0"]\n'
                         '[params.wall_stiffness_N_m]\ndist = "log_uniform"\nrange = [1e2, 1e5]\n'
                         '[params.wall_damping_Ns_m]\ndist = "uniform"\nrange = [0.0, 50.0]\n')
    p = argparse.ArgumentParser()
    add_arguments(p)
    args = p.parse_args([str(spec_file), "--workers", "1", "--no-progress", "--json", str(tmp_path / "runs.json"),
                         "--plot", str(tmp_path / "sweep.png"), "--out", str(tmp_path / "fails")])
    assert sweep_main(args) == 0
    out = capsys.readouterr().out
    assert "tank:wrench-only" in out and "no-tank" in out and "runs/s" in out
    doc = json.loads((tmp_path / "runs.json").read_text())
    assert doc["runs"] == 4 and len(doc["cases"]) == 4
    assert {"overrides", "seed", "values", "passive", "stable", "tank_ok", "final_force_error_N"} <= set(doc["cases"][0])
    assert (tmp_path / "sweep.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    saved = [c["saved_as"] for c in doc["cases"] if not c["ok"]]
    assert saved and all(s and os.path.exists(s) for s in saved)       # the no-tank runs are active


def test_bad_spec_is_one_line_config_error(tmp_path):
    from offboard.config import ConfigError
    bad = tmp_path / "bad.toml"
    bad.write_text('scenario = "contact-10s"\n[params.wall_stifness_N_m]\nrange = [1.0, 2.0]\n')
    with pytest.raises(ConfigError, match="wall_stifness_N_m: unknown variation"):
        load_spec(str(bad))
    bad.write_text('scenario = "contact-10s"\nset = ["tank.eta1=3.0"]\n')
    with pytest.raises(ConfigError, match="eta1"):
        make_cases(load_spec(str(bad), samples=1))


def test_grid_spec_enumerates_the_cartesian_product():
    spec = load_spec("stiffness-grid")
    cases = make_cases(spec)
    assert len(cases) == 7 * 5 * 3
    cells = {(c.values["wall_stiffness_N_m"], c.values["wall_damping_Ns_m"]) for c in cases}
    assert len(cells) == 35 and (1e5, 0.0) in cells
    c = next(c for c in cases if c.values == {"wall_stiffness_N_m": 1e5, "wall_damping_Ns_m": 0.0})
    assert all(w.stiffness_N_m == 1e5 and w.damping_Ns_m == 0.0 for w in c.scenario.walls)
