"""What a flight log holds: the ULog topics and where each field comes from.

One table serves the recorder (FlightRecord row -> ULog fields) and the
reader (ULog fields -> FlightRecord-like arrays), so the two cannot drift
apart.  Every column of the controller output (``O_*``), the reference
(``R_*``), the measured state ``x`` and the simulator truth (``TR_*``) is
mapped to exactly one field; ``tests/test_flight_logs.py`` checks that.

Types: what the summary or a bit-exact replay needs is ``double`` (time,
state, reference, commands, tank energy, force estimate, contact force,
storage, environment energy); the rest is ``float`` as in PX4 logs.
Frames and units are those of the controller: NED / FRD, wrenches
``(torque, force)`` in body FRD, N, N m, J.

Topics named ``sim_truth_*`` are the plant's truth, written only in
simulation; the controller never reads them.
"""
from __future__ import annotations

from dataclasses import dataclass

from offboard.control import controller as C
from sitl.world import TR_EENV, TR_FN, TR_HSPR, TR_KE, TR_LAM, TR_PENV, TR_POS, TR_QUAT, TR_SIZE, TR_STORAGE, TR_VEL, TR_W

#: version of this table; stored in every log as info ``hexa_log_format``
FORMAT_VERSION = 1

#: FlightRecord column blocks a field can come from
SOURCES = ("t", "phase", "x", "ref", "out", "truth")


@dataclass(frozen=True)
class Field:
    type: str          # ULog base type: "double", "float", "uint8_t"
    name: str          # ULog field name (arrays are type[count])
    src: str           # FlightRecord block, one of SOURCES
    col: int = 0       # first column in that block
    count: int = 1     # array length
    unit: str = ""
    doc: str = ""

    @property
    def ulog_type(self) -> str:
        return self.type if self.count == 1 else f"{self.type}[{self.count}]"

    def columns(self) -> range:
        return range(self.col, self.col + self.count)


@dataclass(frozen=True)
class TopicSpec:
    name: str
    doc: str
    fields: tuple
    truth: bool = False      # plant truth: simulation only

    def ulog_fields(self) -> list[tuple[str, str]]:
        return [(f.ulog_type, f.name) for f in self.fields]


def _wrench(prefix: str, col: int, what: str, typ: str = "float") -> tuple[Field, Field]:
    return (Field(typ, f"{prefix}_torque", "out", col, 3, "N m", f"{what}, torque, body FRD"),
            Field(typ, f"{prefix}_force", "out", col + 3, 3, "N", f"{what}, force, body FRD"))


# Doubles wherever the summary reads a column (it is recomputed from the log
# and must agree exactly): the physical port energy integrates the true
# state and rotor thrusts, the commanded and tracking wrenches and E1/D1.
ROW_TOPICS: tuple[TopicSpec, ...] = (
    TopicSpec("state", "the fused state the controller read (x)", (
        Field("double", "t_s", "t", 0, 1, "s", "flight time of the control period (timestamp in s, exact)"),
        Field("double", "position", "x", 0, 3, "m", "CoM position, NED"),
        Field("double", "q", "x", 3, 4, "1", "attitude quaternion w, x, y, z (body FRD -> NED)"),
        Field("double", "velocity", "x", 7, 3, "m/s", "CoM velocity, NED"),
        Field("double", "angular_velocity", "x", 10, 3, "rad/s", "angular velocity, body FRD"),
    )),
    TopicSpec("reference", "what the mission asked of the controller", (
        Field("uint8_t", "phase", "phase", 0, 1, "", "mission phase index (names in info 'phase_names')"),
        Field("uint8_t", "tracking", "ref", C.R_TRACK, 1, "", "1: wrench tracking on"),
        Field("uint8_t", "tare", "ref", C.R_TARE, 1, "", "1: tool free, the force estimate is being tared"),
        Field("double", "force_cmd_N", "ref", C.R_FCMD, 1, "N", "commanded normal force on the surface"),
        Field("double", "direction", "ref", C.R_DIR, 3, "1", "pushing direction into the surface, NED"),
        Field("double", "command_position", "ref", C.R_PC, 3, "m", "desired command frame C position, NED"),
        Field("double", "command_rotation", "ref", C.R_RC, 9, "1", "desired command frame C attitude, row-major"),
    )),
    TopicSpec("controller_wrench", "the impedance law (16), tracking (22) and eq. (27)", (
        *_wrench("command", C.O_WC, "commanded control wrench W_c, eq. (27)", "double"),
        *_wrench("spring", C.O_WSPR, "spring wrench on the body, eq. (16)"),
        *_wrench("damper", C.O_WDMP, "damper wrench, eq. (15)"),
        *_wrench("tracking", C.O_WTR, "wrench tracking, after the tank gate, eq. (38)", "double"),
        Field("float", "force_error_N", "out", C.O_FERR, 1, "N", "f_cmd - f_est"),
        Field("float", "integrator_N", "out", C.O_INTEG, 1, "N", "PI integrator output"),
        Field("float", "tracking_scale", "out", C.O_TRSCALE, 1, "1", "share of the tracking wrench the rotors could take (1: all)"),
        Field("double", "force_command_N", "out", C.O_FCMD, 1, "N", "force command in use after the slew limit"),
    )),
    TopicSpec("observer", "the momentum-based wrench observer (24)-(25)", (
        Field("float", "wrench_torque", "out", C.O_WHAT, 3, "N m", "estimated interaction wrench on the environment, torque, FRD"),
        Field("float", "wrench_force", "out", C.O_WHAT + 3, 3, "N", "estimated interaction wrench on the environment, force, FRD"),
        Field("double", "force_normal_N", "out", C.O_FEST, 1, "N", "estimated normal force on the surface"),
        Field("float", "h_obs", "out", C.O_HOBS, 1, "", "H_obs, eq. (29)"),
        Field("float", "d2_J", "out", C.O_D2, 1, "J", "observer dissipation over the last period (D2)"),
        Field("float", "port_energy_J", "out", C.O_E2, 1, "J", "energy the observer port drew from the tank (E2)"),
    )),
    TopicSpec("energy_tank", "the energy tank (34)-(37) and the controller storage", (
        Field("double", "energy_J", "out", C.O_ET, 1, "J", "tank energy E_t"),
        Field("uint8_t", "alpha", "out", C.O_ALPHA, 1, "", "alpha of eq. (36): 1 port open"),
        Field("uint8_t", "beta", "out", C.O_BETA, 1, "", "beta of eq. (35): 1 tank accepts energy"),
        Field("double", "d1_J", "out", C.O_D1, 1, "J", "damper dissipation over the last period (D1)"),
        Field("double", "port_energy_J", "out", C.O_E1, 1, "J", "energy the tracking port drew (E1, incl. saturation/lag residual)"),
        Field("float", "reference_move_J", "out", C.O_HREF, 1, "J", "energy paid for command-frame moves"),
        Field("uint8_t", "reference_held", "out", C.O_REFHELD, 1, "", "1: the tank could not pay a command-frame move"),
        Field("float", "h_cl_J", "out", C.O_HCL, 1, "J", "H_cl, eq. (17), measured state"),
        Field("float", "h_spr_J", "out", C.O_HSPR, 1, "J", "H_spr, eq. (12)"),
        Field("double", "unbooked_J", "out", C.O_UNBOOKED, 1, "J", "cumulative port energy the tank could not pay (0 unless rotors saturate at E-)"),
    )),
    TopicSpec("rotors", "allocation and what was sent to the rotors", (
        Field("float", "thrust_N", "out", C.O_LAM, 6, "N", "allocated rotor thrusts"),
        Field("double", "command", "out", C.O_CMD, 6, "1", "normalised rotor commands in [0, 1] (SET_ACTUATOR_CONTROL_TARGET)"),
        Field("uint8_t", "saturation", "out", C.O_SAT, 1, "", "bitmask of rotors held at a thrust limit (bit i: rotor i+1)"),
    )),
    TopicSpec("sim_truth_state", "SIMULATION TRUTH: the plant's true state", (
        Field("double", "position", "truth", TR_POS, 3, "m", "true CoM position, NED"),
        Field("double", "q", "truth", TR_QUAT, 4, "1", "true attitude w, x, y, z"),
        Field("double", "velocity", "truth", TR_VEL, 3, "m/s", "true velocity, NED"),
        Field("double", "angular_velocity", "truth", TR_W, 3, "rad/s", "true angular velocity, FRD"),
    ), truth=True),
    TopicSpec("sim_truth_contact", "SIMULATION TRUTH: contact and environment port", (
        Field("double", "normal_force_N", "truth", TR_FN, 1, "N", "true wall normal force along the contact normal"),
        Field("double", "env_power_W", "truth", TR_PENV, 1, "W", "power the environment delivers to the vehicle"),
        Field("double", "env_energy_J", "truth", TR_EENV, 1, "J", "its integral (energy injected by the environment)"),
    ), truth=True),
    TopicSpec("sim_truth_energy", "SIMULATION TRUTH: energies from the true state", (
        Field("float", "kinetic_J", "truth", TR_KE, 1, "J", "true kinetic energy"),
        Field("float", "spring_J", "truth", TR_HSPR, 1, "J", "spring energy at the true pose"),
        Field("double", "storage_J", "truth", TR_STORAGE, 1, "J", "H_a of eq. (39) for the topology in use"),
    ), truth=True),
    TopicSpec("sim_truth_rotors", "SIMULATION TRUTH: delivered rotor thrusts", (
        Field("double", "thrust_N", "truth", TR_LAM, 6, "N", "true rotor thrusts (after the motor lag)"),
    ), truth=True),
)

NAMED_ROW_TOPICS = ROW_TOPICS


def _unmapped_topics() -> tuple[TopicSpec, ...]:
    """Columns added to the controller/plant layouts after this table was
    written still get logged (as ``<src>_<column>`` doubles), until they are
    given a name here; the tests insist that they are."""
    used = {src: set() for src in SOURCES}
    for t in NAMED_ROW_TOPICS:
        for f in t.fields:
            used[f.src].update(f.columns())
    extra = {"controller_unmapped": [], "sim_truth_unmapped": []}
    for src in ("x", "ref", "out", "truth"):
        for c in range(SOURCE_WIDTH[src]):
            if c not in used[src]:
                topic = "sim_truth_unmapped" if src == "truth" else "controller_unmapped"
                extra[topic].append(Field("double", f"{src}_{c}", src, c))
    return tuple(TopicSpec(name, "columns without a name in flight_logs.layout", tuple(fields),
                           truth=name.startswith("sim_truth"))
                 for name, fields in extra.items() if fields)


#: link statistics, sampled once per batch (not per control period)
LINK_TOPIC = TopicSpec("link_stats", "MAVLink link statistics (inproc: NaN/0)", (
    Field("float", "rate_hz", "", 0, 1, "Hz", "state (ODOMETRY) receive rate"),
    Field("float", "latency_ms", "", 0, 1, "ms", "state age when the controller read it"),
    Field("uint32_t", "drops", "", 0, 1, "", "state messages lost (sequence gaps), total"),
    Field("uint32_t", "bad_packets", "", 0, 1, "", "bad CRC / garbage / bad ids / bad values, total"),
    Field("uint32_t", "received", "", 0, 1, "", "packets received, total"),
    Field("uint32_t", "stale", "", 0, 1, "", "control periods without a fresh state, total"),
))
LINK_FIELDS = tuple(f.name for f in LINK_TOPIC.fields)

#: source block -> number of columns in a FlightRecord
SOURCE_WIDTH = {"t": 1, "phase": 1, "x": 13, "ref": C.R_SIZE, "out": C.O_SIZE, "truth": TR_SIZE}


ROW_TOPICS = NAMED_ROW_TOPICS + _unmapped_topics()


def topics(truth: bool) -> tuple[TopicSpec, ...]:
    return tuple(t for t in ROW_TOPICS if truth or not t.truth)
