"""Telemetry over zenoh: typed messages, a never-blocking publisher, a subscriber.

Keys are ``hexa/<vehicle_id>/<topic>``; each vehicle holds the liveliness
token ``hexa/<vehicle_id>``. See README.md in this folder.
"""

from .messages import (
    SCHEMA_VERSION, TOPICS, DecodeError, Energy, Force, Message, Rotors, State, Status,
    decode, encode, key_for, parse_key, to_dict,
)
from .zenoh_link import (
    Received, SubscriberSettings, TelemetryError, TelemetryPublisher, TelemetrySettings,
    TelemetrySubscriber,
)

__all__ = [
    "SCHEMA_VERSION", "TOPICS", "DecodeError", "Energy", "Force", "Message", "Rotors", "State",
    "Status", "decode", "encode", "key_for", "parse_key", "to_dict",
    "Received", "SubscriberSettings", "TelemetryError", "TelemetryPublisher",
    "TelemetrySettings", "TelemetrySubscriber",
]
