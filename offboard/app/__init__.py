"""The offboard app: the flight computer behind a link to the autopilot.

- ``link.py``          what the app needs of any transport (:class:`AutopilotLink`)
- ``mavlink_link.py``  that link over MAVLink (PX4 <= v1.13)
- ``session.py``       the flight session: preflight, take-over, the control step, exit, landing
- ``watchdog.py``      when a state is no longer fit to command from
- ``fly.py``           `hexa fly`, for the operator
"""
