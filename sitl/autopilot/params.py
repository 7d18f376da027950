"""The autopilot's parameters: PX4's names, types, units and defaults,
declared once.  The ones a user of offboard control touches drive the
simulated vehicle (the offboard-loss timeout and action, auto-disarm,
take-off altitude, landing speed, return altitude); the identity ones
(MAV_TYPE, SYS_AUTOSTART, ...) are what a ground station reads.

No MAVLink here: the wire encoding (PX4's bytewise int32-in-float) is the
MAVLink server's job (``mavlink_server``)."""
from __future__ import annotations

from dataclasses import dataclass

INT32, FLOAT = "INT32", "FLOAT"


@dataclass(frozen=True)
class ParamSpec:
    name: str
    type: str                 # INT32 | FLOAT
    default: float
    unit: str
    meaning: str
    min: float | None = None
    max: float | None = None


SPECS = (
    ParamSpec("COM_OF_LOSS_T", FLOAT, 1.0, "s", "offboard setpoint loss before the failsafe", 0.0, 60.0),
    ParamSpec("COM_OBL_RC_ACT", INT32, 0, "", "offboard loss action: 0 Position, 1 Altitude, 2 Manual "
              "(without RC: Return), 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm", 0, 7),
    ParamSpec("NAV_DLL_ACT", INT32, 0, "", "GCS data link loss action: 0 off, 1 Hold, 2 Return, 3 Land, "
              "5 Terminate, 6 Disarm", 0, 6),
    ParamSpec("COM_DL_LOSS_T", INT32, 10, "s", "GCS heartbeat loss before the data link failsafe", 5, 300),
    ParamSpec("COM_DISARM_LAND", FLOAT, 2.0, "s", "auto-disarm after landing (<= 0: off)", -1.0, 20.0),
    ParamSpec("COM_DISARM_PRFLT", FLOAT, 10.0, "s", "auto-disarm when armed and not taking off (<= 0: off)", -1.0, 20.0),
    ParamSpec("COM_RC_IN_MODE", INT32, 4, "", "RC input: 4 = none (stick input disabled)", 0, 4),
    ParamSpec("MIS_TAKEOFF_ALT", FLOAT, 2.5, "m", "take-off altitude above home", 0.0, 80.0),
    ParamSpec("MPC_LAND_SPEED", FLOAT, 0.7, "m/s", "landing descent speed", 0.6, 10.0),
    ParamSpec("MPC_XY_CRUISE", FLOAT, 1.0, "m/s", "horizontal speed of Return (PX4 default 5)", 1.0, 20.0),
    ParamSpec("RTL_RETURN_ALT", FLOAT, 60.0, "m", "Return altitude above home (capped by the cone)", 0.0, 150.0),
    ParamSpec("RTL_CONE_ANG", INT32, 45, "deg", "Return cone half angle: near home it returns lower", 0, 90),
    ParamSpec("MAV_TYPE", INT32, 13, "", "MAVLink vehicle type: 13 hexarotor", 0, 22),
    ParamSpec("MAV_SYS_ID", INT32, 1, "", "MAVLink system id (takes effect after reboot)", 1, 250),
    ParamSpec("MAV_COMP_ID", INT32, 1, "", "MAVLink component id (takes effect after reboot)", 1, 250),
    ParamSpec("SYS_AUTOSTART", INT32, 6001, "", "airframe: 6001 generic hexarotor x", 0, 9999999),
    ParamSpec("SYS_AUTOCONFIG", INT32, 0, "", "reset parameters to the airframe's defaults on reboot", 0, 2),
    ParamSpec("SYS_HITL", INT32, 0, "", "hardware in the loop", -1, 2),
    ParamSpec("CA_AIRFRAME", INT32, 0, "", "control allocation airframe: 0 multirotor", 0, 20),
    ParamSpec("CA_ROTOR_COUNT", INT32, 6, "", "rotors", 0, 12),
    ParamSpec("BAT1_N_CELLS", INT32, 4, "", "battery cells in series", 1, 16),
    ParamSpec("BAT1_CAPACITY", FLOAT, 5000.0, "mAh", "battery capacity", -1.0, 100000.0),
)

BY_NAME = {s.name: s for s in SPECS}


class ParamError(ValueError):
    """Unknown parameter or value out of range: one line."""


class Params:
    """Current values, in declaration order (a parameter's index is its place)."""

    def __init__(self, overrides: dict | None = None):
        self.values = {s.name: (int(s.default) if s.type == INT32 else float(s.default)) for s in SPECS}
        self.names = [s.name for s in SPECS]
        self.on_set = None            # callback(name, value) after every accepted set
        for k, v in (overrides or {}).items():
            self.set(k, v)

    def __len__(self) -> int:
        return len(self.names)

    def __getitem__(self, name: str):
        return self.values[name]

    def spec(self, name: str) -> ParamSpec:
        try:
            return BY_NAME[name]
        except KeyError:
            raise ParamError(f"parameter {name!r} does not exist") from None

    def index(self, name: str) -> int:
        self.spec(name)
        return self.names.index(name)

    def set(self, name: str, value) -> int | float:
        s = self.spec(name)
        v = float(value)
        if v != v or (s.min is not None and v < s.min) or (s.max is not None and v > s.max):
            raise ParamError(f"{name} = {value}: outside [{s.min}, {s.max}] {s.unit}".rstrip())
        v = int(round(v)) if s.type == INT32 else v
        self.values[name] = v
        if self.on_set is not None:
            self.on_set(name, v)
        return v
