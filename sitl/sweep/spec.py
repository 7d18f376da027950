"""What a sweep is: its groups, its named variations and the spec file that picks them."""
from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from offboard.config import ConfigError, read_toml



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
    "contact_regain_depth_m": ParamDoc("m", "... wall 1, this far behind it, is there from then on (contact regained within ~3.5 cm)", 0.02),
    "force_N": ParamDoc("N", "commanded normal force of every tracking phase (beyond the rotors: > ~20 N)", None),
    "mass_error": ParamDoc("1", "true mass = model mass * (1 + this)", 0.0),
    "inertia_error": ParamDoc("1", "true inertia = model inertia * (1 + this)", 0.0),
    "sensor_noise_scale": ParamDoc("1", "fused-state noise std = the sensor.* defaults * this", 0.0),
    "sensor_latency_s": ParamDoc("s", "age of the state the controller reads (whole control periods: sample multiples of the period)", 0.0),
    "sensor_latency_known_s": ParamDoc("s", "the same, measured by the stack and predicted away "
                                       "(controller.state_latency_s = the age the sensor really gives: whole "
                                       "control periods)", 0.0),
    # faults of the true vehicle (scenario.plant.*, see offboard.config.PlantConfig); the
    # scalar ones (weak_rotor, weak_rotor_factor, battery_sag_per_min, motor_time_constant_s,
    # gust_std_m_s, ...) are swept as raw "scenario.plant.KEY" parameters
    **{f"com_offset_{a}_m": ParamDoc("m", f"centre-of-mass offset from the geometric centre along FRD {a}", 0.0)
       for a in "xyz"},
    **{f"rotor_{i}_thrust_factor": ParamDoc("1", f"thrust per command of rotor {i} relative to the thrust curve", 1.0)
       for i in range(1, 7)},
    "rotor_spread": ParamDoc("1", "with rotor_spread_draw: every rotor's thrust factor drawn uniform in "
                             "[1 - this, 1 + this]", None),
    "rotor_spread_draw": ParamDoc("", "which draw of rotor_spread: the factors come from a generator seeded with "
                                  "(the sweep's seed, this), so --holdout flies other spreads", None),
    "wind_north_m_s": ParamDoc("m/s", "steady wind towards north (NED x); needs scenario.plant.drag_coefficient_N_s2_m2", 0.0),
    "wind_east_m_s": ParamDoc("m/s", "steady wind towards east (NED y)", 0.0),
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
        return round_value(v)


def round_value(v):
    """6 significant digits: readable overrides, and the printed value IS the value."""
    if isinstance(v, float) and math.isfinite(v) and v != 0.0:
        return float(f"{v:.6g}")
    if isinstance(v, np.generic):
        return round_value(v.item())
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
    holdout_seed: int | None = None       # environments never used for tuning (hexa sweep SPEC --holdout)
    max_tracking_rms_N: float | None = None  # a run also fails if a tracking phase's RMS force error exceeds this


_SPEC_KEYS = {"name", "description", "scenario", "mode", "samples", "seed", "groups", "set", "params", "plot",
              "holdout_seed", "max_tracking_rms_N"}


def builtin_specs() -> list[str]:
    root = resources.files("sitl.sweep") / "specs"
    if not root.is_dir():
        return []
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def load_spec(name_or_path: str, *, samples: int | None = None, seed: int | None = None,
              extra_sets=(), groups=None, holdout: bool = False) -> Spec:
    """Read and validate a sweep spec (a TOML path or a built-in name).
    ``holdout``: sample the spec's ``holdout_seed`` instead of its (tuning) ``seed``."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        data, base = read_toml(p), p.resolve().parent
        source = str(p)
    else:
        ref = resources.files("sitl.sweep") / "specs" / f"{name_or_path}.toml"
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
    ho = data.get("holdout_seed")
    if ho is not None and (not isinstance(ho, int) or ho < 0 or ho == data.get("seed", 0)):
        raise ConfigError(f"sweep.holdout_seed = {ho!r}: must be an integer >= 0, other than the tuning seed")
    if holdout:
        if ho is None:
            raise ConfigError(f"sweep {name_or_path}: --holdout needs a holdout_seed in the spec")
        sd = ho
    trk = data.get("max_tracking_rms_N")
    if trk is not None and (not isinstance(trk, (int, float)) or isinstance(trk, bool) or trk <= 0):
        raise ConfigError(f"sweep.max_tracking_rms_N = {trk!r}: must be a number > 0 (N)")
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
                plot_pairs=pairs, description=str(data.get("description", "")), source=source,
                holdout_seed=ho, max_tracking_rms_N=None if trk is None else float(trk))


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
