"""`hexa sweep SPEC`: contact stability against many passive environments.

A sweep flies one scenario many times over a grid or a seeded random sample
of environment and vehicle variations, for each *group* (tank on with each
topology, tank off), and judges every run from the physics' truth
(:mod:`offboard.sweep_verdict`).  A run is fully described by
``(spec, overrides, seed)``: every variation is a list of ``--set``-style
overrides (config keys, and ``scenario.*`` keys), and a failing run is
written out as a scenario file that reproduces it alone
(``hexa sim --scenario FILE``, or :func:`rerun_case`).

Spec files are TOML (``offboard/sweeps/*.toml`` are built in)::

    name = "passivity"
    scenario = "contact-10s"          # built-in name or a path (relative to the spec)
    mode = "random"                   # or "grid" (cartesian product of `values`)
    samples = 200                     # random environments (each flown in every group)
    seed = 6
    groups = ["tank:wrench-only", "tank:paper", "no-tank"]
    set = ["controller.rate_hz=250"]  # overrides for every run

    [params.wall_stiffness_N_m]       # a named variation (see PARAMS) ...
    dist = "log_uniform"              # log_uniform | uniform | choice | const
    range = [1e2, 1e5]
    [params.force_N]
    dist = "uniform"
    range = [20.0, 60.0]
    p = 0.2                           # ... applied to 20 % of the environments
    [params."controller.rate_hz"]     # ... or any config / scenario.* key
    dist = "choice"
    values = [100.0, 250.0]

    [plot]
    pairs = [["wall_stiffness_N_m", "wall_damping_Ns_m"]]

Groups: ``tank:wrench-only``, ``tank:paper``, ``no-tank`` (the topology
changes nothing without tank).  Every run flies the default config plus its
overrides, applied in the order spec ``set``, environment, ``sim.seed``,
group; config keys land in the scenario's ``[config]`` table and the true
vehicle's mass/inertia errors in its ``[plant]`` table, so the scenario
alone is the run (``hexa sim --config`` files are not part of a sweep).

Execution: a ``concurrent.futures.ProcessPoolExecutor`` on all cores, or a
Dask distributed cluster (``--dask tcp://host:8786``).  The client builds
and validates every scenario first (a bad spec fails before any work is
sent), workers only fly and judge, so remote workers need the project
installed but not the spec's files.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from .config import ConfigError, load_config, read_toml, to_dict
from .geometry import euler_to_rot, rot_to_euler
from .mission import Scenario, load_scenario
from flight_logs.toml_text import dumps as toml_dumps
from flight_logs.toml_text import value as toml_value

# ---------------------------------------------------------------------------
# groups: the controller variants every environment is flown with

GROUPS = {
    "tank:wrench-only": ["tank.enabled=true", 'tank.topology="wrench-only"'],
    "tank:paper": ["tank.enabled=true", 'tank.topology="paper"'],
    # without tank the topology changes nothing in the controller (it only
    # selects which ports the tank gates) nor in the storage (H_cl + H_obs)
    "no-tank": ["tank.enabled=false"],
}

# ---------------------------------------------------------------------------
# named variations: parameter -> overrides


@dataclass(frozen=True)
class ParamDoc:
    unit: str
    doc: str
    nominal: object


PARAMS = {
    "wall_stiffness_N_m": ParamDoc("N/m", "stiffness of the wall(s)", None),
    "wall_damping_Ns_m": ParamDoc("N s/m", "damping of the wall(s)", None),
    "wall_friction": ParamDoc("1", "Coulomb friction of the wall(s)", None),
    "wall_tilt_deg": ParamDoc("deg", "rotate the scene (walls, command frame positions, pushing directions, "
                              "initial position; not gravity) about an axis through the contact point; "
                              "horizontal axis: + tilts the pushing direction up; the attitude command "
                              "turns with it only about the vertical axis", 0.0),
    "wall_tilt_axis": ParamDoc("", "'horizontal' (in the wall plane) or 'vertical'", "horizontal"),
    "wall_speed_m_s": ParamDoc("m/s", "wall velocity along the pushing direction (+ recedes, - advances)", 0.0),
    "wall_slide_m_s": ParamDoc("m/s", "wall velocity in its plane, horizontal (drags the tool through friction)", 0.0),
    "contact_loss_at_s": ParamDoc("s", "wall 0 vanishes at this time (contact lost) ...", None),
    "contact_regain_depth_m": ParamDoc("m", "... wall 1, this far behind it, is there from then on (contact regained)", 0.1),
    "force_N": ParamDoc("N", "commanded normal force of every tracking phase (beyond the rotors: > ~20 N)", None),
    "mass_error": ParamDoc("1", "true mass = model mass * (1 + this)", 0.0),
    "inertia_error": ParamDoc("1", "true inertia = model inertia * (1 + this)", 0.0),
    "sensor_noise_scale": ParamDoc("1", "fused-state noise std = the sensor.* defaults * this", 0.0),
    "sensor_latency_s": ParamDoc("s", "age of the state the controller reads", 0.0),
}


@dataclass(frozen=True)
class Param:
    name: str
    dist: str = "const"          # log_uniform | uniform | choice | const
    range: tuple = ()
    values: tuple = ()
    p: float = 1.0               # probability that the variation is applied (random mode)

    def draw(self, rng: np.random.Generator):
        """Always consumes the same number of draws, applied or not, so that
        environments stay comparable when p changes."""
        coin = rng.random()
        if self.dist == "log_uniform":
            lo, hi = self.range
            v = float(math.exp(rng.uniform(math.log(lo), math.log(hi))))
        elif self.dist == "uniform":
            lo, hi = self.range
            v = float(rng.uniform(lo, hi))
        elif self.dist == "choice":
            v = self.values[int(rng.integers(len(self.values)))]
        else:
            v = self.values[0] if self.values else None
        if coin >= self.p:
            return None
        return _round(v)


def _round(v):
    """6 significant digits: readable overrides, and the printed value IS the value."""
    if isinstance(v, float) and math.isfinite(v) and v != 0.0:
        return float(f"{v:.6g}")
    if isinstance(v, np.generic):
        return _round(v.item())
    return v


@dataclass(frozen=True)
class Spec:
    name: str
    scenario: str
    mode: str = "random"
    samples: int = 200
    seed: int = 0
    groups: tuple = ("tank:wrench-only", "tank:paper", "no-tank")
    sets: tuple = ()
    params: tuple = ()
    plot_pairs: tuple = (("wall_stiffness_N_m", "wall_damping_Ns_m"),)
    description: str = ""
    source: str = ""


_SPEC_KEYS = {"name", "description", "scenario", "mode", "samples", "seed", "groups", "set", "params", "plot"}


def builtin_specs() -> list[str]:
    root = resources.files("offboard") / "sweeps"
    if not root.is_dir():
        return []
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def load_spec(name_or_path: str, *, samples: int | None = None, seed: int | None = None,
              extra_sets=(), groups=None) -> Spec:
    """Read and validate a sweep spec (a TOML path or a built-in name)."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        data, base = read_toml(p), p.resolve().parent
        source = str(p)
    else:
        ref = resources.files("offboard") / "sweeps" / f"{name_or_path}.toml"
        if not ref.is_file():
            raise ConfigError(f"sweep spec {name_or_path!r}: not a file and not a built-in "
                              f"({', '.join(builtin_specs()) or 'none'})")
        with resources.as_file(ref) as f:
            data, base = read_toml(f), None
        source = name_or_path
    for k in data:
        if k not in _SPEC_KEYS:
            raise ConfigError(f"sweep.{k}: unknown key (known: {', '.join(sorted(_SPEC_KEYS))})")
    scen = data.get("scenario")
    if not isinstance(scen, str):
        raise ConfigError("sweep.scenario: a built-in scenario name or a file path is needed")
    if base is not None and (scen.endswith(".toml") or "/" in scen):
        sp = Path(scen)
        scen = str(sp if sp.is_absolute() else (base / sp))
    mode = data.get("mode", "random")
    if mode not in ("random", "grid"):
        raise ConfigError(f"sweep.mode = {mode!r}: must be 'random' or 'grid'")
    n = data.get("samples", 200) if samples is None else samples
    if not isinstance(n, int) or n < 1:
        raise ConfigError(f"sweep.samples = {n!r}: must be an integer >= 1")
    sd = data.get("seed", 0) if seed is None else seed
    if not isinstance(sd, int) or sd < 0:
        raise ConfigError(f"sweep.seed = {sd!r}: must be an integer >= 0")
    gs = tuple(data.get("groups", list(GROUPS)) if groups is None else groups)
    for g in gs:
        if g not in GROUPS:
            raise ConfigError(f"sweep.groups: {g!r} is not one of {', '.join(GROUPS)}")
    sets = data.get("set", [])
    if not isinstance(sets, list) or not all(isinstance(s, str) and "=" in s for s in sets):
        raise ConfigError("sweep.set: expected a list of 'KEY=VALUE' strings")
    params = []
    for pname, pd in (data.get("params") or {}).items():
        params.append(_param(pname, pd, mode))
    names = {q.name for q in params}
    if "contact_regain_depth_m" in names and "contact_loss_at_s" not in names:
        raise ConfigError("sweep.params.contact_regain_depth_m: only meaningful with contact_loss_at_s")
    pairs = tuple(tuple(x) for x in (data.get("plot") or {}).get("pairs", [("wall_stiffness_N_m", "wall_damping_Ns_m")]))
    for pr in pairs:
        if len(pr) != 2:
            raise ConfigError(f"sweep.plot.pairs: {list(pr)!r} is not a pair of parameter names")
    return Spec(name=str(data.get("name", p.stem if base else name_or_path)), scenario=scen, mode=mode,
                samples=n, seed=sd, groups=gs, sets=tuple(sets) + tuple(extra_sets), params=tuple(params),
                plot_pairs=pairs, description=str(data.get("description", "")), source=source)


def _param(name: str, pd, mode: str) -> Param:
    key = f"sweep.params.{name}"
    if name not in PARAMS and "." not in name:
        raise ConfigError(f"{key}: unknown variation (known: {', '.join(PARAMS)}, or any config/scenario.* key)")
    if not isinstance(pd, dict):
        raise ConfigError(f"{key}: expected a table")
    for k in pd:
        if k not in ("dist", "range", "values", "p"):
            raise ConfigError(f"{key}.{k}: unknown key (dist, range, values, p)")
    dist = pd.get("dist", "choice" if "values" in pd else "uniform")
    if dist not in ("log_uniform", "uniform", "choice", "const"):
        raise ConfigError(f"{key}.dist = {dist!r}: must be log_uniform, uniform, choice or const")
    rng = tuple(pd.get("range", ()))
    vals = tuple(pd.get("values", ()))
    if mode == "grid":
        if not vals:
            raise ConfigError(f"{key}: a grid sweep needs `values`")
    elif dist in ("log_uniform", "uniform"):
        if len(rng) != 2 or not all(isinstance(x, (int, float)) for x in rng) or rng[0] > rng[1]:
            raise ConfigError(f"{key}.range = {list(rng)!r}: expected [low, high]")
        if dist == "log_uniform" and rng[0] <= 0:
            raise ConfigError(f"{key}.range: log_uniform needs low > 0")
    elif not vals:
        raise ConfigError(f"{key}: dist = {dist!r} needs `values`")
    p = pd.get("p", 1.0)
    if not isinstance(p, (int, float)) or not 0 <= p <= 1:
        raise ConfigError(f"{key}.p = {p!r}: must be in [0, 1]")
    return Param(name, dist, tuple(float(x) for x in rng), vals, float(p))


# ---------------------------------------------------------------------------
# variation values -> overrides


def _rotation(axis, deg: float) -> np.ndarray:
    a = np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    th = math.radians(deg)
    K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + math.sin(th) * K + (1.0 - math.cos(th)) * (K @ K)


def _vec(v) -> list:
    return [_round(float(x)) + 0.0 for x in v]   # + 0.0: no -0.0 in files


def _set(key: str, v) -> str:
    return f"{key}={toml_value(v)}"


def environment_overrides(values: dict, sc: Scenario, model_vehicle) -> list[str]:
    """The overrides that realise one environment on scenario ``sc`` (the
    base scenario, before any override).  ``values`` maps PARAMS names (None:
    not applied) and raw keys to values."""
    out = []
    walls = list(range(len(sc.walls)))
    cw = sc.contact_wall
    p0 = np.asarray(sc.walls[cw].point_m, float) if sc.walls else np.asarray(sc.initial.position_m, float)
    n0 = np.asarray(sc.walls[cw].normal, float) if sc.walls else np.array([-1.0, 0.0, 0.0])
    n0 = n0 / np.linalg.norm(n0)

    for key in ("wall_stiffness_N_m", "wall_damping_Ns_m", "wall_friction"):
        v = values.get(key)
        if v is not None:
            out += [_set(f"scenario.walls.{i}.{key[len('wall_'):]}", float(v)) for i in walls]

    # tilt: the whole scene turns rigidly about an axis through the contact point
    tilt = values.get("wall_tilt_deg") or 0.0
    R = np.eye(3)
    if tilt:
        down = np.array([0.0, 0.0, 1.0])
        axis_name = values.get("wall_tilt_axis") or "horizontal"
        if axis_name == "vertical":
            axis = down
        elif axis_name == "horizontal":
            axis = np.cross(n0, down)
            if np.linalg.norm(axis) < 1e-9:
                axis = np.array([0.0, 1.0, 0.0])
        else:
            raise ConfigError(f"wall_tilt_axis = {axis_name!r}: must be 'horizontal' or 'vertical'")
        R = _rotation(axis, tilt)
        for i, w in enumerate(sc.walls):
            out.append(_set(f"scenario.walls.{i}.normal", _vec(R @ np.asarray(w.normal, float))))
            out.append(_set(f"scenario.walls.{i}.point_m", _vec(p0 + R @ (np.asarray(w.point_m, float) - p0))))
        for i, ph in enumerate(sc.phases):
            out.append(_set(f"scenario.phases.{i}.direction", _vec(R @ np.asarray(ph.direction, float))))
            out.append(_set(f"scenario.phases.{i}.command_position_m",
                            _vec(p0 + R @ (np.asarray(ph.command_position_m, float) - p0))))
            if axis_name == "vertical":
                # the tool turns to face the wall; about a horizontal axis the
                # attitude command stays: a 47 deg hexarotor cannot hold +-45 deg
                # more pitch (measured: -50..-65 deg flips it, +25 deg saturates)
                rpy = rot_to_euler(R @ euler_to_rot(*np.radians(ph.command_rpy_deg)))
                out.append(_set(f"scenario.phases.{i}.command_rpy_deg", _vec(np.degrees(rpy))))
        out.append(_set("scenario.initial.position_m",
                        _vec(p0 + R @ (np.asarray(sc.initial.position_m, float) - p0))))
    d = R @ (-n0)                      # pushing direction after the tilt

    vel = np.zeros(3)
    if values.get("wall_speed_m_s"):
        vel += float(values["wall_speed_m_s"]) * d
    if values.get("wall_slide_m_s"):
        tang = np.cross(d, np.array([0.0, 0.0, 1.0]))
        if np.linalg.norm(tang) < 1e-9:
            tang = np.array([0.0, 1.0, 0.0])
        vel += float(values["wall_slide_m_s"]) * tang / np.linalg.norm(tang)
    if np.any(vel):
        out += [_set(f"scenario.walls.{i}.velocity_m_s", _vec(vel)) for i in walls]

    t_loss = values.get("contact_loss_at_s")
    if t_loss is not None:
        if len(sc.walls) < 2:
            raise ConfigError("contact_loss_at_s: the scenario needs a second wall (see contact-10s.toml)")
        depth = values.get("contact_regain_depth_m")
        depth = PARAMS["contact_regain_depth_m"].nominal if depth is None else float(depth)
        p_w0 = p0 + R @ (np.asarray(sc.walls[cw].point_m, float) - p0)
        other = next(i for i in walls if i != cw)
        out.append(_set(f"scenario.walls.{cw}.t_off_s", float(t_loss)))
        out.append(_set(f"scenario.walls.{other}.t_on_s", float(t_loss)))
        # the surface behind, where the moving wall would be at t_loss
        out.append(_set(f"scenario.walls.{other}.point_m", _vec(p_w0 + depth * d + vel * float(t_loss))))

    f = values.get("force_N")
    if f is not None:
        out += [_set(f"scenario.phases.{i}.force_N", float(f)) for i, ph in enumerate(sc.phases) if ph.tracking]

    me, ie = values.get("mass_error"), values.get("inertia_error")
    if me:
        out.append(_set("scenario.plant.mass_kg", _round(model_vehicle.mass_kg * (1.0 + float(me)))))
    if ie:
        out.append(_set("scenario.plant.inertia_kg_m2", _vec(np.asarray(model_vehicle.inertia_kg_m2) * (1.0 + float(ie)))))

    ns, lat = values.get("sensor_noise_scale"), values.get("sensor_latency_s")
    if ns or lat:
        from .config import SensorConfig
        d0 = SensorConfig()
        s = float(ns or 0.0)
        out.append("sensor.enabled=true")
        for k in ("pos_noise_m", "vel_noise_m_s", "att_noise_rad", "gyro_noise_rad_s"):
            out.append(_set(f"sensor.{k}", _round(getattr(d0, k) * s) + 0.0))
        out.append(_set("sensor.latency_s", float(lat or 0.0)))

    for k, v in values.items():
        if "." in k and v is not None:
            out.append(_set(k, v))
    return out


# ---------------------------------------------------------------------------
# cases


@dataclass
class Case:
    """One run: an environment flown by one group."""
    id: int
    env: int
    group: str
    seed: int
    values: dict
    overrides: list            # --set style, config keys and scenario.* keys
    scenario: Scenario = field(repr=False, default=None)   # built and validated by the client


def environments(spec: Spec) -> list[tuple[dict, int]]:
    """(values, seed) per environment, reproducible from the spec alone."""
    envs = []
    if spec.mode == "grid":
        import itertools
        names = [q.name for q in spec.params]
        for i, combo in enumerate(itertools.product(*[q.values for q in spec.params])):
            envs.append(({n: _round(v) for n, v in zip(names, combo)}, spec.seed * 100_003 + i))
        return envs
    for i in range(spec.samples):
        rng = np.random.default_rng([spec.seed, i])
        vals = {q.name: q.draw(rng) for q in spec.params}
        envs.append((vals, int(rng.integers(0, 2**31 - 1))))
    return envs


def to_scenario_sets(overrides) -> list[str]:
    """Config keys go into the scenario's [config] table, so that the
    scenario alone carries the run (and they win over the file's own)."""
    return [s if s.strip().startswith("scenario.") else "scenario.config." + s.strip() for s in overrides]


def make_cases(spec: Spec) -> list[Case]:
    """Every (environment, group) run, its scenario built and validated here.
    Overrides apply in the order spec ``set``, environment, seed, group (the
    group's tank keys win)."""
    import copy

    from .config import apply_set
    from .sim import effective_config
    base = load_scenario(spec.scenario)
    cfg0 = load_config()
    model = effective_config(cfg0, base).vehicle
    cases = []
    for e, (vals, seed) in enumerate(environments(spec)):
        common = list(spec.sets) + environment_overrides(vals, base, model) + [f"sim.seed={seed}"]
        # the scenario once per environment: the groups differ only in [config]
        sc_env = load_scenario(spec.scenario, to_scenario_sets(common))
        for g in spec.groups:
            cid = len(cases)
            table = copy.deepcopy(sc_env.config)
            for s in GROUPS[g]:
                apply_set(table, s)
            sc = dataclasses.replace(sc_env, config=table, name=f"{spec.name}-{cid:05d}",
                                     description=f"sweep {spec.name} case {cid}: env {e}, {g}")
            if e == 0:
                effective_config(cfg0, sc)   # a bad key or value fails here, before any work is sent
            cases.append(Case(cid, e, g, seed, vals, common + GROUPS[g], sc))
    return cases


# ---------------------------------------------------------------------------
# running one case (worker side)

_CFG = None


def _base_config():
    global _CFG
    if _CFG is None:
        _CFG = load_config()
    return _CFG


def evaluate(sc: Scenario) -> dict:
    """Fly a scenario (its [config] and [plant] tables included) on the
    default config and judge it.  The one code path of sweeps and reruns."""
    from .sim import run_inproc
    from .sweep_verdict import judge
    t0 = time.perf_counter()
    res = run_inproc(_base_config(), sc)
    v = judge(res)
    v["wall_time_s"] = time.perf_counter() - t0
    return v


def run_case(case: Case) -> tuple[int, dict]:
    try:
        return case.id, evaluate(case.scenario)
    except Exception as e:  # noqa: BLE001 - one bad run is a finding, not the end of the sweep
        return case.id, {"ok": False, "passive": False, "stable": False, "tank_ok": False,
                         "error": f"{type(e).__name__}: {e}"}


def _warm() -> None:
    """Pool initializer: load the numba cache once per worker, before the
    first timed case."""
    from .sim import run_inproc
    sc = load_scenario("contact-10s", ["scenario.duration_s=0.02"])
    run_inproc(_base_config(), sc)


# ---------------------------------------------------------------------------
# running a sweep


@dataclass
class SweepResult:
    spec: Spec
    cases: list
    verdicts: list
    wall_time_s: float
    engine: str
    workers: int

    def rows(self) -> list[dict]:
        return [{"id": c.id, "env": c.env, "group": c.group, "seed": c.seed, "values": c.values,
                 "overrides": c.overrides, **v} for c, v in zip(self.cases, self.verdicts)]


def run_sweep(spec: Spec, *, workers: int | None = None, dask: str | None = None, progress: bool = True,
              cases: list | None = None) -> SweepResult:
    """Fly every case of the spec; results in case order whatever the engine."""
    from tqdm import tqdm
    cases = make_cases(spec) if cases is None else cases
    verdicts: list = [None] * len(cases)
    pos = {c.id: k for k, c in enumerate(cases)}
    if len(pos) != len(cases):
        raise ValueError("run_sweep: case ids must be unique")
    t0 = time.perf_counter()
    bar = tqdm(total=len(cases), file=sys.stderr, disable=not progress, desc=f"sweep {spec.name}",
               unit="run", dynamic_ncols=True)
    try:
        if dask:
            from dask.distributed import Client
            from dask.distributed import as_completed as dask_completed
            client = dask if not isinstance(dask, str) else Client(dask, timeout="30s")
            try:
                n_workers = len(client.scheduler_info().get("workers", {}))
                futs = client.map(run_case, cases, pure=False)
                for fut in dask_completed(futs):
                    i, v = fut.result()
                    verdicts[pos[i]] = v
                    bar.update(1)
            finally:
                if isinstance(dask, str):
                    client.close()
            engine = f"dask {dask if isinstance(dask, str) else client.scheduler.address}"
        else:
            n_workers = max(1, workers or os.cpu_count() or 1)
            if n_workers == 1:
                for c in cases:
                    i, v = run_case(c)
                    verdicts[pos[i]] = v
                    bar.update(1)
            else:
                with ProcessPoolExecutor(max_workers=n_workers, initializer=_warm) as ex:
                    futs = [ex.submit(run_case, c) for c in cases]
                    for fut in as_completed(futs):
                        i, v = fut.result()
                        verdicts[pos[i]] = v
                        bar.update(1)
            engine = "local"
    finally:
        bar.close()
    return SweepResult(spec, cases, verdicts, time.perf_counter() - t0, engine, n_workers)


# ---------------------------------------------------------------------------
# failures as scenario files


def scenario_to_data(sc: Scenario) -> dict:
    """The complete scenario as a TOML-ready mapping (every field explicit)."""
    d = to_dict(sc)
    out = {k: d[k] for k in ("name", "description", "duration_s", "contact_wall")}
    out["initial"] = d["initial"]
    if d["config"]:
        out["config"] = d["config"]
    if d.get("plant"):
        out["plant"] = d["plant"]
    out["walls"] = list(d["walls"])
    out["phases"] = list(d["phases"])
    return out


def save_case(case: Case, verdict: dict, out_dir: str | Path, spec: Spec | None = None) -> Path:
    from .sweep_verdict import failed_checks
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{case.scenario.name}.toml"
    why = failed_checks(verdict) if "error" not in verdict else [verdict["error"]]
    header = "\n".join([
        f"Failing run of sweep {spec.name if spec else '?'} ({spec.source if spec else ''}), case {case.id}, "
        f"environment {case.env}, group {case.group}, seed {case.seed}.",
        "Verdict: " + ("; ".join(why) or "ok"),
        "Reproduce alone:  hexa sim --scenario THIS_FILE   (or offboard.sweep.rerun_case(path))",
        "It is the sweep's scenario with these overrides applied (config keys in [config],",
        "the true vehicle's mass/inertia errors in [plant]):",
        *[f"  {s}" for s in case.overrides],
    ])
    path.write_text(toml_dumps(scenario_to_data(case.scenario), header))
    return path


def rerun_case(path: str | Path) -> dict:
    """Verdict of a saved case flown alone (same code path as the sweep)."""
    return evaluate(load_scenario(str(path)))


# ---------------------------------------------------------------------------
# CLI


def add_arguments(p) -> None:
    """The flags of `hexa sweep` (for offboard/cli_ext.py)."""
    p.add_argument("spec", metavar="SPEC", help=f"sweep spec TOML file or built-in name ({', '.join(builtin_specs())})")
    p.add_argument("--samples", type=int, metavar="N", help="random environments (overrides the spec)")
    p.add_argument("--seed", type=int, metavar="N", help="sampling seed (overrides the spec)")
    p.add_argument("--group", action="append", choices=list(GROUPS), metavar="GROUP",
                   help=f"fly only these groups ({', '.join(GROUPS)}); repeatable")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override for every run (config key or scenario.* key); repeatable")
    p.add_argument("--workers", type=int, metavar="N", help="local worker processes (default: all cores)")
    p.add_argument("--dask", metavar="ADDRESS", help="run on a Dask distributed cluster, e.g. tcp://scheduler:8786")
    p.add_argument("--json", metavar="PATH", help="write every run (values, overrides, verdict, metrics) as JSON")
    p.add_argument("--plot", metavar="PATH", default="sweep.png", help="PNG of verdicts over the swept parameters (default: %(default)s)")
    p.add_argument("--no-plot", action="store_true", help="do not draw the plot")
    p.add_argument("--out", metavar="DIR", default="sweep-failures", help="folder for failing runs as scenario files (default: %(default)s)")
    p.add_argument("--max-saved", type=int, default=200, metavar="N", help="save at most N failing runs (default: %(default)s)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--strict", action="store_true", help="exit 1 if any run with the tank fails its verdict")


def write_json(res: SweepResult, path: str | Path, saved: dict | None = None) -> None:
    from .sweep_report import group_stats
    from flight_logs.summary import NOISE_SIGMAS, PASSIVE_TOL_J

    from .sweep_verdict import BOX_M, F_BOUND_N
    rows = res.rows()
    for r in rows:
        r["saved_as"] = str(saved[r["id"]]) if saved and r["id"] in saved else None
    doc = {"spec": dataclasses.asdict(res.spec), "engine": res.engine, "workers": res.workers,
           "wall_time_s": res.wall_time_s, "runs": len(rows),
           "thresholds": {"passive_abs_J": PASSIVE_TOL_J, "noise_sigmas": NOISE_SIGMAS, "box_m": BOX_M,
                          "force_bound_N": F_BOUND_N},
           "groups": group_stats(res), "cases": rows}
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(_plain(doc), indent=1, allow_nan=False) + "\n")


def _plain(o):
    """JSON-ready: numpy scalars to Python, tuples to lists, inf/nan to None
    (strict JSON has neither)."""
    if isinstance(o, dict):
        return {str(k): _plain(v) for k, v in o.items()}
    if isinstance(o, (list, tuple, set)):
        return [_plain(v) for v in o]
    if isinstance(o, np.generic):
        o = o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if o is None or isinstance(o, (bool, int, float, str)):
        return o
    return str(o)


def save_failures(res: SweepResult, out_dir, max_saved: int) -> dict:
    saved = {}
    for c, v in zip(res.cases, res.verdicts):
        if not v["ok"] and len(saved) < max_saved:
            saved[c.id] = save_case(c, v, out_dir, res.spec)
    return saved


def sweep_main(args) -> int:
    from .sweep_report import format_table, plot_verdicts
    spec = load_spec(args.spec, samples=args.samples, seed=args.seed, extra_sets=args.set or (),
                     groups=args.group or None)
    res = run_sweep(spec, workers=args.workers, dask=args.dask, progress=not args.no_progress)
    saved = save_failures(res, args.out, args.max_saved)
    print(format_table(res))
    n_fail = sum(not v["ok"] for v in res.verdicts)
    if n_fail:
        more = f" (first {len(saved)})" if len(saved) < n_fail else ""
        print(f"{n_fail} failing runs saved{more} as scenario files in {args.out}/")
    if args.json:
        write_json(res, args.json, saved)
        print(f"runs       {args.json}")
    if not args.no_plot and args.plot:
        plot_verdicts(res, args.plot)
        print(f"plot       {args.plot}")
    if args.strict and any(not v["ok"] for c, v in zip(res.cases, res.verdicts) if c.group != "no-tank"):
        return 1
    return 0
