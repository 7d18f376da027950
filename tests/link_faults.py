"""The link-breaking tools of the tests (they live in the harness: the
reliability bench uses them too)."""
from sitl.bench.reliability import fly_against_a_plant_process  # noqa: F401
from sitl.link_faults import FaultyTransport, msgid  # noqa: F401
