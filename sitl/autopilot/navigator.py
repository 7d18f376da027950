"""What the autopilot flies by itself: Hold, Land, Return, Takeoff and
position setpoints, with a level-attitude position PD on the fused state
(the vehicle is fully actuated: force and torque are set independently).
Pure math on numpy arrays; the mode comes from the commander.  The hold
itself (once per physics period in every mode the autopilot flies: hold,
land, return, take-off, position setpoints) is one compiled call."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from offboard._jit import njit
from offboard.airframe import allocate_into
from offboard.geometry import mm, mtv, quat_to_rot, rot_to_euler, rot_z, vee

from .commander import Mode


@dataclass
class HoldGains:
    """The autopilot's own position/attitude PD."""
    kp_1_s2: float = 4.0          # position, 1/s^2
    kd_1_s: float = 4.0           # velocity, 1/s
    acc_max_m_s2: float = 4.0
    att_wn_rad_s: float = 10.0    # attitude natural frequency
    att_zeta: float = 0.9


def yaw_of(x: np.ndarray) -> float:
    return float(rot_to_euler(quat_to_rot(x[3:7]))[2])


class Navigator:
    """Setpoint generation for the autopilot's own modes.

    ``enter(mode, x)`` when the flown mode changes; ``thrust(mode, x, dt)``
    per physics step returns the rotor thrusts (N)."""

    def __init__(self, airframe, mass_kg: float, g: float, J: np.ndarray, idle_thrust: np.ndarray,
                 home: np.ndarray, params):
        self.airframe, self.m, self.g, self.J = airframe, mass_kg, g, J
        self.idle = idle_thrust
        self.home = home                 # NED, ground level (z = 0)
        self.params = params             # Params (MPC_LAND_SPEED, MIS_TAKEOFF_ALT, RTL_*, MPC_XY_CRUISE)
        self.gains = HoldGains()
        self.hold: tuple[np.ndarray, float] | None = None
        self.sp = None                   # (p, v | None, yaw) for position setpoints
        self.rtl_alt = 0.0
        self.mode_t = 0.0                # s in the current mode
        self.landed = False

    def enter(self, mode: Mode, x: np.ndarray) -> None:
        self.mode_t = 0.0
        if mode is not Mode.OFFBOARD or self.sp is None:
            self.hold = (x[0:3].copy(), yaw_of(x))
        if mode is Mode.AUTO_RTL:
            d = float(np.hypot(*(x[0:2] - self.home[0:2])))
            cone = np.tan(np.radians(max(1.0, float(self.params["RTL_CONE_ANG"]))))
            alt = min(float(self.params["RTL_RETURN_ALT"]), d * cone) if self.params["RTL_CONE_ANG"] < 90 else \
                float(self.params["RTL_RETURN_ALT"])
            self.rtl_alt = max(-float(x[2]), alt)

    def position_setpoint(self, p, v, yaw) -> None:
        self.sp = (p, v, yaw)

    def thrust(self, mode: Mode, x: np.ndarray, dt: float) -> np.ndarray:
        self.mode_t += dt
        if mode is Mode.OFFBOARD and self.sp is not None:
            p, vel, yaw = self.sp
            if vel is not None:
                p = p + vel * dt
                self.sp = (p, vel, yaw)
            return self.hold_thrust(x, p, vel if vel is not None else np.zeros(3), yaw)
        p, yaw = self.hold if self.hold is not None else (x[0:3].copy(), 0.0)
        vel = np.zeros(3)
        if mode is Mode.AUTO_LAND:
            return self._descend(x, p, yaw, self.mode_t)
        if mode is Mode.AUTO_TAKEOFF:
            alt = float(self.params["MIS_TAKEOFF_ALT"])
            p = p.copy()
            p[2] = max(-alt, p[2] - 1.0 * self.mode_t)
            vel = np.array([0.0, 0.0, -1.0 if p[2] > -alt else 0.0])
            return self.hold_thrust(x, p, vel, yaw)
        if mode is Mode.AUTO_RTL:
            return self._rtl(x, p, yaw)
        return self.hold_thrust(x, p, vel, yaw)

    def takeoff_done(self, x: np.ndarray) -> bool:
        return -float(x[2]) >= 0.95 * float(self.params["MIS_TAKEOFF_ALT"])

    def _descend(self, x, p, yaw, t: float) -> np.ndarray:
        v_land = float(self.params["MPC_LAND_SPEED"])
        p = p.copy()
        p[2] = min(p[2] + v_land * t, 0.5)   # aim below the ground: settles on the feet
        vel = np.array([0.0, 0.0, v_land if p[2] < 0.5 else 0.0])
        return self.hold_thrust(x, p, vel, yaw)

    def _rtl(self, x, p0, yaw) -> np.ndarray:
        """Climb to the return altitude, fly home at MPC_XY_CRUISE, land."""
        t = self.mode_t
        cruise = float(self.params["MPC_XY_CRUISE"])
        z_ret = -self.rtl_alt
        t_climb = max(0.0, p0[2] - z_ret) / 1.0
        d = self.home[0:2] - p0[0:2]
        dist = float(np.hypot(*d))
        t_fly = dist / cruise
        if t < t_climb:
            p = p0.copy()
            p[2] = p0[2] - 1.0 * t
            return self.hold_thrust(x, p, np.array([0.0, 0.0, -1.0]), yaw)
        if t < t_climb + t_fly:
            s = (t - t_climb) / t_fly
            p = np.array([p0[0] + s * d[0], p0[1] + s * d[1], z_ret])
            v = np.array([d[0] / t_fly, d[1] / t_fly, 0.0])
            return self.hold_thrust(x, p, v, yaw)
        above = np.array([self.home[0], self.home[1], z_ret])
        return self._descend(x, above, yaw, t - t_climb - t_fly)

    def hold_thrust(self, x, p_d, v_d, yaw_d) -> np.ndarray:
        """Level-attitude position hold.  Landed and not asked to climb:
        rotors at idle, the vehicle stays on its feet (PX4's land detector
        keeping the thrust spooled down)."""
        if self.landed and p_d[2] > x[2] - 0.1 and v_d[2] > -0.1:
            return self.idle
        g, af = self.gains, self.airframe
        lam = np.empty(6)
        hold_thrust_into(x, np.asarray(p_d, float), np.asarray(v_d, float), float(yaw_d), self.m, self.g, self.J,
                         g.kp_1_s2, g.kd_1_s, g.acc_max_m_s2, g.att_wn_rad_s, g.att_zeta,
                         af.M, af.M_inv, af.weights, af.lam_min, af.lam_max, lam)
        return lam


@njit
def hold_thrust_into(x, p_d, v_d, yaw_d, mass, g, J, kp, kd, acc_max, wn, zeta, M, M_inv, weights, lam_min,
                     lam_max, lam):
    """The hold's rotor thrusts (N) into ``lam``: a position PD in NED
    (acceleration saturated at ``acc_max``, m/s^2) with gravity compensated,
    the attitude driven level at yaw ``yaw_d`` (rad) by a PD on the SO(3)
    error with natural frequency ``wn`` (rad/s) and damping ``zeta``
    (``J``: principal inertia, kg m^2, FRD), the wrench (tau body FRD, f
    body FRD) allocated within the rotor limits.  ``x``: the fused state
    (position NED, quaternion, velocity NED, body rates FRD)."""
    R = quat_to_rot(x[3:7])
    a = np.empty(3)
    for i in range(3):
        a[i] = kp * (p_d[i] - x[i]) + kd * (v_d[i] - x[7 + i])
    na = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
    if na > acc_max:
        a *= acc_max / na
    f_ned = np.empty(3)
    for i in range(3):
        f_ned[i] = mass * (a[i] - (g if i == 2 else 0.0))
    Rd = rot_z(yaw_d)
    eR = vee(0.5 * (mm(Rd.T.copy(), R) - mm(R.T.copy(), Rd)))
    W = np.empty(6)
    for i in range(3):
        W[i] = -(wn * wn * J[i]) * eR[i] - (2.0 * zeta * wn * J[i]) * x[10 + i]
    W[3:6] = mtv(R, f_ned)
    allocate_into(M, M_inv, weights, lam_min, lam_max, W, lam)
