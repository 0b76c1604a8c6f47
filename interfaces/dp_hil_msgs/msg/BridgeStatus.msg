# dp-hil: the MAVLink bridge's link and output state.
# Published on {ns}/bridge/status at a fixed rate (1 Hz by default) and at once on every change.

# Definition version; bumped on any change to the fields below.
uint8 VERSION = 1

# stamp: the bridge's monotonic clock, ns; frame_id: empty.
std_msgs/Header header

# The MAVLink link: "waiting" (no vehicle heartbeat yet), "up", or "lost" (no heartbeat for the
# heartbeat timeout; nothing is sent to the vehicle then).
string link
# The actuator stream: "active" (realising wrenches), "neutral" (neutral inputs, see reason) or
# "stopped" (nothing sent: no link, or shutting down).
string output
# Why the output is neutral or stopped ("" when active): "starting", "wrong_mode" (the vehicle
# left the flight mode the bridge set), "no_controller", "controller_gone", "no_wrench",
# "wrench_timeout", "no_link", "link_lost", "shutdown".
string reason

# The vehicle, from its last heartbeat: system id, the armed flag of base_mode, the flight mode
# (custom_mode) and whether it is the mode the bridge is configured for.
uint32 vehicle_system
bool armed
uint32 custom_mode
bool mode_ok

# true: commands are computed and published only; nothing is sent to the autopilot.
bool dry_run

# Time since the vehicle's last heartbeat and since the last accepted wrench, s (-1: none yet).
float64 heartbeat_age
float64 wrench_age

# Since start: actuator command sets sent to the vehicle, states published.
uint64 commands_sent
uint64 states_published

# Inputs rejected since start (wrench payloads, telemetry): total, and per reason (parallel
# arrays, sorted by reason).
uint64 rejected_total
string[] reject_reasons
uint64[] reject_counts
