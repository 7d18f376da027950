"""Scenarios: what the vehicle is asked to do (phases of command frame and
force), and where it flies (walls).  A scenario is a TOML file a user can
read and copy; the embedded ones live in ``offboard/scenarios``.
Pure: a scenario + time gives a reference vector, no I/O besides loading.
"""
from __future__ import annotations

import bisect
import copy
import dataclasses
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from .config import (ConfigError, MissionConfig, PlantConfig, VehicleConfig, _f, _fl, apply_set, build, config_from_dict, deep_merge, length,
                     load_config, non_negative, positive, read_toml, to_dict, validate_plant)
from .control.records import REFERENCE, assign as assign_record, new as new_record
from .geometry import euler_to_rot


def unit3(v):
    if len(v) != 3:
        return "needs 3 values"
    n = math.sqrt(sum(x * x for x in v))
    return None if n > 1e-9 else "must be a non-zero vector"


@dataclass(frozen=True)
class Wall:
    point_m: list = _fl([1.0, 0.0, -1.5], "m", "a point on the wall surface, NED", length(3))
    normal: list = _fl([-1.0, 0.0, 0.0], "1", "normal out of the wall (towards the vehicle), NED", unit3)
    stiffness_N_m: float = _f(1000.0, "N/m", "wall stiffness", positive)
    damping_Ns_m: float = _f(5.0, "N s/m", "wall damping", non_negative)
    friction: float = _f(0.0, "1", "Coulomb friction coefficient", non_negative)
    velocity_m_s: list = _fl([0.0, 0.0, 0.0], "m/s", "wall velocity (a moving or receding wall), NED", length(3))
    t_on_s: float = _f(0.0, "s", "the wall exists from ...", non_negative)
    t_off_s: float = _f(1e9, "s", "... until (contact lost / regained)", positive)


@dataclass(frozen=True)
class Phase:
    name: str = _f("phase", "", "phase name (in logs and summaries)")
    t0_s: float = _f(0.0, "s", "start time", non_negative)
    command_position_m: list = _fl([0.0, 0.0, -1.5], "m", "command frame C position, NED: where the end-effector E is pulled to", length(3))
    command_rpy_deg: list = _fl([0.0, 0.0, 0.0], "deg", "command frame C roll, pitch, yaw", length(3))
    ramp_s: float = _f(0.0, "s", "move C linearly from the previous phase's over this time", non_negative)
    tracking: bool = _f(False, "", "wrench tracking on")
    force_N: float = _f(0.0, "N", "commanded normal force on the surface", non_negative)
    force_amp_N: float = _f(0.0, "N", "sinusoid amplitude on top of force_N", non_negative)
    force_freq_hz: float = _f(0.0, "Hz", "sinusoid frequency", non_negative)
    force_steps_N: list = _fl([], "N", "piecewise-constant force: [[t_rel_s, force_N], ...] (overrides force_N)")
    direction: list = _fl([1.0, 0.0, 0.0], "1", "pushing direction into the surface, NED", unit3)
    tare: bool = _f(False, "", "the tool touches nothing in this phase: the controller learns the model error (mass, CoM, rotors, steady wind) and zeroes the force estimate's bias while at rest")
    excite: bool = _f(False, "", "fly the tare manoeuvre (config mission.tare_excitation_*) at the end of this phase's ramp: the command frame oscillates about its position so the rotors' thrusts vary for the identification; needs tare = true and room before the next phase")


@dataclass(frozen=True)
class Initial:
    position_m: list = _fl([0.0, 0.0, -1.5], "m", "initial CoM position, NED", length(3))
    rpy_deg: list = _fl([0.0, 0.0, 0.0], "deg", "initial roll, pitch, yaw", length(3))
    on_ground: bool = _f(False, "", "start landed, rotors stopped (else hovering)")


@dataclass(frozen=True)
class Scenario:
    name: str = _f("unnamed", "", "scenario name")
    description: str = _f("", "", "what it shows")
    duration_s: float = _f(30.0, "s", "flight time (at most an hour: the flight record is preallocated)",
                           lambda v: None if 0 < v <= 3600 else "must be in (0, 3600]")
    contact_wall: int = _f(0, "", "index of the wall whose normal force is 'the contact force'")
    initial: Initial = field(default_factory=Initial)
    walls: list = field(default_factory=list)
    phases: list = field(default_factory=list)
    config: dict = field(default_factory=dict)   # overrides of the Config (same keys)
    plant: dict = field(default_factory=dict)    # the TRUE vehicle where it differs from the controller's model (PlantConfig: vehicle.* keys and faults)


def _build_scenario(data: dict) -> Scenario:
    data = dict(data)
    walls = data.pop("walls", [])
    phases = data.pop("phases", [])
    cfg = data.pop("config", {})
    plant = data.pop("plant", {})
    if not isinstance(walls, list) or not isinstance(phases, list):
        raise ConfigError("scenario: walls and phases must be arrays of tables ([[walls]], [[phases]])")
    sc = build(Scenario, data, "scenario.")
    ws = tuple(build(Wall, w, f"scenario.walls[{i}].") for i, w in enumerate(walls))
    ps = tuple(build(Phase, p, f"scenario.phases[{i}].") for i, p in enumerate(phases))
    if not ps:
        raise ConfigError("scenario.phases: at least one phase is needed")
    for i in range(1, len(ps)):
        if ps[i].t0_s <= ps[i - 1].t0_s:
            raise ConfigError(f"scenario.phases[{i}].t0_s = {ps[i].t0_s}: phases must start in increasing order")
    if ps[0].t0_s != 0.0:
        raise ConfigError("scenario.phases[0].t0_s: the first phase must start at 0")
    if ws and not 0 <= sc.contact_wall < len(ws):
        raise ConfigError(f"scenario.contact_wall = {sc.contact_wall}: no such wall")
    if not isinstance(cfg, dict):
        raise ConfigError("scenario.config: expected a table")
    if not isinstance(plant, dict):
        raise ConfigError("scenario.plant: expected a table")
    validate_plant(build(PlantConfig, plant, "scenario.plant."))   # checked now, merged onto the model in sim
    return dataclasses.replace(sc, walls=ws, phases=ps, config=cfg, plant=plant)


def builtin_scenarios() -> list[str]:
    root = resources.files("offboard") / "scenarios"
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def scenario_data(name_or_path: str) -> dict:
    """Raw TOML of a built-in scenario name or a file path."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        return read_toml(p)
    root = resources.files("offboard") / "scenarios" / f"{name_or_path}.toml"
    if not root.is_file():
        raise ConfigError(f"scenario {name_or_path!r}: not a file and not a built-in ({', '.join(builtin_scenarios())})")
    with resources.as_file(root) as f:
        return read_toml(f)


def load_scenario(name_or_path: str, sets: list[str] = ()) -> Scenario:
    """Load and validate; ``sets`` are ``scenario.key=value`` overrides
    (``scenario.phases.regulate.force_N=12`` addresses a phase by name,
    ``scenario.walls.0.stiffness_N_m=5e3`` a wall by index)."""
    data = scenario_data(name_or_path)
    for s in sets:
        key, _, val = s.partition("=")
        parts = key.strip().split(".")[1:]
        if len(parts) >= 3 and parts[0] in ("phases", "walls"):
            items = data.get(parts[0], [])
            sel = parts[1]
            idx = None
            if sel.isdigit():
                idx = int(sel)
            else:
                idx = next((i for i, ph in enumerate(items) if ph.get("name") == sel), None)
            if idx is None or idx >= len(items):
                raise ConfigError(f"{key.strip()}: no {parts[0][:-1]} {sel!r} in the scenario")
            apply_set(items[idx], ".".join(parts[2:]) + "=" + val)
        else:
            apply_set(data, ".".join(parts) + "=" + val)
    return _build_scenario(data)


def load_flight(config_path, sets, scenario: str):
    """(Config, Scenario) of a flight: the config file, the ``--set``
    overrides (``scenario.*`` keys address the scenario) and the scenario.
    A config override always wins over the scenario's own ``[config]`` table
    (it is written into that table too), so no ``--set`` is silently lost."""
    sets = list(sets or ())
    for s in sets:
        if "=" not in s:
            raise ConfigError(f"--set {s!r}: expected KEY=VALUE")
    cfg_sets = [s for s in sets if not s.strip().startswith("scenario.")]
    sc_sets = [s for s in sets if s.strip().startswith("scenario.")]
    cfg = load_config(config_path, cfg_sets)
    sc = load_scenario(scenario, sc_sets)
    if cfg_sets and sc.config:
        table = copy.deepcopy(sc.config)
        for s in cfg_sets:
            apply_set(table, s)
        sc = dataclasses.replace(sc, config=table)
    eff = effective_config(cfg, sc)    # the merged table is validated now, before anything flies
    excitation_windows(sc, eff.mission)  # and the tare manoeuvre against the phases it flies in
    return cfg, sc


def effective_config(cfg, sc: Scenario):
    """The scenario's [config] table applies on top of the user's config."""
    if not sc.config:
        return cfg
    return config_from_dict(deep_merge(to_dict(cfg), sc.config))


class Mission:
    """Scenario + time -> REFERENCE record for the controller (called once per
    control period: per-phase constants are precomputed)."""

    def __init__(self, sc: Scenario, mcfg: MissionConfig | None = None, tool_offset_m=None):
        self.sc = sc
        self.phases = sc.phases
        self.t0 = [p.t0_s for p in sc.phases]
        self.pos = [np.asarray(p.command_position_m, float) for p in sc.phases]
        self.excitation = excitation_windows(sc, mcfg if mcfg is not None else MissionConfig())
        # the tare manoeuvre turns the body about its centre, not about the
        # tool (about the tool the centre swings 0.35 m x the angle)
        self.r_tip = np.asarray(VehicleConfig().tool_offset_m if tool_offset_m is None else tool_offset_m, float)
        self.rot = [euler_to_rot(*np.radians(p.command_rpy_deg)) for p in sc.phases]
        self.dirs = [np.asarray(p.direction, float) / np.linalg.norm(p.direction) for p in sc.phases]
        self.ref = new_record(REFERENCE)
        self._pos = np.zeros(3)
        self.phase = 0                      # the phase of the last reference asked for
        # per phase: the record of its constant part (what a phase without a
        # ramp, a tare manoeuvre or a varying force asks all along), copied in
        # whole each period; the parts that vary are written over it
        self._constant = []
        self._force_varies = []
        for i, ph in enumerate(sc.phases):
            c = new_record(REFERENCE)
            c["command_position"] = self.pos[i]
            c["command_rotation"] = self.rot[i]
            c["force_cmd_N"] = ph.force_N if ph.tracking else 0.0
            c["direction"] = self.dirs[i]
            c["tracking"] = 1.0 if ph.tracking else 0.0
            c["tare"] = 1.0 if ph.tare else 0.0
            self._constant.append(c)
            self._force_varies.append(bool(ph.tracking and (ph.force_steps_N or (ph.force_amp_N and ph.force_freq_hz))))

    def phase_index(self, t: float) -> int:
        return max(0, bisect.bisect_right(self.t0, t) - 1)

    def force(self, i: int, t: float) -> float:
        ph = self.phases[i]
        tr = t - ph.t0_s
        if ph.force_steps_N:
            f = ph.force_N
            for ts, fs in ph.force_steps_N:
                if tr >= ts:
                    f = fs
            return float(f)
        f = ph.force_N
        if ph.force_amp_N and ph.force_freq_hz:
            f += ph.force_amp_N * math.sin(2 * math.pi * ph.force_freq_hz * tr)
        return f

    def reference(self, t: float, out=None):
        """The REFERENCE record at flight time t, written into ``out`` (default:
        this mission's own record, overwritten by the next call); ``phase``
        is then the phase of t."""
        i = self.phase = self.phase_index(t)
        ph = self.phases[i]
        r = self.ref if out is None else out
        if isinstance(r, np.ndarray):
            assign_record(r, self._constant[i])
        else:                               # a row of a record array (numpy.void): field by field
            for name in REFERENCE.names:
                r[name] = self._constant[i][name]
        in_ramp = ph.ramp_s > 0 and i > 0 and t - ph.t0_s < ph.ramp_s
        if in_ramp:
            s = (t - ph.t0_s) / ph.ramp_s
            p0, p1 = self.pos[i - 1], self.pos[i]
            r["command_position"] = p0 + s * (p1 - p0)
        ex = self.excitation[i]
        if ex is not None and not in_ramp:
            d = excitation_offset(ex, t - ph.t0_s)
            r["command_position"] = self.pos[i] + d[:3]
            if d[3] or d[4] or d[5]:
                Rd = euler_to_rot(d[3], d[4], d[5])
                r["command_rotation"] = self.rot[i] @ Rd
                r["command_position"] = r["command_position"] + self.rot[i] @ (Rd @ self.r_tip - self.r_tip)
        if self._force_varies[i]:
            r["force_cmd_N"] = self.force(i, t)
        return r


def excitation_windows(sc: Scenario, mcfg: MissionConfig) -> list:
    """Per phase, None or the tare manoeuvre it flies: (t_start_rel_s,
    period_s, cycles, [(axis, amplitude_m), ...]).  Checked here (one line,
    names the phase): the manoeuvre needs a free tool and must end before
    the next phase starts."""
    out = []
    axes = ([(k, float(a)) for k, a in enumerate(mcfg.tare_excitation_amplitude_m) if a > 0.0]
            + [(3 + k, math.radians(a)) for k, a in enumerate(mcfg.tare_excitation_amplitude_deg) if a > 0.0])
    for i, ph in enumerate(sc.phases):
        if not (ph.excite and mcfg.tare_excitation and axes):
            out.append(None)
            continue
        if not ph.tare:
            raise ConfigError(f"scenario.phases[{i}].excite: the tare manoeuvre needs a free tool (tare = true)")
        start = ph.ramp_s if i > 0 else 0.0
        period = 1.0 / mcfg.tare_excitation_frequency_hz
        dur = len(axes) * mcfg.tare_excitation_cycles * period
        end = sc.phases[i + 1].t0_s if i + 1 < len(sc.phases) else sc.duration_s
        if ph.t0_s + start + dur > end + 1e-9:
            raise ConfigError(f"scenario.phases[{i}].excite: the tare manoeuvre ({dur:.2f} s from {ph.t0_s + start:.2f} s) "
                              f"does not end before {end:.2f} s (fewer cycles or axes, a higher frequency, or a longer phase)")
        out.append((start, period, mcfg.tare_excitation_cycles, axes))
    return out


def excitation_offset(ex, t_rel: float) -> np.ndarray:
    """The command frame's displacement of tare manoeuvre ``ex`` at ``t_rel``
    s into its phase, (dx, dy, dz) m NED and (roll, pitch, yaw) rad about
    C's own axes: each axis in turn, whole sine periods, zero before and
    after (C starts and ends at rest at the phase's pose)."""
    start, period, cycles, axes = ex
    d = np.zeros(6)
    u = t_rel - start
    if u < 0.0:
        return d
    per_axis = cycles * period
    j = int(u // per_axis)
    if j >= len(axes):
        return d
    k, a = axes[j]
    d[k] = a * math.sin(2.0 * math.pi * (u - j * per_axis) / period)
    return d
