# Stiffness indicator p -> Baxter left-arm joint stiffness: THE one mapping of the package.
# Read by stiffness_estimator, dmp_planner and impedance_bridge through
# dmp_impedance.stiffness_map.load_mapping(path=None). Not a ROS parameter file.
#
#   p_hat = clip((p - p_min) / (p_max - p_min), 0, 1)
#   exponential: K_j = k_min_j (k_max_j / k_min_j)^p_hat      (linear / tanh forms also exist)
#   |dK_j/dt| <= max_rate_j;  stale stream / fault: K -> k_safe with time constant safe_tau_s
#
# Why these numbers (docs/STIFFNESS_MAPPING.md has the derivation; benchmarks/STIFFNESS_LIMITS.md
# the measurements):
# * k_min: Rethink's default springs of the torque-mode JointSprings example
#   (baxter_examples/cfg/JointSpringsExample.cfg, shared/reference/emg.md sec. 1.5) [V]: the
#   compliant, well-tested state, given to the tutor's relaxed co-contraction.
# * k_max: the torque limit at a 0.25 rad tracking error, tau_max / 0.25 rad = 200 N m/rad (s0-e1,
#   tau_max 50 N m) and 60 N m/rad (w0-w2, 15 N m), the binding one of three bounds:
#   - the largest gain the 1 kHz law keeps stable in the simulator with a one-period state delay,
#     divided by a gain margin of 4: >= 1360 (w0) .. > 25000 (s1) N m/rad, measured;
#   - the SEA spring / 3 (passivity ceiling of a series-elastic joint; Rethink spec 843 / 250
#     N m/rad, unverified): 281 / 83 N m/rad;
#   - tau_max / 0.25 rad: 200 / 60 N m/rad.
#   At the cut pose this spans 44 -> 777 N/m vertical endpoint stiffness (knife held in its
#   kerf), relaxed-to-moderately-stiff human arm range (0.2-1 kN/m).
# * form exponential: equal steps of co-contraction multiply the stiffness by equal factors, so
#   the 5-40x span is spread evenly over the indicator (no shape parameter of its own).
# * p_min = 0.2: the tutor's relaxed co-contraction while holding the knife (the demonstration's
#   rest level) gives k_min; p_max = 1 (maximal co-contraction) gives k_max.
# * max_rate: the full range in 0.5 s, as before. k_safe = k_min.
# Validate on the robot before raising k_max: no public source runs Baxter's torque mode above
# ~30 N m/rad (cutting.md sec. 3.2).
version: 1
units: N*m/rad
joint_names: [left_s0, left_s1, left_e0, left_e1, left_w0, left_w1, left_w2]
form: exponential       # linear | tanh | exponential
tanh_b: 3.0             # tanh steepness (used only when form: tanh), > 0
p_min: 0.2              # indicator giving k_min (the tutor's relaxed level)
p_max: 1.0              # indicator giving k_max
k_min: [10.0, 15.0, 5.0, 5.0, 3.0, 2.0, 1.5]          # N*m/rad, Rethink default springs
k_max: [200.0, 200.0, 200.0, 200.0, 60.0, 60.0, 60.0]  # N*m/rad, tau_max / 0.25 rad
k_safe: [10.0, 15.0, 5.0, 5.0, 3.0, 2.0, 1.5]          # N*m/rad, compliant fallback (= k_min)
max_rate: [380.0, 370.0, 390.0, 390.0, 114.0, 116.0, 117.0]  # N*m/rad/s (full range in 0.5 s)
safe_tau_s: 0.5         # s, time constant of the ramp to k_safe
