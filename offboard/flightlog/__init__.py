"""The flight stack's flight log: its records as ULog topics and back.

topics.py    the log's topics, derived from the records (offboard/control/records.py)
recorder.py  ULogSink: the flight loop's sink that streams the ULog
reader.py    a log -> the FlightRecord, config and scenario it was flown with; its summary
replay.py    re-run the controller on the logged inputs and compare every output
report.py    the summary table, the paper's figures, ``hexa log list``
cli.py       ``hexa log list|report|replay|export``

The generic layer (ULog/tlog writers, packing, reading topics by name,
summary metrics, figures on plain arrays) is :mod:`flight_logs`.
"""
