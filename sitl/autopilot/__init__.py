"""A PX4-like autopilot around the simulated vehicle, one job per module:

``commander``       modes, arming, the offboard-loss failsafe (no MAVLink: any front end)
``params``          PX4's parameters, declared once (names, types, units, defaults)
``navigator``       what the autopilot flies itself: Hold, Land, Return, Takeoff, position setpoints
``vehicle``         physics, sensor, clocks (lockstep / real time), land detector: ``Autopilot``
``mavlink_server``  the MAVLink front end: commands, parameters, mission, timesync, ping, statustext
``streams``         the telemetry messages and their default rates per link

What a MAVLink client sees is in ``mavlink_server``'s and
``offboard/mavlink/README.md``; rotor commands are SET_ACTUATOR_CONTROL_TARGET,
controls[0..5] = rotors 1..6 in [0, 1] through ``Plant.thrust_from_commands``
(the PX4 <= v1.13 pass-through mixer).
"""
from .commander import Commander, CommanderParams, Mode, Result, Status, Verdict
from .mavlink_server import COMPID, FORCE_DISARM_MAGIC, SYSID, MavlinkServer
from .params import Params, ParamError
from .streams import PX4_VERSION
from .vehicle import Autopilot

__all__ = ["Autopilot", "Commander", "CommanderParams", "COMPID", "FORCE_DISARM_MAGIC", "MavlinkServer", "Mode",
           "Params", "ParamError", "PX4_VERSION", "Result", "Status", "SYSID", "Verdict"]
