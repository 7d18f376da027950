"""Long flights show a status line on a terminal, and nothing elsewhere."""
from __future__ import annotations

import io

from offboard.control import records
from offboard.flight import FlightRecord
from offboard.mission import load_scenario
from offboard.progress import ProgressLine


def test_the_status_line_shows_time_phase_and_is_cleared_at_the_end():
    sc = load_scenario("paper-sim")
    rec = FlightRecord(None, capacity=8)
    meas, ref, out = records.new(records.MEASURED), records.new(records.REFERENCE), records.new(records.OUTPUTS)
    meas["position"], meas["q"] = (0.0, 0.0, -1.5), (1.0, 0.0, 0.0, 0.0)
    for k in range(3):
        rec.append(k * 0.004, 1, meas, ref, out)
    buf = io.StringIO()
    line = ProgressLine(sc, stream=buf, period_s=0.0)
    line.on_row(rec, 2)
    text = buf.getvalue()
    assert "t   0.01 / 30 s" in text and sc.phases[1].name in text
    line.close()
    assert buf.getvalue().endswith("\r\033[K")


def test_no_status_line_when_quiet_or_not_on_a_terminal(monkeypatch):
    sc = load_scenario("paper-sim")

    class Tty(io.StringIO):
        def isatty(self):
            return True
    monkeypatch.setattr("sys.stderr", io.StringIO())
    assert ProgressLine.for_terminal(sc) is None
    monkeypatch.setattr("sys.stderr", Tty())
    assert ProgressLine.for_terminal(sc) is not None
    assert ProgressLine.for_terminal(sc, quiet=True) is None
