# dp-hil: one input dp-service applied to the controller: a setpoint, a reset or a bridge status.
# Published on {ns}/controller/input at the moment dp-service applies the input, which is just
# before it answers the next state: every wrench stamped after header.stamp was computed with it.
# hil replay applies each input at that same step, whatever order a recorder received it in.

# Definition version; bumped on any change to the fields below.
uint8 VERSION = 1

# Values of kind.
uint8 SETPOINT = 0
uint8 RESET = 1
uint8 BRIDGE_STATUS = 2

# stamp: the last new state dp-service had answered when it applied the input, ns (0 with
# after_state false: applied before the first state); frame_id: empty.
std_msgs/Header header
bool after_state

# New states answered before the input was applied (the status' steps at that moment).
uint64 steps
# Inputs applied since dp-service started, counted from 0 (a gap in a recording: one was lost).
uint64 sequence
uint8 kind
# Inputs of this kind received since the last one applied that this one replaced: setpoints
# superseded before the next state (the newest wins), resets merged into this one.
uint32 superseded
# Why the controller refused the input ("" when it took it): a setpoint out of its limits.
string refused

# The input as received: a geometry_msgs/PoseStamped (setpoint) or dp_hil_msgs/BridgeStatus in
# CDR; for a reset, the put's payload ("" or "reset"), empty for a reset query.
uint8[] payload
