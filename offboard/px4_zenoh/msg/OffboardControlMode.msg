# PX4 message definition, copied unchanged (below this header) from PX4/px4_msgs commit b088bd069cd7
# = PX4/PX4-Autopilot 8765275b5d1a (main, 2026-03-18). BSD-3-Clause, Copyright PX4 Development Team: see LICENSE.
# Off-board control mode

uint64 timestamp		# time since system start (microseconds)

bool position
bool velocity
bool acceleration
bool attitude
bool body_rate
bool thrust_and_torque
bool direct_actuator
