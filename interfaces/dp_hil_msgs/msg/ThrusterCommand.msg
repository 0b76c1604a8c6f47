# dp-hil: what the MAVLink bridge made of one wrench: per-thruster forces and ESC commands.
# Published on {ns}/thrusters once per wrench. Body frame x forward / y starboard / z down.

# Definition version; bumped on any change to the fields below.
uint8 VERSION = 1

# stamp: the stamp of the wrench it realises; frame_id: the body frame.
std_msgs/Header header

# Per thruster i, in vehicle-file order (force, pwm and saturated have the same length):
# force along its direction e_i (N) and ESC pulse width (us).
float64[] force
float64[] pwm

# Wrench asked for, and the wrench the clipped forces give, B_config force ([X Y Z K M N]; N, N m).
float64[6] tau_requested
float64[6] tau_achieved

# Per thruster: the force was clipped to the thruster's limits.
bool[] saturated

# true: computed and published only; nothing was sent to the autopilot.
bool dry_run
