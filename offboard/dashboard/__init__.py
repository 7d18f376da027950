"""``hexa dashboard``: live telemetry plots in a browser, fed by zenoh (read-only)."""

from .server import DashboardServer, main, serve

__all__ = ["DashboardServer", "main", "serve"]
