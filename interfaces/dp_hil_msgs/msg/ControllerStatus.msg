# dp-hil: the internals of one step of the adaptive backstepping quaternion DP controller.
# Published on {ns}/controller/status once per answered state. Symbols follow the seed and
# Fossen (2021). Frames: NED world, body x forward / y starboard / z down.

# Definition version; bumped on any change to the fields below.
uint8 VERSION = 1

# stamp: the stamp of the state this step answered (as the wrench's); frame_id: empty.
std_msgs/Header header

# Backstepping errors. z1 = [p - p_d (NED, m); 2 eps_e (rad, small-angle rotation vector)],
# z2 = nu - alpha (body frame; m/s, rad/s).
float64[6] z1
float64[6] z2
# Compound Lyapunov function V = V1 + V2 + V_theta + V_d (mixed units).
float64 lyapunov_v
# Scalar part of the error quaternion dq = q_d* x q, sign chosen so that eta_e >= 0; det J_e.
float64 eta_e

# Adaptive estimates: damping Theta_hat, interleaved [d_lin_1, d_quad_1, ..., d_lin_6, d_quad_6]
# (N s/m, N s^2/m^2; N m s/rad, N m s^2/rad^2), and the disturbance tau_d_hat (body; N, N m).
float64[12] theta_hat
float64[6] tau_d_hat

# The law's wrench before saturation to the vehicle's per-axis limits (body; N, N m).
float64[6] tau_unsaturated
# Per axis [X Y Z K M N]: the wrench was clipped to its limit.
bool[6] saturated
# Theta_hat was projected back into its admissible set this step.
bool projected
# Per axis: adaptation held (not integrated) this step, e.g. because that axis saturated.
bool[6] adaptation_frozen
# J_e was (near) singular (eta_e close to 0, a 180 deg attitude error) and the step was guarded.
bool singular

# Wall time the pure step took, ns; steps computed since start.
uint64 compute_time_ns
uint64 steps

# Payloads rejected since start: total, and per reason (parallel arrays, sorted by reason).
uint64 rejected_total
string[] reject_reasons
uint64[] reject_counts

# A setpoint has been received (false: holding the pose at start-up).
bool has_setpoint
