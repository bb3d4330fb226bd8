# Stiffness indicator p -> Baxter left-arm joint stiffness: THE one mapping of the package.
# Read by stiffness_estimator, dmp_planner and impedance_bridge through
# dmp_impedance.stiffness_map.load_mapping(path=None). Not a ROS parameter file.
#
#   p_hat = clip((p - p_min) / (p_max - p_min), 0, 1)
#   linear: s = p_hat            tanh: s = tanh(tanh_b * p_hat / 2) / tanh(tanh_b / 2)
#   K_j   = k_min_j + (k_max_j - k_min_j) * s        clamped to [k_min_j, k_max_j]
#   |dK_j/dt| <= max_rate_j;  stale stream / fault: K -> k_safe with time constant safe_tau_s
#
# Bounds: Rethink baxter_examples JointSpringsExample.cfg (torque mode): default springs as
# k_min, maximum springs as k_max (shared/reference/emg.md section 1.5). Validate on the robot
# before raising k_max.
version: 1
units: N*m/rad
joint_names: [left_s0, left_s1, left_e0, left_e1, left_w0, left_w1, left_w2]
form: linear            # linear | tanh
tanh_b: 3.0             # tanh steepness (used only when form: tanh), > 0
p_min: 0.0              # indicator giving k_min
p_max: 1.0              # indicator giving k_max
k_min: [10.0, 15.0, 5.0, 5.0, 3.0, 2.0, 1.5]     # N*m/rad
k_max: [30.0, 30.0, 15.0, 15.0, 9.0, 4.0, 4.0]   # N*m/rad
k_safe: [10.0, 15.0, 5.0, 5.0, 3.0, 2.0, 1.5]    # N*m/rad, compliant fallback (= k_min)
max_rate: [40.0, 30.0, 20.0, 20.0, 12.0, 4.0, 5.0]  # N*m/rad/s (full range in 0.5 s)
safe_tau_s: 0.5         # s, time constant of the ramp to k_safe
