"""``hexa status --connect zenoh/tcp/HOST:7447``: what PX4 says over its zenoh
bridge, read-only (it declares no publisher): mode, armed, landed, pose,
the rates of vehicle_odometry and vehicle_attitude, and whether PX4's
message versions (type hashes in its keys and rmw_zenoh tokens) are the ones
this stack was built for.  Same dict as ``offboard.status.gather_status``.
"""
from __future__ import annotations

import asyncio
import math
import time

import numpy as np

from offboard.control.records import MEASURED, new as new_record

from ..geometry import quat_to_rot, rot_to_euler
from ..mavlink.codec import px4_custom_mode, px4_mode_name
from . import convert as cv
from .messages import TOPICS, VersionMismatch, parse_entity_token, parse_key, peer_registry, registry
from .link import parse_zenoh_url
from .node import ZenohNode

WATCH = ("vehicle_status", "vehicle_odometry", "vehicle_land_detected", "vehicle_attitude")


async def gather_zenoh_status(url: str, domain: int = 0, timeout: float = 5.0, window: float = 1.0) -> dict | None:
    """PX4's status over zenoh as a dict, or None when no vehicle_status arrived."""
    reg = registry()
    node = ZenohNode(mode="client", connect=[parse_zenoh_url(url)], domain=domain, name="hexa status")
    seen: dict[str, object] = {}
    times: dict[str, list] = {t: [] for t in WATCH}
    problems: list[str] = []
    releases: set[str] = set()
    try:
        def on(topic, key, payload, att, ns):
            try:
                r = peer_registry(reg, topic, parse_key(key).type_hash)
                seen[topic] = r.decode(TOPICS[topic].type, payload)
                releases.add(r.release)
            except (VersionMismatch, ValueError) as e:
                if str(e) not in problems:
                    problems.append(str(e))
                return
            times[topic].append(time.monotonic())
        for t in WATCH:
            node.subscribe(t, lambda k, p, a, ns, t=t: on(t, k, p, a, ns))
        node.attach(asyncio.get_running_loop())
        t_end = time.monotonic() + timeout
        while "vehicle_status" not in seen and time.monotonic() < t_end and not problems:
            await asyncio.sleep(0.05)
        if "vehicle_status" not in seen:
            if problems:
                return {"connect": url, "version_mismatch": problems}
            return None
        for t in times:
            times[t].clear()
        await asyncio.sleep(window)
        tokens = await asyncio.get_running_loop().run_in_executor(None, node.graph, 1.0)
    finally:
        node.close()
    st = seen["vehicle_status"]
    main, sub = cv.mode_of_nav_state(st.nav_state)
    out = {"connect": url, "system_id": int(st.system_id), "autopilot": f"PX4 over zenoh, domain {domain}",
           "vehicle": "rotary wing" if st.vehicle_type == 1 else f"vehicle type {st.vehicle_type}",
           "flight_mode": px4_mode_name(px4_custom_mode(main, sub)), "armed": st.arming_state == cv.ARMING_STATE_ARMED,
           "failsafe": bool(st.failsafe), "landed_state": None,
           "rates_hz": {"odometry": round(len(times["vehicle_odometry"]) / window, 1),
                        "attitude_quaternion": round(len(times["vehicle_attitude"]) / window, 1)}}
    ld = seen.get("vehicle_land_detected")
    if ld is not None:
        out["landed_state"] = "ON_GROUND" if ld.landed else "IN_AIR"
    od = seen.get("vehicle_odometry")
    if od is not None:
        x = new_record(MEASURED)
        if cv.state_from_odometry(od, x) == cv.OK:
            out["position_ned_m"] = x["position"].tolist()
            out["velocity_ned_m_s"] = x["velocity"].tolist()
            r, p, y = rot_to_euler(quat_to_rot(x["q"]))
            out["attitude_deg"] = {"roll": math.degrees(r), "pitch": math.degrees(p), "yaw": math.degrees(y)}
    ents = [e for e in map(parse_entity_token, tokens) if e is not None]
    for e in ents:
        topic = e.topic_path.rsplit("/", 1)[-1]
        if topic in TOPICS and TOPICS[topic].path == e.topic_path:
            try:
                releases.add(peer_registry(reg, topic, e.type_hash).release)
            except VersionMismatch as err:
                if str(err) not in problems:
                    problems.append(str(err))
    out["message_versions"] = ("known: PX4 " + ", ".join(sorted(releases))) if not problems else problems
    out["rmw_zenoh_tokens"] = len(tokens)
    return out
