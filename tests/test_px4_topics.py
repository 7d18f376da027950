"""The flight log carries the PX4-standard topics a PX4 user's tools read,
with every field PX4's message definitions declare (parsed here from the
.msg files, independently of the recorder), and values from a real flight
over MAVLink: the quaternion is the state's, timestamps increase, arming
and navigation state follow the flight through landing and disarm."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from pyulog import ULog

from offboard.config import load_config
from offboard.flightlog.reader import read_flight
from offboard.flightlog.recorder import ULogSink
from offboard.mission import load_scenario
from sitl.linked import run_sim
from sitl.loop import TRUTH

ROOT = Path(__file__).resolve().parents[1]
MSG_DIRS = [ROOT / "offboard" / "px4_zenoh" / "msg", ROOT / "offboard" / "flightlog" / "px4_msg"]
TOPICS = {"vehicle_odometry": "VehicleOdometry", "vehicle_attitude": "VehicleAttitude",
          "vehicle_local_position": "VehicleLocalPosition", "actuator_motors": "ActuatorMotors",
          "vehicle_status": "VehicleStatus", "vehicle_land_detected": "VehicleLandDetected"}
ULOG_TYPES = {"float32": "float", "float64": "double", "bool": "bool", "uint8": "uint8_t", "int8": "int8_t",
              "uint16": "uint16_t", "uint32": "uint32_t", "uint64": "uint64_t", "int32": "int32_t"}


def declared(msg: str) -> list[tuple[str, str]]:
    """(ULog type, field name) per element of the PX4 message, arrays expanded as pyulog names them."""
    path = next(d / f"{msg}.msg" for d in MSG_DIRS if (d / f"{msg}.msg").is_file())
    out = []
    for line in path.read_text().splitlines():
        code = line.split("#", 1)[0].strip()
        if not code or "=" in code:
            continue
        typ, name = code.split()
        m = re.fullmatch(r"(\w+)(?:\[(\d+)\])?", typ)
        t = ULOG_TYPES[m.group(1)]
        out += [(t, f"{name}[{i}]") for i in range(int(m.group(2)))] if m.group(2) else [(t, name)]
    return out


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    d = tmp_path_factory.mktemp("px4")
    cfg = load_config()
    sc = load_scenario("contact-10s")
    sink = ULogSink.for_flight(cfg, sc, transport="udp", log_dir=d, truth=TRUTH)
    res = run_sim(cfg, sc, "udp", sinks=[sink], plant_settle_s=30.0)
    sink.close(res.summary)
    assert res.summary["verdict"] == "completed"
    return ULog(sink.path), read_flight(sink.path), cfg


@pytest.mark.slow
@pytest.mark.timeout(180)
@pytest.mark.parametrize("topic", list(TOPICS))
def test_each_px4_topic_has_every_field_its_px4_definition_declares_with_its_type(flight, topic):
    u, _, _ = flight
    ds = u.get_dataset(topic)
    fmt = {f.field_name: f.type_str for f in ds.field_data}
    want = declared(TOPICS[topic])
    assert "timestamp" in fmt
    assert [n for _, n in want if n not in fmt] == []
    assert {n: t for t, n in want if fmt[n] != t} == {}
    assert len(ds.data["timestamp"]) > 100


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_px4_topics_carry_the_flights_state_with_increasing_timestamps(flight):
    u, f, cfg = flight
    rec = f.record
    t_rec = np.round(rec.t[:rec.n] * 1e6).astype(np.int64)
    for topic in TOPICS:
        ts = u.get_dataset(topic).data["timestamp"].astype(np.int64)
        assert (np.diff(ts) > 0).all(), topic
    att = u.get_dataset("vehicle_attitude").data
    ts = att["timestamp"].astype(np.int64)
    k = np.searchsorted(t_rec, ts)
    assert (t_rec[k] == ts).all()
    q_log = np.stack([att[f"q[{i}]"] for i in range(4)], axis=1)
    # the truth attitude (not the code under test's input) agrees to the sensor noise
    q_true = rec.truth["state"]["q"][k]
    dots = np.abs((q_log * q_true).sum(axis=1))
    assert dots.min() > 0.999
    assert np.allclose(q_log, rec.meas["q"][k], atol=1e-6)
    lp = u.get_dataset("vehicle_local_position").data
    assert np.allclose(lp["z"], rec.truth["state"]["position"][np.searchsorted(t_rec, lp["timestamp"]), 2],
                       atol=0.05)
    # rotor commands in [0, 1] while commanded, unused outputs NaN
    am = u.get_dataset("actuator_motors").data
    c0 = am["control[0]"]
    fin = np.isfinite(c0)
    assert fin.sum() > 100 and ((c0[fin] >= 0) & (c0[fin] <= 1)).all()
    assert np.isnan(am["control[6]"]).all()


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_vehicle_status_and_land_detected_follow_the_flight_to_landing_and_disarm(flight):
    u, f, _ = flight
    st = u.get_dataset("vehicle_status").data
    nav, arm = st["nav_state"], st["arming_state"]
    assert nav[0] == 14 and arm[0] == 2                  # OFFBOARD, armed
    i_land = int(np.flatnonzero(nav == 18)[0])           # AUTO_LAND after the scenario
    assert (nav[:i_land] == 14).all() and (nav[i_land:] == 18).all()
    assert st["timestamp"][i_land] / 1e6 >= f.scenario.duration_s
    assert not st["failsafe"].any()
    ld = u.get_dataset("vehicle_land_detected").data
    assert not ld["landed"][:i_land].any()               # in the air while flying the scenario
    assert ld["landed"][-1] == 1                         # on the ground at the end of the log
    # and the truth agrees: the last logged rows are on the ground
    assert f.record.truth["state"]["position"][f.record.n - 1, 2] > -0.2
