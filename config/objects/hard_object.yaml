# The new, harder object of the generalization trials (paper Fig. 5). Base frame, SI units.
# Tuned in simulation (dmp_impedance.task.simulate_impedance_cut: joint impedance in torque
# mode, D = 2*0.7*sqrt(K*M_ii), gravity compensation by the robot, 1 s hold at the end) along
# reference_motion, with the joint stiffness of config/stiffness_mapping.yaml (version 1, linear,
# k_min = [10, 15, 5, 5, 3, 2, 1.5], k_max = [30, 30, 15, 15, 9, 4, 4] N m/rad):
#   terminal indicator p:   0.65 -> stalls at 42.9 mm, 0.80 -> stalls at 48.4 mm,
#                           0.90 -> cut through (50 mm); the threshold is p* = 0.85
#   (the same along dmp_impedance.demonstration.CutDemonstration's default path, and it holds
#   if the arm ends up to 2 mm short of / 1 mm past the demonstrated end height)
# The outcome follows from the force the impedance can build up (~ k_z * 6 cm) against the
# resistance F_c + mu_d * depth; change the material or the mapping and it changes.
name: hard_object
description: thicker, tougher block; only a stiff arm (indicator > ~0.85) cuts it through
block:
  center_xy: [0.65, 0.60]     # m
  size_xy: [0.20, 0.20]       # m
  bottom_z: -0.01             # m
  thickness: 0.05             # m  -> top at z = 0.04
material:
  contact_stiffness: 3000.0   # N/m
  fracture_force: 1.594       # N
  friction_per_depth: 16.0    # N/m  -> resistance at full depth 2.39 N
  viscosity: 5.0              # N s/m
reference_motion:             # the demonstrated cut (same as demo_object.yaml)
  xy: [0.65, 0.60]
  start_z: 0.10
  end_z: -0.07
  duration: 7.0
