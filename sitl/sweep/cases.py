"""The runs of a sweep: one scenario per (environment, group), each reproducible alone as a scenario file."""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from offboard.config import ConfigError, load_config, to_dict
from offboard.geometry import euler_to_rot, rot_to_euler
from offboard.mission import Scenario, load_scenario
from flight_logs.toml_text import dumps as toml_dumps
from flight_logs.toml_text import value as toml_value

from sitl.sweep.spec import GROUPS, PARAMS, Spec, round_value


# ---------------------------------------------------------------------------
# variation values -> overrides


def _rotation(axis, deg: float) -> np.ndarray:
    a = np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    th = math.radians(deg)
    K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + math.sin(th) * K + (1.0 - math.cos(th)) * (K @ K)


def _vec(v) -> list:
    return [round_value(float(x)) + 0.0 for x in v]   # + 0.0: no -0.0 in files


def _set(key: str, v) -> str:
    return f"{key}={toml_value(v)}"


def spread_factors(amplitude: float, draw: int, sample_seed: int) -> list:
    """Six rotor thrust factors uniform in [1 - amplitude, 1 + amplitude],
    from a generator seeded with (the sweep's seed, draw)."""
    rng = np.random.default_rng([int(sample_seed), int(draw)])
    return [round_value(float(x)) for x in 1.0 + float(amplitude) * rng.uniform(-1.0, 1.0, 6)]


def environment_overrides(values: dict, sc: Scenario, model_vehicle, sample_seed: int = 0) -> list[str]:
    """The overrides that realise one environment on scenario ``sc`` (the
    base scenario, before any override).  ``values`` maps PARAMS names (None:
    not applied) and raw keys to values; ``sample_seed`` is the sweep's seed
    (drawn spreads depend on it)."""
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
        out.append(_set("scenario.plant.mass_kg", round_value(model_vehicle.mass_kg * (1.0 + float(me)))))
    if ie:
        out.append(_set("scenario.plant.inertia_kg_m2", _vec(np.asarray(model_vehicle.inertia_kg_m2) * (1.0 + float(ie)))))

    com = [values.get(f"com_offset_{a}_m") for a in "xyz"]
    if any(c is not None for c in com):
        out.append(_set("scenario.plant.com_offset_m", _vec([c or 0.0 for c in com])))
    kr = [values.get(f"rotor_{i}_thrust_factor") for i in range(1, 7)]
    amp, draw = values.get("rotor_spread"), values.get("rotor_spread_draw")
    if (amp is None) != (draw is None):
        raise ConfigError("sweep: rotor_spread and rotor_spread_draw go together")
    if amp is not None:
        if any(k is not None for k in kr):
            raise ConfigError("sweep: rotor_spread and rotor_N_thrust_factor exclude each other")
        if not 0.0 <= float(amp) < 1.0:
            raise ConfigError(f"sweep: rotor_spread = {amp!r} must be in [0, 1)")
        kr = spread_factors(float(amp), int(draw), sample_seed)
    if any(k is not None for k in kr):
        out.append(_set("scenario.plant.rotor_thrust_factors", _vec([1.0 if k is None else k for k in kr])))
    wn, we = values.get("wind_north_m_s"), values.get("wind_east_m_s")
    if wn is not None or we is not None:
        out.append(_set("scenario.plant.wind_m_s", _vec([wn or 0.0, we or 0.0, 0.0])))

    ns, lat = values.get("sensor_noise_scale"), values.get("sensor_latency_s")
    known = values.get("sensor_latency_known_s")
    if known is not None:
        if lat is not None:
            raise ConfigError("sweep: sensor_latency_s and sensor_latency_known_s exclude each other")
        lat = known
    if ns or lat:
        from offboard.config import SensorConfig
        d0 = SensorConfig()
        s = float(ns or 0.0)
        out.append("sensor.enabled=true")
        for k in ("pos_noise_m", "vel_noise_m_s", "att_noise_rad", "gyro_noise_rad_s"):
            out.append(_set(f"sensor.{k}", round_value(getattr(d0, k) * s) + 0.0))
        out.append(_set("sensor.latency_s", float(lat or 0.0)))
        if known:
            # what the sensor model really delays by: whole control periods
            from offboard.mission import effective_config
            rate = effective_config(load_config(), sc).controller.rate_hz
            out.append(_set("controller.state_latency_s", round_value(round(float(known) * rate) / rate) + 0.0))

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
    max_tracking_rms_N: float | None = None                # the spec's tracking bound (None: not judged)


def environments(spec: Spec) -> list[tuple[dict, int]]:
    """(values, seed) per environment, reproducible from the spec alone."""
    envs = []
    if spec.mode == "grid":
        import itertools
        names = [q.name for q in spec.params]
        for i, combo in enumerate(itertools.product(*[q.values for q in spec.params])):
            envs.append(({n: round_value(v) for n, v in zip(names, combo)}, spec.seed * 100_003 + i))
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

    from offboard.config import apply_set
    from offboard.mission import effective_config
    base = load_scenario(spec.scenario)
    cfg0 = load_config()
    model = effective_config(cfg0, base).vehicle
    cases = []
    for e, (vals, seed) in enumerate(environments(spec)):
        common = list(spec.sets) + environment_overrides(vals, base, model, spec.seed) + [f"sim.seed={seed}"]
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
            cases.append(Case(cid, e, g, seed, vals, common + GROUPS[g], sc, spec.max_tracking_rms_N))
    return cases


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
    from sitl.sweep.verdict import failed_checks
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{case.scenario.name}.toml"
    why = failed_checks(verdict) if "error" not in verdict else [verdict["error"]]
    header = "\n".join([
        f"Failing run of sweep {spec.name if spec else '?'} ({spec.source if spec else ''}), case {case.id}, "
        f"environment {case.env}, group {case.group}, seed {case.seed}.",
        "Verdict: " + ("; ".join(why) or "ok"),
        "Reproduce alone:  hexa sim --scenario THIS_FILE   (or sitl.sweep.runner.rerun_case(path))",
        "It is the sweep's scenario with these overrides applied (config keys in [config],",
        "the true vehicle's mass/inertia errors in [plant]):",
        *[f"  {s}" for s in case.overrides],
    ])
    path.write_text(toml_dumps(scenario_to_data(case.scenario), header))
    return path
