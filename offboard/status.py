"""``hexa status --connect URL``: what the autopilot says, through MAVSDK 4.x
(the native binding, ``mavsdk.asyncio``): health, flight mode, armed and
landed state, position and attitude, battery, and the rates at which the
odometry and attitude streams really arrive.  Read-only: it never commands.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
import time

from .argtypes import positive_float
from .mavlink.transports import LinkError, parse_url


def add_status_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    p.add_argument("--connect", default="udpin://127.0.0.1:14540", metavar="URL",
                   help="udpin://HOST:PORT, udpout://HOST:PORT, serial:/dev/ttyACM0:921600 (MAVLink) or "
                        "zenoh/tcp/HOST:7447 (PX4's zenoh bridge)")
    p.add_argument("--domain", type=int, default=0, choices=range(0, 233), metavar="0..232",
                   help="zenoh: PX4's ZENOH_DOMAIN_ID")
    p.add_argument("--timeout", type=positive_float, default=5.0, help="seconds to wait for the autopilot")
    p.add_argument("--window", type=positive_float, default=1.0, help="seconds over which stream rates are measured")
    p.add_argument("--json", default=None, metavar="PATH", help="also write the status as JSON")
    return p


add_arguments = add_status_arguments


def mavsdk_url(url: str) -> str:
    """Our link URL in MAVSDK's spelling (it wants ``serial:///dev/...``)."""
    spec = parse_url(url)
    if spec.kind == "serial":
        return f"serial://{spec.device}:{spec.baud}"
    return f"{spec.kind}://{spec.host}:{spec.port}"


async def _first(agen, timeout: float):
    async def take():
        async for item in agen:
            return item
    try:
        return await asyncio.wait_for(take(), timeout)
    except asyncio.TimeoutError:
        return None


async def _rate(agen, window: float) -> float:
    n = 0

    async def count():
        nonlocal n
        async for _ in agen:
            n += 1
    t0 = time.monotonic()
    try:
        await asyncio.wait_for(count(), window)
    except asyncio.TimeoutError:
        pass
    return n / max(1e-9, time.monotonic() - t0)


def _enum_name(enum, v) -> str:
    try:
        return enum(v).name
    except ValueError:
        return str(v)


async def gather_status(url: str, timeout: float = 5.0, window: float = 1.0) -> dict | None:
    """The autopilot's status as a dict, or None when none answered."""
    import mavsdk as mavsdk_module
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as mavsdk:
        await mavsdk.add_any_connection(mavsdk_url(url))
        system = await mavsdk.first_autopilot(timeout_s=timeout)
        if system is None:
            return None
        tel = TelemetryAsync(system)
        wait = min(2.0, timeout)
        health, mode, armed, landed, pv, euler, battery = await asyncio.gather(
            _first(tel.subscribe_health(), wait), _first(tel.subscribe_flight_mode(), wait),
            _first(tel.subscribe_armed(), wait), _first(tel.subscribe_landed_state(), wait),
            _first(tel.subscribe_position_velocity_ned(), wait), _first(tel.subscribe_attitude_euler(), wait),
            _first(tel.subscribe_battery(), wait))
        odo_hz, att_hz = await asyncio.gather(_rate(tel.subscribe_odometry(), window),
                                              _rate(tel.subscribe_attitude_quaternion(), window))
        autopilot, vehicle = await system.autopilot_type(), await system.vehicle_type()
        out = {"connect": url, "system_id": await system.get_system_id(),
               "autopilot": _enum_name(mavsdk_module.Autopilot, autopilot),
               "vehicle": _enum_name(mavsdk_module.Vehicle, vehicle),
               "flight_mode": mode.name if mode is not None else None,
               "armed": armed, "landed_state": landed.name if landed is not None else None,
               "rates_hz": {"odometry": round(odo_hz, 1), "attitude_quaternion": round(att_hz, 1)}}
        if health is not None:
            out["health"] = {k: bool(getattr(health, k)) for k in (
                "is_gyrometer_calibration_ok", "is_accelerometer_calibration_ok", "is_magnetometer_calibration_ok",
                "is_local_position_ok", "is_global_position_ok", "is_home_position_ok", "is_armable")}
        if pv is not None:
            p, v = pv.position, pv.velocity
            out["position_ned_m"] = [p.north_m, p.east_m, p.down_m]
            out["velocity_ned_m_s"] = [v.north_m_s, v.east_m_s, v.down_m_s]
        if euler is not None:
            out["attitude_deg"] = {"roll": euler.roll_deg, "pitch": euler.pitch_deg, "yaw": euler.yaw_deg}
        if battery is not None:
            out["battery"] = {"voltage_v": battery.voltage_v, "remaining_percent": battery.remaining_percent}
        return out


def format_status(s: dict) -> str:
    def f(v, fmt="{:+.3f}"):
        return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else fmt.format(v)
    lines = [f"autopilot  system {s['system_id']} on {s['connect']} ({s['autopilot']}, {s['vehicle']})",
             f"mode       {s['flight_mode']}   {'ARMED' if s['armed'] else 'disarmed'}   {s['landed_state']}"]
    if "position_ned_m" in s:
        lines.append("position   NED " + " ".join(f(x) for x in s["position_ned_m"]) + " m   velocity "
                     + " ".join(f(x) for x in s["velocity_ned_m_s"]) + " m/s")
    if "attitude_deg" in s:
        a = s["attitude_deg"]
        lines.append(f"attitude   roll {f(a['roll'], '{:+.1f}')}  pitch {f(a['pitch'], '{:+.1f}')}  yaw {f(a['yaw'], '{:+.1f}')} deg")
    if "battery" in s:
        b = s["battery"]
        lines.append(f"battery    {f(b['voltage_v'], '{:.2f}')} V  {f(b['remaining_percent'], '{:.0f}')} %")
    if "health" in s:
        bad = [k[3:] for k, v in s["health"].items() if not v]
        lines.append("health     " + ("all ok" if not bad else "NOT ok: " + ", ".join(bad)))
    r = s["rates_hz"]
    lines.append(f"streams    odometry {r['odometry']:.0f} Hz   attitude {r['attitude_quaternion']:.0f} Hz")
    if "message_versions" in s:
        mv = s["message_versions"]
        lines.append("messages   " + (mv if isinstance(mv, str) else "MISMATCH: " + "; ".join(mv)))
    return "\n".join(lines)


def status_main(args: argparse.Namespace) -> int:
    """``hexa status``: prints the status; 0 when an autopilot answered."""
    url = getattr(args, "connect", "udpin://127.0.0.1:14540")
    zenoh = url.strip().startswith("zenoh")
    try:
        if zenoh:
            from .px4_zenoh.link import parse_zenoh_url
            from .px4_zenoh.node import ZenohLinkError
            try:
                parse_zenoh_url(url)
            except ZenohLinkError as e:
                raise LinkError(str(e)) from None
        else:
            parse_url(url)
    except LinkError as e:
        print(f"hexa status: {e}", file=sys.stderr)
        return 2
    timeout = float(getattr(args, "timeout", 5.0))
    window = float(getattr(args, "window", 1.0))
    try:
        if zenoh:
            from .px4_zenoh.status import gather_zenoh_status
            s = asyncio.run(gather_zenoh_status(url, int(getattr(args, "domain", 0)), timeout, window))
            if s is not None and "system_id" not in s:
                print(f"hexa status: {s['version_mismatch'][0]}", file=sys.stderr)
                return 1
        else:
            s = asyncio.run(gather_status(url, timeout, window))
    except KeyboardInterrupt:
        return 130
    except RuntimeError as e:
        if type(e).__name__ != "ZenohLinkError":
            raise
        print(f"hexa status: {e}", file=sys.stderr)
        return 1
    except Exception as e:  # noqa: BLE001 - a connection problem is a one-line message, not a traceback
        print(f"hexa status: cannot connect to {url}: {e}", file=sys.stderr)
        return 1
    if s is None:
        print(f"hexa status: no autopilot heartbeat on {url} within {timeout:.0f} s", file=sys.stderr)
        return 1
    print(format_status(s))
    if getattr(args, "json", None):
        with open(args.json, "w") as fh:
            json.dump(s, fh, indent=2)
    return 0
