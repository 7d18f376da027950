"""What a flight log holds: the ULog topics, derived from the records.

Nothing is listed by hand: the topics and their fields come from the record
declarations (:mod:`offboard.control.records`, and the harness's truth
record, whatever its dtype) by the rules of :mod:`flight_logs.layout` --
field names as declared, sub-records flattened with ``_`` (a wrench
``spring`` logs as ``spring_torque[3]``, ``spring_force[3]``), the ULog type
from each field's log hint (double unless the record says float or uint8).
Adding a field to a record adds it to the log; adding a group to the outputs
adds a topic.

* ``state``: ``t_s`` (flight time, double) + the MEASURED record;
* ``reference``: ``phase`` (mission phase index) + the REFERENCE record;
* one topic per OUTPUTS group: ``controller_wrench``, ``observer``,
  ``energy_tank``, ``rotors``;
* in simulation, one ``sim_truth_<group>`` topic per group of the harness's
  truth record; the controller never reads them;
* ``link_stats``, once per batch (not per control period).

Timestamps are flight time in µs.  The names are those of format 1, so logs
written before the records existed read back the same.
"""
from __future__ import annotations

import numpy as np

from flight_logs.layout import Field, TopicSpec, group_topics, plain_field, record_fields

from ..control.records import MEASURED, OUTPUTS, REFERENCE

#: version of this layout; stored in every log as info ``hexa_log_format``
FORMAT_VERSION = 1

#: FlightRecord blocks, in the order the packer reads them
SOURCES = ("t", "phase", "meas", "ref", "out", "truth")

#: an OUTPUTS group whose log topic is named otherwise
OUTPUT_TOPICS = {"wrench": "controller_wrench", "tank": "energy_tank"}
TRUTH_PREFIX = "sim_truth_"

DOCS = {
    "state": "the fused state the controller read",
    "reference": "what the mission asked of the controller",
    "controller_wrench": "the impedance law (16), tracking (22) and eq. (27)",
    "observer": "the momentum-based wrench observer (24)-(25)",
    "energy_tank": "the energy tank (34)-(37) and the controller storage",
    "rotors": "allocation and what was sent to the rotors",
}


def row_topics(truth: np.dtype | None = None) -> tuple[TopicSpec, ...]:
    """The control-rate topics of a flight whose truth rows have dtype
    ``truth`` (None: a real flight, no truth topics)."""
    state = TopicSpec("state", DOCS["state"], (
        plain_field("t_s", "t", np.float64), *record_fields(MEASURED, "meas")))
    reference = TopicSpec("reference", DOCS["reference"], (
        plain_field("phase", "phase", np.int32, "uint8_t"), *record_fields(REFERENCE, "ref")))
    topics = (state, reference, *group_topics(OUTPUTS, "out", names=OUTPUT_TOPICS, docs=DOCS))
    if truth is not None:
        topics += group_topics(truth, "truth", prefix=TRUTH_PREFIX, truth=True,
                               docs={TRUTH_PREFIX + g: "SIMULATION TRUTH: the plant's " + g for g in truth.names})
    return topics


#: link statistics, sampled once per batch (not per control period)
LINK_TOPIC = TopicSpec("link_stats", "MAVLink link statistics (inproc: NaN/0)", (
    Field("float", "rate_hz", ""),        # Hz, state (ODOMETRY) receive rate
    Field("float", "latency_ms", ""),     # ms, state in -> command out inside the app, last period
    Field("uint32_t", "drops", ""),       # state messages lost (sequence gaps), total
    Field("uint32_t", "bad_packets", ""), # bad CRC / garbage / bad ids / bad values, total
    Field("uint32_t", "received", ""),    # states received, total
    Field("uint32_t", "stale", ""),       # control periods without a fresh state (lost + late), total
    Field("uint32_t", "lost", ""),        # states lost in flight (gaps in the state clock, periods), total
    Field("uint32_t", "late", ""),        # states too old to command from (link.max_state_age_s), total
    Field("uint32_t", "bad_crc", ""),     # packets with a bad CRC, total
    Field("uint32_t", "bad_signature", ""),  # unsigned or badly signed packets on a signed link, total
    Field("float", "state_age_ms", ""),   # ms, age of the state the last command was computed from
    Field("float", "max_state_age_ms", ""),  # ms, the largest such age so far
))
LINK_FIELDS = tuple(f.name for f in LINK_TOPIC.fields)
