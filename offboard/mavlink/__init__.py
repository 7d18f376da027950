"""MAVLink adapters of the offboard stack (layer 2): link URLs and
transports (``transports``), the endpoint (``links``), signing
(``signing``), what crosses the link as pure functions (``codec``, ``wire``,
``frames``).
See README.md beside this file for flying on hardware."""
from .codec import state_from_odometry
from .links import LinkCounters, MavlinkEndpoint, open_endpoint
from .transports import LinkError, open_transport, parse_url

__all__ = ["LinkCounters", "LinkError", "MavlinkEndpoint", "open_endpoint", "open_transport", "parse_url",
           "state_from_odometry"]
