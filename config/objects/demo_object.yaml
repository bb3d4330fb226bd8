# Demonstration object of the cutting task (dmp_impedance.task, loaded by fake_baxter's
# `task_object` parameter). Plain data file, not a ROS parameter file. Base frame, SI units.
# A soft block (think tofu): every stiffness the mapping in config/stiffness_mapping.yaml can
# give (p = 0 .. 1) cuts it through along reference_motion, and so does position mode.
name: demo_object
description: soft block used for the demonstration (cut by any indicator 0..1)
block:
  center_xy: [0.65, 0.60]     # m, footprint centre (the knife line x = 0.65, y = 0.60)
  size_xy: [0.20, 0.20]       # m, footprint (the tip drifts a few cm outward under load)
  bottom_z: -0.01             # m, the block rests on two supports; the cut line below is free
  thickness: 0.04             # m  -> top at z = 0.03
material:
  contact_stiffness: 1500.0   # N/m, elastic contact stiffness k_e
  fracture_force: 0.30        # N, F_c: force needed to advance the cut
  friction_per_depth: 4.0     # N/m, mu_d: blade friction per metre of cut depth
  viscosity: 3.0              # N s/m, b: viscous resistance to the tip velocity
# The demonstrated cut (dmp_impedance.task.reference_cut): knife vertical, tip straight down
# along z at xy, minimum-jerk from start_z to end_z in `duration` s. The hard object was tuned
# for exactly this path (end 6 cm below the block bottom): demonstrate it, or retune.
reference_motion:
  xy: [0.65, 0.60]            # m
  start_z: 0.10               # m
  end_z: -0.07                # m
  duration: 7.0               # s
