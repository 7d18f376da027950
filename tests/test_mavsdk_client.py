"""A MAVSDK 4.x client (the native binding, ``mavsdk.asyncio``) talks to the
plant as to a PX4 vehicle: discovery, telemetry, arming, offboard in and out,
disarming; PX4 parameters read and set; an (empty) mission downloaded."""
from __future__ import annotations

import asyncio
import time

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

from offboard.config import load_config
from offboard.mavlink.transports import UdpTransport
from offboard.mission import load_scenario
from sitl.autopilot import Autopilot

pytestmark = pytest.mark.timeout(90)


def _free_udp_port() -> int:
    t = UdpTransport(("127.0.0.1", 0))
    port = t.local[1]
    t.close()
    return port


async def _first(agen, timeout=5.0):
    async def take():
        async for item in agen:
            return item
    return await asyncio.wait_for(take(), timeout)


async def _until(agen, pred, timeout=5.0):
    async def take():
        async for item in agen:
            if pred(item):
                return item
    return await asyncio.wait_for(take(), timeout)


async def _fly_with_mavsdk():
    # a vehicle standing on its feet, wall-clock physics like PX4 SITL
    sc = load_scenario("paper-experiment")
    ap = Autopilot(load_config(), sc, lockstep=False)
    port = _free_udp_port()
    ap.add_link(UdpTransport(("127.0.0.1", 0), ("127.0.0.1", port)), "onboard")
    plant = asyncio.get_running_loop().create_task(ap.run())
    out = {}
    try:
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as mavsdk:
            await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            t0 = time.monotonic()
            system = await mavsdk.first_autopilot(timeout_s=5.0)
            out["discovered_s"] = time.monotonic() - t0
            assert system is not None
            tel, action, offboard = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
            out["odometry"] = await _first(tel.subscribe_odometry())
            out["attitude"] = await _first(tel.subscribe_attitude_quaternion())
            out["mode_before"] = await _first(tel.subscribe_flight_mode())
            await action.arm()
            out["armed"] = await _until(tel.subscribe_armed(), lambda a: a)
            # PX4 rule: a setpoint stream first (MAVSDK resends it at 20 Hz), then OFFBOARD
            await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
            await asyncio.sleep(1.3)
            await offboard.start()
            out["offboard_mode"] = await _until(tel.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD)
            out["plant_mode_in"] = ap.mode_name
            await asyncio.sleep(0.3)
            await offboard.stop()
            out["mode_after"] = await _until(tel.subscribe_flight_mode(), lambda m: m != FlightMode.OFFBOARD)
            await action.disarm()
            out["disarmed"] = await _until(tel.subscribe_armed(), lambda a: not a)
    finally:
        plant.cancel()
        try:
            await plant
        except asyncio.CancelledError:
            pass
    return out, ap


def test_mavsdk_discovers_reads_arms_enters_and_leaves_offboard_and_disarms():
    out, ap = asyncio.run(_fly_with_mavsdk())
    assert out["discovered_s"] < 2.0
    odo = out["odometry"]
    assert odo.position_body.z_m == pytest.approx(-0.12, abs=0.02)       # standing on its feet, NED
    q = out["attitude"]
    assert abs(q.w ** 2 + q.x ** 2 + q.y ** 2 + q.z ** 2 - 1.0) < 1e-5
    assert out["mode_before"] == FlightMode.HOLD                          # PX4 boots in Hold
    assert out["armed"] is True
    assert out["offboard_mode"] == FlightMode.OFFBOARD and out["plant_mode_in"] == "OFFBOARD"
    assert out["mode_after"] == FlightMode.HOLD                         # MAVSDK's stop() asks for Hold
    assert out["disarmed"] is False and not ap.armed
    texts = [t for _, t in ap.events]
    assert any("mode OFFBOARD" in t for t in texts)
    assert not any("failsafe" in t for t in texts)


async def _params_and_mission_with_mavsdk():
    ap = Autopilot(load_config(), load_scenario("paper-experiment"), lockstep=False)
    port = _free_udp_port()
    ap.add_link(UdpTransport(("127.0.0.1", 0), ("127.0.0.1", port)), "gcs")
    plant = asyncio.get_running_loop().create_task(ap.run())
    out = {}
    try:
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as mavsdk:
            await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await mavsdk.first_autopilot(timeout_s=5.0)
            param, mission = ParamAsync(system), MissionRawAsync(system)
            out["loss_t"] = await param.get_param_float("COM_OF_LOSS_T")
            out["mav_type"] = await param.get_param_int("MAV_TYPE")
            out["autostart"] = await param.get_param_int("SYS_AUTOSTART")
            await param.set_param_int("COM_OBL_RC_ACT", 4)
            await param.set_param_float("COM_OF_LOSS_T", 0.8)
            try:
                await param.get_param_int("NO_SUCH_PARAM")
                out["unknown"] = "answered"
            except Exception as e:       # noqa: BLE001 - MAVSDK raises its ParamError
                out["unknown"] = type(e).__name__ + ": " + str(e)
            all_params = await param.get_all_params()
            out["n_params"] = len(all_params.int_params) + len(all_params.float_params)
            out["mission"] = await mission.download_mission()
    finally:
        plant.cancel()
        try:
            await plant
        except asyncio.CancelledError:
            pass
    return out, ap


def test_mavsdk_reads_and_sets_px4_parameters_and_downloads_an_empty_mission():
    out, ap = asyncio.run(_params_and_mission_with_mavsdk())
    assert out["loss_t"] == pytest.approx(load_config().link.offboard_timeout_s)
    assert out["mav_type"] == 13 and out["autostart"] == 6001          # bytewise-encoded int32s, read as ints
    # what was set drives the vehicle's offboard-loss failsafe
    assert ap.params["COM_OBL_RC_ACT"] == 4 and ap.commander.params.offboard_loss_action == 4
    assert ap.commander.params.offboard_loss_timeout_s == pytest.approx(0.8)
    assert out["unknown"] != "answered"
    assert out["n_params"] == len(ap.params)
    assert list(out["mission"]) == []
