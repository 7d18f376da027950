"""The one validated configuration of the stack: every tunable, with its unit.

A config is a tree of frozen dataclasses.  Each leaf declares its unit and
meaning in ``field(metadata=...)``; ``load_config`` reads TOML on top of the
embedded defaults, applies ``--set section.key=value`` overrides and
validates everything, raising :class:`ConfigError` with a one-line message
that names the offending key.  The field name carries the unit suffix
(``_N``, ``_m``, ``_s``, ``_hz`` ...) so a TOML file reads unambiguously.
"""
from __future__ import annotations

import copy
import dataclasses
import functools
import math
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np


from .errors import ConfigError  # noqa: E402,F401 - re-exported: config is where it is raised


def _f(default, unit: str, doc: str, check=None):
    return field(default=default, metadata={"unit": unit, "doc": doc, "check": check})


def _fl(default, unit: str, doc: str, check=None):
    return field(default_factory=lambda: list(default), metadata={"unit": unit, "doc": doc, "check": check})


def positive(v):
    return None if v > 0 else "must be > 0"


def non_negative(v):
    return None if v >= 0 else "must be >= 0"


def fraction_0_1(v):
    return None if 0 < v <= 1 else "must be in (0, 1]"


def all_positive(v):
    return None if all(x > 0 for x in v) else "every entry must be > 0"


def all_non_negative(v):
    return None if all(x >= 0 for x in v) else "every entry must be >= 0"


def length(n):
    def chk(v):
        return None if len(v) == n else f"needs {n} values, got {len(v)}"
    return chk


def both(*checks):
    def chk(v):
        for c in checks:
            msg = c(v)
            if msg:
                return msg
        return None
    return chk


def zenoh_endpoints(v):
    from .argtypes import ENDPOINT_FORM
    bad = [e for e in v if not isinstance(e, str) or not ENDPOINT_FORM.match(e)]
    return f"{bad[0]!r} is not a zenoh endpoint <protocol>/<address> (e.g. tcp/127.0.0.1:7447)" if bad else None


def one_of(*choices):
    def chk(v):
        return None if v in choices else f"must be one of {', '.join(map(repr, choices))}"
    return chk


def spd_matrix(v):
    """A stiffness: 3 values (diagonal) or 9 (row-major), symmetric positive definite."""
    if len(v) not in (3, 9):
        return "needs 3 values (diagonal) or 9 (row-major 3x3)"
    K = np.diag(v) if len(v) == 3 else np.asarray(v, float).reshape(3, 3)
    if not np.allclose(K, K.T, atol=1e-12):
        return "must be symmetric"
    if np.min(np.linalg.eigvalsh(K)) <= 0:
        return "must be positive definite"
    return None


def as_matrix(v) -> np.ndarray:
    return np.diag(np.asarray(v, float)) if len(v) == 3 else np.asarray(v, float).reshape(3, 3)


@dataclass(frozen=True)
class VehicleConfig:
    mass_kg: float = _f(1.6, "kg", "vehicle mass (paper)", positive)
    inertia_kg_m2: list = _fl([0.02, 0.02, 0.04], "kg m^2", "principal inertia about FRD x, y, z", both(length(3), all_positive))
    tilt_deg: float = _f(47.0, "deg", "rotor tilt alpha*, alternating sign (paper)", lambda v: None if 0 <= v < 90 else "must be in [0, 90)")
    arm_length_m: float = _f(0.3, "m", "distance from the central axis to each rotor", positive)
    drag_ratio_m: float = _f(0.01, "m", "drag torque / thrust, gamma", non_negative)
    spin: list = _fl([1, -1, 1, -1, 1, -1], "1", "rotor spin direction sigma_i", both(length(6), lambda v: None if all(x in (1, -1) for x in v) else "entries must be 1 or -1"))
    rotor_max_thrust_N: float = _f(16.0, "N", "maximum thrust per rotor (paper)", positive)
    rotor_min_thrust_N: float = _f(0.0, "N", "minimum thrust per rotor (no reversing)", non_negative)
    thrust_curve_k: float = _f(0.5, "1", "thrust curve: T/T_max = (1-k) u + k u^2 for command u in [0, 1]", lambda v: None if 0 <= v <= 1 else "must be in [0, 1]")
    motor_time_constant_s: float = _f(0.03, "s", "first-order rotor thrust lag", non_negative)
    tool_offset_m: list = _fl([0.35, 0.0, 0.0], "m", "end-effector position in FRD body frame", length(3))
    gravity_m_s2: float = _f(9.81, "m/s^2", "gravity", positive)


# The fused-state age the stack flies with (offboard/control/README.md,
# "Latency"), with the model (Smith) prediction: paper-experiment (100 Hz)
# tracks <= 0.3 N RMS, passive on every interval, up to 30 ms (40 ms fails);
# paper-sim (250 Hz) tracks <= 0.32 N up to 24 ms (28 ms: 0.57 N).  The
# ceiling of link.max_state_latency_s (the measured age the app accepts) and
# of controller.state_latency_s; the default envelope holds at both rates.
MAX_STATE_LATENCY_S = 0.030
DEFAULT_STATE_LATENCY_ENVELOPE_S = 0.025


def _rotor_index(v):
    return None if 0 <= v <= 6 else "must be 0 (none) or a rotor number 1..6"


@dataclass(frozen=True)
class PlantConfig(VehicleConfig):
    """The TRUE vehicle of a simulation (a scenario's ``[plant]`` table): every
    vehicle key, where it differs from the controller's model, plus the faults
    of a real airframe that the model does not have at all.  Defaults are the
    fault-free vehicle."""
    com_offset_m: list = _fl([0.0, 0.0, 0.0], "m", "centre of mass relative to the geometric centre (the rotors' and the tracked frame's origin), FRD; inertia_kg_m2 is about the true CoM", length(3))
    rotor_thrust_factors: list = _fl([1.0] * 6, "1", "thrust (and drag torque) per command of rotors 1..6, relative to the thrust curve (a +-10 % spread: 0.9..1.1)", both(length(6), lambda v: None if all(0 < x <= 2 for x in v) else "every entry must be in (0, 2]"))
    weak_rotor: int = _f(0, "", "rotor number 1..6 that delivers only weak_rotor_factor of its thrust (0: none)", _rotor_index)
    weak_rotor_factor: float = _f(1.0, "1", "thrust of the weak rotor relative to its rotor_thrust_factors entry (0.8: 80 %)", lambda v: None if 0 < v <= 1 else "must be in (0, 1]")
    battery_sag_per_min: float = _f(0.0, "1/min", "battery sag: thrust per command falls linearly by this fraction per minute of flight (0.1: 90 % after one minute; clamped at 0)", lambda v: None if 0 <= v <= 1 else "must be in [0, 1]")
    wind_m_s: list = _fl([0.0, 0.0, 0.0], "m/s", "steady wind velocity, NED (blows towards +x for [1, 0, 0])", length(3))
    drag_coefficient_N_s2_m2: float = _f(0.0, "N s^2/m^2", "air drag on the body, f = c |u - v| (u - v) with u the air velocity and v the vehicle's (c = rho C_D A / 2: ~0.03-0.1 for a 1.6 kg hexarotor; 0: no air)", non_negative)
    gust_std_m_s: float = _f(0.0, "m/s", "gusts: standard deviation of each NED component of the air velocity added to the wind", non_negative)
    gust_period_s: float = _f(4.0, "s", "period of the slowest gust component (four incommensurate components down to period / 7.3, amplitude ~ period^(5/6))", positive)
    gust_seed: int = _f(0, "", "seed of the gust phases (the gust is a fixed function of time per seed)", lambda v: None if v >= 0 else "must be >= 0")


def validate_plant(p: PlantConfig, prefix: str = "scenario.plant.") -> PlantConfig:
    """Cross-field checks of a true vehicle (one line, names the key)."""
    if (any(p.wind_m_s) or p.gust_std_m_s > 0) and p.drag_coefficient_N_s2_m2 <= 0:
        raise ConfigError(f"{prefix}drag_coefficient_N_s2_m2 = {p.drag_coefficient_N_s2_m2}: wind and gusts act "
                          "only through drag, set it > 0 (~0.05)")
    return p


@dataclass(frozen=True)
class ControllerConfig:
    rate_hz: float = _f(250.0, "Hz", "control rate (the paper's experiment ran at 100 Hz); below 100 Hz the sampled loop is not passive (50 Hz: 1.7 mJ generated in paper-sim) and 25 Hz flips the vehicle", lambda v: None if 100 <= v <= 2000 else "must be in [100, 2000] (below 100 Hz the sampled loop is measured non-passive)")
    stiffness_translational_N_m: list = _fl([15.0, 15.0, 30.0], "N/m", "K_t, spring between E and C, in C", spd_matrix)
    stiffness_rotational_Nm_rad: list = _fl([4.0, 4.0, 4.0], "N m/rad", "K_R (the paper's orientational stiffness; G_o = 1/2 tr(K_R) I - K_R)", spd_matrix)
    damping_translational_Ns_m: list = _fl([10.0, 10.0, 10.0], "N s/m", "K_d linear part, body frame", both(length(3), all_positive))
    damping_rotational_Nms_rad: list = _fl([0.5, 0.5, 0.5], "N m s/rad", "K_d angular part, body frame", both(length(3), all_positive))
    observer_gain_1_s: list = _fl([30.0] * 6, "1/s", "K_o per wrench component (tau, f); time constant 1/K_o", both(length(6), all_positive))
    state_latency_s: float = _f(0.0, "s", "known age of the fused state; the controller predicts it forward by this much (the stated envelope: <= MAX_STATE_LATENCY_S)", lambda v: None if 0 <= v <= MAX_STATE_LATENCY_S else f"outside the stack's latency envelope [0, {MAX_STATE_LATENCY_S * 1e3:.0f} ms]: beyond it the attitude loop loses its phase margin even predicted (paper-experiment fails at 40 ms)")
    latency_source: str = _f("measured", "", "the age the prediction uses in the app: 'measured' (the state clock's median age, fed each time it updates, at most link.max_state_latency_s) or 'config' (state_latency_s; the in-process simulation always uses state_latency_s)", one_of("measured", "config"))
    latency_prediction: str = _f("model", "", "how the state's age is predicted away: 'model' (the rigid body driven by the wrenches delivered since the sample: a Smith predictor) or 'twist' (the measured twist held constant)", one_of("model", "twist"))
    model_learning_time_constant_s: float = _f(1.0, "s", "in phases marked tare = true (tool free) the model error the estimate shows (mass, CoM offset, rotor spread, battery sag, steady wind) is learnt with this time constant into the observer's model and the gravity compensation (through the tank port), frozen elsewhere; 0: off", non_negative)
    model_learning_max_force_N: float = _f(4.0, "N", "bound of the learnt force (~25 % of the weight); a larger residual is a contact, not a model error: learning pauses", positive)
    model_learning_max_torque_Nm: float = _f(0.6, "N m", "bound of the learnt torque (a 2 cm CoM offset is ~0.3 N m)", positive)
    thrust_scale_time_constant_s: float = _f(2.0, "s", "while tracking a contact (after a free-flight learning), the rotors' thrust scale is learnt with this time constant from the estimated moment about the tool tip (a point contact exerts none) and divided out of the commands: one common factor (the battery) after the free-flight identification, each rotor's scale without it; 0: off", non_negative)
    thrust_scale_identification_ridge_N2: float = _f(1.0, "N^2", "at the end of the free phases (tare = true) each rotor's thrust scale and a constant model-error wrench are solved by least squares from the learning window (residual = M diag(lambda) (1 - s) + c); this ridge per sample keeps the scales at 1 along directions the flight did not excite (a common scale is a mass error: left to W_l); 0: off", non_negative)
    thrust_scale_common_gain: float = _f(1.0, "1", "after the free-flight identification, the in-contact learning corrects only a common scale (the battery), at this fraction of thrust_scale_time_constant_s's rate; 0: the identified sag model alone", non_negative)
    thrust_scale_identification_drag: bool = _f(False, "", "the free-flight identification also fits a drag force linear in the body velocity (a headwind during the climb and approach): keeps a 6 m/s headwind at 0.29 N RMS instead of 0.40 N, but with every target fault at once costs 0.29-0.38 -> 0.37-0.58 N (the approach's velocity and its excitation go together)")
    thrust_scale_identification_common_ridge: float = _f(0.001, "1", "the identification's ridge along the common direction of the scales, as a fraction of the ridge on every other direction: a mass error is a common scale on the rotors' force to the free-flight data (m a = s F), so a common direction held near 1 by the ridge pushed it into a per-rotor pattern that loads in contact (rotors 2, 3, 5, 6: a heavier vehicle overshot); small but > 0 keeps the fit definite when the total thrust never varies; 1: a plain ridge", fraction_0_1)
    battery_sag_identification: bool = _f(True, "", "the free-flight identification also fits a battery sag linear in the time since start (every scale falls by the same fraction per second), told from a mass error by its growth, and extrapolates it in contact; with the common direction free it is needed: a sag the fit lacks correlates with the approach's thrust pattern (rotors 3/6 read 3 % strong)")
    thrust_scale_common_from_yaw: bool = _f(False, "", "the identified scales' common level (a mass error to the force data) is read from the yaw torques when the free phases turned the vehicle (the tare manoeuvre's yaw, mission.tare_excitation_amplitude_deg): a yaw of the body moves rotors 1/3/5 against 2/4/6 and the yaw residual is the scales' mean error times that torque, which a mass error does not enter (the inertia is the reference); without enough yaw the median prior below holds")
    thrust_scale_common_from_inertia: bool = _f(False, "", "the free-flight identification fits, with the rotors' scales, a mass error (a free column on the force rows: to them a common scale is a mass error, m a = s F) and the CoM offset (its lever of the rotors' force, m alpha x c when the body turns about its centre), so that the scales' common level is read from the torque rows alone, whose reference is the inertia (the tare manoeuvre's yaw: J alpha = s tau); needs a yaw in the manoeuvre (mission.tare_excitation_amplitude_deg) and an inertia the model knows -- an inertia error is read as a common thrust gain; replaces the median prior and the yaw reading above when the free phases yawed enough (thrust_scale_yaw_excitation_min_Nm; else the median prior stays) and turns the in-contact common correction off (the tip moment weighs the rotors against the weight's lever: a mass error again). Off by default: measured, on the robustness sweep (inertia +-20 % unknown) 58 -> 15 of 60 <= 0.5 N; on the fault matrix (inertia known) hold-out feasible 63 -> 72 of 72 <= 0.4 N")
    thrust_scale_joint_ridge_N2: float = _f(0.01, "N^2", "with thrust_scale_common_from_inertia: the joint fit's ridge per sample on the rotors' scales (its own: the joint fit's regressors go through the observer's filter and it has a yaw to read; chosen on seed 1's extra spreads, draws 0-5 of mass +15 %: 0.003 / 0.01 / 0.03 / 0.1 / 0.3 -> 141 / 142 / 140 / 125 / 101 of 144 <= 0.4 N); the common direction keeps thrust_scale_identification_common_ridge x this", positive)
    thrust_scale_yaw_excitation_min_Nm: float = _f(0.3, "N m", "the least RMS variation of the rotors' yaw torque over the learning window for reading the common level from it (by the yaw reading or the joint fit, thrust_scale_common_from_inertia) (the tare manoeuvre's 15 deg at 2 Hz gives ~0.5; the climb and approach alone ~0.01)", positive)
    thrust_scale_median_prior: bool = _f(True, "", "the common level of the identified scales (which free flight cannot tell from a mass error) puts the median rotor on the thrust curve; false: their mean")
    allocation_weights: list = _fl([10.0, 10.0, 10.0, 1.0, 1.0, 3.0], "1", "priority when rotors saturate: tau_x,y,z, f_x,y,z (FRD)", both(length(6), all_positive))


@dataclass(frozen=True)
class TrackingConfig:
    kp: float = _f(0.2, "1", "K_p,w of eq. (22) on the normal force", non_negative)
    ki_1_s: float = _f(4.0, "1/s", "K_i,w of eq. (22)", non_negative)
    feedforward: bool = _f(True, "", "add the commanded force to the PI output (inside the tank port)")
    max_force_N: float = _f(30.0, "N", "limit of the tracking force", positive)
    integrator_limit_N: float = _f(20.0, "N", "anti-windup clamp of the integrator output", positive)
    force_slew_N_s: float = _f(20.0, "N/s", "the force command moves at most this fast (bumpless from the estimate when tracking engages)", positive)
    rotor_headroom: float = _f(0.05, "1", "share of each rotor's thrust range the tracking wrench may not use (kept for the impedance law)", lambda v: None if 0 <= v < 0.5 else "must be in [0, 0.5)")
    tare_time_constant_s: float = _f(1.0, "s", "in phases marked tare = true (tool free, vehicle at rest) the estimate's bias is learnt with this time constant and removed", positive)
    max_push_speed_m_s: float = _f(0.3, "m/s", "moving faster than this along the pushing direction means the contact is lost", positive)
    contact_drop_rate_N_s: float = _f(100.0, "N/s", "the estimated normal force falling faster than this means the surface went away", positive)
    contact_supervisor: bool = _f(True, "", "contact supervisor: pause tracking when the estimate shows the contact gone (below contact_threshold_N, falling faster than contact_drop_rate_N_s, or moving faster than max_push_speed_m_s along the push); off: only the tank bounds what the tracking port delivers")
    contact_threshold_N: float = _f(0.3, "N", "estimated normal force below which tracking pauses (contact lost); resumes above twice it", positive)


@dataclass(frozen=True)
class TankConfig:
    enabled: bool = _f(True, "", "energy tank on (off reproduces the paper's Fig. 4a)")
    topology: str = _f("wrench-only", "", "which ports go through the tank: 'wrench-only' (observer outside) or 'paper' (tracking and observer, as published)", one_of("wrench-only", "paper"))
    initial_J: float = _f(100.0, "J", "E_t at start (paper's experiment)", positive)
    min_J: float = _f(5.0, "J", "E^-: below it the tank detaches the ports", positive)
    max_J: float = _f(150.0, "J", "E^+: the energy budget, no filling above", positive)
    hysteresis_J: float = _f(0.5, "J", "alpha re-opens only above E^- + this", non_negative)
    eta1: float = _f(0.5, "1", "eta_1: share of the damper's dissipation routed to the tank; above 0.85 the rotors' lag makes the booked dissipation exceed the real one (0.9 at 100 Hz, 0.98 at 250 Hz measured non-passive in paper-sim)", lambda v: None if 0 < v <= 0.85 else "must be in (0, 0.85] (above, the rotors' lag makes the damper credit more than it dissipates: measured non-passive)")
    eta2: float = _f(1.0, "1", "eta_2: share of the observer's dissipation routed to the tank (paper topology)", lambda v: None if 0 < v <= 1 else "must be in (0, 1]")
    safety_factor: float = _f(2.0, "1", "predictive gate: the tank must hold this many times the next period's expected draw", lambda v: None if v >= 1 else "must be >= 1")
    booking_time_constant_s: float = _f(0.3, "s", "the tank port is booked with the fused twist, pulled towards the fused pose with this time constant (noise-robust and drift-free)", positive)
    reference_moves_through_tank: bool = _f(True, "", "moving the command frame is paid by the tank (held when it cannot pay)")


@dataclass(frozen=True)
class SensorConfig:
    enabled: bool = _f(False, "", "fused-state errors on (off: perfect state)")
    pos_noise_m: float = _f(0.002, "m", "position error std", non_negative)
    vel_noise_m_s: float = _f(0.004, "m/s", "velocity error std", non_negative)
    att_noise_rad: float = _f(0.002, "rad", "attitude error std", non_negative)
    gyro_noise_rad_s: float = _f(0.004, "rad/s", "angular rate error std", non_negative)
    correlation_time_s: float = _f(0.05, "s", "errors are first-order Gauss-Markov (a fused estimate is filtered)", positive)
    pos_bias_m: list = _fl([0.0, 0.0, 0.0], "m", "constant position bias, NED", length(3))
    latency_s: float = _f(0.0, "s", "age of the state when the controller reads it (the model delays by whole control periods: rounded to the nearest)", non_negative)
    rate_hz: float = _f(0.0, "Hz", "fused-state stream rate (0: every control period); between updates the last estimate is held", non_negative)
    latency_growth_s_per_s: float = _f(0.0, "s/s", "latency fault: from latency_growth_start_s the state's age grows this fast (periods without a fresh sample send nothing, as PX4); 0: off", lambda v: None if 0 <= v <= 0.5 else "must be in [0, 0.5]")
    latency_growth_start_s: float = _f(0.0, "s", "flight time (from the sensor's first sample) at which the latency starts to grow", non_negative)
    latency_growth_max_s: float = _f(0.1, "s", "the latency grows by at most this much", lambda v: None if 0 <= v <= 1.0 else "must be in [0, 1]")


@dataclass(frozen=True)
class SimConfig:
    physics_rate_hz: float = _f(1000.0, "Hz", "rigid-body integration rate (>= 1 kHz)", lambda v: None if v >= 1000 else "must be >= 1000")
    seed: int = _f(0, "", "random seed (sensor noise, sweeps)")
    ground_stiffness_N_m: float = _f(3000.0, "N/m", "ground plane stiffness (per contact point)", positive)
    ground_damping_Ns_m: float = _f(60.0, "N s/m", "ground plane damping", non_negative)
    ground_friction: float = _f(0.6, "1", "ground Coulomb friction", non_negative)


@dataclass(frozen=True)
class LogConfig:
    enabled: bool = _f(True, "", "write a ULog flight log")
    dir: str = _f("logs", "", "folder for flight logs")
    tlog: bool = _f(False, "", "also record the raw MAVLink link as .tlog")
    saturation_gap_s: float = _f(0.05, "s", "rotors unsaturated this long end a saturation episode in the log's events", positive)
    px4_topics_hz: float = _f(50.0, "Hz", "rate of the PX4-standard topics in the log (vehicle_attitude...); at most the control rate", positive)


@dataclass(frozen=True)
class TelemetryConfig:
    enabled: bool = _f(True, "", "publish telemetry over zenoh")
    vehicle_id: str = _f("hexa1", "", "key prefix hexa/<vehicle_id>/...")
    mode: str = _f("peer", "", "zenoh mode", one_of("peer", "client"))
    listen: list = _fl(["tcp/127.0.0.1:7447"], "", "zenoh listen endpoints", zenoh_endpoints)
    connect: list = _fl([], "", "zenoh endpoints to connect to (a router in client mode)", zenoh_endpoints)
    multicast_scouting: bool = _f(False, "", "zenoh multicast scouting")
    max_rate_hz: float = _f(50.0, "Hz", "per-topic publish rate limit", positive)


@dataclass(frozen=True)
class LinkConfig:
    offboard_timeout_s: float = _f(0.5, "s", "COM_OF_LOSS_T: setpoint loss before the autopilot takes over", positive)
    state_timeout_periods: int = _f(10, "periods", "state older than this many control periods stops the commands", lambda v: None if v >= 1 else "must be >= 1")
    stream_rate_hz: float = _f(0.0, "Hz", "ODOMETRY rate to request (0: the control rate)", non_negative)
    max_state_age_s: float = _f(0.02, "s", "a state that reached this host longer ago is never commanded from (the command is skipped, counted late)", positive)
    stall_timeout_s: float = _f(0.25, "s", "no command sent for this long (wall clock: the vehicle flies on a held command) stops the commands; above this VM's scheduler stalls, below COM_OF_LOSS_T", positive)
    preflight_states: int = _f(20, "states", "fused states whose time_usec spacing (the autopilot's clock) measures the state rate before arming", lambda v: None if v >= 6 else "must be >= 6")
    command_retry_s: float = _f(0.15, "s", "OFFBOARD/ARM retried this often until acknowledged (faster than COM_OF_LOSS_T)", positive)
    max_state_latency_s: float = _f(DEFAULT_STATE_LATENCY_ENVELOPE_S, "s", "the stack's latency envelope: a measured fused-state age (autopilot now minus sample time, median over state_clock_window_s) beyond it refuses the arm (exit 2) or, in flight, hands the vehicle to the autopilot's failsafe", lambda v: None if 0 < v <= MAX_STATE_LATENCY_S else f"must be in (0, {MAX_STATE_LATENCY_S * 1e3:.0f} ms]: beyond it the attitude loop loses its phase margin even predicted (paper-experiment fails at 40 ms)")
    max_state_jitter_s: float = _f(0.004, "s", "envelope of the age's spread (half the 16-84 % range of the age samples, ~1 std) over state_clock_window_s: beyond it the arm is refused (in flight it is logged; stalls are the watchdog's)", positive)
    state_clock_window_s: float = _f(0.5, "s", "the state's age and jitter are judged over this much of the latest samples", lambda v: None if 0.05 <= v <= 10 else "must be in [0.05, 10]")
    timesync_rate_hz: float = _f(20.0, "Hz", "MAVLink TIMESYNC requests (the autopilot's clock, for the state's age)", lambda v: None if 1 <= v <= 200 else "must be in [1, 200]")
    signing_key: str = _f("", "", "path of a MAVLink 2 signing key file (32 bytes or hex); empty: unsigned")


@dataclass(frozen=True)
class SafetyConfig:
    """When the flight stack declares a loss of control (offboard/safety.py)."""
    max_tilt_deg: float = _f(75.0, "deg", "body down axis vs gravity beyond which control is lost",
                             lambda v: None if 10.0 <= v <= 180.0 else "must be in [10, 180]")
    max_all_saturated_s: float = _f(1.0, "s", "all six rotors at a thrust limit for longer than this: control is lost", positive)
    geofence_m: float = _f(3.0, "m", "distance outside the box of the scenario's command and initial positions that means lost", positive)


@dataclass(frozen=True)
class Px4ZenohConfig:
    """PX4 v1.17+ over its zenoh bridge (offboard/px4_zenoh/README.md)."""
    domain_id: int = _f(0, "", "ZENOH_DOMAIN_ID of the PX4 (key prefix <domain>/fmu/...)", lambda v: None if 0 <= v <= 232 else "must be in 0..232")
    mode: str = _f("client", "", "zenoh mode of the app: client (to a router or the plant) or peer", one_of("peer", "client"))
    offboard_mode_rate_hz: float = _f(10.0, "Hz", "offboard_control_mode rate, in state time (PX4 needs >= 2 Hz)", lambda v: None if v >= 2 else "must be >= 2 (PX4's offboard rule)")
    listen: list = _fl(["tcp/127.0.0.1:7447"], "", "endpoints the plant listens on (hexa plant --bridge zenoh)")
    px4_release: str = _f("main-8765275b", "", "PX4 release whose message definitions the plant speaks "
                          "(the app decodes every known one)", one_of("main-8765275b", "v1.17", "v1.18"))


@dataclass(frozen=True)
class MissionConfig:
    tare_excitation: bool = _f(True, "", "fly the tare manoeuvre in the phases that ask for it (scenario phase key excite = true; paper-experiment: the climb's hold, 5-7 s): after the phase's ramp the command frame C moves sinusoidally along each axis with a non-zero amplitude in turn, then turns about each rotation axis with one (about the body's centre), so that the free-flight identification sees the rotors' thrusts vary; a command-frame move, booked by the tank like every other (paper-experiment: 0.29 J); false: the phase holds still. Measured (offboard/control/README.md): fault matrix tuning 72/72 feasible kept, hold-out 59 -> 63/72; what it cannot show is a common thrust gain (m a = s F)")
    tare_excitation_amplitude_m: list = _fl([0.15, 0.15, 0.0], "m", "amplitude of the command frame's sinusoidal displacement along NED x, y, z (each axis with a non-zero one flies in turn); the impedance is soft (K_t 15 N/m), so the force it asks of the rotors is ~K_t x this: 15 cm ~2 N", both(length(3), all_non_negative))
    tare_excitation_amplitude_deg: list = _fl([0.0, 0.0, 0.0], "deg", "amplitude of the command frame's sinusoidal rotation about its own roll, pitch, yaw axes (each axis with a non-zero one flies in turn, after the displacements); the body turns about its geometric centre, not about the tool (about the tool the centre would swing 0.35 m x the angle). 15 deg of yaw at 2 Hz asks ~1 N m of the rotors: what controller.thrust_scale_common_from_yaw reads", both(length(3), all_non_negative))
    tare_excitation_frequency_hz: float = _f(1.0, "Hz", "frequency of the sinusoid; the observer's 1/K_o lag shrinks what a reading of it sees by 1/(1 + (2 pi f / K_o)^2) (12 % at 2 Hz), which the yaw reading filters away", lambda v: None if 0.1 <= v <= 3.0 else "must be in [0.1, 3] Hz")
    tare_excitation_cycles: float = _f(1.0, "1", "whole periods flown along each axis (duration: axes x cycles / frequency; checked against the phase it flies in)", lambda v: None if v >= 1 and float(v).is_integer() else "must be a whole number >= 1 (C returns to rest)")


@dataclass(frozen=True)
class Config:
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    tank: TankConfig = field(default_factory=TankConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    link: LinkConfig = field(default_factory=LinkConfig)
    log: LogConfig = field(default_factory=LogConfig)
    telemetry: TelemetryConfig = field(default_factory=TelemetryConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    mission: MissionConfig = field(default_factory=MissionConfig)
    px4_zenoh: Px4ZenohConfig = field(default_factory=Px4ZenohConfig)


# ---------------------------------------------------------------------------
# generic tree handling (also used by scenarios)

def _is_dc(t) -> bool:
    return isinstance(t, type) and dataclasses.is_dataclass(t)


def _coerce(key: str, value: Any, default: Any):
    """Coerce a TOML/CLI value to the type of the default, or fail naming key."""
    if isinstance(default, bool):
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{key}: expected true or false, got {value!r}")
    if isinstance(default, int) and not isinstance(default, bool):
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise ConfigError(f"{key}: expected an integer, got {value!r}")
    if isinstance(default, float):
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            v = float(value)
            if not math.isfinite(v):
                raise ConfigError(f"{key}: must be finite, got {value!r}")
            return v
        raise ConfigError(f"{key}: expected a number, got {value!r}")
    if isinstance(default, str):
        if isinstance(value, str):
            return value
        raise ConfigError(f"{key}: expected a string, got {value!r}")
    if isinstance(default, list):
        if not isinstance(value, list):
            raise ConfigError(f"{key}: expected a list, got {value!r}")
        proto = default[0] if default else None
        out = []
        for i, x in enumerate(value):
            if proto is None:
                out.append(x)
            else:
                out.append(_coerce(f"{key}[{i}]", x, proto))
        return out
    return value


@functools.lru_cache(maxsize=None)
def _hints(cls) -> dict:
    """Resolved field types of a config dataclass (resolving them is slow)."""
    return typing.get_type_hints(cls)


@functools.lru_cache(maxsize=None)
def _plan(cls) -> tuple:
    """Per field of a config dataclass, what :func:`build` needs: (name, the
    field, its resolved type if a nested dataclass else None, its check);
    and the set of the names.
    Resolving hints and reading metadata once per class (a sweep builds a
    config per run)."""
    out = []
    for f in dataclasses.fields(cls):
        ftype = f.type if not isinstance(f.type, str) else _hints(cls)[f.name]
        out.append((f.name, f, ftype if _is_dc(ftype) else None, f.metadata.get("check")))
    return tuple(out), frozenset(p[0] for p in out)


def build(cls, data: dict | None, prefix: str = ""):
    """Build dataclass ``cls`` from a mapping, rejecting unknown keys."""
    data = data or {}
    kwargs = {}
    plan, names = _plan(cls)
    for key in data:
        if key not in names:
            near = [p[0] for p in plan if p[0].split("_")[0] == str(key).split("_")[0]]
            hint = f" (did you mean {near[0]!r}?)" if near else ""
            raise ConfigError(f"{prefix}{key}: unknown key{hint}")
    for name, f, sub_cls, chk in plan:
        key = f"{prefix}{name}"
        if sub_cls is not None:
            sub = data.get(name, {})
            if not isinstance(sub, dict):
                raise ConfigError(f"{key}: expected a table")
            kwargs[name] = build(sub_cls, sub, key + ".")
            continue
        default = f.default if f.default is not dataclasses.MISSING else (
            f.default_factory() if f.default_factory is not dataclasses.MISSING else None)
        if name in data:
            v = _coerce(key, data[name], default) if default is not None else data[name]
        else:
            if default is None and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(f"{key}: missing")
            v = default
        if chk is not None:
            msg = chk(v)
            if msg:
                raise ConfigError(f"{key} = {v!r}: {msg}")
        kwargs[name] = v
    return cls(**kwargs)


_ATOMS = (str, int, float, bool, type(None))


def _plain(v):
    """``dataclasses.asdict``'s conversion of one value, without its deep
    copy of immutable leaves (the trees here hold numbers, strings, lists and
    tables; anything else is still deep-copied as asdict does)."""
    if isinstance(v, _ATOMS):
        return v
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {f.name: _plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
    if isinstance(v, list):
        return [_plain(x) for x in v]
    if isinstance(v, tuple) and not hasattr(v, "_fields"):
        return tuple(_plain(x) for x in v)
    if isinstance(v, dict):
        return {_plain(k): _plain(x) for k, x in v.items()}
    return dataclasses.asdict(v) if dataclasses.is_dataclass(v) else copy.deepcopy(v)


def to_dict(obj) -> dict:
    """The dataclass tree as plain tables (equal to ``dataclasses.asdict``)."""
    if not (dataclasses.is_dataclass(obj) and not isinstance(obj, type)):
        raise TypeError("to_dict() should be called on dataclass instances")
    return _plain(obj)


def flatten(d: dict, prefix: str = "") -> dict[str, Any]:
    """{'a': {'b': 1}} -> {'a.b': 1} (lists kept as values)."""
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def parse_value(text: str):
    """A --set value: TOML literal (number, bool, list, quoted string) or a bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_set(data: dict, assignment: str) -> None:
    """Apply one ``dotted.key=value`` override to a nested mapping in place."""
    if "=" not in assignment:
        raise ConfigError(f"--set {assignment!r}: expected KEY=VALUE")
    key, _, text = assignment.partition("=")
    key = key.strip()
    parts = key.split(".")
    if not all(parts):
        raise ConfigError(f"--set {assignment!r}: bad key")
    node = data
    for p in parts[:-1]:
        nxt = node.setdefault(p, {})
        if not isinstance(nxt, dict):
            raise ConfigError(f"{key}: {p} is not a table")
        node = nxt
    node[parts[-1]] = parse_value(text.strip())


def deep_merge(base: dict, extra: dict) -> dict:
    out = dict(base)
    for k, v in extra.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = v
    return out


def read_toml(path: str | Path) -> dict:
    p = Path(path)
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such file") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{p}: not valid TOML ({e})") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{p}: not a text file (expected TOML)") from None
    except IsADirectoryError:
        raise ConfigError(f"{p}: is a folder, expected a TOML file") from None
    except OSError as e:
        raise ConfigError(f"{p}: cannot read ({e.strerror})") from None


def validate(cfg: Config) -> Config:
    """Cross-field checks that a single key cannot express."""
    v, t = cfg.vehicle, cfg.tank
    hover = v.mass_kg * v.gravity_m_s2 / (6.0 * math.cos(math.radians(v.tilt_deg)))
    if v.rotor_max_thrust_N <= hover:
        raise ConfigError(f"vehicle.rotor_max_thrust_N = {v.rotor_max_thrust_N}: below the hover thrust per rotor ({hover:.2f} N)")
    if v.rotor_min_thrust_N >= hover:
        raise ConfigError(f"vehicle.rotor_min_thrust_N = {v.rotor_min_thrust_N}: at or above the hover thrust per rotor ({hover:.2f} N)")
    if not t.min_J < t.initial_J <= t.max_J:
        raise ConfigError(f"tank.initial_J = {t.initial_J}: must satisfy tank.min_J < initial_J <= tank.max_J ({t.min_J} .. {t.max_J})")
    lat, env = cfg.controller.state_latency_s, cfg.link.max_state_latency_s
    if lat > env:
        raise ConfigError(f"controller.state_latency_s = {lat}: outside the stack's latency envelope "
                          f"link.max_state_latency_s = {env * 1e3:.1f} ms (the app refuses such a state)")
    return cfg


def config_from_dict(data: dict) -> Config:
    return validate(build(Config, data))


def load_config(path: str | Path | None = None, sets: list[str] = (), base: dict | None = None) -> Config:
    data = dict(base or {})
    if path is not None:
        data = deep_merge(data, read_toml(path))
    for s in sets:
        apply_set(data, s)
    return config_from_dict(data)


def describe(cls=Config, prefix: str = "") -> list[tuple[str, Any, str, str]]:
    """(key, default, unit, doc) for every leaf: the reference table in the README."""
    rows = []
    for f in dataclasses.fields(cls):
        ftype = _hints(cls)[f.name]
        if _is_dc(ftype):
            rows += describe(ftype, f"{prefix}{f.name}.")
        else:
            d = f.default if f.default is not dataclasses.MISSING else f.default_factory()
            rows.append((prefix + f.name, d, f.metadata.get("unit", ""), f.metadata.get("doc", "")))
    return rows
