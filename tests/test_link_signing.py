"""MAVLink 2 signing on both ends: a signed link flies the same flight; a
signing plant refuses unsigned (or wrongly signed) commands."""
from __future__ import annotations

import asyncio

import pytest

from offboard.config import load_config
from offboard.mavlink.signing import load_signing_key
from offboard.mavlink.transports import LinkError
from offboard.mission import load_scenario
from sitl.inproc import run_inproc
from sitl.linked import fly_linked, run_sim

from test_link_sim import assert_same_flight

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))


def test_a_signed_link_flies_the_same_flight(tmp_path):
    path = tmp_path / "key.hex"
    path.write_text(KEY.hex() + "\n")
    key = load_signing_key(path)
    assert key == KEY
    cfg, sc = load_config(), load_scenario("paper-sim", ["scenario.duration_s=3.0"])
    s = run_sim(cfg, sc, "udp", signing_key=key).summary
    assert s["link"]["app_status"] == "completed"
    assert_same_flight(run_inproc(cfg, sc).summary, s)
    plant = s["link"]["plant"][0]
    assert plant["rx_unsigned_rejected"] == plant["rx_bad_signature"] == 0
    assert plant["by_type"]["SET_ACTUATOR_CONTROL_TARGET"] > 500


def _fly_with_app_key(app_key):
    cfg, sc = load_config(), load_scenario("paper-sim", ["scenario.duration_s=3.0"])
    kw = {"command_timeout_s": 0.3, "heartbeat_timeout_s": 2.0}
    res, ap, app = asyncio.run(fly_linked(cfg, sc, "udp", signing_key=KEY, app_signing_key=app_key, app_kwargs=kw))
    return res, ap


def test_a_signing_plant_refuses_unsigned_commands():
    res, ap = _fly_with_app_key(None)
    c = ap.endpoints[0].counters
    assert c.rx_unsigned_rejected >= 5          # heartbeats, commands
    assert c.by_type.get("COMMAND_LONG", 0) == 0 and c.by_type.get("SET_ACTUATOR_CONTROL_TARGET", 0) == 0
    assert not ap.armed and ap.mode_name == "AUTO_LOITER" and ap.steps_total == 0
    assert res.status == "refused" and "no AUTOPILOT_VERSION" in res.message     # nothing it sends is believed


def test_a_wrong_key_is_refused_both_ways():
    res, ap = _fly_with_app_key(OTHER_KEY)
    assert ap.endpoints[0].counters.rx_bad_signature > 0
    assert not ap.armed and ap.steps_total == 0
    assert res.status == "refused" and "no autopilot heartbeat" in res.message
    assert res.counters["rx_bad_signature"] > 0


def test_signing_key_files_are_checked(tmp_path):
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    assert load_signing_key(raw) == KEY
    bad = tmp_path / "short.key"
    bad.write_bytes(b"0123")
    with pytest.raises(LinkError, match="32 bytes or 64 hex"):
        load_signing_key(bad)
    with pytest.raises(LinkError, match="cannot read"):
        load_signing_key(tmp_path / "missing.key")
